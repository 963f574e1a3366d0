"""``dcgame margin``: Lemma 1 margins, certified margins, Theorem 1 on local trajectories and on
the dwell intervals of engine trajectories, and how much the margin drives the bound.

Glue only: the formulas are :mod:`dcgame.theory.resilience`, the local trajectories
:mod:`dcgame.theory.rollout`, the dwell intervals :mod:`dcgame.theory.dwell`. Everything is
computed before anything is written, so bad input writes nothing.

With ``--study FILE`` the plant, the r_s grid, the switching scenarios (schedules and β), the
seeds, the horizon and the detector come from the study file; any number of modes M ≥ 2 is
handled (beliefs on the edges between mode 0 and each other mode). Theorem 1 is stated for two
modes: its local rollouts and the sensitivity ∂ω/∂m_i run only when M = 2, and the command says
so otherwise; the dwell-interval tables apply the theorem's chain to each switch's mode pair.

Files written to ``--out`` (default ``results/margin``), manifest last:

- ``margin_grid.csv``: one row per (mode, edge, π_0, r_s): Lemma 1's terms, the true Lyapunov
  margin, the spectral radius, the condition and Schur flags.
- ``margin_summary.csv``: per (mode, edge, r_s): belief ranges with m_i > 0 and with A_cl^i
  Schur, and at the own and the blind belief: m_i, true margin, certified decrease rates.
- ``theorem1_region.csv``: per (pair, margin, r_s): the π_0 region where Theorem 1's hypotheses
  hold (m_0 > 0 and m_1 > 0), boundaries refined (:mod:`dcgame.theory.applicability`).
- ``output_feedback_map.csv``: per (r_s, true mode, belief, alternative): the augmented loop's
  spectral radius, decrease rate, stationary evidence drift and post-switch transient beside
  Lemma 1's state-feedback loop (:mod:`dcgame.theory.loop`); one-hot beliefs and every edge.
- ``theorem1_steps.csv``, ``theorem1_summary.csv``, ``theorem1_sensitivity.csv`` (M = 2).
- ``dwell_intervals.csv`` (per trajectory and switch), ``dwell_summary.csv`` (medians per
  scenario, r_s and mode pair).
- ``margin_heatmap.png/.pdf``, ``output_feedback.png/.pdf``, ``theorem1_bound.png/.pdf`` (M = 2),
  ``dwell_bound.png/.pdf``.
- ``manifest.json``.
"""

from __future__ import annotations

import argparse
import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..detector import DetectorConfig
from ..errors import DcgameError
from ..model import SwitchedLinearModel, paper_model
from ..schedules import PeriodicSchedule
from ..studies.paper import PAPER_R_S, PART2_SEED_START
from ..theory.resilience import (
    belief_grid,
    certified_rates,
    e_bar_from_covariance,
    kalman_error_covariance,
    lemma1_terms,
    margin_sensitivity,
    theorem1_terms,
)
from . import add_plugin_option

__all__ = [
    "add_parser",
    "run",
    "load_model",
    "load_study",
    "StudyInputs",
    "margin_tables",
    "theorem1_tables",
    "sensitivity_table",
    "dwell_tables",
    "margin_report",
    "parse_floats",
]

MANIFEST_FILE = "manifest.json"
DEFAULT_OUT = "results/margin"


def parse_floats(text: str, option: str) -> tuple[float, ...]:
    """'0.25,1,4' → (0.25, 1.0, 4.0), or DcgameError naming the option."""
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise DcgameError(f"{option}: expected comma-separated numbers, got {text!r}") from None
    if not values:
        raise DcgameError(f"{option}: expected at least one number")
    return values


@dataclass(frozen=True)
class StudyInputs:
    """What the theory commands take from a study file (or the paper's defaults).

    Attributes
    ----------
    model : SwitchedLinearModel
    r_s : tuple of float
        The study's r_s grid (the paper's seven values by default).
    scenarios : tuple of (name, Schedule, beta)
        Switching scenarios whose detector has no transition prior.
    fixed : tuple of (name, Schedule, beta)
        Fixed-mode scenarios.
    seeds : tuple of int
    horizon : int
    detector : DetectorConfig
    baseline_r_s : float
    source : str
        ``"paper"`` or the study file's path.
    skipped : tuple of str
        Scenarios left out (and why).
    """

    model: SwitchedLinearModel
    r_s: tuple[float, ...]
    scenarios: tuple[tuple[str, Any, float], ...]
    fixed: tuple[tuple[str, Any, float], ...]
    seeds: tuple[int, ...]
    horizon: int
    detector: DetectorConfig
    baseline_r_s: float
    source: str
    skipped: tuple[str, ...] = ()


def paper_inputs() -> StudyInputs:
    """The paper's plant with the Part II switching scenario (H = 200, β = 1) and seeds 1018…."""
    from ..schedules import FixedSchedule

    return StudyInputs(
        model=paper_model(),
        r_s=tuple(PAPER_R_S),
        scenarios=(("periodic_H200_beta1", PeriodicSchedule(200), 1.0),),
        fixed=(("fixed_beta1", FixedSchedule(0), 1.0),),
        seeds=tuple(range(PART2_SEED_START, PART2_SEED_START + 20)),
        horizon=600,
        detector=DetectorConfig(),
        baseline_r_s=0.25,
        source="paper",
    )


