"""A general paired sweep: scenarios × r_s × seeds on one model, run through the engine.

A *scenario* is a schedule and a detector sensitivity β. Every (scenario, r_s) of a seed sees
the same noise (common random numbers), and each cost is normalised by the baseline r_s of the
same scenario and seed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

from ..controller import weight_matrices
from ..detector import DetectorConfig
from ..engine import SimulationResult, StreamingBatch, TrajectoryBatch, simulate
from ..errors import DcgameError
from ..gaintable import GainTable, build_gain_table
from ..metrics import relative_cost
from ..model import SwitchedLinearModel
from ..noise import noise_for_seeds
from ..schedules import Schedule

__all__ = ["Scenario", "Sweep", "SweepResult", "run_sweep"]


@dataclass(frozen=True)
class Scenario:
    """A named (schedule, β) pair."""

    name: str
    schedule: Schedule
    beta: float = 1.0

    def __post_init__(self) -> None:
        if not np.isfinite(self.beta) or self.beta <= 0:
            raise DcgameError(f"scenario {self.name!r}: beta must be > 0, got {self.beta}")


@dataclass(frozen=True)
class Sweep:
    """Scenarios × r_s × seeds on one model.

    Parameters
    ----------
    model : SwitchedLinearModel
    scenarios : sequence of Scenario
    r_s : sequence of float
        Control weights R = r_s·I; must contain ``baseline_r_s``.
    seeds : sequence of int
        Noise seeds (common random numbers, see :mod:`dcgame.noise`).
    horizon : int
        T.
    baseline_r_s : float
        The r_s that relative costs are normalised by (paper: 0.25).
    detector : DetectorConfig
    observer_gains : array (T_c, M, n, p), optional
        Default: the time-varying Kalman filters.
    gain_table : (intervals, degree), optional
        Approximate K(π) by a piecewise-Chebyshev table of that size (two-mode plants; see
        :mod:`dcgame.gaintable`) instead of solving the DARE at every step. ``None``: exact.
    kernel : {"auto", "lanes", "scalar"}
        The compiled block kernel (see :func:`dcgame.engine.simulate`); it never changes a
        result, only the speed (a campaign picks ``lanes`` for large runs).
    """

    model: SwitchedLinearModel
    scenarios: tuple[Scenario, ...]
    r_s: tuple[float, ...]
    seeds: tuple[int, ...]
    horizon: int
    baseline_r_s: float
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    observer_gains: np.ndarray | None = None
    gain_table: tuple[int, int] | None = None
    kernel: str = "auto"

    def __post_init__(self) -> None:
        object.__setattr__(self, "scenarios", tuple(self.scenarios))
        object.__setattr__(self, "r_s", tuple(float(r) for r in self.r_s))
        object.__setattr__(self, "seeds", tuple(int(s) for s in self.seeds))
        if int(self.horizon) != self.horizon or self.horizon <= 0:
            raise DcgameError(f"horizon: expected a positive integer, got {self.horizon}")
        if not self.scenarios:
            raise DcgameError("scenarios: expected at least one scenario")
        names = [s.name for s in self.scenarios]
        if len(set(names)) != len(names):
            raise DcgameError("scenarios: names must be unique")
        if not self.r_s or any(not np.isfinite(r) or r <= 0 for r in self.r_s):
            raise DcgameError(f"r_s: expected values > 0, got {list(self.r_s)}")
        if self.baseline_r_s not in self.r_s:
            raise DcgameError(f"baseline_r_s: {self.baseline_r_s} is not in r_s {list(self.r_s)}")
        if not self.seeds:
            raise DcgameError("seeds: expected at least one seed")
        if min(self.seeds) < 0 or max(self.seeds) > 2**63 - 1:
            raise DcgameError(
                f"seeds: expected integers from 0 to 2^63 - 1, got {min(self.seeds)}..{max(self.seeds)}"
            )
        for s in self.scenarios:
            if s.schedule.max_mode() >= self.model.n_modes:
                raise DcgameError(
                    f"scenario {s.name!r}: schedule visits mode {s.schedule.max_mode()}, "
                    f"but the model has {self.model.n_modes} modes"
                )
        self.detector.validate(self.model.n_modes)
        if self.gain_table is not None:
            intervals, degree = self.gain_table
            if self.model.n_modes != 2 or intervals < 1 or degree < 0:
                raise DcgameError(
                    "gain_table: needs a two-mode plant, intervals >= 1 and degree >= 0, "
                    f"got {self.model.n_modes} modes and {self.gain_table}"
                )
            object.__setattr__(self, "gain_table", (int(intervals), int(degree)))

    def build_gain_table(self) -> GainTable | None:
        """The gain table for this sweep's r_s values, or None for the exact engine."""
        if self.gain_table is None:
            return None
        intervals, degree = self.gain_table
        R = weight_matrices(np.asarray(self.r_s), self.model.n_inputs)
        return build_gain_table(self.model, R, intervals=intervals, degree=degree)

    def with_seeds(self, seeds: Sequence[int]) -> Sweep:
        """The same sweep on other seeds (chunks of a campaign)."""
        return replace(self, seeds=tuple(seeds))

    def _rows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, pd.DataFrame]:
        """Seed, scenario and r_s index of each trajectory, with R, β and the label frame."""
        n_seed, n_scen, n_r = len(self.seeds), len(self.scenarios), len(self.r_s)
        seed_i, scen_i, r_i = (a.ravel() for a in np.meshgrid(
            np.arange(n_seed), np.arange(n_scen), np.arange(n_r), indexing="ij"))  # fmt: skip
        r_s = np.asarray(self.r_s)[r_i]
        beta = np.array([s.beta for s in self.scenarios])[scen_i]
        labels = pd.DataFrame({
            "seed": np.asarray(self.seeds)[seed_i],
            "scenario": [self.scenarios[i].name for i in scen_i],
            "schedule": [self.scenarios[i].schedule.kind for i in scen_i],
            "H": pd.array([self.scenarios[i].schedule.period for i in scen_i], dtype="Int64"),
            "beta": beta,
            "r_s": r_s,
        })  # fmt: skip
        return seed_i, scen_i, weight_matrices(r_s, self.model.n_inputs), beta, labels

    def streaming_batch(self) -> tuple[StreamingBatch, pd.DataFrame]:
        """Like :meth:`batch`, with schedules and noise produced block by block (long horizons)."""
        seed_i, scen_i, R, beta, labels = self._rows()
        batch = StreamingBatch(
            schedules=tuple(s.schedule for s in self.scenarios), schedule_index=scen_i,
            seeds=self.seeds, noise_index=seed_i, R=R, beta=beta, horizon=self.horizon,
        )  # fmt: skip
        return batch, labels

    def batch(self) -> tuple[TrajectoryBatch, pd.DataFrame]:
        """The engine batch of this sweep and a frame that labels its rows.

        Rows are ordered seed-major, then scenario, then r_s.
        """
        seed_i, scen_i, R, beta, labels = self._rows()
        w, v = noise_for_seeds(self.seeds, self.model.W, self.model.V, self.horizon)
        batch = TrajectoryBatch(
            schedules=np.stack([s.schedule.modes(self.horizon) for s in self.scenarios]),
            schedule_index=scen_i, w=w, v=v, noise_index=seed_i, R=R, beta=beta, seeds=self.seeds,
        )  # fmt: skip
        return batch, labels


