"""Detector–controller co-design on a (β, r_s) grid, on the paper's own objectives in closed loop.

All designs are evaluated in one paired Monte Carlo (common random numbers: every cell of a seed
sees the same noise) under a switching schedule (the paper's periodic θ_k = ⌊k/H⌋ mod 2, or any
schedule of a study file, which must visit every mode). Each module has its own objective, as in
the paper's Nash conditions (eq. def_br), evaluated on closed-loop engine trajectories:

- **controller**: J_C = Σ_k x_kᵀQ_{θ_k}x_k + u_kᵀR_obj u_k on the switching plant (eq.
  def_JC_general, truncated at T). The controller *chooses* the design weight r_s of its gain
  K(π) (R = r_s·I in the DARE); the objective's R_obj = r_obj·I is fixed (default the baseline
  r_s), so a cheap design weight is not rewarded by a cheap objective.
- **detector**: J_D = Σ_k ℓ_D(π_k, π_{k-1}) + log Z_k (eq. def_det_prob, truncated at T) with the
  objective's β_obj (default 1, the Bayesian objective). The detector *chooses* the β it runs
  with; J_D is evaluated on the data its own belief produced through the control (closed loop).
  Since ℓ_D + log Z_k = KL(π_k‖π*_k) ≥ 0, with π*_k the β_obj-tempered update, β = β_obj is the
  best response whatever the controller (up to the floor), and the tables show it.
- **team (performance)**: the realised state cost J_total = Σ_k‖x_k‖² (eq. J_total_empirical),
  the paper's measure of the outcome.

Designs (``stat`` = mean over seeds, or the median; a cell with a diverged seed counts as +∞):

- controller best response r*(β) = argmin_r stat J_C(r, β); detector best response
  β*(r) = argmin_β stat J_D(r, β); each flagged ``at_edge`` if it is the first or last grid point.
- **modular**: each module designed alone: β = β_obj and r_s^mod = argmin_r stat J_C(r) under the
  *fixed* nominal mode; evaluated under switching.
- **co-designed**: argmin over the grid of stat J_total under switching (the team optimum).
- **Stackelberg, controller leads**: r^L = argmin_r stat J_C(r, β*(r)); outcome (β*(r^L), r^L).
- **Stackelberg, detector leads**: β^L = argmin_β stat J_D(r*(β), β); outcome (β^L, r*(β^L)).
- **Nash** (pure, on the grid): every (β, r) with r = r*(β) and β = β*(r); none is flagged.
- **price of modularity** = stat J_total(modular)/stat J_total(co-designed) ≥ 1, and likewise for
  every design (an adaptive detector, off the β grid, may beat the co-designed point: < 1).
  The interval is a paired percentile bootstrap over seeds in which **every design
  is re-chosen inside each resample**, so the ratio is ≥ 1 in every resample (the modular point is
  on the grid the co-designed optimum minimises over): the interval cannot cross 1.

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
from ..schedules import FixedSchedule, PeriodicSchedule, Schedule
from ..studies.paper import PAPER_BASELINE_R_S, PAPER_HORIZON, PAPER_R_S, PART2_SEED_START
from ..studies.sweep import Scenario, Sweep, tabulate
from .bestresponse import closed_loop_objectives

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
    "bootstrap_shares",
    "identification_notes",
    "paired_difference_ci",
]

DEFAULT_BETAS = (1.0, 2.0, 4.0, 6.0, 8.0)
FIXED_SCENARIO = "fixed_beta1"
DESIGNS = ("modular", "codesigned", "stackelberg_controller_leads", "stackelberg_detector_leads")


def _switch_name(beta: float) -> str:
    return f"switch_beta{beta:g}"


@dataclass(frozen=True)
class CodesignConfig:
    """The co-design study.

    Parameters
    ----------
    model : SwitchedLinearModel
    betas : sequence of float
        β grid (must contain ``beta_objective``, the modular detector).
    r_s : sequence of float
        r_s grid of the design weight (must contain ``baseline_r_s``).
    seeds : sequence of int
    horizon : int
    H : int
        Switching period of the default schedule θ_k = ⌊k/H⌋ mod 2 (used if ``schedule`` is None).
    baseline_r_s : float
        Normalisation of the relative costs in the run table.
    detector : DetectorConfig
    policies : sequence of BetaPolicy
        Adaptive detectors (each needs a ``name``), run with base β = 1.
    statistic : {"mean", "median"}
        How a cell's seeds are summarised for the choices.
    n_boot : int
        Bootstrap resamples of seeds for the ratio intervals (designs re-chosen in each).
    boot_seed : int
        Seed of the bootstrap Generator.
    level : float
        Confidence level of the intervals.
    schedule : Schedule, optional
        The switching schedule (e.g. from a study file); it must visit every mode.
    fixed_mode : int
        The nominal mode of the fixed-mode design of the modular controller.
    beta_objective : float
        β of the detector's objective J_D.
    r_objective : float, optional
        R_obj = r_objective·I of the controller's objective J_C; default ``baseline_r_s``.
    identification_share : float
        A Nash point (and a best response) counts as identified when the bootstrap re-chooses
        it in more than this share of the resamples (default 0.5); otherwise a note says so.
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
    schedule: Schedule | None = None
    fixed_mode: int = 0
    beta_objective: float = 1.0
    r_objective: float | None = None
    identification_share: float = 0.5

    def __post_init__(self) -> None:
        object.__setattr__(self, "betas", tuple(float(b) for b in self.betas))
        object.__setattr__(self, "r_s", tuple(float(r) for r in self.r_s))
        object.__setattr__(self, "seeds", tuple(int(s) for s in self.seeds))
        object.__setattr__(self, "policies", tuple(self.policies))
        if self.model.n_modes < 2:
            raise DcgameError("model: co-design needs at least two modes")
        if not self.betas or any(not np.isfinite(b) or b <= 0 for b in self.betas):
            raise DcgameError(f"betas: expected values > 0, got {list(self.betas)}")
        if not (np.isfinite(self.beta_objective) and self.beta_objective > 0):
            raise DcgameError(f"beta_objective: expected a value > 0, got {self.beta_objective}")
        if self.beta_objective not in self.betas:
            raise DcgameError(
                f"betas: must contain {self.beta_objective:g} (the modular detector, beta_objective), "
                f"got {list(self.betas)}"
            )
        if len(set(self.betas)) != len(self.betas):
            raise DcgameError("betas: values must be distinct")
        if self.r_objective is not None and not (np.isfinite(self.r_objective) and self.r_objective > 0):
            raise DcgameError(f"r_objective: expected a value > 0, got {self.r_objective}")
        if int(self.H) != self.H or self.H <= 0:
            raise DcgameError(f"H: expected a positive integer, got {self.H}")
        if self.schedule is None and (int(self.horizon) != self.horizon or self.horizon <= self.H):
            raise DcgameError(
                f"horizon: expected an integer > H = {self.H} (at least one switch), got {self.horizon}"
            )
        if int(self.fixed_mode) != self.fixed_mode or not 0 <= self.fixed_mode < self.model.n_modes:
            raise DcgameError(
                f"fixed_mode: expected a mode in 0..{self.model.n_modes - 1}, got {self.fixed_mode}"
            )
        visited = set(np.unique(self.switching_schedule().modes(int(self.horizon))).tolist())
        missing = sorted(set(range(self.model.n_modes)) - visited)
        if missing:
            raise DcgameError(
                f"schedule: never visits mode(s) {', '.join(map(str, missing))} of the "
                f"{self.model.n_modes}-mode plant within the horizon; give a schedule that does "
                "(e.g. --study with a switching scenario)"
            )
        if len(self.seeds) < 2:
            raise DcgameError("seeds: expected at least two seeds for confidence intervals")
        if self.statistic not in ("mean", "median"):
            raise DcgameError(f"statistic: expected 'mean' or 'median', got {self.statistic!r}")
        if not (0 < self.level < 1):
            raise DcgameError(f"level: expected a value in (0, 1), got {self.level}")
        if not (0 < self.identification_share < 1):
            raise DcgameError(
                f"identification_share: expected a value in (0, 1), got {self.identification_share}"
            )
        if int(self.n_boot) != self.n_boot or self.n_boot < 100:
            raise DcgameError(f"n_boot: expected an integer >= 100, got {self.n_boot}")
        names = [getattr(p, "name", None) for p in self.policies]
        if any(not isinstance(n, str) for n in names) or len(set(names)) != len(names):
            raise DcgameError("policies: each policy needs a distinct string attribute 'name'")
        self.sweep()  # validates r_s, baseline and the detector

    def switching_schedule(self) -> Schedule:
        """The switching schedule: the given one, or the paper's periodic 0/1 schedule."""
        return self.schedule if self.schedule is not None else PeriodicSchedule(self.H)

    @property
    def R_objective(self) -> np.ndarray:
        """R_obj of the controller's objective J_C, (m, m)."""
        r = self.baseline_r_s if self.r_objective is None else self.r_objective
        return float(r) * np.eye(self.model.n_inputs)

    def sweep(self) -> Sweep:
        """The fixed-β sweep: the fixed nominal mode with β_obj, and switching with every β."""
        scenarios = (
            Scenario(FIXED_SCENARIO, FixedSchedule(self.fixed_mode), self.beta_objective),
            *(Scenario(_switch_name(b), self.switching_schedule(), b) for b in self.betas),
        )
        return Sweep(
            self.model, scenarios, self.r_s, self.seeds, self.horizon, self.baseline_r_s, self.detector
        )

    def policy_sweep(self) -> Sweep:
        """Switching with base β = 1, the batch every adaptive policy runs on."""
        scenario = Scenario(_switch_name(1.0), self.switching_schedule(), 1.0)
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
        regime (``fixed``/``switching``), beta, r_s, J_total, J_C, J_D, relative_cost_pct,
        aggregate_delay, failed_switches, E_pi.
    cells : DataFrame
        One row per (detector, regime, r_s): seed statistics with t intervals.
    designs : DataFrame
        One row per design: its β (or policy), r_s, cost statistic and interval, ratio to the
        co-designed cost with a paired bootstrap interval in which the designs are re-chosen.
    ranking : DataFrame
        Per r_s, every detector ranked by realised cost and by median aggregated delay.
    best_responses : DataFrame
        r*(β) for every β and β*(r_s) for every r_s, with their costs and grid-edge flags.
    notes : list of str
        Flags in words: grid-edge optima, missing equilibria, Nash points the bootstrap does not
        identify.
    nash_shares : DataFrame
        Per grid point (β, r_s): the share of bootstrap resamples in which it is a pure Nash
        point and in which r_s = r*(β) (:func:`bootstrap_shares`).
    """

    runs: pd.DataFrame
    cells: pd.DataFrame
    designs: pd.DataFrame
    ranking: pd.DataFrame
    best_responses: pd.DataFrame
    notes: list[str] = field(default_factory=list)
    nash_shares: pd.DataFrame = field(default_factory=pd.DataFrame)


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


def cell_table(runs: pd.DataFrame, level: float, horizon: int | None = None) -> pd.DataFrame:
    """Seed statistics per (detector, regime, r_s); the ``schedule`` column holds the regime.

    Delays follow :mod:`dcgame.metrics`: ``delay_mean``/``delay_median`` over the seeds whose every
    switch was detected, ``delay_failures`` the seeds with a switch missed or pre-held (a fixed
    regime has no switch, so none), and the switch-pooled ``switches``, ``detected_share``,
    ``preheld_share``, ``missed_share`` beside them (empty without a switch)."""
    rows = []
    for (detector, schedule, r_s), g in runs.groupby(["detector", "regime", "r_s"], sort=False):
        mean, lo, hi = mean_ci(g["J_total"].to_numpy(), level)
        delay = g["aggregate_delay"].to_numpy()
        ok = delay[~np.isnan(delay)]
        alive = g["J_total"].notna().to_numpy()
        n_sw = g["n_switches"].to_numpy(dtype=float)[alive] if "n_switches" in g else np.zeros(alive.sum())
        missed = g["failed_switches"].to_numpy(dtype=float)[alive]
        preheld = (g["preheld_switches"].to_numpy(dtype=float)[alive] if "preheld_switches" in g
                   else np.zeros_like(missed))  # fmt: skip
        total = float(n_sw.sum())
        switched = (g["n_switches"].to_numpy() > 0) if "n_switches" in g else np.ones(len(g), dtype=bool)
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
                "J_C_mean": float(g["J_C"].mean()),
                "J_D_mean": float(g["J_D"].mean()),
                "delay_mean": float(ok.mean()) if ok.size else np.nan,
                "delay_median": float(np.median(ok)) if ok.size else np.nan,
                "delay_failures": int(np.sum(np.isnan(delay) & alive & switched)),
                "n_diverged": int(g["J_total"].isna().sum()),
                "switches": int(total),
                "detected_share": 1.0 - (missed.sum() + preheld.sum()) / total if total else np.nan,
                "preheld_share": preheld.sum() / total if total else np.nan,
                "missed_share": missed.sum() / total if total else np.nan,
                **_switch_pooled(g, alive, horizon),
            }
        )
    return pd.DataFrame(rows)


def _switch_pooled(g: pd.DataFrame, alive: np.ndarray, horizon: int | None) -> dict[str, float]:
    """Quartiles of the detected switches' delays pooled over a cell's live runs, and false alarms
    per 1,000 steps (empty where the runs do not carry them)."""
    out = {"switch_delay_q25": np.nan, "switch_delay_median": np.nan, "switch_delay_q75": np.nan,
           "false_alarms_per_1000": np.nan}  # fmt: skip
    if "_detected_delays" in g:
        kept = [d for d, ok in zip(g["_detected_delays"], alive, strict=True) if ok]
        values = np.concatenate(kept) if kept else np.zeros(0)
        if values.size:
            q = np.quantile(values, [0.25, 0.5, 0.75])
            out.update(switch_delay_q25=q[0], switch_delay_median=q[1], switch_delay_q75=q[2])
    if "n_false_alarms" in g and horizon and alive.any():
        alarms = g["n_false_alarms"].to_numpy(dtype=float)[alive]
        out["false_alarms_per_1000"] = 1000.0 * float(alarms.sum()) / (horizon * int(alive.sum()))
    return out


def _stat_array(values: np.ndarray, statistic: str) -> np.ndarray:
    """stat over the last axis; +inf where any seed is NaN (a diverged seed is unacceptable)."""
    with np.errstate(invalid="ignore"):
        f = np.mean(values, axis=-1) if statistic == "mean" else np.median(values, axis=-1)
    return np.where(np.any(np.isnan(values), axis=-1), np.inf, f)


def _choose(
    J: np.ndarray, JC: np.ndarray, JD: np.ndarray, JC_fixed: np.ndarray, modular_beta: int
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Design indices (β index, r index) from cell statistics with leading batch axes.

    J, JC, JD : (..., nβ, nr) under switching; JC_fixed : (..., nr) under the fixed mode.
    Returns {design: (β index, r index)} with arrays of shape (...), plus the best responses
    ``r_star`` (..., nβ) and ``beta_star`` (..., nr) and ``nash`` (..., nβ) booleans.
    """
    nb, nr = J.shape[-2:]
    r_star = np.argmin(JC, axis=-1)  # (..., nβ)
    beta_star = np.argmin(JD, axis=-2)  # (..., nr)
    flat = np.argmin(J.reshape(*J.shape[:-2], nb * nr), axis=-1)
    co = (flat // nr, flat % nr)
    mod = (np.full(J.shape[:-2], modular_beta), np.argmin(JC_fixed, axis=-1))
    JC_follow = np.take_along_axis(JC, beta_star[..., None, :], axis=-2)[..., 0, :]  # JC(β*(r), r)
    r_lead = np.argmin(JC_follow, axis=-1)
    c_lead = (np.take_along_axis(beta_star, r_lead[..., None], axis=-1)[..., 0], r_lead)
    JD_follow = np.take_along_axis(JD, r_star[..., None], axis=-1)[..., 0]  # JD(β, r*(β))
    b_lead = np.argmin(JD_follow, axis=-1)
    d_lead = (b_lead, np.take_along_axis(r_star, b_lead[..., None], axis=-1)[..., 0])
    nash = np.take_along_axis(beta_star, r_star, axis=-1) == np.arange(nb)  # β*(r*(β)) = β
    return {
        "modular": mod,
        "codesigned": co,
        "stackelberg_controller_leads": c_lead,
        "stackelberg_detector_leads": d_lead,
        "r_star": r_star,
        "beta_star": beta_star,
        "nash": nash,
    }


def _cube(runs: pd.DataFrame, value: str, betas, r_s, seeds) -> np.ndarray:
    """(nβ, nr, nS) array of ``value`` over the switching fixed-β cells, seeds in order."""
    sw = runs[(runs["regime"] == "switching") & runs["detector"].str.startswith("beta=")]
    table = sw.pivot_table(index=["beta", "r_s"], columns="seed", values=value, dropna=False)
    index = pd.MultiIndex.from_product([list(betas), list(r_s)], names=["beta", "r_s"])
    return (
        table.reindex(index=index, columns=list(seeds)).to_numpy().reshape(len(betas), len(r_s), len(seeds))
    )


def choose_designs(runs: pd.DataFrame, statistic: str, *, betas, r_s, seeds, modular_beta: float):
    """The (β, r_s) of every design of the module docstring, the best responses and the flags."""
    betas, r_s = list(betas), list(r_s)
    J, JC, JD = (_stat_array(_cube(runs, v, betas, r_s, seeds), statistic) for v in ("J_total", "J_C", "J_D"))
    fixed = runs[runs["regime"] == "fixed"].pivot_table(
        index="r_s", columns="seed", values="J_C", dropna=False
    )
    JC_fixed = _stat_array(fixed.reindex(index=r_s, columns=list(seeds)).to_numpy(), statistic)
    picked = _choose(J, JC, JD, JC_fixed, betas.index(modular_beta))
    designs = [
        {"design": name, "beta": betas[int(picked[name][0])], "r_s": r_s[int(picked[name][1])]}
        for name in DESIGNS
    ]
    nash = [(betas[b], r_s[int(picked["r_star"][b])]) for b in range(len(betas)) if picked["nash"][b]]
    for j, (b, r) in enumerate(nash):
        designs.append({"design": f"nash_{j + 1}" if len(nash) > 1 else "nash", "beta": b, "r_s": r})
    rows, notes = [], []
    for b in range(len(betas)):
        k = int(picked["r_star"][b])
        edge = len(r_s) > 1 and k in (0, len(r_s) - 1)
        rows.append(
            {
                "response": "controller r*(beta) on J_C",
                "given": betas[b],
                "best": r_s[k],
                "cost": JC[b, k],
                "at_edge": edge,
            }
        )
    for r in range(len(r_s)):
        k = int(picked["beta_star"][r])
        # β = β_obj with J_D ≈ 0 is the exact best response (J_D ≥ 0), wherever it sits on the grid.
        exact = betas[k] == modular_beta and JD[k, r] <= 1e-6
        edge = len(betas) > 1 and k in (0, len(betas) - 1) and not exact
        rows.append(
            {
                "response": "detector beta*(r_s) on J_D",
                "given": r_s[r],
                "best": betas[k],
                "cost": JD[k, r],
                "at_edge": edge,
            }
        )
    br = pd.DataFrame(rows)
    for response, g in br.groupby("response", sort=False):
        if g["at_edge"].any():
            at = g[g["at_edge"]]
            notes.append(
                f"{response}: grid-edge optimum for given = {', '.join(f'{v:g}' for v in at['given'])} "
                f"(best = {', '.join(f'{v:g}' for v in at['best'])}); "
                "the true best response may lie off the grid"
            )
    if not nash:
        notes.append("no pure Nash equilibrium on the grid (no (beta, r_s) is a mutual best response)")
    return designs, br, notes, picked


def _bootstrap_ratios(
    runs, config: CodesignConfig, designs: list[dict], rng: np.random.Generator
) -> tuple[dict, dict]:
    """Per design: ratio of stat J_total to the co-designed one, designs re-chosen in every resample.

    Returns ({design: (lo, hi, share)}, picked): ``share`` is the fraction of resamples in which
    the design exists (always 1 except for Nash points); ``picked`` the choices per resample.
    """
    betas, r_s, seeds = list(config.betas), list(config.r_s), list(config.seeds)
    cubes = {v: _cube(runs, v, betas, r_s, seeds) for v in ("J_total", "J_C", "J_D")}
    fixed = runs[runs["regime"] == "fixed"].pivot_table(
        index="r_s", columns="seed", values="J_C", dropna=False
    )
    JC_fixed = fixed.reindex(index=r_s, columns=seeds).to_numpy()
    S, B = len(seeds), int(config.n_boot)
    idx = rng.integers(0, S, size=(B, S))
    J = _stat_array(cubes["J_total"][:, :, idx].transpose(2, 0, 1, 3), config.statistic)  # (B, nβ, nr)
    JC = _stat_array(cubes["J_C"][:, :, idx].transpose(2, 0, 1, 3), config.statistic)
    JD = _stat_array(cubes["J_D"][:, :, idx].transpose(2, 0, 1, 3), config.statistic)
    JCf = _stat_array(JC_fixed[:, idx].transpose(1, 0, 2), config.statistic)  # (B, nr)
    picked = _choose(J, JC, JD, JCf, betas.index(config.beta_objective))
    rows = np.arange(B)
    co = J[rows, picked["codesigned"][0], picked["codesigned"][1]]
    policy_J = {}
    for d in designs:
        if d["design"].startswith("adaptive:"):
            g = runs[(runs["detector"] == d["detector"]) & (runs["regime"] == "switching")]
            table = g.pivot_table(index="r_s", columns="seed", values="J_total", dropna=False)
            cube = table.reindex(index=r_s, columns=seeds).to_numpy()  # (nr, S)
            Jp = _stat_array(cube[:, idx].transpose(1, 0, 2), config.statistic)  # (B, nr)
            policy_J[d["design"]] = Jp.min(axis=1)  # the policy's best r_s, re-chosen
    q = [0.5 - config.level / 2, 0.5 + config.level / 2]
    out = {}
    with np.errstate(invalid="ignore", divide="ignore"):
        for name in DESIGNS:
            ratio = J[rows, picked[name][0], picked[name][1]] / co
            out[name] = (*np.quantile(ratio, q), 1.0)
        # Nash: the first pure equilibrium of each resample, where there is one.
        has = picked["nash"].any(axis=1)
        first = np.argmax(picked["nash"], axis=1)
        ratio = J[rows, first, picked["r_star"][rows, first]] / co
        if has.any():
            lo, hi = np.quantile(ratio[has], q)
        else:
            lo = hi = np.nan
        for d in designs:
            if d["design"].startswith("nash"):
                out[d["design"]] = (lo, hi, float(has.mean()))
        for name, Jp in policy_J.items():
            out[name] = (*np.quantile(Jp / co, q), 1.0)
    return out, picked


def bootstrap_shares(picked: dict, betas, r_s) -> tuple[pd.DataFrame, pd.DataFrame]:
    """How often each choice recurs over the bootstrap resamples (``picked`` from :func:`_choose`
    with a leading resample axis).

    Returns (nash_shares, response_shares): one row per grid point (β, r_s) with the share of
    resamples in which it is a pure Nash point (``nash_share``) and in which r_s = r*(β)
    (``r_star_share``); and one row per (response, given, best) with the share of resamples in
    which the best response to ``given`` is ``best``.
    """
    betas, r_s = list(betas), list(r_s)
    r_star, beta_star, nash = picked["r_star"], picked["beta_star"], picked["nash"]  # (B, nβ), (B, nr)
    rows = []
    for b, beta in enumerate(betas):
        for r, rs in enumerate(r_s):
            hit = r_star[:, b] == r
            rows.append(
                {
                    "beta": beta,
                    "r_s": rs,
                    "nash_share": float(np.mean(nash[:, b] & hit)),
                    "r_star_share": float(np.mean(hit)),
                }
            )
    nash_shares = pd.DataFrame(rows)
    resp = []
    for b, beta in enumerate(betas):
        for r, rs in enumerate(r_s):
            resp.append(
                {"response": "controller r*(beta) on J_C", "given": beta, "best": rs,
                 "share": float(np.mean(r_star[:, b] == r))}
            )  # fmt: skip
    for r, rs in enumerate(r_s):
        for b, beta in enumerate(betas):
            resp.append(
                {"response": "detector beta*(r_s) on J_D", "given": rs, "best": beta,
                 "share": float(np.mean(beta_star[:, r] == b))}
            )  # fmt: skip
    return nash_shares, pd.DataFrame(resp)


def paired_difference_ci(
    values: np.ndarray, reference: np.ndarray, level: float
) -> tuple[float, float, float]:
    """Mean of the per-seed difference values − reference with its Student-t interval (paired)."""
    return mean_ci(np.asarray(values, dtype=float) - np.asarray(reference, dtype=float), level)


def _point_share(choice: dict, nash_shares: pd.DataFrame) -> float:
    hit = nash_shares[(nash_shares["beta"] == choice["beta"]) & (nash_shares["r_s"] == choice["r_s"])]
    return float(hit["nash_share"].iloc[0]) if len(hit) else np.nan


def identification_notes(
    designs: pd.DataFrame, nash_shares: pd.DataFrame, response_shares: pd.DataFrame, config: CodesignConfig
) -> list[str]:
    """A note per Nash point the bootstrap re-chooses in no more than ``identification_share``."""
    notes = []
    threshold = config.identification_share
    for row in designs[designs["design"].str.startswith("nash")].itertuples():
        if row.point_share > threshold:
            continue
        others = nash_shares[nash_shares["nash_share"] > 0].sort_values(
            "nash_share", ascending=False, kind="mergesort"
        )
        listed = ", ".join(f"(beta={b:g}, r_s={r:g}) {100 * v:.0f} %" for b, r, v in
                           zip(others["beta"], others["r_s"], others["nash_share"]))  # fmt: skip
        resp = response_shares[
            (response_shares["response"] == "controller r*(beta) on J_C")
            & (response_shares["given"] == row.beta)
            & (response_shares["share"] > 0)
        ].sort_values("share", ascending=False, kind="mergesort")
        r_star = ", ".join(f"{r:g} in {100 * v:.0f} %" for r, v in zip(resp["best"], resp["share"]))
        notes.append(
            f"{row.design} (beta={row.beta:g}, r_s={row.r_s:g}) is not identified: it is the pure Nash "
            f"point in {100 * row.point_share:.0f} % of the bootstrap resamples (threshold "
            f"{100 * threshold:.0f} %); r*(beta={row.beta:g}) is {r_star}; Nash candidates: {listed}"
        )
    return notes


def _with_paired_intervals(cells: pd.DataFrame, runs: pd.DataFrame, co: dict, level: float) -> pd.DataFrame:
    """Add ``J_diff_mean``, ``J_diff_ci_low/high`` (J_total − J_total of the co-designed cell, per
    seed, t interval) and ``J_C_diff_*`` likewise for J_C against the cheapest J_C of the regime."""
    cells = cells.copy()
    ref_det = f"beta={co['beta']:g}"
    sw = runs[runs["regime"] == "switching"]
    ref = sw[(sw["detector"] == ref_det) & (sw["r_s"] == co["r_s"])].set_index("seed")["J_total"]
    out = {k: [] for k in ("J_diff_mean", "J_diff_ci_low", "J_diff_ci_high")}
    out_c = {k: [] for k in ("J_C_diff_mean", "J_C_diff_ci_low", "J_C_diff_ci_high")}
    for cell in cells.itertuples():
        g = runs[
            (runs["detector"] == cell.detector)
            & (runs["regime"] == cell.schedule)
            & (runs["r_s"] == cell.r_s)
        ]
        g = g.set_index("seed")
        if cell.schedule == "switching":
            m, lo, hi = paired_difference_ci(g["J_total"].to_numpy(), ref.loc[g.index].to_numpy(), level)
        else:
            m = lo = hi = np.nan
        for k, v in zip(out, (m, lo, hi)):
            out[k].append(v)
        regime = runs[(runs["regime"] == cell.schedule) & (runs["detector"] == cell.detector)]
        best_r = regime.groupby("r_s")["J_C"].mean().idxmin()
        base = regime[regime["r_s"] == best_r].set_index("seed")["J_C"]
        m, lo, hi = paired_difference_ci(g["J_C"].to_numpy(), base.loc[g.index].to_numpy(), level)
        for k, v in zip(out_c, (m, lo, hi)):
            out_c[k].append(v)
    for k, v in {**out, **out_c}.items():
        cells[k] = v
    return cells


def rank_detectors(cells: pd.DataFrame) -> pd.DataFrame:
    """Per r_s: every switching detector ranked by J_mean (1 = cheapest) and by median delay."""
    switching = cells[cells["schedule"] == "switching"].copy()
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


def _with_objectives(config: CodesignConfig, sweep: Sweep, policy: BetaPolicy | None = None) -> pd.DataFrame:
    batch, labels = sweep.batch()
    result = simulate(sweep.model, batch, detector=sweep.detector, beta_policy=policy, traces=True)
    runs = tabulate(labels, result, sweep.baseline_r_s).runs
    runs["n_false_alarms"] = result.extra["n_false_alarms"]  # the default (detection) metric set
    # each run's detected switches' delays (dcgame.metrics), for the cells' switch-pooled quartiles
    detected = np.where(result.outcomes == 0, result.delays, np.nan)
    runs["_detected_delays"] = [row[np.isfinite(row)] for row in detected]
    objectives = closed_loop_objectives(
        sweep.model,
        batch,
        result,
        detector=sweep.detector,
        beta_objective=config.beta_objective,
        R_objective=config.R_objective,
    )
    runs["J_C"] = objectives["J_C"].to_numpy()
    runs["J_D"] = objectives["J_D"].to_numpy()
    runs["regime"] = np.where(runs["scenario"] == FIXED_SCENARIO, "fixed", "switching")
    if policy is not None:
        runs["detector"] = policy.name  # type: ignore[attr-defined]
    else:
        runs["detector"] = [f"beta={b:g}" for b in runs["beta"]]
    return runs


def run_codesign(config: CodesignConfig) -> CodesignResult:
    """Run the fixed-β grid and every adaptive policy in closed loop (with traces for J_C, J_D); tabulate."""
    runs = pd.concat(
        [
            _with_objectives(config, config.sweep()),
            *(_with_objectives(config, config.policy_sweep(), p) for p in config.policies),
        ],
        ignore_index=True,
    )
    columns = [
        "detector",
        "scenario",
        "regime",
        "schedule",
        "beta",
        "r_s",
        "seed",
        "J_total",
        "J_C",
        "J_D",
        "relative_cost_pct",
        "aggregate_delay",
        "failed_switches",
        "preheld_switches",
        "n_switches",
        "n_false_alarms",
        "E_pi",
    ]
    pooled = runs["_detected_delays"]
    runs = runs[columns]
    cells = cell_table(runs.assign(_detected_delays=pooled), config.level, horizon=int(config.horizon))
    choices, best_responses, notes, _ = choose_designs(
        runs,
        config.statistic,
        betas=config.betas,
        r_s=config.r_s,
        seeds=config.seeds,
        modular_beta=config.beta_objective,
    )
    rng = np.random.default_rng(config.boot_seed)
    switching = runs[runs["regime"] == "switching"]

    def seeds_of(detector: str, r_s: float) -> np.ndarray:
        g = switching[(switching["detector"] == detector) & (switching["r_s"] == r_s)]
        return g.sort_values("seed")["J_total"].to_numpy()

    for name in [p.name for p in config.policies]:  # type: ignore[attr-defined]
        policy_cells = cells[(cells["detector"] == name)]
        best = policy_cells.loc[policy_cells["J_mean" if config.statistic == "mean" else "J_median"].idxmin()]
        choices.append(
            {"design": f"adaptive:{name}", "beta": np.nan, "r_s": float(best["r_s"]), "detector": name}
        )
    reselected, boot_picked = _bootstrap_ratios(runs, config, choices, rng)
    nash_shares, response_shares = bootstrap_shares(boot_picked, config.betas, config.r_s)
    co = next(c for c in choices if c["design"] == "codesigned")
    reference = seeds_of(f"beta={co['beta']:g}", co["r_s"])
    rows = []
    for c in choices:
        detector = c.get("detector", f"beta={c['beta']:g}")
        values = seeds_of(detector, c["r_s"])
        mean, lo, hi = mean_ci(values, config.level)
        if c["design"] in reselected:
            ratio = _stat(values, config.statistic) / _stat(reference, config.statistic)
            rlo, rhi, share = reselected[c["design"]]
        else:  # adaptive policies: the policy's best r_s, not re-chosen (evaluation noise only)
            ratio, rlo, rhi = paired_ratio_ci(
                values,
                reference,
                statistic=config.statistic,
                n_boot=config.n_boot,
                rng=rng,
                level=config.level,
            )
            share = np.nan
        cell = cells[
            (cells["detector"] == detector) & (cells["r_s"] == c["r_s"]) & (cells["schedule"] == "switching")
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
                "reselected": c["design"] in reselected,
                "exists_share": share,
                "point_share": _point_share(c, nash_shares) if c["design"].startswith("nash") else np.nan,
                "J_C_mean": float(cell["J_C_mean"].iloc[0]),
                "J_D_mean": float(cell["J_D_mean"].iloc[0]),
                "delay_median": float(cell["delay_median"].iloc[0]),
                "E_pi_mean": float(cell["E_pi_mean"].iloc[0]),
            }
        )
    designs = pd.DataFrame(rows)
    designs["identified"] = np.where(
        designs["design"].str.startswith("nash"), designs["point_share"] > config.identification_share, True
    )
    notes += identification_notes(designs, nash_shares, response_shares, config)
    best_responses = best_responses.merge(response_shares, on=["response", "given", "best"], how="left")
    best_responses = best_responses.rename(columns={"share": "boot_share"})
    # Paired intervals for the figure: each cell against the co-designed cell, seed by seed.
    cells = _with_paired_intervals(cells, runs, co, config.level)
    return CodesignResult(
        runs=runs,
        cells=cells,
        designs=designs,
        ranking=rank_detectors(cells),
        best_responses=best_responses,
        notes=notes,
        nash_shares=nash_shares,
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
