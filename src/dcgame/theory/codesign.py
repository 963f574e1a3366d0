"""Detector–controller co-design on a (β, r_s) grid: modular vs co-designed, Stackelberg, Nash, adaptive β.

All designs are evaluated in one paired Monte Carlo (common random numbers: every cell of a seed
sees the same noise) under a periodic switching schedule, on the realised state cost
J_total = Σ_k‖x_k‖² (eq. J_total_empirical). Definitions (``stat`` is the mean over seeds by
default, or the median):

- **controller's best response** to β: r*(β) = argmin_{r_s} stat J(r_s, β) under switching.
- **detector's best response** to r_s: β*(r_s) = argmin_β stat E_π(r_s, β) under switching, where
  E_π = Σ_k|π_{k,0} − 1[θ_k = 0]| is the detector's own tracking error (it is not told J).
- **modular design**: β = 1 (the Bayes detector) and r_s^mod = argmin_{r_s} stat J(r_s, 1) under
  the *fixed* nominal mode (each module designed alone); evaluated under switching.
- **co-designed**: (β, r_s)^co = argmin over the grid of stat J under switching (the team optimum).
- **Stackelberg, controller leads**: r_s^L = argmin_{r_s} stat J(r_s, β*(r_s)), outcome (β*(r_s^L), r_s^L).
- **Stackelberg, detector leads**: β^L = argmin_β stat E_π(r*(β), β), outcome (β^L, r*(β^L)).
- **Nash** (pure, on the grid): every (β, r_s) with r_s = r*(β) and β = β*(r_s); there may be none.
- **price of modularity** = stat J(modular)/stat J(co-designed) ≥ 1, and likewise the ratio of
  every design to the co-designed one, with a paired bootstrap interval over seeds.

Selecting the optimum on the same seeds that evaluate it is optimistic (winner's curse); the
intervals describe the noise of the evaluation, not of the selection.

Adaptive detectors (:mod:`dcgame.policies`) run on the same seeds and schedule with base β = 1 and
are ranked against the fixed-β detectors at every r_s by realised cost and detection delay.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..detector import BetaPolicy, DetectorConfig
from ..engine import simulate
from ..errors import DcgameError
from ..model import SwitchedLinearModel, paper_model
from ..policies import EntropyBeta, WeakEvidenceBeta
from ..schedules import FixedSchedule, PeriodicSchedule
from ..studies.paper import PAPER_BASELINE_R_S, PAPER_HORIZON, PAPER_R_S, PART2_SEED_START
from ..studies.sweep import Scenario, Sweep, run_sweep, tabulate

__all__ = [
    "CodesignConfig",
    "CodesignResult",
    "run_codesign",
    "cell_table",
    "choose_designs",
    "paired_ratio_ci",
    "mean_ci",
    "rank_detectors",
    "DEFAULT_BETAS",
    "quick_config",
]

DEFAULT_BETAS = (1.0, 2.0, 4.0, 6.0, 8.0)
FIXED_SCENARIO = "fixed_beta1"


def _switch_name(beta: float) -> str:
    return f"switch_beta{beta:g}"


@dataclass(frozen=True)
class CodesignConfig:
    """The co-design study.

    Parameters
    ----------
    model : SwitchedLinearModel
    betas : sequence of float
        β grid (must contain 1 for the modular design).
    r_s : sequence of float
        r_s grid (must contain ``baseline_r_s``).
    seeds : sequence of int
    horizon : int
    H : int
        Switching period of the periodic schedule θ_k = ⌊k/H⌋ mod 2.
    baseline_r_s : float
        Normalisation of the relative costs in the run table.
    detector : DetectorConfig
    policies : sequence of BetaPolicy
        Adaptive detectors (each needs a ``name``), run with base β = 1.
    statistic : {"mean", "median"}
        How a cell's seeds are summarised for the choices.
    n_boot : int
        Bootstrap resamples of seeds for the ratio intervals.
    boot_seed : int
        Seed of the bootstrap Generator.
    level : float
        Confidence level of the intervals.
    """

    model: SwitchedLinearModel = field(default_factory=paper_model)
    betas: tuple[float, ...] = DEFAULT_BETAS
    r_s: tuple[float, ...] = PAPER_R_S
    seeds: tuple[int, ...] = tuple(range(PART2_SEED_START, PART2_SEED_START + 20))
    horizon: int = PAPER_HORIZON
    H: int = 200
    baseline_r_s: float = PAPER_BASELINE_R_S
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    policies: tuple[BetaPolicy, ...] = (WeakEvidenceBeta(), EntropyBeta())
    statistic: str = "mean"
    n_boot: int = 2000
    boot_seed: int = 0
    level: float = 0.95

    def __post_init__(self) -> None:
        object.__setattr__(self, "betas", tuple(float(b) for b in self.betas))
        object.__setattr__(self, "r_s", tuple(float(r) for r in self.r_s))
        object.__setattr__(self, "seeds", tuple(int(s) for s in self.seeds))
        object.__setattr__(self, "policies", tuple(self.policies))
        if self.model.n_modes < 2:
            raise DcgameError("model: co-design needs at least two modes")
        if not self.betas or any(not np.isfinite(b) or b <= 0 for b in self.betas):
            raise DcgameError(f"betas: expected values > 0, got {list(self.betas)}")
        if 1.0 not in self.betas:
            raise DcgameError(f"betas: must contain 1 (the modular Bayes detector), got {list(self.betas)}")
        if len(set(self.betas)) != len(self.betas):
            raise DcgameError("betas: values must be distinct")
        if int(self.H) != self.H or self.H <= 0:
            raise DcgameError(f"H: expected a positive integer, got {self.H}")
        if int(self.horizon) != self.horizon or self.horizon <= self.H:
            raise DcgameError(
                f"horizon: expected an integer > H = {self.H} (at least one switch), got {self.horizon}"
            )
        if len(self.seeds) < 2:
            raise DcgameError("seeds: expected at least two seeds for confidence intervals")
        if self.statistic not in ("mean", "median"):
            raise DcgameError(f"statistic: expected 'mean' or 'median', got {self.statistic!r}")
        if not (0 < self.level < 1):
            raise DcgameError(f"level: expected a value in (0, 1), got {self.level}")
        if int(self.n_boot) != self.n_boot or self.n_boot < 100:
            raise DcgameError(f"n_boot: expected an integer >= 100, got {self.n_boot}")
        names = [getattr(p, "name", None) for p in self.policies]
        if any(not isinstance(n, str) for n in names) or len(set(names)) != len(names):
            raise DcgameError("policies: each policy needs a distinct string attribute 'name'")
        self.sweep()  # validates r_s, baseline and the detector

    def sweep(self) -> Sweep:
        """The fixed-β sweep: the fixed nominal mode with β = 1, and switching with every β."""
        scenarios = (
            Scenario(FIXED_SCENARIO, FixedSchedule(0), 1.0),
            *(Scenario(_switch_name(b), PeriodicSchedule(self.H), b) for b in self.betas),
        )
        return Sweep(
            self.model, scenarios, self.r_s, self.seeds, self.horizon, self.baseline_r_s, self.detector
        )

    def policy_sweep(self) -> Sweep:
        """Switching with base β = 1, the batch every adaptive policy runs on."""
        scenario = Scenario(_switch_name(1.0), PeriodicSchedule(self.H), 1.0)
        return Sweep(
            self.model, (scenario,), self.r_s, self.seeds, self.horizon, self.baseline_r_s, self.detector
        )


@dataclass
class CodesignResult:
    """Tables of the co-design study.

    Attributes
    ----------
    runs : DataFrame
        One row per (detector, seed, r_s): detector (``beta=…`` or a policy name), scenario,
        beta (base β), r_s, J_total, relative_cost_pct, aggregate_delay, failed_switches, E_pi.
    cells : DataFrame
        One row per (detector, schedule, r_s): seed statistics with t intervals.
    designs : DataFrame
        One row per design: its β (or policy), r_s, cost statistic and interval, ratio to the
        co-designed cost with a paired bootstrap interval.
    ranking : DataFrame
        Per r_s, every detector ranked by realised cost and by median aggregated delay.
    best_responses : DataFrame
        r*(β) for every β and β*(r_s) for every r_s.
    """

    runs: pd.DataFrame
    cells: pd.DataFrame
    designs: pd.DataFrame
    ranking: pd.DataFrame
    best_responses: pd.DataFrame


def mean_ci(values: np.ndarray, level: float) -> tuple[float, float, float]:
    """Mean and Student-t interval of ``values`` (NaN if a value is NaN or fewer than two)."""
    values = np.asarray(values, dtype=float)
    if values.size < 2 or np.any(np.isnan(values)):
        return float(np.mean(values)) if values.size else np.nan, np.nan, np.nan
    mean = float(values.mean())
    from scipy.stats import t as student_t  # lazily: scipy.stats costs ~0.4 s at CLI start-up

    half = float(student_t.ppf(0.5 + level / 2, values.size - 1) * values.std(ddof=1) / np.sqrt(values.size))
    return mean, mean - half, mean + half


def paired_ratio_ci(
    a: np.ndarray, b: np.ndarray, *, statistic: str, n_boot: int, rng: np.random.Generator, level: float
) -> tuple[float, float, float]:
    """stat(a)/stat(b) for paired per-seed values, with a percentile bootstrap over seeds."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    f = np.mean if statistic == "mean" else np.median
    if np.any(np.isnan(a)) or np.any(np.isnan(b)):
        return np.nan, np.nan, np.nan
    point = float(f(a) / f(b))
    idx = rng.integers(0, a.size, size=(n_boot, a.size))
    ratios = f(a[idx], axis=1) / f(b[idx], axis=1)
    lo, hi = np.quantile(ratios, [0.5 - level / 2, 0.5 + level / 2])
    return point, float(lo), float(hi)