def load_study(study: str | None) -> StudyInputs:
    """The paper's inputs, or those of a study file (read with :meth:`dcgame.study.Study.from_toml`)."""
    if study is None:
        return paper_inputs()
    if not Path(study).is_file():
        raise DcgameError(f"--study: no such file {study!r}")
    from ..study import Study

    cfg = Study.from_toml(study).config
    switching, fixed, skipped = [], [], []
    for s in cfg.scenarios:
        entry = (s.name, s.schedule, float(s.beta))
        if s.schedule.kind == "fixed":
            fixed.append(entry)
        elif s.detector.transition is not None:
            skipped.append(f"{s.name} (detector with a transition prior)")
        else:
            switching.append(entry)
    seeds = tuple(sorted({seed for part in cfg.parts for seed in part.seeds}))
    return StudyInputs(
        model=cfg.model,
        r_s=tuple(cfg.r_s),
        scenarios=tuple(switching),
        fixed=tuple(fixed),
        seeds=seeds,
        horizon=int(cfg.horizon),
        detector=cfg.detector,
        baseline_r_s=float(cfg.baseline_r_s),
        source=str(study),
        skipped=tuple(skipped),
    )


def load_model(study: str | None) -> SwitchedLinearModel:
    """The paper's model, or the plant of a study file."""
    return load_study(study).model


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "margin",
        help="Lemma 1 and certified margins, where Theorem 1 applies, the output-feedback map, "
        "Theorem 1 on local and engine trajectories",
        description="Tables and figures of Lemma 1 (m_i, true and certified Lyapunov margins, Schur "
        "stability) over (belief, r_s), of Theorem 1 (|l| vs its bound) on local closed-loop "
        "trajectories (two modes) and summed over the dwell intervals of engine trajectories, and "
        "of the sensitivity d omega / d m_i.",
    )
    parser.add_argument("--out", default=DEFAULT_OUT, help=f"output folder (default: {DEFAULT_OUT})")
    parser.add_argument(
        "--study",
        default=None,
        help="study file (TOML): its plant, r_s grid, switching scenarios, seeds, horizon, detector",
    )
    add_plugin_option(parser)
    parser.add_argument("--pi-points", type=int, default=101, help="points of the pi_0 grid on [0, 1]")
    parser.add_argument(
        "--r-s", default=None, help="comma-separated r_s grid; default the study's (the paper's)"
    )
    parser.add_argument(
        "--theorem-pi", type=float, default=0.0, help="fixed belief pi_0 of the Theorem 1 rollouts"
    )
    parser.add_argument("--true-mode", type=int, default=0, help="active mode of the Theorem 1 rollouts")
    parser.add_argument("--steps", type=int, default=50, help="steps of the Theorem 1 rollouts")
    parser.add_argument(
        "--confidence",
        type=float,
        default=0.99,
        help="probability that (A2) holds on every step and observer (union bound); default 0.99",
    )
    parser.add_argument(
        "--dwell-seeds", type=int, default=5, help="seeds of the dwell-interval tables (default 5)"
    )
    parser.add_argument(
        "--transient-steps",
        type=int,
        default=20,
        help="steps of the post-switch evidence transient in the output-feedback map (default 20)",
    )
    parser.add_argument("--no-figures", action="store_true", help="tables and manifest only")
    return parser


def _edge_beliefs(pis: np.ndarray, n_modes: int, other: int) -> np.ndarray:
    """π = π_0 e_0 + (1 − π_0) e_other, shape (G, M); the paper's π for M = 2."""
    belief = np.zeros((len(pis), n_modes))
    belief[:, 0] = pis
    belief[:, other] += 1.0 - pis
    return belief


