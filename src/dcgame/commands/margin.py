"""``dcgame margin``: Lemma 1 margins over (π, r_s) and the Theorem 1 evidence bound, as tables and figures.

Glue only: the formulas are :mod:`dcgame.theory.resilience`, the local rollouts :mod:`dcgame.theory.rollout`.
Everything is computed before anything is written, so bad input writes nothing.

Files written to ``--out``:

- ``margin_grid.csv``: one row per (mode, π_0, r_s): α, ‖P‖, ‖K‖, ‖Ā_cl‖, ε_av, ‖E_i‖, m_i,
  true margin −λ_max(A_cl^iᵀPA_cl^i − P), spectral radius, Lemma 1 condition, Schur stability.
- ``margin_summary.csv``: per (mode, r_s): the π_0 ranges where m_i > 0 and where A_cl^i is
  Schur stable, and the margins at the belief on the other mode (the "blind" belief).
- ``theorem1_steps.csv``, ``theorem1_summary.csv``: per rollout variant and r_s.
- ``margin_heatmap.png/.pdf``, ``theorem1_bound.png/.pdf``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import DcgameError
from ..model import SwitchedLinearModel, paper_model
from ..studies.paper import PAPER_R_S
from ..theory.resilience import belief_grid, e_bar_from_covariance, kalman_error_covariance, lemma1_terms
from ..theory.rollout import theorem1_check, theorem1_summary

__all__ = ["add_parser", "run", "load_model", "margin_tables", "theorem1_tables", "parse_floats"]


def parse_floats(text: str, option: str) -> tuple[float, ...]:
    """'0.25,1,4' → (0.25, 1.0, 4.0), or DcgameError naming the option."""
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise DcgameError(f"{option}: expected comma-separated numbers, got {text!r}") from None
    if not values:
        raise DcgameError(f"{option}: expected at least one number")
    return values


def load_model(study: str | None) -> SwitchedLinearModel:
    """The paper's model, or the plant of a study file (``--study FILE``, see :mod:`dcgame.study`)."""
    if study is None:
        return paper_model()
    if not Path(study).is_file():
        raise DcgameError(f"--study: no such file {study!r}")
    from ..study import Study

    return Study.from_toml(study).config.model


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "margin",
        help="Lemma 1 resilience margins over (belief, r_s) and the Theorem 1 evidence bound",
        description="Tables and figures of Lemma 1 (m_i, true Lyapunov margin, Schur stability) on a "
        "(pi_0, r_s) grid and of Theorem 1 (|l| vs its bound) on local noise-free rollouts.",
    )
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument(
        "--study", default=None, help="study file (TOML) whose plant to use; default the paper's"
    )
    parser.add_argument("--pi-points", type=int, default=101, help="points of the pi_0 grid on [0, 1]")
    parser.add_argument("--r-s", default=None, help="comma-separated r_s grid; default 25 points 0.25..16")
    parser.add_argument(
        "--theorem-pi", type=float, default=0.0, help="fixed belief pi_0 of the Theorem 1 rollouts"
    )
    parser.add_argument("--true-mode", type=int, default=0, help="active mode of the Theorem 1 rollouts")
    parser.add_argument("--steps", type=int, default=50, help="steps of the Theorem 1 rollouts")
    parser.add_argument("--level", type=float, default=0.997, help="confidence level for e_bar (Remark)")
    parser.add_argument("--no-figures", action="store_true", help="tables only")
    return parser