def _stat(values: np.ndarray, statistic: str) -> float:
    """The cell statistic; a cell with a diverged (NaN) seed counts as +inf (unacceptable)."""
    values = np.asarray(values, dtype=float)
    if np.any(np.isnan(values)):
        return np.inf
    return float(np.mean(values) if statistic == "mean" else np.median(values))


def cell_table(runs: pd.DataFrame, level: float) -> pd.DataFrame:
    """Seed statistics per (detector, schedule, r_s)."""
    rows = []
    for (detector, schedule, r_s), g in runs.groupby(["detector", "schedule", "r_s"], sort=False):
        mean, lo, hi = mean_ci(g["J_total"].to_numpy(), level)
        delay = g["aggregate_delay"].to_numpy()
        ok = delay[~np.isnan(delay)]
        rows.append(
            {
                "detector": detector,
                "schedule": schedule,
                "beta": g["beta"].iloc[0],
                "r_s": r_s,
                "n_seeds": len(g),
                "J_mean": mean,
                "J_ci_low": lo,
                "J_ci_high": hi,
                "J_median": float(np.median(g["J_total"])),
                "E_pi_mean": float(g["E_pi"].mean()),
                "delay_mean": float(ok.mean()) if ok.size else np.nan,
                "delay_median": float(np.median(ok)) if ok.size else np.nan,
                "delay_failures": int(np.isnan(delay).sum() - g["J_total"].isna().sum()),
                "n_diverged": int(g["J_total"].isna().sum()),
            }
        )
    return pd.DataFrame(rows)


