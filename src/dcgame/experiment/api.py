"""A study of a user's own system, from a TOML file or Python, to tidy pandas tables and figures.

    >>> study = Study.from_toml("examples/motor.toml")          # doctest: +SKIP
    >>> result = study.run()                                     # doctest: +SKIP
    >>> result.summary                                           # doctest: +SKIP
    >>> result.plot()                                            # doctest: +SKIP
    >>> result.to_files("results-motor")                         # doctest: +SKIP

A :class:`Study` wraps the validated specification (:class:`~dcgame.experiment.spec.StudyConfig`);
:meth:`Study.run` runs every part through the one runner,
:func:`~dcgame.experiment.runner.run_campaign` — in memory, or chunked and resumable in a folder,
inline, on worker processes or on a Dask cluster — and returns a :class:`StudyResult`.

Diverged trajectories (‖x_k‖ above the bound, or non-finite) have NaN costs and delays. The
summaries never fold them silently into a quantile: cost and delay quantiles are taken over the
seeds with a finite value, and ``n_diverged`` counts the seeds whose run diverged.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..errors import DcgameError, NumericalBreakdown
from ..model import SwitchedLinearModel
from .runner import (
    DEFAULT_CHUNK_SIZE,
    CampaignInterrupted,
    check_runner_arguments,
    progress_bar,
    resolved_kernel,
    run_campaign,
    warm_up,
)
from .spec import PartConfig, StudyConfig
from .tables import PartResult, SweepResult, split_detector_labels, summarise_runs, table_columns
from .toml import load_study_file, parse_study

__all__ = ["Study", "StudyResult", "PartResult", "summarise_runs", "table_columns", "CAMPAIGN_SUFFIX"]

CAMPAIGN_SUFFIX = "_campaign"  # OUT/<part>_campaign/ holds a part's chunks while a run is unfinished


@dataclass
class StudyResult:
    """Every table of one run, as pandas frames, with its figures and files one call away.

    Attributes
    ----------
    study : Study
    parts : dict of str to PartResult
        Raw tables per part.
    tables : dict of str to DataFrame
        The output tables, keyed ``"<part>_<kind>"`` (e.g. ``part1_costs``), with the study's
        column set.
    chunks_reused : int
        Chunks found finished in the folder (a resumed run has ``chunks_reused > 0``).
    """

    study: Study
    parts: dict[str, PartResult]
    tables: dict[str, pd.DataFrame]
    chunks_reused: int = 0

    def __repr__(self) -> str:
        tables = ", ".join(f"{name} ({len(frame)} rows)" for name, frame in self.tables.items())
        title = self.study.config.title or "untitled"
        return (f"StudyResult of {title!r}: tables {tables}; {self.n_diverged} diverged, "
                f"{self.chunks_reused} chunks reused")  # fmt: skip

    def __getitem__(self, name: str) -> pd.DataFrame:
        try:
            return self.tables[name]
        except KeyError:
            raise KeyError(f"no table {name!r}; tables: {', '.join(self.tables)}") from None

    def __iter__(self):
        return iter(self.tables)

    def _stacked(self, frames: dict[str, pd.DataFrame]) -> pd.DataFrame:
        return pd.concat([f.assign(part=name)[["part", *f.columns]] for name, f in frames.items()],
                         ignore_index=True)  # fmt: skip

    @property
    def runs(self) -> pd.DataFrame:
        """One row per (part, seed, scenario, r_s): costs, delays, errors, ``diverged_at``."""
        return self._stacked({name: p.runs for name, p in self.parts.items()})

    @property
    def delays(self) -> pd.DataFrame:
        """One row per (part, seed, scenario, r_s, switch): switch time, direction, delay, failed."""
        return self._stacked({name: p.delays for name, p in self.parts.items()})

    @property
    def summary(self) -> pd.DataFrame:
        """Per (part, scenario, r_s): quartiles across seeds, bootstrap intervals, reversal shares."""
        return self._stacked({name: p.table("summary", "extended") for name, p in self.parts.items()})

    @property
    def n_diverged(self) -> int:
        """Diverged trajectories over all parts."""
        return sum(p.n_diverged for p in self.parts.values())

    def plot(self) -> dict[str, Any]:
        """The figures of the parts that ask for one, ``{part name: matplotlib Figure}``.

        A single-seed part (``figure = "costs"``) gets the relative cost and detection delays per
        r_s (the paper's Fig. 2); a Monte Carlo part (``"summary"``) the medians with
        interquartile bands and bootstrap intervals (Fig. 3), or with ``[[detectors]]`` one curve
        per (scenario, detector) and the operating-curve panel
        (:func:`~dcgame.plotting.figure_detectors`).
        """
        from ..plotting import figure_detectors, figure_part1, figure_part2

        figures = {}
        for part in self.study.config.parts:
            result = self.parts[part.name]
            if part.figure == "costs":
                costs, delays = result.table("costs", "paper"), result.table("delays", "paper")
                if result.detectors:  # one curve per (scenario, detector)
                    costs, delays = (_joined_labels(costs), _joined_labels(delays))
                figures[part.name] = figure_part1(costs, delays)
            elif part.figure == "summary" and result.detectors:
                figures[part.name] = figure_detectors(result.table("summary", "extended"),
                                                      result.table("detectors"))  # fmt: skip
            elif part.figure == "summary":
                figures[part.name] = figure_part2(result.table("summary", "extended"))
        return figures

    def to_files(self, folder: str | os.PathLike[str], *, figures: bool = True) -> list[str]:
        """Write the tables (CSV or Parquet), the full Parquet tables of Monte Carlo parts and the
        figures (``figure_<part>.png``/``.pdf``) into ``folder``, atomically; return the file names.
        """
        from ..io import prepare_output_dir, write_csv, write_parquet

        if not isinstance(folder, str | os.PathLike):
            raise DcgameError(f"folder: expected a folder path, got {type(folder).__name__}")
        if not isinstance(figures, bool):
            raise DcgameError(f"figures: expected True or False, got {type(figures).__name__}")
        folder = prepare_output_dir(folder)
        cfg = self.study.config
        files, full = [], []
        for part in cfg.parts:
            # The large tables in full (every column, every switch) beside the CSVs.
            if "runs" in part.tables and cfg.outputs.format != "parquet":
                result = self.parts[part.name]
                for kind, frame in (("runs", result.runs), ("delays", result.delays)):
                    full.append((frame, f"{part.name}_{kind}.parquet"))
        # pyarrow encodes and compresses without the GIL: the full tables are written in a
        # thread while this one formats the CSVs (each file atomic; file order as before).
        with concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="dcgame-parquet") as pool:
            written = [pool.submit(lambda f, path: write_parquet(f.reset_index(drop=True), path),
                                   frame, folder / name)
                       for frame, name in full]  # fmt: skip
            for name, frame in self.tables.items():
                if cfg.outputs.format == "parquet":
                    write_parquet(frame, folder / f"{name}.parquet")
                    files.append(f"{name}.parquet")
                else:
                    write_csv(frame, folder / f"{name}.csv")
                    files.append(f"{name}.csv")
            for future, (_, name) in zip(written, full):
                future.result()
                files.append(name)
        if figures and cfg.outputs.figures:
            from ..plotting import save_figure

            for name, fig in self.plot().items():
                files += save_figure(fig, folder, f"figure_{name}")
        return files


@dataclass(frozen=True, eq=False)
class Study:
    """A validated study, ready to run. Build it with :meth:`from_toml`, :meth:`from_dict` or
    :meth:`from_state_space`; run it with :meth:`run`.

    Attributes
    ----------
    config : StudyConfig
        Every setting, validated once (see :mod:`dcgame.experiment.toml`).
    """

    config: StudyConfig

    # ---- construction ---------------------------------------------------------------------

    @classmethod
    def from_toml(cls, path: str | Path) -> Study:
        """Read and validate a TOML study file."""
        if not isinstance(path, str | os.PathLike):
            raise DcgameError(f"path: expected the path of a study file, got {type(path).__name__}")
        return cls(parse_study(load_study_file(path), base=Path(path).resolve().parent))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, model: SwitchedLinearModel | None = None) -> Study:
        """Validate a study given as a dict (the TOML structure); ``model`` replaces ``[plant]``."""
        if model is not None and not isinstance(model, SwitchedLinearModel):
            raise DcgameError(f"model: expected a SwitchedLinearModel, got {type(model).__name__}")
        return cls(parse_study(data, model=model))

    def __post_init__(self) -> None:
        if not isinstance(self.config, StudyConfig):
            raise DcgameError(
                f"config: expected a StudyConfig (or use Study.from_toml, from_dict, from_state_space), "
                f"got {type(self.config).__name__}"
            )

    @classmethod
    def from_state_space(
        cls,
        systems: Sequence[Any],
        data: Mapping[str, Any] | None = None,
        *,
        W: Any,
        V: Any,
        likelihood_cov: Any,
        Q: Any = 1.0,
        x0: Any = None,
        mode_names: Sequence[str] = (),
        dt: float | None = None,
        noise: str | None = None,
    ) -> Study:
        """A study whose plant is one system per mode (python-control ``StateSpace`` or any object
        with ``.A .B .C .D .dt``); ``data`` holds the other sections of a study file.

        The arguments take what a study file's ``[plant]`` takes, and are validated by the same
        code: ``W``, ``V``, ``likelihood_cov`` and ``Q`` may be a number (c·I), a diagonal or a
        matrix (``likelihood_cov`` and ``Q`` also one per mode); ``mode_names`` names the modes.
        Continuous-time systems (``.dt == 0``) need ``dt``: they are sampled with a zero-order
        hold (``plant.dt`` in a study file); the manifest keeps the continuous-time matrices
        (``resolved.continuous_time``) and the sampled ones (``resolved.model``). ``noise``
        is ``plant.noise``: ``"sampled"`` (the default: ``W``, ``V`` per sample) or
        ``"continuous"`` (``W``, ``V`` continuous-time intensities, sampled by Van Loan's method
        and V/dt).
        """
        if not systems:
            raise DcgameError("systems: expected at least one mode")
        if mode_names and len(mode_names) != len(systems):
            raise DcgameError(f"mode_names: expected {len(systems)} names, got {len(mode_names)}")
        modes, continuous = [], []
        for i, system in enumerate(systems):
            for attr in ("A", "B", "C", "D", "dt"):
                if not hasattr(system, attr):
                    raise DcgameError(f"systems[{i}]: has no attribute {attr!r}")
            if np.any(np.asarray(system.D, dtype=float) != 0):
                raise DcgameError(f"systems[{i}].D: feedthrough is not supported, expected zero")
            continuous.append(system.dt is None or system.dt is False or system.dt == 0)
            mode = {k: np.asarray(getattr(system, k), dtype=float).tolist() for k in ("A", "B", "C")}
            for key, value in (("Q", Q), ("likelihood_cov", likelihood_cov)):
                per_mode = np.ndim(value) == 3  # (M, d, d): one matrix per mode, else shared
                mode[key] = (
                    np.asarray(value, dtype=float)[i].tolist() if per_mode else _plain_number_or_list(value)
                )
            if mode_names:
                mode["name"] = mode_names[i]
            modes.append(mode)
        plant: dict[str, Any] = {"modes": modes, "W": _plain_number_or_list(W), "V": _plain_number_or_list(V)}
        if x0 is not None:
            plant["x0"] = _plain_number_or_list(x0)
        if any(continuous):
            if not all(continuous):
                raise DcgameError("systems: mix continuous-time (dt = 0) and discrete-time modes")
            if dt is None:
                raise DcgameError("dt: the systems are continuous-time; give the sample time dt > 0")
            plant["dt"] = dt
            if noise is not None:
                plant["noise"] = noise
        else:
            if noise is not None:
                raise DcgameError("noise: needs continuous-time systems (dt = 0) and dt")
            times = {float(s.dt) for s in systems if s.dt is not True}
            if len(times) > 1:
                raise DcgameError(f"systems: modes have different sample times dt {sorted(times)}")
            if dt is not None and times and dt != next(iter(times)):
                raise DcgameError(f"dt: the systems are sampled every {next(iter(times))}, not {dt}")
        return cls.from_dict({**dict(data or {}), "plant": plant})

    @property
    def model(self) -> SwitchedLinearModel:
        """The plant."""
        return self.config.model

    def __repr__(self) -> str:
        """Two lines: the title, the plant, T and the r_s grid; the scenarios and the parts' seeds."""
        cfg = self.config
        model = cfg.model
        title = f"Study({cfg.title!r})" if cfg.title else "Study(untitled)"
        detectors = f"; detectors {', '.join(d.name for d in cfg.detectors)}" if cfg.detectors else ""
        parts = ", ".join(f"{p.name} ({_seeds_text(p.seeds)})" for p in cfg.parts)
        return (
            f"{title}: M={model.n_modes} modes ({', '.join(model.mode_names)}), n={model.n_states}, "
            f"m={model.n_inputs}, p={model.n_outputs}; T={cfg.horizon}; r_s {_grid_text(cfg.r_s)} "
            f"({len(cfg.r_s)} values, baseline {cfg.baseline_r_s:g})\n"
            f"  {len(cfg.scenarios)} scenarios {_names_text([s.name for s in cfg.scenarios])}{detectors}; "
            f"parts {parts}"
        )

    # ---- running --------------------------------------------------------------------------

    def n_steps(self) -> int:
        """Trajectory-steps of the whole study (what the progress bar counts)."""
        cfg = self.config
        return sum(len(cfg.part_scenarios(p)) * len(cfg.r_s) * len(p.seeds) for p in cfg.parts) * cfg.horizon

    def run_part(
        self,
        part: PartConfig | str,
        *,
        out_dir: str | os.PathLike[str] | None = None,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        workers: int = 1,
        scheduler: Any = None,
        progress: bool | Callable[[int], None] = False,
        announce: Callable[[str], None] | None = None,
        kernel: str = "auto",
    ) -> tuple[PartResult, int]:
        """Run one part through :func:`~dcgame.experiment.runner.run_campaign`; return its raw
        tables and the number of chunks reused from ``out_dir``. ``kernel``: the compiled layout
        (``auto``: resolved for this part alone; :meth:`run` resolves it once for every part)."""
        cfg = self.config
        _check_run_arguments(out_dir, chunk_size, workers, scheduler, progress, announce)
        if not isinstance(part, PartConfig | str):
            raise DcgameError(f"part: expected a part name, got {type(part).__name__}")
        part = cfg.part(part) if isinstance(part, str) else part
        with _in_part(cfg, part):
            sweep = dataclasses.replace(cfg.sweep(part), kernel=kernel)
            outcome = run_campaign(
                sweep, out_dir, chunk_size=chunk_size, workers=workers, scheduler=scheduler,
                progress=progress, tables_prefix=None, announce=announce,
            )  # fmt: skip
        if not cfg.detectors:
            result = PartResult(part, outcome.runs, outcome.delays, cfg.baseline_r_s, horizon=cfg.horizon)
            return result, outcome.chunks_reused
        labels = cfg.detector_labels(part)
        runs = split_detector_labels(outcome.runs, labels)
        delays = split_detector_labels(outcome.delays, labels)
        detectors = tuple((d.name, d.rule) for d in cfg.detectors)
        curves = tuple((d.curve, float(d.params["h"]) if "h" in d.params else np.nan) for d in cfg.detectors)
        result = PartResult(part, runs, delays, cfg.baseline_r_s, detectors, cfg.horizon, curves)
        return result, outcome.chunks_reused

    def run(
        self,
        out_dir: str | os.PathLike[str] | None = None,
        *,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        workers: int = 1,
        scheduler: Any = None,
        progress: bool | Callable[[int], None] = False,
        announce: Callable[[str], None] | None = None,
    ) -> StudyResult:
        """Run every part; return the tables named ``<part>_<kind>`` with the study's column set.

        Parameters
        ----------
        out_dir : path, optional
            Keep each part's finished chunks in ``out_dir/<part>_campaign/`` so that a rerun with
            the same arguments resumes (the caller removes them once the outputs are written).
            ``None``: run in memory.
        chunk_size, workers, scheduler
            As for :func:`~dcgame.experiment.runner.run_campaign`; they never change a number.
        progress : bool or callable
            ``True``: one tqdm bar on stderr over all parts, counting trajectory-steps; a callable
            is called with the trajectory-steps just finished.
        announce : callable, optional
            Receives one-line notices (kernel compilation, chunks reused).

        Raises
        ------
        CampaignInterrupted
            On Ctrl-C; the chunks finished so far stay in ``out_dir``.
        """
        cfg = self.config
        _check_run_arguments(out_dir, chunk_size, workers, scheduler, progress, announce)
        # One layout for every part (a small part beside a large one runs the large one's kernel),
        # and every kernel compiled before the bar starts, so the ETA excludes it.
        kernel = resolved_kernel(*(cfg.sweep(part) for part in cfg.parts))
        for part in cfg.parts:
            with _in_part(cfg, part):
                warm_up(dataclasses.replace(cfg.sweep(part), kernel=kernel), announce=announce)
        bar = None
        if not callable(progress):
            bar = progress_bar(self.n_steps(), enabled=bool(progress), desc="dcgame")
            progress = bar.update
        parts: dict[str, PartResult] = {}
        tables: dict[str, pd.DataFrame] = {}
        reused = 0
        try:
            for part in cfg.parts:
                folder = None if out_dir is None else Path(out_dir) / f"{part.name}{CAMPAIGN_SUFFIX}"
                if bar is not None:
                    bar.set_postfix_str(part.name)
                result, n = self.run_part(
                    part, out_dir=folder, chunk_size=chunk_size, workers=workers, scheduler=scheduler,
                    progress=progress, announce=announce, kernel=kernel,
                )  # fmt: skip
                reused += n
                parts[part.name] = result
                for kind in (*part.tables, *(("detectors",) if cfg.detectors else ())):
                    tables[f"{part.name}_{kind}"] = result.table(kind, cfg.outputs.columns)
        finally:
            if bar is not None:
                bar.close()
        return StudyResult(self, parts, tables, reused)

    def compile_estimate(self) -> tuple[float, int]:
        """``(seconds, kernels)``: what :meth:`run` will spend compiling kernels that are neither
        loaded nor cached (0 s when every kernel it needs is compiled), as the compile notice
        announces it (:func:`~dcgame.experiment.runner.study_compile_estimate`). Compiles nothing."""
        from .runner import study_compile_estimate

        sweeps = []
        for part in self.config.parts:
            with _in_part(self.config, part):
                sweeps.append(self.config.sweep(part))
        seconds, kernels, _ = study_compile_estimate(*sweeps)
        return seconds, kernels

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
        if cfg.plugins:
            lines.append(f"plugins: {', '.join(cfg.plugins)}")
        if cfg.detectors:
            listed = ", ".join(f"{d.name} ({d.rule})" for d in cfg.detectors)
            lines.append(f"detectors: {listed}; every scenario runs with each")
        for part in cfg.parts:
            n_scenarios = len(cfg.part_scenarios(part))
            n = n_scenarios * len(cfg.r_s) * len(part.seeds)
            lines.append(
                f"part {part.name}: {n_scenarios} scenarios x {len(cfg.r_s)} r_s x "
                f"{len(part.seeds)} seeds = {n} trajectories; tables {', '.join(part.tables)}"
            )
        return "\n".join(lines)

    def to_manifest(self) -> dict[str, Any]:
        """The resolved specification as plain JSON-able data (derived from its fields)."""
        return self.config.to_plain()


def _joined_labels(frame: pd.DataFrame) -> pd.DataFrame:
    """``scenario`` and ``detector`` joined into one label (``H200_beta1 · cusum``) for the figures."""
    out = frame.drop(columns="detector")
    out["scenario"] = [f"{s} · {d}" for s, d in zip(frame["scenario"], frame["detector"], strict=True)]
    return out


@contextlib.contextmanager
def _in_part(config: StudyConfig, part: PartConfig) -> Iterator[None]:
    """Name the part (``parts[i]`` of the study file) in a numerical breakdown raised inside."""
    try:
        yield
    except NumericalBreakdown as exc:
        i = [p.name for p in config.parts].index(part.name)
        raise exc.locate(f"part {part.name!r} (parts[{i}])") from None


def _check_run_arguments(out_dir: Any, chunk_size: Any, workers: Any, scheduler: Any, progress: Any,
                         announce: Any) -> None:  # fmt: skip
    """Refuse bad arguments of :meth:`Study.run` before any work (the kernels' warm-up included)."""
    if out_dir is not None and not isinstance(out_dir, str | os.PathLike):
        raise DcgameError(f"out_dir: expected a folder path or None, got {type(out_dir).__name__}")
    check_runner_arguments(chunk_size, workers, scheduler)
    if not (isinstance(progress, bool) or callable(progress)):
        raise DcgameError(f"progress: expected True, False or a callable, got {type(progress).__name__}")
    if announce is not None and not callable(announce):
        raise DcgameError(f"announce: expected a callable or None, got {type(announce).__name__}")


def _seeds_text(seeds: Sequence[int]) -> str:
    """``seed 1``, ``seeds 3, 7``, ``20 seeds 1018-1037`` (a run of consecutive seeds), ``5 seeds``."""
    if len(seeds) == 1:
        return f"seed {seeds[0]}"
    if list(seeds) == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"{len(seeds)} seeds {seeds[0]}-{seeds[-1]}"
    if len(seeds) <= 4:
        return f"seeds {', '.join(map(str, seeds))}"
    return f"{len(seeds)} seeds"


def _grid_text(values: Sequence[float]) -> str:
    """``[0.25, 0.5, 1]``, or the first two and the last of a longer grid: ``[0.25, 0.5, …, 16]``."""
    if len(values) <= 4:
        return "[" + ", ".join(f"{v:g}" for v in values) + "]"
    return f"[{values[0]:g}, {values[1]:g}, …, {values[-1]:g}]"


def _names_text(names: Sequence[str], shown: int = 5) -> str:
    """The names, or the first ``shown`` of a longer list and ``…``."""
    return ", ".join(names) if len(names) <= shown + 1 else ", ".join(names[:shown]) + ", …"


def _plain_number_or_list(value: Any) -> Any:
    """A number stays a number (c·I in a study file); arrays become nested lists; anything else is
    left for the study-file reader to name (``plant.W: expected numbers, got …``)."""
    from .toml import python_value

    return python_value(value)


def as_sweep_result(part: PartResult) -> SweepResult:
    """The part's tables as a :class:`~dcgame.experiment.tables.SweepResult` (for the paper helpers)."""
    return SweepResult(runs=part.runs, delays=part.delays)


__all__ += ["CampaignInterrupted", "as_sweep_result"]