@dataclass
class SweepResult:
    """Tidy tables of a sweep.

    Attributes
    ----------
    runs : DataFrame
        One row per (seed, scenario, r_s): seed, scenario, schedule, H, beta, r_s, J_total,
        relative_cost_pct, aggregate_delay, failed_switches, E_pi, E_K.
    delays : DataFrame
        One row per (seed, scenario, r_s, switch): seed, scenario, beta, H, r_s, switch_time,
        direction, delay, failed.
    """

    runs: pd.DataFrame
    delays: pd.DataFrame


def tabulate(labels: pd.DataFrame, result: SimulationResult, baseline_r_s: float) -> SweepResult:
    """Turn engine output into the tidy tables of :class:`SweepResult`.

    Parameters
    ----------
    labels : DataFrame
        One row per trajectory of the batch (seed, scenario, schedule, H, beta, r_s), as
        :meth:`Sweep.batch` returns it.
    result : SimulationResult
        The engine's output for that batch (it carries the modes before and after each switch).
    baseline_r_s : float
        The r_s each relative cost is normalised by, within its seed and scenario.
    """
    runs = labels.copy()
    runs["J_total"] = result.J_total
    baseline = runs[runs["r_s"] == baseline_r_s].set_index(["seed", "scenario"])["J_total"]
    runs["relative_cost_pct"] = relative_cost(
        runs["J_total"].to_numpy(),
        baseline.reindex(pd.MultiIndex.from_frame(runs[["seed", "scenario"]])).to_numpy(),
    )
    runs["aggregate_delay"] = result.aggregate_delay
    runs["failed_switches"] = result.failed_switches
    runs["E_pi"] = result.E_pi
    runs["E_K"] = result.E_K

    row, col = np.nonzero(np.arange(result.delays.shape[1])[None, :] < result.n_switches[:, None])
    times = result.switch_times[row, col]
    before = result.switch_from[row, col]
    after = result.switch_to[row, col]
    delay_values = result.delays[row, col]
    delays = pd.DataFrame({
        "seed": labels["seed"].to_numpy()[row],
        "scenario": labels["scenario"].to_numpy()[row],
        "beta": labels["beta"].to_numpy()[row],
        "H": labels["H"].array[row],
        "r_s": labels["r_s"].to_numpy()[row],
        "switch_time": times,
        "direction": [f"{a}->{b}" for a, b in zip(before, after)],
        "delay": delay_values,
        # a diverged run's delays are NaN because it stopped: not a failed detection
        "failed": np.isnan(delay_values) & ~result.diverged[row],
    })  # fmt: skip
    return SweepResult(runs=runs, delays=delays)


def run_sweep(sweep: Sweep, *, progress=None) -> SweepResult:
    """Run every trajectory of ``sweep`` in one engine batch and tabulate the results.

    The batch streams its noise and schedules in time blocks (:class:`StreamingBatch`), so
    memory does not grow with the horizon; the numbers are those of :meth:`Sweep.batch`.
    """
    batch, labels = sweep.streaming_batch()
    result = simulate(
        sweep.model, batch, detector=sweep.detector, observer_gains=sweep.observer_gains, progress=progress,
        gain_table=sweep.build_gain_table(), kernel=sweep.kernel,
    )  # fmt: skip
    return tabulate(labels, result, sweep.baseline_r_s)