def _pivot(runs: pd.DataFrame, value: str, statistic: str) -> pd.DataFrame:
    """stat(value) per (β, r_s) over the switching fixed-β cells: index β, columns r_s."""
    switching = runs[(runs["schedule"] == "periodic") & runs["detector"].str.startswith("beta=")]
    return (
        switching.groupby(["beta", "r_s"])[value]
        .apply(lambda v: _stat(v.to_numpy(), statistic))
        .unstack("r_s")
    )


def choose_designs(runs: pd.DataFrame, statistic: str) -> tuple[list[dict], pd.DataFrame]:
    """The (β, r_s) of every design in the module docstring, and the best-response table."""
    J = _pivot(runs, "J_total", statistic)
    E = _pivot(runs, "E_pi", statistic)
    fixed = (
        runs[(runs["schedule"] == "fixed")]
        .groupby("r_s")["J_total"]
        .apply(lambda v: _stat(v.to_numpy(), statistic))
    )
    r_best = {b: float(J.loc[b].idxmin()) for b in J.index}  # r*(β)
    b_best = {r: float(E[r].idxmin()) for r in E.columns}  # β*(r_s)
    designs = [{"design": "modular", "beta": 1.0, "r_s": float(fixed.idxmin())}]
    flat = J.stack()
    b_co, r_co = flat.idxmin()
    designs.append({"design": "codesigned", "beta": float(b_co), "r_s": float(r_co)})
    r_lead = min(E.columns, key=lambda r: J.loc[b_best[r], r])
    designs.append({"design": "stackelberg_controller_leads", "beta": b_best[r_lead], "r_s": float(r_lead)})
    b_lead = min(J.index, key=lambda b: E.loc[b, r_best[b]])
    designs.append({"design": "stackelberg_detector_leads", "beta": float(b_lead), "r_s": r_best[b_lead]})
    nash = [(b, r) for b, r in r_best.items() if b_best[r] == b]
    for j, (b, r) in enumerate(nash):
        designs.append({"design": f"nash_{j + 1}" if len(nash) > 1 else "nash", "beta": float(b), "r_s": r})
    br = pd.concat(
        [
            pd.DataFrame(
                {"response": "controller r*(beta)", "given": list(r_best), "best": list(r_best.values())}
            ),
            pd.DataFrame(
                {"response": "detector beta*(r_s)", "given": list(b_best), "best": list(b_best.values())}
            ),
        ],
        ignore_index=True,
    )
    return designs, br