def margin_tables(
    model: SwitchedLinearModel, pis: np.ndarray, r_s: np.ndarray
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``margin_grid`` and ``margin_summary`` for a two-mode model (π_0 grid × r_s grid)."""
    if model.n_modes != 2:
        raise DcgameError(f"margin: the (pi_0, r_s) grid needs a two-mode plant, got {model.n_modes} modes")
    P, RS = np.meshgrid(pis, r_s, indexing="ij")
    terms = lemma1_terms(model, belief_grid(P.ravel()), RS.ravel())
    frames = []
    for i in range(model.n_modes):
        frames.append(
            pd.DataFrame(
                {
                    "mode": i,
                    "pi0": P.ravel(),
                    "r_s": RS.ravel(),
                    "alpha": terms.alpha,
                    "norm_P": terms.norm_P,
                    "norm_K": terms.norm_K,
                    "norm_Acl_bar": terms.norm_Acl_bar,
                    "eps_av": terms.eps_av[:, i],
                    "eps_exact": terms.eps_exact[:, i],
                    "margin": terms.margin[:, i],
                    "true_margin": terms.true_margin[:, i],
                    "spectral_radius": terms.spectral_radius[:, i],
                    "condition_holds": terms.condition_holds[:, i],
                    "schur": terms.schur[:, i],
                }
            )
        )
    grid = pd.concat(frames, ignore_index=True)
    rows = []
    for (mode, r), g in grid.groupby(["mode", "r_s"], sort=True):
        holds, schur = g[g["condition_holds"]], g[g["schur"]]
        blind = g.loc[(g["pi0"] - (1.0 if mode == 1 else 0.0)).abs().idxmin()]  # belief on the other mode
        own = g.loc[(g["pi0"] - (1.0 if mode == 0 else 0.0)).abs().idxmin()]
        rows.append(
            {
                "mode": mode,
                "r_s": r,
                "lemma1_pi0_min": holds["pi0"].min() if len(holds) else np.nan,
                "lemma1_pi0_max": holds["pi0"].max() if len(holds) else np.nan,
                "schur_pi0_min": schur["pi0"].min() if len(schur) else np.nan,
                "schur_pi0_max": schur["pi0"].max() if len(schur) else np.nan,
                "margin_own_belief": own["margin"],
                "true_margin_own_belief": own["true_margin"],
                "margin_blind_belief": blind["margin"],
                "true_margin_blind_belief": blind["true_margin"],
                "radius_blind_belief": blind["spectral_radius"],
            }
        )
    return grid, pd.DataFrame(rows)


def theorem1_tables(
    model: SwitchedLinearModel, r_s: np.ndarray, *, pi0: float, true_mode: int, steps: int, level: float
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Theorem 1 on three rollout variants per r_s: Lemma 1's m_i; the true margin with ē = 0;
    the true margin with ē from the Kalman error covariance at ``level`` (errors drawn in the ball)."""
    belief = belief_grid(np.full(len(r_s), pi0))
    labels = pd.DataFrame({"r_s": r_s})
    e_bar = e_bar_from_covariance(kalman_error_covariance(model), level)
    variants = [
        ("lemma1 margin, e_bar=0", dict(margin="lemma1")),
        ("true margin, e_bar=0", dict(margin="true")),
        (
            f"true margin, e_bar={e_bar:.3g} (level {level:g})",
            dict(margin="true", e_bar=e_bar, e_bar_level=level, rng=np.random.default_rng(0)),
        ),
    ]
    steps_frames, summaries = [], []
    for name, kw in variants:
        table = theorem1_check(model, belief, r_s, true_mode=true_mode, steps=steps, labels=labels, **kw)
        table.insert(0, "variant", name)
        steps_frames.append(table)
        summary = theorem1_summary(table, ["r_s"])
        summary.insert(0, "variant", name)
        summaries.append(summary)
    steps_table = pd.concat(steps_frames, ignore_index=True)
    steps_table.insert(1, "pi0", pi0)
    summary = pd.concat(summaries, ignore_index=True)
    summary.insert(1, "pi0", pi0)
    return steps_table, summary


def _monotone_report(summary: pd.DataFrame) -> list[str]:
    lines = []
    for mode, g in summary.groupby("mode"):
        g = g.sort_values("r_s")
        tm = g["true_margin_blind_belief"].to_numpy()
        trend = np.diff(tm)
        if np.all(trend <= 0):
            verdict = "grows with aggressiveness (falls as r_s grows) everywhere"
        elif np.all(trend >= 0):
            verdict = "falls with aggressiveness everywhere"
        else:
            peak = g["r_s"].to_numpy()[int(np.argmax(tm))]
            verdict = f"is not monotone in r_s: largest at r_s = {peak:g}"
        lines.append(
            f"mode {mode}: true margin at the blind belief (all mass on the other mode) {verdict}; "
            f"range {tm.min():.4g} .. {tm.max():.4g}"
        )
    return lines


def run(args: argparse.Namespace) -> int:
    from ..io import prepare_output_dir, write_csv

    if args.pi_points < 2:
        raise DcgameError(f"--pi-points: expected an integer >= 2, got {args.pi_points}")
    if not (0.0 <= args.theorem_pi <= 1.0):
        raise DcgameError(f"--theorem-pi: expected a belief in [0, 1], got {args.theorem_pi}")
    if args.steps < 1:
        raise DcgameError(f"--steps: expected a positive integer, got {args.steps}")
    if not (0.0 < args.level < 1.0):
        raise DcgameError(f"--level: expected a value in (0, 1), got {args.level}")
    if args.true_mode not in (0, 1):
        raise DcgameError(f"--true-mode: expected 0 or 1, got {args.true_mode}")
    r_s = np.array(parse_floats(args.r_s, "--r-s") if args.r_s else 2.0 ** np.linspace(-2, 4, 25))
    if np.any(~np.isfinite(r_s)) or np.any(r_s <= 0):
        raise DcgameError(f"--r-s: expected values > 0, got {r_s.tolist()}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise DcgameError(f"--out: {str(out)!r} is a file, expected a folder")
    model = load_model(args.study)
    pis = np.linspace(0.0, 1.0, args.pi_points)
    grid, summary = margin_tables(model, pis, r_s)
    theorem_r_s = np.array(PAPER_R_S) if args.r_s is None else r_s
    steps_table, t_summary = theorem1_tables(
        model, theorem_r_s, pi0=args.theorem_pi, true_mode=args.true_mode, steps=args.steps, level=args.level
    )

    folder = prepare_output_dir(out)
    write_csv(grid, folder / "margin_grid.csv")
    write_csv(summary, folder / "margin_summary.csv")
    write_csv(steps_table, folder / "theorem1_steps.csv")
    write_csv(t_summary, folder / "theorem1_summary.csv")
    if not args.no_figures:
        from ..plotting_theory import margin_heatmap, theorem1_figure

        margin_heatmap(grid, folder / "margin_heatmap", model.mode_names)
        theorem1_figure(t_summary, folder / "theorem1_bound")

    shown = summary[summary["r_s"].isin(PAPER_R_S)] if summary["r_s"].isin(PAPER_R_S).any() else summary
    with pd.option_context("display.width", 160, "display.max_columns", 20, "display.precision", 4):
        print("Lemma 1 on the (pi_0, r_s) grid (pi0 ranges where m_i > 0 / where A_cl^i is Schur stable):")
        print(shown.to_string(index=False))
        print()
        for line in _monotone_report(summary):
            print(line)
        print()
        print(f"Theorem 1 on local noise-free rollouts (pi_0 = {args.theorem_pi:g}, mode {args.true_mode}):")
        cols = ["variant", "r_s", "sum_abs_ell", "sum_bound", "max_ratio", "holds_every_step", "status"]
        print(t_summary[cols].to_string(index=False))
    print(f"\nwrote {folder}")
    return 0