def margin_tables(
    model: SwitchedLinearModel, pis: np.ndarray, r_s: np.ndarray
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``margin_grid`` and ``margin_summary`` over π_0 × r_s on every edge 0–j of the simplex."""
    M = model.n_modes
    P, RS = np.meshgrid(pis, r_s, indexing="ij")
    frames, rows = [], []
    for other in range(1, M):
        belief = _edge_beliefs(P.ravel(), M, other)
        terms = lemma1_terms(model, belief, RS.ravel())
        for i in range(M):
            frames.append(
                pd.DataFrame(
                    {
                        "mode": i,
                        "edge": other,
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
        # Own belief (all mass on the active mode's end of the edge) and blind belief (the other end).
        ends = _edge_beliefs(np.array([1.0, 0.0]), M, other)
        for r in r_s:
            end_terms = lemma1_terms(model, ends, np.full(2, r))
            rates = certified_rates(end_terms, model)
            for i in range(M):
                if i not in (0, other):
                    continue
                own, blind = (0, 1) if i == 0 else (1, 0)
                rows.append(
                    {
                        "mode": i,
                        "edge": other,
                        "r_s": r,
                        "margin_own_belief": end_terms.margin[own, i],
                        "true_margin_own_belief": end_terms.true_margin[own, i],
                        "margin_blind_belief": end_terms.margin[blind, i],
                        "true_margin_blind_belief": end_terms.true_margin[blind, i],
                        "radius_blind_belief": end_terms.spectral_radius[blind, i],
                        "rate_lemma1_blind": rates.lemma1[blind, i],
                        "rate_true_blind": rates.true_margin[blind, i],
                        "rate_P_blind": rates.P_rate[blind, i],
                        "rate_certified_blind": rates.certified[blind, i],
                        "certificate_c_blind": rates.certificate_c[blind, i],
                    }
                )
    grid = pd.concat(frames, ignore_index=True)
    summary = pd.DataFrame(rows)
    ranges = []
    for (mode, edge, r), g in grid.groupby(["mode", "edge", "r_s"], sort=True):
        holds, schur = g[g["condition_holds"]], g[g["schur"]]
        ranges.append(
            {
                "mode": mode,
                "edge": edge,
                "r_s": r,
                "lemma1_pi0_min": holds["pi0"].min() if len(holds) else np.nan,
                "lemma1_pi0_max": holds["pi0"].max() if len(holds) else np.nan,
                "schur_pi0_min": schur["pi0"].min() if len(schur) else np.nan,
                "schur_pi0_max": schur["pi0"].max() if len(schur) else np.nan,
            }
        )
    summary = pd.DataFrame(ranges).merge(summary, on=["mode", "edge", "r_s"], how="inner")
    return grid, summary


def theorem1_tables(
    model: SwitchedLinearModel,
    r_s: np.ndarray,
    *,
    pi0: float,
    true_mode: int,
    steps: int,
    confidence: float,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Theorem 1 on local closed-loop trajectories, four variants per r_s: Lemma 1's m_i; the true
    margin with ē = 0; the true margin with ē from the matched Kalman covariances only; the true
    margin with ē covering every observer of the bank (stationary matched and mismatched error
    covariances at this belief and r_s; skipped where the augmented loop has none). Both ē are at
    the per-step level that gives ``confidence`` over the rollout (union bound); errors are drawn
    in the ball."""
    from ..theory.resilience import a2_radius, observer_error_covariances
    from ..theory.rollout import theorem1_check, theorem1_summary

    belief = belief_grid(np.full(len(r_s), pi0))
    labels = pd.DataFrame({"r_s": r_s})
    level = 1 - (1 - confidence) / (2 * steps)
    e_bar = e_bar_from_covariance(kalman_error_covariance(model), level)
    variants = [
        ("lemma1 margin, e_bar=0", None, dict(margin="lemma1")),
        ("true margin, e_bar=0", None, dict(margin="true")),
        (
            f"true margin, e_bar={e_bar:.3g} (matched filters only)",
            None,
            dict(
                margin="true",
                e_bar=e_bar,
                e_bar_level=level,
                rng=np.random.default_rng(0),
                a2_covers="the matched filter of each mode only (its own mode active; the mismatched "
                "observer's error is not covered)",
            ),
        ),
    ]
    bank = a2_radius(
        observer_error_covariances(model, belief, r_s, true_mode), steps=steps, confidence=confidence
    )[0]
    for g in np.flatnonzero(np.isfinite(bank)):
        variants.append(
            (
                "true margin, e_bar of the whole bank",
                g,
                dict(
                    margin="true",
                    e_bar=float(bank[g]),
                    e_bar_level=level,
                    rng=np.random.default_rng(1),
                    a2_covers="every observer of the bank (stationary matched and mismatched covariances "
                    "at this belief)",
                ),
            )
        )
    steps_frames, summaries = [], []
    for name, point, kw in variants:
        sel = slice(None) if point is None else slice(point, point + 1)
        table = theorem1_check(
            model, belief[sel], r_s[sel], true_mode=true_mode, steps=steps, labels=labels.iloc[sel], **kw
        )
        table.insert(0, "variant", name)
        steps_frames.append(table)
        summary = theorem1_summary(table, ["r_s"])
        summary.insert(0, "variant", name)
        summary["e_bar"] = kw.get("e_bar", 0.0)
        summaries.append(summary)
    missing = [f"{r:g}" for r in r_s[~np.isfinite(bank)]]
    if missing:
        summaries.append(
            pd.DataFrame(
                {
                    "variant": "true margin, e_bar of the whole bank",
                    "r_s": r_s[~np.isfinite(bank)],
                    "status": "no stationary covariance (mismatched observer's loop unstable)",
                }
            )
        )
    steps_table = pd.concat(steps_frames, ignore_index=True)
    steps_table.insert(1, "pi0", pi0)
    summary = pd.concat(summaries, ignore_index=True)
    summary.insert(1, "pi0", pi0)
    return steps_table, summary


def sensitivity_table(model: SwitchedLinearModel, r_s: np.ndarray, pi0: float) -> pd.DataFrame:
    """Per r_s: c_P, K̄, ρ_i, the state coefficient of ω, ∂ω/∂m_i, elasticity and span (true margins)."""
    terms = theorem1_terms(model, belief_grid(np.full(len(r_s), pi0)), r_s, margin="true")
    sens = margin_sensitivity(terms, model)
    return pd.DataFrame(
        {
            "r_s": r_s,
            "pi0": pi0,
            "status": terms.status,
            "c_P": terms.c_P,
            "K_bar": terms.K_bar,
            "m_0": terms.margin_used[:, 0],
            "m_1": terms.margin_used[:, 1],
            "rho_0": terms.rho[:, 0],
            "rho_1": terms.rho[:, 1],
            "c_P_rho_0": terms.c_P * terms.rho[:, 0],
            "c_P_rho_1": terms.c_P * terms.rho[:, 1],
            "omega_state": terms.omega_state,
            "d_omega_dm_0": sens.d_omega_dm[:, 0],
            "d_omega_dm_1": sens.d_omega_dm[:, 1],
            "elasticity_0": sens.elasticity[:, 0],
            "elasticity_1": sens.elasticity[:, 1],
            "span_0": sens.span[:, 0],
            "span_1": sens.span[:, 1],
        }
    )


def dwell_tables(
    inputs: StudyInputs, r_s: np.ndarray, *, n_seeds: int, confidence: float
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Dwell intervals of every switching scenario × r_s × the first ``n_seeds`` seeds, with the
    realised errors (sure) and with the (A2) radius at ``confidence`` (union bound over the horizon)."""
    from ..studies.sweep import Scenario, Sweep
    from ..theory.dwell import dwell_study, dwell_summary

    if not inputs.scenarios:
        return pd.DataFrame(), pd.DataFrame()
    scenarios = tuple(Scenario(name, schedule, beta) for name, schedule, beta in inputs.scenarios)
    seeds = inputs.seeds[:n_seeds]
    sweep = Sweep(inputs.model, scenarios, tuple(r_s), seeds, inputs.horizon, float(r_s[0]), inputs.detector)
    batch, labels = sweep.batch()
    labels = labels[["seed", "scenario", "beta", "r_s"]]
    from ..engine import simulate

    result = simulate(inputs.model, batch, detector=inputs.detector, traces=True)
    tables = []
    variants = (
        ("realised", None, "all"),
        (f"confidence {confidence:g}", confidence, "all"),
        (f"confidence {confidence:g}, post-detection loops only", confidence, "post-detection"),
    )
    for e_name, conf, configurations in variants:
        table, _ = dwell_study(
            inputs.model,
            batch,
            labels,
            detector=inputs.detector,
            confidence=conf,
            result=result,
            configurations=configurations,
        )
        if not table.empty:
            table.insert(0, "e_bar", e_name)
            tables.append(table)
    if not tables:
        return pd.DataFrame(), pd.DataFrame()
    intervals = pd.concat(tables, ignore_index=True)
    summary = dwell_summary(intervals, ["e_bar", "scenario", "r_s", "mode_from", "mode_to"])
    return intervals, summary


def applicability_tables(model: SwitchedLinearModel, r_s: np.ndarray, *, pi_points: int) -> pd.DataFrame:
    """Where Theorem 1's hypotheses hold, per r_s, with Lemma 1's and with the true margins.

    Two modes: the plant itself (``pair`` "0,1"); M > 2: each two-mode sub-plant {0, j}, whose
    beliefs are the edge 0–j of the simplex (Lemma 1's terms on the edge equal the sub-plant's).
    """
    from ..theory.applicability import applicability_region
    from ..theory.resilience import two_mode_subplant

    frames = []
    for j in range(1, model.n_modes):
        sub = model if model.n_modes == 2 else two_mode_subplant(model, 0, j)
        for margin in ("lemma1", "true"):
            table = applicability_region(sub, r_s, margin=margin, pi_points=pi_points)
            table.insert(0, "pair", f"0,{j}")
            frames.append(table)
    return pd.concat(frames, ignore_index=True)


def applicability_report(table: pd.DataFrame, plant: str) -> list[str]:
    """One verdict line per (pair, margin)."""
    from ..theory.applicability import applicability_verdict

    lines = []
    pairs = table["pair"].unique()
    for pair in pairs:
        for margin in ("lemma1", "true"):
            g = table[(table["pair"] == pair) & (table["margin"] == margin)]
            prefix = "" if len(pairs) == 1 else f"[modes {pair}] "
            lines.append(prefix + applicability_verdict(g, plant))
    return lines


def output_feedback_tables(
    model: SwitchedLinearModel, r_s: np.ndarray, pis: np.ndarray, *, transient_steps: int
) -> pd.DataFrame:
    """The output-feedback map: one-hot beliefs (``kind`` "believed mode"), then every edge 0–j
    of the simplex on the π_0 grid ``pis`` (``kind`` "edge", column ``edge``)."""
    from ..theory.loop import output_feedback_map

    hot = output_feedback_map(model, r_s, transient_steps=transient_steps)
    hot.insert(0, "kind", "believed mode")
    hot.insert(1, "edge", -1)
    hot.insert(2, "pi0", np.nan)
    frames = [hot]
    for j in range(1, model.n_modes):
        beliefs = _edge_beliefs(pis, model.n_modes, j)
        edge = output_feedback_map(model, r_s, beliefs=beliefs, transient_steps=transient_steps)
        edge.insert(0, "kind", "edge")
        edge.insert(1, "edge", j)
        edge.insert(2, "pi0", edge["pi_0"])
        frames.append(edge)
    return pd.concat(frames, ignore_index=True)


def output_feedback_report(table: pd.DataFrame, names: tuple[str, ...]) -> list[str]:
    """What the output-feedback map says next to Lemma 1, in words that follow the numbers."""
    hot = table[table["kind"] == "believed mode"]
    lines = []
    for (theta, believed), g in hot.groupby(["true_mode", "believed"], sort=True):
        g = g.drop_duplicates("r_s").sort_values("r_s")
        sr, sf, tm = g["spectral_radius"].to_numpy(), g["state_feedback_radius"].to_numpy(), g["true_margin"]
        where = f"mode {theta} ({names[theta]}) active, belief on mode {believed}"
        if theta == believed:
            stable = (
                "stable" if np.all(sr < 1) else ("unstable" if np.all(sr >= 1) else "stable for some r_s")
            )
            lines.append(f"{where}: output-feedback loop {stable}, spectral radius {_span(sr)}")
            continue
        trend = ""
        if len(sr) > 1 and np.all(np.diff(sr) > 0):
            trend = ", rising with r_s"
        elif len(sr) > 1 and np.all(np.diff(sr) < 0):
            trend = ", falling with r_s"
        state = "Schur" if np.all(sf < 1) else ("unstable" if np.all(sf >= 1) else "Schur for some r_s")
        line = (
            f"{where} (right after {believed}->{theta}): output-feedback spectral radius {_span(sr)}{trend}; "
            f"state feedback A_cl^{theta} {state} ({_span(sf)}), true margin {_span(tm.to_numpy())}"
        )
        if np.any((sr >= 1) & (sf < 1) & (tm.to_numpy() > 0)):
            line += " -- Lemma 1's loop has a positive margin where the real loop diverges"
        lines.append(line)
    matched = hot[hot["true_mode"] == hot["believed"]]
    worst = matched.groupby(["r_s", "true_mode"])["drift"].min().unstack("true_mode")  # (r_s, mode)
    if worst.shape[1] >= 2 and np.all(worst.to_numpy() > 0):
        parts = ", ".join(f"mode {i} {_span(worst[i].to_numpy())}" for i in worst.columns)
        ratio = (worst.max(axis=1) / worst.min(axis=1)).to_numpy()
        lines.append(
            "stationary evidence per step with the belief matched (log L(true) - log L(other), the "
            f"weakest alternative) over r_s: {parts}; between the modes at one r_s {_span(ratio)}x apart"
        )
    return lines


def heatmap_notes(region: pd.DataFrame) -> dict[tuple[int, int], list[str]]:
    """Per (edge, mode) panel of the margin heat map: where Lemma 1's and the true margin are > 0,
    in words computed from the refined regions (never a grid column read as "[0, 0]")."""
    from ..theory.applicability import region_phrase

    notes = {}
    for pair, g in region.groupby("pair", sort=False):
        edge = int(pair.split(",")[1])
        for k, mode in ((0, 0), (1, edge)):
            lines = []
            for margin, label in (("lemma1", "Lemma 1 $m_i>0$"), ("true", "true margin $>0$")):
                h = g[g["margin"] == margin]
                phrase = region_phrase(h[f"m{k}_low"].to_numpy(), h[f"m{k}_high"].to_numpy())
                lines.append(f"{label}: {phrase.replace('pi_0', 'π₀').replace('<=', '≤').replace('>=', '≥')}")
            notes[(edge, mode)] = lines
    return notes


def _span(values: np.ndarray) -> str:
    return f"{np.nanmin(values):.4g} .. {np.nanmax(values):.4g}"


def margin_report(
    summary: pd.DataFrame, names: tuple[str, ...], output_feedback: pd.DataFrame | None = None
) -> list[str]:
    """One line per (mode, edge): what the margin at the blind belief is, in words that follow its sign.

    With the output-feedback map (:func:`output_feedback_tables`), a positive state-feedback margin
    whose output-feedback loop diverges at the same belief says so on the same line.
    """
    lines = []
    for (mode, edge), g in summary.groupby(["mode", "edge"], sort=True):
        blind = edge if mode == 0 else 0
        diverges = ""
        if output_feedback is not None:
            hot = output_feedback[
                (output_feedback["kind"] == "believed mode")
                & (output_feedback["true_mode"] == mode)
                & (output_feedback["believed"] == blind)
            ].drop_duplicates("r_s")
            sr = hot["spectral_radius"].to_numpy()
            if sr.size and np.all(sr >= 1):
                diverges = (
                    "; yet the output-feedback loop there diverges for every r_s "
                    f"(spectral radius {_span(sr)})"
                )
            elif sr.size and np.any(sr >= 1):
                rs = ", ".join(f"{r:g}" for r in hot.loc[hot["spectral_radius"] >= 1, "r_s"])
                diverges = f"; yet the output-feedback loop there diverges for r_s in {{{rs}}}"
        g = g.sort_values("r_s")
        tm = g["true_margin_blind_belief"].to_numpy()
        radius = g["radius_blind_belief"].to_numpy()
        where = (
            f"mode {mode} ({names[mode]}) at the blind belief (all mass on mode {edge if mode == 0 else 0})"
        )
        if np.all(tm <= 0):
            stable = (
                "Schur stable"
                if np.all(radius < 1)
                else ("unstable" if np.all(radius >= 1) else "Schur stable only for some r_s")
            )
            lines.append(
                f"{where}: no Lyapunov margin for any r_s (true margin {_span(tm)} <= 0; "
                f"spectral radius {_span(radius)}, {stable})"
            )
            continue
        if np.all(tm > 0):
            trend = np.diff(tm)
            if np.all(trend <= 0):
                verdict = "positive and shrinking as r_s grows"
            elif np.all(trend >= 0):
                verdict = "positive and growing as r_s grows"
            else:
                verdict = f"positive, largest at r_s = {g['r_s'].to_numpy()[int(np.argmax(tm))]:g}"
            lines.append(f"{where}: true margin {verdict} (range {_span(tm)}){diverges}")
            continue
        pos = g["r_s"].to_numpy()[tm > 0]
        lines.append(
            f"{where}: true margin positive only for r_s in {{{', '.join(f'{r:g}' for r in pos)}}}, "
            f"negative elsewhere (range {_span(tm)}){diverges}"
        )
    return lines


def sensitivity_report(table: pd.DataFrame) -> list[str]:
    """Does the margin drive ω on this plant? Words that follow the numbers."""
    ok = table[table["status"] == "ok"]
    if ok.empty:
        return [
            "Theorem 1 sensitivity: the true margins are not positive at this belief for any r_s; "
            "the bound gives no number, so there is no sensitivity to report"
        ]
    span = np.nanmax(ok[["span_0", "span_1"]].to_numpy())
    omega = ok["omega_state"].to_numpy()
    lines = [
        f"Theorem 1 sensitivity over r_s in {_span(ok['r_s'])}: any admissible margin (0 < m_i <= "
        f"lambda_min(P)) changes omega's state coefficient by at most {100 * span:.3g} %; "
        f"elasticities {_span(ok[['elasticity_0', 'elasticity_1']].to_numpy())}",
        f"  omega's state coefficient ranges {_span(omega)}, c_P {_span(ok['c_P'])}, "
        f"K_bar {_span(ok['K_bar'])}, c_P*rho_i {_span(ok[['c_P_rho_0', 'c_P_rho_1']].to_numpy())}",
    ]
    if span < 0.05:
        lines.append(
            "  the margin is numerically invisible in the bound here: omega varies with r_s through "
            "c_P and K_bar, not through m_i"
        )
    else:
        lines.append("  the margin moves the bound noticeably here (span >= 5 %)")
    return lines


def coverage_report(intervals: pd.DataFrame, n_trajectories: int, confidence: float) -> list[str]:
    """Per confidence variant of ē: for how many trajectories it exists and how often it held."""
    lines = []
    if intervals.empty or "a2_trajectory_held" not in intervals:
        return lines
    for name, g in intervals[intervals["a2_trajectory_held"].notna()].groupby("e_bar", sort=False):
        per = g.drop_duplicates("traj")
        held = int(per["a2_trajectory_held"].sum())
        in_dwell = int((g.groupby("traj")["a2_coverage"].min() >= 1).sum())
        covers = (
            "the loops before and after detection"
            if per["a2_configurations"].iloc[0] == "all"
            else "the post-detection loops only; the steps before detection are not covered"
        )
        steps = int(per["a2_trajectory_exceeded"].sum())
        lines.append(
            f"(A2) with e_bar '{name}' (every observer of the bank, stationary covariances of {covers}): "
            f"defined for {len(per)} of {n_trajectories} trajectories; held on every step of the horizon in "
            f"{held} of {len(per)}, exceeded in {len(per) - held} ({steps} steps in all); on every step of "
            f"the dwell intervals (after the first switch) in {in_dwell} of {len(per)}"
        )
    missing = intervals[intervals["e_bar"] == f"confidence {confidence:g}"]
    if missing.empty:
        lines.append(
            f"(A2) with e_bar at {confidence:.0%} over the loops before and after detection: none exists "
            "(a pre-detection loop has no stationary covariance: it diverges)"
        )
    return lines


def dwell_report(summary: pd.DataFrame, max_rows: int = 30, *, skipped: bool = False) -> list[str]:
    """The dwell-interval verdict and a compact table (medians; realised (A2) errors)."""
    if skipped:
        return ["dwell intervals: skipped (--dwell-seeds 0)"]
    if summary.empty:
        return ["dwell intervals: no switching scenario without a transition prior; none tabulated"]
    real = summary[summary["e_bar"] == "realised"].copy()
    held = bool(real["holds_state_all"].all())
    lines = [
        "Theorem 1's chain over the dwell intervals of engine trajectories (medians over seeds; "
        "realised (A2) errors): the state bound "
        + (
            "held at every step of every interval"
            if held
            else "FAILED on some step (see dwell_intervals.csv)"
        )
    ]
    real["switch"] = [f"{int(a)}->{int(b)}" for a, b in zip(real["mode_from"], real["mode_to"])]
    real["abs_ell/bound"] = real["abs_evidence"] / real["bound_state"]
    cols = [
        "scenario",
        "switch",
        "r_s",
        "z_in",
        "needed",
        "evidence_to_detection",
        "floor_to_detection",
        "delay",
        "delay_bound_state",
        "abs_ell/bound",
    ]
    shown = real[cols].rename(
        columns={
            "evidence_to_detection": "evidence",
            "floor_to_detection": "floor",
            "delay_bound_state": "delay_min",
        }
    )
    with pd.option_context("display.width", 160, "display.max_columns", 20, "display.precision", 3):
        lines += shown.head(max_rows).to_string(index=False).splitlines()
    if len(shown) > max_rows:
        lines.append(f"... {len(shown) - max_rows} more rows in dwell_summary.csv")
    return lines


def run(args: argparse.Namespace) -> int:
    from ..io import package_versions, prepare_output_dir, write_csv, write_json

    started = time.perf_counter()
    if args.pi_points < 2:
        raise DcgameError(f"--pi-points: expected an integer >= 2, got {args.pi_points}")
    if not (0.0 <= args.theorem_pi <= 1.0):
        raise DcgameError(f"--theorem-pi: expected a belief in [0, 1], got {args.theorem_pi}")
    if args.steps < 1:
        raise DcgameError(f"--steps: expected a positive integer, got {args.steps}")
    if not (0.0 < args.confidence < 1.0):
        raise DcgameError(f"--confidence: expected a value in (0, 1), got {args.confidence}")
    if args.dwell_seeds < 0:
        raise DcgameError(f"--dwell-seeds: expected an integer >= 0, got {args.dwell_seeds}")
    if args.transient_steps < 1:
        raise DcgameError(f"--transient-steps: expected a positive integer, got {args.transient_steps}")
    inputs = load_study(args.study)
    model = inputs.model
    if args.true_mode not in (0, 1):
        raise DcgameError(f"--true-mode: expected 0 or 1, got {args.true_mode}")
    r_s = np.array(parse_floats(args.r_s, "--r-s") if args.r_s else inputs.r_s)
    if np.any(~np.isfinite(r_s)) or np.any(r_s <= 0):
        raise DcgameError(f"--r-s: expected values > 0, got {r_s.tolist()}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise DcgameError(f"--out: {str(out)!r} is a file, expected a folder")
    pis = np.linspace(0.0, 1.0, args.pi_points)
    plant = "paper plant" if inputs.source == "paper" else Path(inputs.source).name
    grid, summary = margin_tables(model, pis, r_s)
    region = applicability_tables(model, r_s, pi_points=args.pi_points)
    of_pis = np.linspace(0.0, 1.0, min(args.pi_points, 51))
    of_map = output_feedback_tables(model, r_s, of_pis, transient_steps=args.transient_steps)
    two_modes = model.n_modes == 2
    if not two_modes:  # Theorem 1 on each two-mode sub-plant {0, j}
        from ..theory.resilience import two_mode_subplant

        frames = []
        for j in range(1, model.n_modes):
            table = sensitivity_table(two_mode_subplant(model, 0, j), r_s, args.theorem_pi)
            table.insert(0, "pair", f"0,{j}")
            frames.append(table)
        sens = pd.concat(frames, ignore_index=True)
    if two_modes:
        steps_table, t_summary = theorem1_tables(
            model,
            r_s,
            pi0=args.theorem_pi,
            true_mode=args.true_mode,
            steps=args.steps,
            confidence=args.confidence,
        )
        sens = sensitivity_table(model, r_s, args.theorem_pi)
    if args.dwell_seeds:
        intervals, d_summary = dwell_tables(inputs, r_s, n_seeds=args.dwell_seeds, confidence=args.confidence)
    else:
        intervals = d_summary = pd.DataFrame()

    folder = prepare_output_dir(out)
    (folder / MANIFEST_FILE).unlink(missing_ok=True)
    files = []
    tables = {
        "margin_grid": grid,
        "margin_summary": summary,
        "theorem1_region": region,
        "output_feedback_map": of_map,
    }
    if two_modes:
        tables |= {"theorem1_steps": steps_table, "theorem1_summary": t_summary}
    tables["theorem1_sensitivity"] = sens
    if not intervals.empty:
        tables |= {"dwell_intervals": intervals, "dwell_summary": d_summary}
    for name, frame in tables.items():
        write_csv(frame, folder / f"{name}.csv")
        files.append(f"{name}.csv")
    if not args.no_figures:
        from ..plotting_theory import dwell_figure, margin_heatmap, output_feedback_figure, theorem1_figure

        files += [
            p.name
            for p in margin_heatmap(
                grid, folder / "margin_heatmap", model.mode_names, plant, notes=heatmap_notes(region)
            )
        ]
        files += [
            p.name
            for p in output_feedback_figure(of_map, folder / "output_feedback", model.mode_names, plant)
        ]
        if two_modes:
            files += [
                p.name
                for p in theorem1_figure(
                    t_summary,
                    folder / "theorem1_bound",
                    plant=plant,
                    pi0=args.theorem_pi,
                    true_mode=args.true_mode,
                    steps=args.steps,
                )
            ]
        if not intervals.empty:
            files += [p.name for p in dwell_figure(d_summary, folder / "dwell_bound", plant=plant)]
    manifest = {
        "command": "margin",
        "options": {k: v for k, v in vars(args).items() if not k.startswith("_")},
        "source": inputs.source,
        "model": model.to_dict(),
        "r_s": r_s,
        "dwell": {
            "scenarios": [(n, s.kind, b) for n, s, b in inputs.scenarios],
            "skipped": list(inputs.skipped),
            "seeds": list(inputs.seeds[: args.dwell_seeds]),
            "horizon": inputs.horizon,
        },
        "theorem1": "two modes only"
        + ("" if two_modes else f"; skipped for this {model.n_modes}-mode plant"),
        "files": files,
        "versions": package_versions(),
        "platform": platform.platform(),
        "elapsed_s": time.perf_counter() - started,
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    write_json(manifest, folder / MANIFEST_FILE)
    files.append(MANIFEST_FILE)

    shown = summary[summary["r_s"].isin(PAPER_R_S)] if summary["r_s"].isin(PAPER_R_S).any() else summary
    cols = [
        "mode",
        "edge",
        "r_s",
        "lemma1_pi0_min",
        "lemma1_pi0_max",
        "schur_pi0_min",
        "schur_pi0_max",
        "true_margin_blind_belief",
        "radius_blind_belief",
        "rate_certified_blind",
    ]
    with pd.option_context("display.width", 160, "display.max_columns", 20, "display.precision", 4):
        print(
            f"Lemma 1 on the (pi_0, r_s) grid of {inputs.source} (pi0 ranges where m_i > 0 / A_cl^i Schur):"
        )
        print(shown[cols].to_string(index=False))
        print()
        for line in margin_report(summary, model.mode_names, of_map):
            print(line)
        print()
        print(
            "Where Theorem 1's hypotheses hold (m_0 > 0 and m_1 > 0 at the fixed belief; "
            "theorem1_region.csv):"
        )
        for line in applicability_report(region, plant):
            print(line)
        print()
        print(
            "Output feedback (plant + observer bank + belief LQR; output_feedback_map.csv; Lemma 1 "
            "covers the state-feedback loop only):"
        )
        hot = of_map[(of_map["kind"] == "believed mode")].drop_duplicates(["r_s", "true_mode", "believed"])
        ocols = ["r_s", "true_mode", "believed", "spectral_radius", "state_feedback_radius", "true_margin"]
        print(hot.sort_values(["true_mode", "believed", "r_s"])[ocols].to_string(index=False))
        for line in output_feedback_report(of_map, model.mode_names):
            print(line)
        print()
        if two_modes:
            print(
                f"Theorem 1 on local closed-loop trajectories (pi_0 = {args.theorem_pi:g}, "
                f"mode {args.true_mode}, {args.steps} steps):"
            )
            tcols = [
                "variant",
                "r_s",
                "sum_abs_ell",
                "sum_bound",
                "holds_every_step",
                "holds_trajectory_every_step",
                "status",
            ]
            print(t_summary[tcols].to_string(index=False))
            for line in sensitivity_report(sens):
                print(line)
        else:
            print(
                f"Theorem 1 is stated for two modes; its local rollouts are skipped for this "
                f"{model.n_modes}-mode plant, its sensitivity is read on each two-mode sub-plant {{0, j}} "
                "and the dwell tables apply its chain to each switch's mode pair"
            )
            for pair, g in sens.groupby("pair", sort=True):
                for line in sensitivity_report(g):
                    print(f"[modes {pair}] {line}")
        print()
        for line in dwell_report(d_summary, skipped=args.dwell_seeds == 0):
            print(line)
        n_traj = len(inputs.scenarios) * len(r_s) * len(inputs.seeds[: args.dwell_seeds])
        for line in coverage_report(intervals, n_traj, args.confidence):
            print(line)
    print(f"\nwrote {len(files)} files to {folder}/")
    return 0