def rank_detectors(cells: pd.DataFrame) -> pd.DataFrame:
    """Per r_s: every switching detector ranked by J_mean (1 = cheapest) and by median delay."""
    switching = cells[cells["schedule"] == "periodic"].copy()
    switching["rank_cost"] = switching.groupby("r_s")["J_mean"].rank(method="min")
    switching["rank_delay"] = switching.groupby("r_s")["delay_median"].rank(method="min")
    columns = [
        "r_s",
        "detector",
        "J_mean",
        "J_ci_low",
        "J_ci_high",
        "rank_cost",
        "delay_median",
        "delay_failures",
        "rank_delay",
    ]
    return switching[columns].sort_values(["r_s", "rank_cost"]).reset_index(drop=True)


def _policy_runs(config: CodesignConfig, policy: BetaPolicy) -> pd.DataFrame:
    sweep = config.policy_sweep()
    batch, labels = sweep.batch()
    result = simulate(sweep.model, batch, detector=sweep.detector, beta_policy=policy)
    runs = tabulate(labels, result, sweep.baseline_r_s).runs
    runs["detector"] = policy.name  # type: ignore[attr-defined]
    return runs


def run_codesign(config: CodesignConfig) -> CodesignResult:
    """Run the fixed-β grid (through :func:`run_sweep`) and every adaptive policy; tabulate."""
    fixed_runs = run_sweep(config.sweep()).runs
    fixed_runs["detector"] = [f"beta={b:g}" for b in fixed_runs["beta"]]
    runs = pd.concat([fixed_runs, *(_policy_runs(config, p) for p in config.policies)], ignore_index=True)
    columns = [
        "detector",
        "scenario",
        "schedule",
        "beta",
        "r_s",
        "seed",
        "J_total",
        "relative_cost_pct",
        "aggregate_delay",
        "failed_switches",
        "E_pi",
    ]
    runs = runs[columns]
    cells = cell_table(runs, config.level)
    choices, best_responses = choose_designs(runs, config.statistic)
    rng = np.random.default_rng(config.boot_seed)
    switching = runs[runs["schedule"] == "periodic"]

    def seeds_of(detector: str, r_s: float) -> np.ndarray:
        g = switching[(switching["detector"] == detector) & (switching["r_s"] == r_s)]
        return g.sort_values("seed")["J_total"].to_numpy()

    for name in [p.name for p in config.policies]:  # type: ignore[attr-defined]
        policy_cells = cells[(cells["detector"] == name)]
        best = policy_cells.loc[policy_cells["J_mean" if config.statistic == "mean" else "J_median"].idxmin()]
        choices.append(
            {"design": f"adaptive:{name}", "beta": np.nan, "r_s": float(best["r_s"]), "detector": name}
        )
    co = next(c for c in choices if c["design"] == "codesigned")
    reference = seeds_of(f"beta={co['beta']:g}", co["r_s"])
    rows = []
    for c in choices:
        detector = c.get("detector", f"beta={c['beta']:g}")
        values = seeds_of(detector, c["r_s"])
        mean, lo, hi = mean_ci(values, config.level)
        ratio, rlo, rhi = paired_ratio_ci(
            values, reference, statistic=config.statistic, n_boot=config.n_boot, rng=rng, level=config.level
        )
        cell = cells[
            (cells["detector"] == detector) & (cells["r_s"] == c["r_s"]) & (cells["schedule"] == "periodic")
        ]
        rows.append(
            {
                "design": c["design"],
                "detector": detector,
                "beta": c["beta"],
                "r_s": c["r_s"],
                "J_stat": _stat(values, config.statistic),
                "J_mean": mean,
                "J_ci_low": lo,
                "J_ci_high": hi,
                "ratio_to_codesigned": ratio,
                "ratio_ci_low": rlo,
                "ratio_ci_high": rhi,
                "delay_median": float(cell["delay_median"].iloc[0]),
                "E_pi_mean": float(cell["E_pi_mean"].iloc[0]),
            }
        )
    designs = pd.DataFrame(rows)
    return CodesignResult(
        runs=runs, cells=cells, designs=designs, ranking=rank_detectors(cells), best_responses=best_responses
    )


def quick_config(
    model: SwitchedLinearModel | None = None, seeds: Sequence[int] | None = None
) -> CodesignConfig:
    """A small grid for a fast look (β ∈ {1, 4, 8}, r_s ∈ {0.25, 1, 4, 16}, 4 seeds)."""
    return CodesignConfig(
        model=model or paper_model(),
        betas=(1.0, 4.0, 8.0),
        r_s=(0.25, 1.0, 4.0, 16.0),
        seeds=tuple(seeds) if seeds is not None else tuple(range(PART2_SEED_START, PART2_SEED_START + 4)),
        n_boot=500,
    )
