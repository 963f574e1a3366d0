"""A study of a user's own system: from a TOML file or Python, to tidy pandas tables.

    >>> study = Study.from_toml("examples/motor.toml")          # doctest: +SKIP
    >>> result = study.run()                                     # doctest: +SKIP
    >>> result["study_summary"]                                  # doctest: +SKIP

A study is a set of *scenarios* (a schedule θ_k, a detector sensitivity β and detector settings)
crossed with a grid of control weights R = r_s·R₀ and a set of noise seeds (common random
numbers: every scenario and r_s of a seed sees the same (w, v)). It is organised in *parts*, each
a block of output tables over some scenarios and seeds — the paper's study is two parts, Part I
(7 scenarios, seed 1) and Part II (5 scenarios, seeds 1018…). Each part runs through the one
engine, :func:`dcgame.engine.simulate`, with the study's divergence bound, and is tabulated
with :func:`dcgame.studies.sweep.tabulate` so that its tables are those of ``dcgame reproduce``.

Diverged trajectories (‖x_k‖ above the bound, or non-finite) have NaN costs and delays. The
summaries never fold them silently into a quantile: cost and delay quantiles are taken over the
seeds with a finite value, and ``n_diverged`` counts the seeds whose run diverged.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .detector import DetectorConfig
from .engine import StreamingBatch, simulate
from .model import SwitchedLinearModel
from .schedules import MarkovSchedule, Schedule
from .studies.paper import (
    PART1_COST_COLUMNS,
    PART1_DELAY_COLUMNS,
    PART2_RUN_COLUMNS,
    PART2_SUMMARY_COLUMNS,
    SUMMARY_COLUMNS,
    summarise_part2,
)
from .studies.sweep import SweepResult, tabulate
from .studyfile import PartConfig, ScenarioConfig, StudyConfig, load_study_file, parse_study

__all__ = [
    "Study",
    "StudyResult",
    "PartResult",
    "summarise_runs",
    "SUMMARY_COLUMNS",
    "table_columns",
]

# Columns added in the "extended" column set (and in "paper" too when some run diverged).
EXTRA_COLUMNS = {
    "costs": ["diverged_at"],
    "runs": ["E_pi", "E_K", "diverged_at"],
    "summary": ["n_diverged"],
    "delays": [],
}


def summarise_runs(runs: pd.DataFrame) -> pd.DataFrame:
    """Per (scenario, r_s): quartiles, bootstrap intervals, reversal shares, divergence counted.

    The paper's ``part2_summary`` (:func:`dcgame.studies.paper.summarise_part2`), which leaves
    diverged runs out of the quartiles and counts them in ``n_diverged``.
    """
    return summarise_part2(runs)


def table_columns(kind: str, n_seeds: int, columns: str, any_diverged: bool) -> list[str]:
    """Column list of a table ``kind`` for a part with ``n_seeds`` seeds.

    ``paper`` gives exactly the columns of ``dcgame reproduce``; ``extended`` adds
    ``diverged_at`` (costs, runs), ``E_pi``/``E_K`` (runs) and ``n_diverged`` (summary). The
    divergence columns are added in the ``paper`` set too as soon as some run diverged, so a
    divergence is never hidden.
    """
    base = {
        "costs": PART1_COST_COLUMNS,
        "delays": PART1_DELAY_COLUMNS,
        "runs": PART2_RUN_COLUMNS,
        "summary": PART2_SUMMARY_COLUMNS,
    }[kind]
    base = list(base)
    if kind in ("costs", "delays") and n_seeds > 1:
        base = ["seed", *base]
    if columns == "extended":
        return base + [c for c in EXTRA_COLUMNS[kind] if c not in base]
    if any_diverged:
        return base + [c for c in EXTRA_COLUMNS[kind] if c in ("diverged_at", "n_diverged")]
    return base


@dataclass
class PartResult:
    """Raw results of one part: ``runs`` (one row per seed, scenario, r_s) and ``delays``."""

    part: PartConfig
    runs: pd.DataFrame
    delays: pd.DataFrame

    @property
    def n_diverged(self) -> int:
        """Number of diverged trajectories in the part."""
        return int(np.sum(self.runs["diverged_at"].to_numpy() >= 0))

    def table(self, kind: str, columns: str = "extended") -> pd.DataFrame:
        """The output table ``kind`` (costs, delays, runs or summary) with the chosen column set."""
        any_diverged = self.n_diverged > 0
        cols = table_columns(kind, len(self.part.seeds), columns, any_diverged)
        if kind == "summary":
            frame = summarise_runs(self.runs)
        elif kind == "delays":
            frame = self.delays
        else:
            frame = self.runs
        return frame[cols].reset_index(drop=True)


@dataclass
class StudyResult:
    """All tables of a study, keyed ``"<part>_<kind>"`` (e.g. ``part1_costs``), as pandas frames."""

    study: Study
    parts: dict[str, PartResult]
    tables: dict[str, pd.DataFrame]

    def __getitem__(self, name: str) -> pd.DataFrame:
        try:
            return self.tables[name]
        except KeyError:
            raise KeyError(f"no table {name!r}; tables: {', '.join(self.tables)}") from None

    def __iter__(self):
        return iter(self.tables)

    @property
    def n_diverged(self) -> int:
        """Diverged trajectories over all parts."""
        return sum(p.n_diverged for p in self.parts.values())


@dataclass(frozen=True)
class Study:
    """A validated study, ready to run. Build it with :meth:`from_toml`, :meth:`from_dict` or
    :meth:`from_state_space`; run it with :meth:`run`.

    Attributes
    ----------
    config : StudyConfig
        Every setting, validated (see :mod:`dcgame.studyfile`).
    """

    config: StudyConfig

    # ---- construction ---------------------------------------------------------------------

    @classmethod
    def from_toml(cls, path: str | Path) -> Study:
        """Read and validate a TOML study file."""
        return cls(parse_study(load_study_file(path)))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, model: SwitchedLinearModel | None = None) -> Study:
        """Validate a study given as a dict (the TOML structure); ``model`` replaces ``[plant]``."""
        return cls(parse_study(data, model=model))

    @classmethod
    def from_state_space(
        cls,
        systems: Sequence[Any],
        data: Mapping[str, Any] | None = None,
        *,
        W: Any,
        V: Any,
        likelihood_cov: Any,
        Q: Any,
        x0: Any,
        mode_names: Sequence[str] = (),
    ) -> Study:
        """A study whose plant is one discrete-time system per mode (python-control ``StateSpace``
        or any object with ``.A .B .C .D .dt``); ``data`` holds the other sections of a study file.
        """
        model = SwitchedLinearModel.from_state_space(
            systems, W=W, V=V, likelihood_cov=likelihood_cov, Q=Q, x0=x0, mode_names=mode_names
        )
        return cls.from_dict(dict(data or {}), model=model)

    @property
    def model(self) -> SwitchedLinearModel:
        """The plant."""
        return self.config.model

    # ---- running --------------------------------------------------------------------------

    def run_part(self, part: PartConfig, *, progress: Any = None) -> PartResult:
        """Simulate one part and return its raw tables.

        Scenarios with the same detector settings share one engine batch; rows come out
        seed-major, then scenario (in the part's order), then r_s, like the paper's sweeps.
        """
        cfg = self.config
        scenarios = [cfg.scenario(name) for name in part.scenarios]
        groups: list[tuple[DetectorConfig, list[int]]] = []
        for j, scenario in enumerate(scenarios):
            for detector, members in groups:
                if _same_detector(detector, scenario.detector):
                    members.append(j)
                    break
            else:
                groups.append((scenario.detector, [j]))
        gains = cfg.observer.gains(cfg.model, cfg.horizon)
        run_frames, delay_frames = [], []
        for detector, members in groups:
            batch, labels = self._batch([scenarios[j] for j in members], part.seeds)
            result = simulate(
                cfg.model, batch, detector=detector, observer_gains=gains,
                divergence_bound=cfg.divergence_bound,
            )  # fmt: skip
            tables = tabulate(labels, result, cfg.baseline_r_s)
            runs = tables.runs
            runs["diverged_at"] = pd.array(
                np.where(result.diverged_at >= 0, result.diverged_at, None), dtype="Int64"
            )
            order = {scenarios[j].name: j for j in members}
            for frame in (runs, tables.delays):
                frame["_scenario_order"] = frame["scenario"].map(order)
            run_frames.append(runs)
            delay_frames.append(tables.delays)
            if progress is not None:
                progress(len(members))
        seed_rank = {s: i for i, s in enumerate(part.seeds)}
        r_rank = {r: i for i, r in enumerate(cfg.r_s)}

        def ordered(frames: list[pd.DataFrame]) -> pd.DataFrame:
            frame = pd.concat(frames, ignore_index=True) if len(frames) > 1 else frames[0]
            if len(frames) > 1:
                frame = frame.assign(_seed=frame["seed"].map(seed_rank), _r=frame["r_s"].map(r_rank))
                frame = frame.sort_values(["_seed", "_scenario_order", "_r"], kind="stable")
                frame = frame.drop(columns=["_seed", "_r"])
            return frame.drop(columns=["_scenario_order"]).reset_index(drop=True)

        return PartResult(part, ordered(run_frames), ordered(delay_frames))

    def _batch(
        self, scenarios: Sequence[ScenarioConfig], seeds: Sequence[int]
    ) -> tuple[StreamingBatch, pd.DataFrame]:
        """The engine batch of some scenarios × seeds × r_s; noise and schedules stream in blocks."""
        cfg = self.config
        rows: list[Schedule] = []
        row_of: dict[tuple[int, int], int] = {}  # (scenario j, seed i) -> schedule row
        for j, scenario in enumerate(scenarios):
            if scenario.redraw_per_seed and isinstance(scenario.schedule, MarkovSchedule):
                for i, seed in enumerate(seeds):
                    row_of[j, i] = len(rows)
                    rows.append(scenario.schedule.for_noise_seed(seed))
            else:
                shared = len(rows)
                rows.append(scenario.schedule)
                for i in range(len(seeds)):
                    row_of[j, i] = shared
        n_seed, n_scen, n_r = len(seeds), len(scenarios), len(cfg.r_s)
        seed_i, scen_i, r_i = (a.ravel() for a in np.meshgrid(
            np.arange(n_seed), np.arange(n_scen), np.arange(n_r), indexing="ij"))  # fmt: skip
        r_s = np.asarray(cfg.r_s)[r_i]
        beta = np.array([s.beta for s in scenarios])[scen_i]
        batch = StreamingBatch(
            schedules=tuple(rows),
            schedule_index=np.array([row_of[j, i] for j, i in zip(scen_i, seed_i)], dtype=np.int64),
            seeds=tuple(int(s) for s in seeds),
            noise_index=seed_i,
            R=r_s[:, None, None] * cfg.R0,
            beta=beta,
            horizon=cfg.horizon,
        )
        labels = pd.DataFrame({
            "seed": np.asarray(seeds)[seed_i],
            "scenario": [scenarios[j].name for j in scen_i],
            "schedule": [scenarios[j].schedule.kind for j in scen_i],
            "H": pd.array([scenarios[j].schedule.period for j in scen_i], dtype="Int64"),
            "beta": beta,
            "r_s": r_s,
        })  # fmt: skip
        return batch, labels

    def run(self, *, progress: Any = None) -> StudyResult:
        """Run every part; return the tables named ``<part>_<kind>`` with the study's column set.

        Parameters
        ----------
        progress : callable, optional
            Called with the number of scenarios finished after each engine batch.
        """
        parts: dict[str, PartResult] = {}
        tables: dict[str, pd.DataFrame] = {}
        columns = self.config.outputs.columns
        for part in self.config.parts:
            result = self.run_part(part, progress=progress)
            parts[part.name] = result
            for kind in part.tables:
                tables[f"{part.name}_{kind}"] = result.table(kind, columns)
        return StudyResult(self, parts, tables)

    def describe(self) -> str:
        """A few lines saying what the study contains (for ``dcgame run --check``)."""
        cfg = self.config
        model = cfg.model
        lines = [
            f"study: {cfg.title or '(untitled)'}",
            f"plant: M={model.n_modes} modes ({', '.join(model.mode_names)}), n={model.n_states}, "
            f"m={model.n_inputs}, p={model.n_outputs}",
            f"observer: {cfg.observer.kind}; horizon T={cfg.horizon}; r_s={list(cfg.r_s)} "
            f"(baseline {cfg.baseline_r_s:g})",
        ]
        for part in cfg.parts:
            n = len(part.scenarios) * len(cfg.r_s) * len(part.seeds)
            lines.append(
                f"part {part.name}: {len(part.scenarios)} scenarios x {len(cfg.r_s)} r_s x "
                f"{len(part.seeds)} seeds = {n} trajectories; tables {', '.join(part.tables)}"
            )
        return "\n".join(lines)

    def to_manifest(self) -> dict[str, Any]:
        """The resolved configuration as plain JSON-able data."""
        cfg = self.config
        return {
            "title": cfg.title,
            "model": cfg.model.to_dict(),
            "observer": {"kind": cfg.observer.kind,
                         "L": None if cfg.observer.L is None else cfg.observer.L.tolist(),
                         "P0": None if cfg.observer.P0 is None else cfg.observer.P0.tolist()},
            "r_s": list(cfg.r_s),
            "baseline_r_s": cfg.baseline_r_s,
            "R0": cfg.R0.tolist(),
            "horizon": cfg.horizon,
            "divergence_bound": cfg.divergence_bound,
            "scenarios": [_scenario_manifest(s) for s in cfg.scenarios],
            "parts": [{"name": p.name, "scenarios": list(p.scenarios), "seeds": list(p.seeds),
                       "tables": list(p.tables), "figure": p.figure} for p in cfg.parts],
            "outputs": {"figures": cfg.outputs.figures, "columns": cfg.outputs.columns,
                        "format": cfg.outputs.format},
        }  # fmt: skip


def _detector_manifest(d: DetectorConfig) -> dict[str, Any]:
    return {
        "floor": d.floor,
        "threshold": d.threshold,
        "initial_weight": d.initial_weight,
        "transition": None if d.transition is None else np.asarray(d.transition).tolist(),
    }


def _scenario_manifest(s: ScenarioConfig) -> dict[str, Any]:
    schedule = s.schedule
    info: dict[str, Any] = {"kind": schedule.kind, "name": s.schedule_name}
    for attr in ("mode", "H", "cycle", "times", "modes_after", "initial", "seed"):
        if hasattr(schedule, attr):
            value = getattr(schedule, attr)
            info[attr] = list(value) if isinstance(value, tuple) else value
    if isinstance(schedule, MarkovSchedule):
        info["transition"] = schedule.transition.tolist()
        info["redraw"] = "per_seed" if s.redraw_per_seed else "once"
    return {"name": s.name, "beta": s.beta, "schedule": info, "detector": _detector_manifest(s.detector)}


def _same_detector(a: DetectorConfig, b: DetectorConfig) -> bool:
    if (a.floor, a.threshold, a.initial_weight) != (b.floor, b.threshold, b.initial_weight):
        return False
    if a.transition is None or b.transition is None:
        return a.transition is None and b.transition is None
    return bool(np.array_equal(a.transition, b.transition))


def as_sweep_result(part: PartResult) -> SweepResult:
    """The part's tables as a :class:`~dcgame.studies.sweep.SweepResult` (for the paper helpers)."""
    return SweepResult(runs=part.runs, delays=part.delays)
