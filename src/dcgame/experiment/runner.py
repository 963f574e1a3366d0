"""The one runner: chunked, resumable, distributed campaigns over a :class:`~dcgame.experiment.spec.Sweep`.

:func:`run_sweep` runs one batch of a sweep through :func:`dcgame.engine.simulate`;
:func:`run_campaign` is how everything runs (``dcgame run``, ``dcgame reproduce``, the Python API),
with a folder (resumable) or without one (inline, in memory).

A campaign splits the sweep's seeds into chunks of ``chunk_size`` consecutive seeds. Each chunk is
an independent ``run_sweep(sweep.with_seeds(chunk))``: every (scenario, r_s) of a seed lies in the
same chunk, so relative costs are normalised within the seed exactly as in one big batch, and the
engine treats trajectories independently, so the assembled tables are bit-identical to
``run_sweep(sweep)`` whatever the chunk size, the worker count or the executor.

Executors (the same API for all three):

- ``workers=1``: chunks run inline, in this process;
- ``workers>1``: a pool of ``workers`` spawned processes, BLAS/OpenMP/numba limited to one
  thread each (parallelism is over chunks, not inside 3×3 algebra);
- ``scheduler="tcp://host:port"`` (or a ``dask.distributed.Client``): chunks run as tasks on an
  existing Dask cluster; results come back to this process, which alone writes files.

Nothing is lost. The output folder holds::

    OUT/campaign.json                         configuration + fingerprint, written before any chunk
    OUT/chunks/chunk000000_seeds1018-1067.delays.parquet
    OUT/chunks/chunk000000_seeds1018-1067.runs.parquet   (written last: the chunk's commit mark)
    OUT/<prefix>_runs.parquet, OUT/<prefix>_delays.parquet   the assembled tables

Each file is written under a temporary dot-name in the same folder, flushed, fsync-ed and renamed
(:func:`os.replace`), so a chunk is either complete or absent; temporary leftovers of a killed run
are never taken for chunks and are removed on the next start. Started again with the same
configuration, a campaign reads the finished chunks and runs only the missing ones; a different
configuration in the same folder is refused (:class:`~dcgame.errors.DcgameError` naming the folder
and what differs). On assembly every seed is checked to appear exactly once, with all its
(scenario, r_s) rows. Memory is O(N) in the number of trajectories: chunks carry per-trajectory
results only, never traces.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import itertools
import json
import multiprocessing
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..engine import StreamingBatch, auto_layout, simulate

# The compile estimates and notices live with the rest of compile handling (dcgame.engine.compilation);
# their names stay here for the callers that import them from the runner.
from ..engine.compilation import (  # noqa: F401
    compile_estimate,
    compile_notice,
    compile_notice_seconds,
    kernel_weight,
)
from ..errors import DcgameError, NumericalBreakdown
from ..schedules import MarkovSchedule, Schedule
from .spec import Scenario, Sweep, canonical_json, fingerprint, to_plain
from .tables import SweepResult, tabulate

__all__ = [
    "DEFAULT_CHUNK_SIZE",
    "CAMPAIGN_FILE",
    "CHUNK_DIR",
    "Chunk",
    "CampaignResult",
    "campaign_config",
    "config_fingerprint",
    "sweep_fingerprint",
    "sweep_plugins",
    "plan_chunks",
    "table_digest",
    "run_campaign",
    "run_sweep",
    "detector_groups",
    "component_groups",
    "step_components",
    "extra_columns",
    "assemble",
    "warm_up",
    "kernels_cold",
    "resolved_kernel",
    "study_compile_estimate",
    "check_runner_arguments",
    "progress_bar",
    "CampaignInterrupted",
    "check_scheduler",
    "locate_breakdown",
]

DEFAULT_CHUNK_SIZE = 50
CAMPAIGN_FILE = "campaign.json"
CHUNK_DIR = "chunks"
LOCK_FILE = ".campaign.lock"
FORMAT_VERSION = 3  # 2: runs tables carry baseline_diverged; 3: switch outcomes, false alarms
_META_KEY = b"dcgame_campaign"
_THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS",
               "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")  # fmt: skip

ProgressArg = bool | Callable[[int], None]


# --------------------------------------------------------------------------- configuration


def campaign_config(sweep: Sweep, chunk_size: int) -> dict[str, Any]:
    """The canonical, plain-data configuration of a campaign (what its fingerprint hashes).

    Every field of the sweep, derived by :func:`~dcgame.experiment.spec.to_plain` (large
    arrays such as observer gains by shape and SHA-256), plus the chunk size, the file format
    and the dcgame version.
    """
    from .. import __version__

    config = {
        "format": FORMAT_VERSION,
        "dcgame_version": __version__,
        **to_plain(sweep, for_fingerprint=True),
        "chunk_size": int(chunk_size),
    }
    # The code of plug-in components (outside dcgame) is part of what a chunk was computed with:
    # an edited plug-in gets a new fingerprint. Built-in components only: no key, as before.
    plugins = sweep_plugins(sweep)
    if plugins:
        config["plugins"] = {module: source["sha256"] for module, source in plugins.items()}
    return config


def sweep_plugins(sweep: Sweep) -> dict[str, dict[str, str]]:
    """``{module: {"file", "sha256"}}`` of the plug-in modules defining the sweep's components
    (:func:`dcgame.components.plugins.plugin_sources`); empty for built-in components only."""
    from ..components.plugins import plugin_sources
    from .spec import SCENARIO_COMPONENTS

    return plugin_sources([getattr(s, name) for s in sweep.scenarios for name in SCENARIO_COMPONENTS])


def config_fingerprint(config: dict[str, Any]) -> str:
    """SHA-256 (hex) of the canonical JSON (sorted keys, no spaces) of a campaign configuration."""
    return fingerprint(config)


def sweep_fingerprint(sweep: Sweep) -> str:
    """Fingerprint of the sweep alone: :func:`campaign_config` without the chunk size."""
    config = campaign_config(sweep, 1)
    del config["chunk_size"]
    return config_fingerprint(config)


# --------------------------------------------------------------------------- one batch of a sweep


def _batch(sweep: Sweep, scenarios: Sequence[Scenario]) -> tuple[StreamingBatch, pd.DataFrame]:
    """The engine batch of some scenarios × the sweep's seeds × r_s, rows seed-major, then
    scenario, then r_s; noise and schedules stream in time blocks. A Markov schedule redrawn per
    seed gets one schedule row per (scenario, seed)."""
    seeds = sweep.seeds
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
    n_seed, n_scen, n_r = len(seeds), len(scenarios), len(sweep.r_s)
    seed_i, scen_i, r_i = (a.ravel() for a in np.meshgrid(
        np.arange(n_seed), np.arange(n_scen), np.arange(n_r), indexing="ij"))  # fmt: skip
    r_s = np.asarray(sweep.r_s)[r_i]
    beta = np.array([s.beta for s in scenarios])[scen_i]
    batch = StreamingBatch(
        schedules=tuple(rows),
        schedule_index=np.array([row_of[j, i] for j, i in zip(scen_i, seed_i)], dtype=np.int64),
        seeds=seeds,
        noise_index=seed_i,
        R=sweep.weights(r_s),
        beta=beta,
        horizon=sweep.horizon,
    )
    # Per scenario once, then taken per trajectory (a Python call per trajectory cost ~2 ms a chunk).
    names = np.array([s.name for s in scenarios], dtype=object)
    kinds = np.array([s.schedule.kind for s in scenarios], dtype=object)
    periods = pd.array([s.schedule.period for s in scenarios], dtype="Int64")
    labels = pd.DataFrame({
        "seed": np.asarray(seeds)[seed_i],
        "scenario": list(names[scen_i]),
        "schedule": list(kinds[scen_i]),
        "H": periods.take(scen_i),
        "beta": beta,
        "r_s": r_s,
    })  # fmt: skip
    return batch, labels


def step_components(sweep: Sweep, scenario: Scenario) -> dict[str, Any]:
    """The keyword arguments of :func:`dcgame.engine.simulate` that choose ``scenario``'s step.

    Without component fields this is exactly today's call: the tempered Bayes rule of the
    scenario's (or the sweep's) :class:`~dcgame.detector.DetectorConfig`, belief LQR or the
    sweep's gain table, no excitation, the paper's metrics with the configured threshold. A
    ``rule`` replaces the tempered Bayes rule (the settings' threshold still goes to the paper's
    metrics unless ``metrics`` is set); a ``control`` law replaces belief LQR and the gain table.
    """
    config = scenario.detector or sweep.detector
    kwargs: dict[str, Any] = {"detector": config, "observer_gains": sweep.observer_gains}
    if scenario.rule is not None:
        kwargs["detector"] = scenario.rule
        if scenario.metrics is None:
            from ..changedetection.runmetrics import DetectionMetrics

            kwargs["metrics"] = DetectionMetrics(threshold=config.threshold)
    if scenario.control is not None:
        kwargs["control"] = scenario.control
    if scenario.excitation is not None:
        kwargs["excitation"] = scenario.excitation
    if scenario.metrics is not None:
        kwargs["metrics"] = scenario.metrics
    return kwargs


def _component_key(value: Any) -> Any:
    """Plain data of a component including its class (two unregistered classes never merge)."""
    if value is None:
        return None
    cls = type(value)
    return [f"{cls.__module__}.{cls.__qualname__}", to_plain(value)]


def _combination_key(sweep: Sweep, scenario: Scenario) -> str:
    from .spec import SCENARIO_COMPONENTS

    parts = [to_plain(scenario.detector or sweep.detector)]
    parts += [_component_key(getattr(scenario, name)) for name in SCENARIO_COMPONENTS]
    return canonical_json(parts)


def detector_groups(sweep: Sweep) -> list[list[int]]:
    """Indices of the sweep's scenarios grouped by step-component combination (one engine batch
    each), in order of first appearance.

    Two scenarios share a batch when their detector settings and their component fields
    (``rule``, ``control``, ``excitation``, ``metrics``: class and parameters) have the same
    plain data (every field, :func:`~dcgame.experiment.spec.to_plain`), so a new field can
    never be ignored.
    """
    groups: dict[str, list[int]] = {}
    for j, scenario in enumerate(sweep.scenarios):
        groups.setdefault(_combination_key(sweep, scenario), []).append(j)
    return list(groups.values())


component_groups = detector_groups


def extra_columns(runs: pd.DataFrame, extra: dict[str, Any]) -> pd.DataFrame:
    """Append the per-run outputs a component reported (``SimulationResult.extra``) to ``runs``.

    Every entry that is one value per trajectory (an (N,) array) becomes a column of that name
    (``extra_<name>`` if the runs table has one already): integers as nullable ``Int64`` and
    booleans as ``boolean`` (so that concatenating groups with and without the column gives
    ``<NA>``, not floats), floats as float64. Other shapes are left out.
    """
    N = len(runs)
    for name, value in extra.items():
        array = np.asarray(value)
        if array.shape != (N,):
            continue
        column = name if name not in runs.columns else f"extra_{name}"
        if array.dtype.kind == "b":
            runs[column] = pd.array(array, dtype="boolean")
        elif array.dtype.kind in "iu":
            runs[column] = pd.array(array.astype(np.int64), dtype="Int64")
        elif array.dtype.kind == "f":
            runs[column] = array.astype(np.float64)
    return runs


def run_sweep(sweep: Sweep, *, progress: Callable[[int], None] | None = None) -> SweepResult:
    """Run every trajectory of ``sweep`` through :func:`dcgame.engine.simulate` and tabulate them.

    Scenarios with the same step components (detector settings, rule, control law, excitation,
    metrics; :func:`detector_groups`) share one engine batch; the rows come out seed-major, then
    scenario (in the sweep's order), then r_s. ``runs`` has a ``diverged_at`` column (``<NA>``
    for a trajectory that did not diverge) and one column per per-run output of a component
    (:func:`extra_columns`; e.g. ``alarms`` and ``decision`` of the change detectors,
    ``control_energy``, ``probe_energy``, ``lq_cost`` of the ``costs`` metrics).

    Parameters
    ----------
    progress : callable, optional
        Called with the number of trajectory-steps just finished (after each time block).
    """
    if not isinstance(sweep, Sweep):
        raise DcgameError("sweep: expected a dcgame Sweep")
    table = sweep.build_gain_table()
    run_frames, delay_frames = [], []
    for members in detector_groups(sweep):
        scenarios = [sweep.scenarios[j] for j in members]
        batch, labels = _batch(sweep, scenarios)
        step = None
        if progress is not None:
            done = [0]

            def step(stop: int, size: int = batch.size, done: list[int] = done) -> None:
                progress((stop - done[0]) * size)
                done[0] = stop

        components = step_components(sweep, scenarios[0])
        gain_table = table if "control" not in components else None
        try:
            result = simulate(
                sweep.model, batch, **components, divergence_bound=sweep.divergence_bound,
                gain_table=gain_table, kernel=sweep.kernel, progress=step,
            )  # fmt: skip
        except NumericalBreakdown as exc:
            raise locate_breakdown(exc, labels, sweep) from None
        tables = tabulate(labels, result, sweep.baseline_r_s)
        tables.runs["diverged_at"] = pd.array(
            np.where(result.diverged_at >= 0, result.diverged_at, None), dtype="Int64"
        )
        extra_columns(tables.runs, result.extra)
        run_frames.append(tables.runs)
        delay_frames.append(tables.delays)
    if len(run_frames) == 1:
        return SweepResult(runs=run_frames[0], delays=delay_frames[0])
    return SweepResult(
        runs=_sorted(pd.concat(run_frames, ignore_index=True), sweep),
        delays=_sorted(pd.concat(delay_frames, ignore_index=True), sweep, "switch_time"),
    )


def locate_breakdown(exc: NumericalBreakdown, labels: pd.DataFrame, sweep: Sweep) -> NumericalBreakdown:
    """``exc`` with its batch trajectory mapped back to (scenario, r_s, seed) through the batch's
    ``labels``; a breakdown blamed on the control weight names the grid entry ``controller.r_s[j]``."""
    row = labels.iloc[exc.trajectory]
    r_s = float(row["r_s"])
    j = list(sweep.r_s).index(r_s)
    scenario = str(row["scenario"])
    where = (f"scenario {scenario!r} (schedule {row['schedule']!r}, beta {float(row['beta']):g})",
             f"r_s = {r_s:g} (controller.r_s[{j}])", f"seed {int(row['seed'])}")  # fmt: skip
    field = f"controller.r_s[{j}]" if exc.field == "controller.r_s" else None
    return exc.locate(*where, field=field)


def _describe_seeds(seeds: Sequence[int]) -> str:
    if not seeds:
        return "none"
    return f"{len(seeds)} seeds {seeds[0]}..{seeds[-1]}"


def _config_differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    out = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if a == b:
            continue
        if key == "plugins" and isinstance(a, dict | None) and isinstance(b, dict | None):
            a, b = a or {}, b or {}
            edited = sorted(m for m in set(a) | set(b) if a.get(m) != b.get(m))
            out.append("plug-in source edited since the campaign started: " + ", ".join(edited))
        elif key == "seeds" and isinstance(a, list) and isinstance(b, list):
            out.append(f"seeds ({_describe_seeds(a)} in the folder, {_describe_seeds(b)} requested)")
        elif isinstance(a, dict | list) or isinstance(b, dict | list):
            out.append(key)
        else:
            out.append(f"{key} ({a!r} in the folder, {b!r} requested)")
    return out


# --------------------------------------------------------------------------- chunks


@dataclass(frozen=True)
class Chunk:
    """One chunk of a campaign: its index and its seeds (consecutive in the sweep's order)."""

    index: int
    seeds: tuple[int, ...]

    @property
    def name(self) -> str:
        """File stem, e.g. ``chunk000003_seeds1168-1217``."""
        return f"chunk{self.index:06d}_seeds{self.seeds[0]}-{self.seeds[-1]}"


def plan_chunks(seeds: Sequence[int], chunk_size: int) -> list[Chunk]:
    """Split ``seeds`` into consecutive chunks of ``chunk_size`` (the last may be shorter)."""
    seeds = tuple(int(s) for s in seeds)
    return [Chunk(i, seeds[start : start + chunk_size])
            for i, start in enumerate(range(0, len(seeds), chunk_size))]  # fmt: skip


def _chunk_paths(folder: Path, chunk: Chunk) -> tuple[Path, Path]:
    return folder / f"{chunk.name}.runs.parquet", folder / f"{chunk.name}.delays.parquet"


def _write_parquet(frame: pd.DataFrame, path: Path, meta: dict[str, Any]) -> None:
    """Atomic Parquet: temporary dot-name beside ``path``, fsync, :func:`os.replace`, fsync folder."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from ..io import atomic_open

    # One conversion thread: pyarrow would start a thread pool for each small chunk table
    # (about 3 ms of thread start-up a file, and threads taken from the running chunks).
    table = pa.Table.from_pandas(frame, preserve_index=False, nthreads=1)
    metadata = dict(table.schema.metadata or {})
    metadata[_META_KEY] = json.dumps(meta, sort_keys=True).encode()
    table = table.replace_schema_metadata(metadata)
    with atomic_open(path, "wb") as handle:
        pq.write_table(table, handle, compression="zstd")
    with contextlib.suppress(OSError):  # make the rename itself durable (POSIX)
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def table_digest(frame: pd.DataFrame) -> str:
    """SHA-256 (hex) of a table's content: column names and dtypes, then every column's values.

    Numeric and boolean columns are hashed by their bytes (so -0.0 and 0.0 differ), with every NaN
    in one bit pattern (Parquet stores a missing float as null, not its NaN payload); other
    columns (text, nullable and categorical dtypes) by :func:`pandas.util.hash_pandas_object`.
    A table read back from a chunk file has the digest of the table that was written.
    """
    digest = hashlib.sha256(canonical_json([[str(c), str(t)] for c, t in frame.dtypes.items()]).encode())
    digest.update(str(len(frame)).encode())
    for _, column in frame.items():
        dtype = column.dtype
        if isinstance(dtype, np.dtype) and dtype.kind in "fiub":
            values = np.ascontiguousarray(column.to_numpy())
            if dtype.kind == "f":
                values = np.where(np.isnan(values), np.array(np.nan, dtype=dtype), values)
            digest.update(values.tobytes())
        else:
            digest.update(pd.util.hash_pandas_object(column, index=False).to_numpy().tobytes())
    return digest.hexdigest()


def _read_parquet(path: Path) -> tuple[pd.DataFrame, dict[str, Any]]:
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except Exception as exc:  # pyarrow raises several types for a damaged file
        raise DcgameError(f"{path}: cannot read this campaign file ({exc}); delete it to recompute") from None
    raw = (table.schema.metadata or {}).get(_META_KEY)
    meta = json.loads(raw) if raw else {}
    return table.to_pandas(), meta


def _task(task: tuple[int, Sweep]) -> tuple[int, SweepResult]:
    """Run one chunk in a worker: BLAS/OpenMP and numba limited to one thread meanwhile."""
    from threadpoolctl import threadpool_limits

    index, sweep = task
    # The compiled kernels release the GIL and use no threading layer, so several chunks may
    # run at once in the threads of one Dask worker; each uses one thread (numba's count, which
    # the engine follows, is per thread).
    with threadpool_limits(limits=1), _numba_threads(1):
        return index, run_sweep(sweep)


def _task_inline(
    task: tuple[int, Sweep], step: Callable[[int], None] | None = None
) -> tuple[int, SweepResult]:
    """Run one chunk in this process: one BLAS thread, numba's threads over trajectories;
    ``step`` hears the trajectory-steps as each time block finishes."""
    from threadpoolctl import threadpool_limits

    index, sweep = task
    with threadpool_limits(limits=1):
        return index, run_sweep(sweep, progress=step)


@contextlib.contextmanager
def _numba_threads(n: int) -> Iterator[None]:
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a dependency
        yield
        return
    previous = numba.get_num_threads()
    numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
    try:
        yield
    finally:
        numba.set_num_threads(previous)


def _init_worker() -> None:
    """Process-pool initializer: one BLAS thread, and Ctrl-C handled by the parent only."""
    import signal

    from threadpoolctl import threadpool_limits

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threadpool_limits(limits=1)


@contextlib.contextmanager
def _single_thread_environment() -> Iterator[None]:
    """Set the thread-count variables to 1 while worker processes are spawned (they inherit them)."""
    saved = {name: os.environ.get(name) for name in _THREAD_ENV}
    os.environ.update({name: "1" for name in _THREAD_ENV})
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def chunk_threads(n_chunks: int) -> int:
    """Threads that each run a whole chunk at once in an inline campaign (1: one chunk at a time).

    Inline, a chunk's trajectories are split over numba's threads, and between two chunks this
    process builds the tables, writes the chunk files and sets up the next batch while those
    threads wait. With at least two chunks per thread, whole chunks run in threads of their own
    instead (one numba thread each; the kernel releases the GIL), so one chunk's Python work
    overlaps another's kernel. Fewer chunks keep the split over trajectories, which leaves no
    core idle at the end. Never changes a number (a chunk's results do not depend on its
    threads).
    """
    from ..engine.compiled import compiled_threads

    threads = compiled_threads()
    return threads if threads > 1 and n_chunks >= 2 * threads else 1


class _ChunkStopped(Exception):
    """Raised in a chunk thread, at its next time block, once the campaign stops."""


def _run_inline(
    tasks: list[tuple[int, Sweep]], step: Callable[[int], None] | None = None, threads: int = 1
) -> Iterator[tuple[int, SweepResult]]:
    """Run ``tasks`` in this process, in order, or ``threads`` chunks at once
    (:func:`chunk_threads`), yielding each as it finishes."""
    if threads <= 1 or len(tasks) < 2:
        for task in tasks:
            yield _task_inline(task, step)
        return
    yield from _run_chunk_threads(tasks, step, threads)


def _run_chunk_threads(
    tasks: list[tuple[int, Sweep]], step: Callable[[int], None] | None, threads: int
) -> Iterator[tuple[int, SweepResult]]:
    import queue

    from threadpoolctl import threadpool_limits

    stopped = threading.Event()
    heard = threading.Lock()
    finished: queue.Queue = queue.Queue()

    def hear(steps: int) -> None:
        if stopped.is_set():  # the campaign stopped (error, Ctrl-C): leave at this time block
            raise _ChunkStopped
        if step is not None:
            with heard:  # a progress bar's counter is not thread-safe
                step(steps)

    def work(index: int, sweep: Sweep) -> None:
        try:
            with _numba_threads(1):
                finished.put((index, run_sweep(sweep, progress=hear), None))
        except BaseException as exc:  # handed to the campaign's thread, which raises it
            finished.put((index, None, exc))

    def start(task: tuple[int, Sweep]) -> None:
        # Daemon threads, not an executor: on Ctrl-C the campaign stops at once and a chunk
        # still inside a time block leaves at the next one (or with the process).
        threading.Thread(target=work, args=task, name=f"dcgame-chunk-{task[0]}", daemon=True).start()

    queued = iter(tasks)
    running = 0
    # One BLAS limit around all chunks: threadpoolctl's limits are process-wide, and limits
    # entered and left by concurrent threads would restore each other's settings.
    with threadpool_limits(limits=1):
        try:
            for task in itertools.islice(queued, threads):
                start(task)
                running += 1
            while running:
                index, result, error = finished.get()
                running -= 1
                if error is not None:
                    raise error
                following = next(queued, None)
                if following is not None:  # keep every thread busy while this chunk is written
                    start(following)
                    running += 1
                yield index, result
        finally:
            stopped.set()


def _run_processes(tasks: list[tuple[int, Sweep]], workers: int) -> Iterator[tuple[int, SweepResult]]:
    context = multiprocessing.get_context("spawn")
    with _single_thread_environment():
        pool = context.Pool(min(workers, len(tasks)), initializer=_init_worker)
    try:
        yield from pool.imap_unordered(_task, tasks, chunksize=1)
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()


def _run_dask(
    tasks: list[tuple[int, Sweep]], scheduler: Any, label: str
) -> Iterator[tuple[int, SweepResult]]:
    try:
        from dask.distributed import Client, as_completed
    except ImportError:  # pragma: no cover - dask is a dependency
        raise DcgameError("scheduler: dask.distributed is not installed") from None
    own = isinstance(scheduler, str)
    if own:
        try:
            client = Client(scheduler, timeout=30, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise DcgameError(
                f"scheduler: cannot connect to the Dask scheduler at {scheduler!r} ({exc})"
            ) from None
    else:
        client = scheduler
    futures = None
    try:
        futures = client.map(_task, tasks, key=[f"dcgame-chunk-{label}-{i}" for i, _ in tasks], pure=False)
        completed = as_completed(futures, with_results=True, loop=client.loop)
        futures = None  # as_completed holds them; each is released once yielded
        for _, result in completed:
            yield result
    except BaseException:
        if futures is not None:
            client.cancel(futures)
        raise
    finally:
        if own:
            client.close()


# --------------------------------------------------------------------------- assembly


@dataclass
class CampaignResult:
    """The assembled tables of a campaign and what it did.

    Attributes
    ----------
    runs, delays : DataFrame
        Exactly the tables of ``run_sweep(sweep)`` (:class:`~dcgame.experiment.tables.SweepResult`).
    out_dir : Path or None
        ``None`` for a campaign run without a folder.
    fingerprint : str
        SHA-256 of the configuration (see :func:`campaign_config`).
    n_chunks : int
    chunks_reused : int
        Chunks found finished in the folder (a resumed campaign has ``chunks_reused > 0``).
    files : list of str
        The assembled Parquet tables written, relative to ``out_dir``.
    """

    runs: pd.DataFrame
    delays: pd.DataFrame
    out_dir: Path | None
    fingerprint: str
    n_chunks: int
    chunks_reused: int
    files: list[str]

    def sweep_result(self) -> SweepResult:
        """The tables as a :class:`~dcgame.studies.sweep.SweepResult`."""
        return SweepResult(runs=self.runs, delays=self.delays)


def _positions(values: pd.Series, order: Sequence[Any], what: str) -> np.ndarray:
    pos = pd.Index(list(order)).get_indexer(values.to_numpy())
    if np.any(pos < 0):
        raise DcgameError(f"campaign tables: unexpected {what} {values.to_numpy()[pos < 0][0]!r}")
    return pos


def _sorted(frame: pd.DataFrame, sweep: Sweep, extra: str | None = None) -> pd.DataFrame:
    """Rows by seed (the sweep's order), scenario order, r_s order[, ``extra``]; stable."""
    keys = [_positions(frame["seed"], sweep.seeds, "seed"),
            _positions(frame["scenario"], [s.name for s in sweep.scenarios], "scenario"),
            _positions(frame["r_s"], sweep.r_s, "r_s")]  # fmt: skip
    if extra is not None:
        keys.append(frame[extra].to_numpy())
    order = np.lexsort(keys[::-1])
    return frame.iloc[order].reset_index(drop=True)


def _check_chunk(runs: pd.DataFrame, delays: pd.DataFrame, chunk: Chunk, sweep: Sweep, path: Path) -> None:
    per_seed = len(sweep.scenarios) * len(sweep.r_s)
    counts = runs["seed"].value_counts()
    if set(counts.index) != set(chunk.seeds) or np.any(counts.to_numpy() != per_seed):
        raise DcgameError(
            f"{path}: holds seeds {sorted(counts.index)[:5]}... with {sorted(set(counts))} rows each, "
            f"expected seeds {chunk.seeds[0]}..{chunk.seeds[-1]} with {per_seed} rows each; "
            "delete it to recompute"
        )
    if runs.duplicated(["seed", "scenario", "r_s"]).any():
        raise DcgameError(f"{path}: duplicate (seed, scenario, r_s) rows; delete it to recompute")
    if not set(delays["seed"]).issubset(chunk.seeds):
        raise DcgameError(f"{path}: delay rows of seeds outside the chunk; delete it to recompute")


def _load_chunk(folder: Path, chunk: Chunk, fingerprint: str, sweep: Sweep) -> SweepResult:
    """Read a finished chunk back and verify it: its configuration, the row counts of both tables
    and their content digests (:func:`table_digest`) recorded when it was written, its seeds."""
    runs_path, delays_path = _chunk_paths(folder, chunk)
    if not delays_path.exists():
        raise DcgameError(
            f"{delays_path}: missing although {runs_path.name} exists; delete both to recompute"
        )
    runs, meta_r = _read_parquet(runs_path)
    delays, meta_d = _read_parquet(delays_path)
    again = f"delete {runs_path.name} and {delays_path.name} to recompute"
    for path, meta in ((runs_path, meta_r), (delays_path, meta_d)):
        if meta.get("fingerprint") != fingerprint or meta.get("chunk") != chunk.index:
            raise DcgameError(f"{path}: written by another campaign configuration; delete it to recompute")
        if not isinstance(meta.get("rows"), dict) or not isinstance(meta.get("digest"), dict):
            raise DcgameError(f"{path}: carries no content checksum; {again}")
    if (meta_r["rows"], meta_r["digest"]) != (meta_d["rows"], meta_d["digest"]):
        raise DcgameError(f"{delays_path}: its checksums are not those of {runs_path.name} (another "
                          f"run's file?); {again}")  # fmt: skip
    for path, kind, frame in ((runs_path, "runs", runs), (delays_path, "delays", delays)):
        if len(frame) != meta_r["rows"].get(kind):
            raise DcgameError(f"{path}: holds {len(frame)} {kind} rows, {meta_r['rows'].get(kind)} were "
                              f"written (the file is damaged); {again}")  # fmt: skip
        if table_digest(frame) != meta_r["digest"].get(kind):
            raise DcgameError(f"{path}: its {kind} table does not match the checksum written with it "
                              f"(the file is damaged); {again}")  # fmt: skip
    _check_chunk(runs, delays, chunk, sweep, runs_path)
    return SweepResult(runs=runs, delays=delays)


def assemble(parts: Sequence[SweepResult], sweep: Sweep) -> SweepResult:
    """Concatenate chunk tables, check every seed appears exactly once, order as ``run_sweep``.

    Raises
    ------
    DcgameError
        If a seed is missing, counted twice or not one of the sweep's, or a (seed, scenario, r_s)
        row or a (seed, scenario, r_s, switch_time) delay row appears twice.
    """
    runs = pd.concat([p.runs for p in parts], ignore_index=True)
    delays = pd.concat([p.delays for p in parts], ignore_index=True)
    per_seed = len(sweep.scenarios) * len(sweep.r_s)
    counts = runs["seed"].value_counts()
    found, wanted = set(counts.index), set(sweep.seeds)  # built once: 10⁴ seeds are 10⁸ lookups otherwise
    missing = [s for s in sweep.seeds if s not in found]
    if missing:
        raise DcgameError(f"campaign: seed {missing[0]} is missing ({len(missing)} missing seeds)")
    extra = [s for s in counts.index if s not in wanted]
    if extra:
        raise DcgameError(f"campaign: seed {extra[0]} is not a seed of this sweep ({counts[extra[0]]} rows)")
    twice = counts[counts != per_seed]
    if len(twice):
        bad = twice.index[0]
        raise DcgameError(
            f"campaign: seed {bad} has {counts[bad]} rows, expected {per_seed} (counted twice?)"
        )
    if runs.duplicated(["seed", "scenario", "r_s"]).any():
        raise DcgameError("campaign: duplicate (seed, scenario, r_s) rows")
    if delays.duplicated(["seed", "scenario", "r_s", "switch_time"]).any():
        raise DcgameError("campaign: duplicate (seed, scenario, r_s, switch_time) delay rows")
    return SweepResult(runs=_sorted(runs, sweep), delays=_sorted(delays, sweep, "switch_time"))


# --------------------------------------------------------------------------- the campaign


@contextlib.contextmanager
def _folder_lock(folder: Path) -> Iterator[None]:
    """An exclusive advisory lock on the folder (released by the OS even on SIGKILL)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    handle = open(folder / LOCK_FILE, "a")  # noqa: SIM115 - held for the whole campaign
    try:
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise DcgameError(f"{folder}: another campaign is running in this folder") from None
        yield
    finally:
        handle.close()


def _prepare_folder(out_dir: str | os.PathLike[str]) -> Path:
    folder = Path(out_dir)
    if folder.exists() and not folder.is_dir():
        raise DcgameError(f"out_dir: {str(folder)!r} is a file, expected a folder")
    try:
        (folder / CHUNK_DIR).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DcgameError(f"out_dir: cannot create folder {str(folder)!r} ({exc.strerror})") from None
    return folder


def _check_or_write_config(folder: Path, config: dict[str, Any], fingerprint: str, n_chunks: int) -> None:
    from ..io import write_json

    path = folder / CAMPAIGN_FILE
    chunk_files = sorted(p.name for p in (folder / CHUNK_DIR).glob("chunk*.parquet"))
    if path.exists():
        try:
            stored = json.loads(path.read_text(encoding="utf-8"))
            old_fp, old_config = stored["fingerprint"], stored["config"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise DcgameError(f"{path}: not a readable campaign description ({exc})") from None
        if old_fp != fingerprint and not chunk_files:
            # An earlier campaign here finished no chunk (it failed at once): nothing to mix in.
            write_json({"format": FORMAT_VERSION, "fingerprint": fingerprint, "n_chunks": n_chunks,
                        "config": config}, path)  # fmt: skip
            return
        if old_fp != fingerprint:
            differs = _config_differences(old_config, config) or ["fingerprint"]
            raise DcgameError(
                f"{folder}: holds a campaign with a different configuration ({'; '.join(differs)}); "
                f"use another folder, or delete {CAMPAIGN_FILE} and {CHUNK_DIR}/ there to start over"
            )
        return
    if chunk_files:
        raise DcgameError(
            f"{folder}: {CHUNK_DIR}/ holds chunk files ({chunk_files[0]}, ...) but there is no "
            f"{CAMPAIGN_FILE}; refusing to mix them in: use another folder or delete {CHUNK_DIR}/"
        )
    write_json({"format": FORMAT_VERSION, "fingerprint": fingerprint, "n_chunks": n_chunks,
                "config": config}, path)  # fmt: skip


def _forget_campaign(folder: Path, *, remove_folder: bool) -> None:
    """Remove what a campaign that finished no chunk wrote into ``folder`` (its description,
    the empty chunk folder, the lock), and ``folder`` itself if this campaign created it."""
    chunk_dir = folder / CHUNK_DIR
    _remove_temporaries(chunk_dir)
    if any(chunk_dir.glob("chunk*.parquet")):  # pragma: no cover - done == 0 means none
        return
    for path in (folder / CAMPAIGN_FILE, folder / LOCK_FILE):
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
    for path in (chunk_dir, folder) if remove_folder else (chunk_dir,):
        with contextlib.suppress(OSError):
            path.rmdir()  # only if empty


def _remove_temporaries(chunk_dir: Path) -> None:
    for leftover in chunk_dir.glob(".*.tmp"):
        with contextlib.suppress(FileNotFoundError):
            leftover.unlink()


def _progress(
    progress: ProgressArg, total: int, done: int
) -> tuple[Callable[[int], None], Callable[[], None]]:
    if callable(progress):
        if done:
            progress(done)
        return progress, lambda: None
    bar = progress_bar(total, enabled=bool(progress), initial=done)
    return bar.update, bar.close


def progress_bar(total: int, *, enabled: bool = True, initial: int = 0, desc: str = "dcgame") -> Any:
    """A tqdm bar on stderr counting trajectory-steps (one trajectory advanced by one step k)."""
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, unit="step", unit_scale=True, desc=desc, file=sys.stderr,
                disable=not enabled, dynamic_ncols=True, smoothing=0.1, leave=False)  # fmt: skip


# --------------------------------------------------------------------------- compilation

_WARMED: set[tuple] = set()  # (kernel family, compiled keys of each combination) warmed up in this process


def resolved_kernel(sweep: Sweep, *others: Sweep) -> str:
    """The compiled kernel family the runner uses for ``sweep`` (never changes a number).

    ``auto``: :func:`~dcgame.engine.auto_layout` over the whole run — the lanes kernel (16 lanes)
    when ``sweep`` and ``others`` (the other parts of a study, run with the same family) have
    :data:`~dcgame.engine.SMALL_RUN_STEPS` trajectory-steps together, or when the lanes kernel of
    every component combination they use is compiled already; else the 1-lane kernel, which
    compiles faster. One family for every chunk and part, so one compilation serves the run.
    """
    if sweep.kernel != "auto":
        return sweep.kernel
    sweeps = (sweep, *others)
    steps = sum(s.n_trajectories * s.horizon for s in sweeps)

    def ready() -> bool:
        from ..engine import lanes_ready
        from ..engine.compose import compile_key

        asked = set()  # parts and groups that share a combination share its kernel: ask once
        for s in sweeps:
            for components in _sweep_components(s):
                if not _has_compiled_step(components):  # numpy path: nothing to compile
                    continue
                key = compile_key(components)
                if key not in asked:
                    asked.add(key)
                    if not lanes_ready(components):
                        return False
        return True

    return auto_layout(steps, ready)


def _has_compiled_step(components: Sequence[Any]) -> bool:
    """Whether every component of a combination has a compiled step (else the combination runs on
    the numpy path and has no kernel to compile)."""
    return all(type(c).compiled_step is not None for c in components)


def _sweep_components(sweep: Sweep) -> list[tuple[Any, ...]]:
    """The resolved step components of each component combination of ``sweep`` (one per group)."""
    from ..engine import resolve_components

    table = sweep.build_gain_table()
    out = []
    for members in detector_groups(sweep):
        kwargs = step_components(sweep, sweep.scenarios[members[0]])
        gain_table = table if "control" not in kwargs else None
        out.append(resolve_components(sweep.model, **kwargs, gain_table=gain_table))
    return out


def kernels_cold(kernel: str, sweep: Sweep | None = None) -> bool:
    """True when neither this process nor numba's on-disk cache holds a kernel that ``sweep``
    needs in layout ``kernel`` (the first run after installing, or a new component combination):
    the next call will compile for ~:func:`compile_estimate` seconds. Every component combination
    of the sweep is asked about; without a sweep, the paper's default components. An unknown
    layout never claims a compile.
    """
    from ..engine.kernels.lanes import LANE_WIDTHS

    if kernel not in LANE_WIDTHS:
        return False
    if sweep is None:
        from ..engine import resolve_components
        from ..model import paper_model

        combinations = [resolve_components(paper_model())]
    else:
        combinations = _sweep_components(sweep)
    return bool(_cold_combinations(kernel, combinations))


def _cold_combinations(kernel: str, combinations: Sequence[tuple[Any, ...]]) -> list[int]:
    """Indices of the compiled ``combinations`` whose kernel in layout ``kernel`` is neither loaded
    in this process nor cached on disk, one per kernel (combinations that differ only in data,
    such as two CUSUM thresholds, share one)."""
    from ..engine.compose import compile_status
    from ..engine.kernels.lanes import LANE_WIDTHS

    cold: dict[str, int] = {}
    for i, components in enumerate(combinations):
        if not _has_compiled_step(components):
            continue  # runs on the numpy path: nothing to compile
        status = compile_status(components, LANE_WIDTHS[kernel])
        if not (status["loaded"] or status["cached"]):
            cold.setdefault(status["path"], i)
    return list(cold.values())


def warm_up(sweep: Sweep, *, announce: Callable[[str], None] | None = None) -> bool:
    """Compile (or load from the cache) the kernels ``sweep`` needs, before any timed work.

    Runs one trajectory of the first scenario of each component combination (baseline r_s,
    first seed) with the same kernel family and gain-table setting. When the cache is cold,
    ``announce`` is called first with ``"compiling kernels, once per installation: ~N s"``, and
    the cold kernels are compiled on the usable cores (:func:`_compile_cold`). Returns whether it
    was cold. Run in the parent before spawning workers, the workers then load the cache.
    """
    kernel = resolved_kernel(sweep)
    firsts = tuple(sweep.scenarios[members[0]] for members in detector_groups(sweep))
    # What selects compiled code: the component classes of each combination and their
    # compile-time constants (other parameters are data).
    classes = tuple(
        tuple(None if c is None else c.compiled_key() for c in (s.rule, s.control, s.excitation, s.metrics))
        for s in firsts
    )
    key = (kernel, sweep.gain_table is not None, classes)
    if key in _WARMED:  # compiled (or loaded) in this process already: nothing to do
        return False
    tiny = _warm_up_sweep(sweep, kernel, firsts)
    # On a new installation every kernel is cold: compile helpers start before this process
    # generates the kernels' source (the first run's critical path, docs/engine.md).
    combinations = _sweep_components(tiny)
    started = _start_helpers_early(tiny, combinations)
    try:
        cold = kernels_cold(kernel, sweep)
        pending = _cold_combinations(kernel, combinations) if cold else []
        combinations = combinations if cold else []
        weight = sum(kernel_weight(combinations[i]) for i in pending)
        announced = compile_notice_seconds(kernel, len(pending), weight) if pending else 0.0
        if cold and announce is not None:
            announce(compile_notice(kernel, len(pending), weight if pending else None))
        from threadpoolctl import threadpool_limits

        begin = time.perf_counter()
        with threadpool_limits(limits=1), contextlib.suppress(NumericalBreakdown):
            # A breakdown here comes after the kernel ran, so it is compiled; the run itself reports
            # the breakdown, for every trajectory of its chunk, not for this one trajectory.
            if pending:
                _compile_cold(tiny, pending, combinations, started)
            run_sweep(tiny)
        if pending:  # the next notice on this installation uses the speed measured here
            from ..engine.compilation import record_compile

            record_compile(announced, time.perf_counter() - begin)
    finally:
        for helper in started.values():
            helper.stop()
    _WARMED.add(key)
    return cold


def _warm_up_sweep(sweep: Sweep, kernel: str, firsts: tuple[Scenario, ...] | None = None) -> Sweep:
    """The sweep :func:`warm_up` runs to compile ``sweep``'s kernels: one trajectory of the first
    scenario of each component combination (``firsts``), baseline r_s, first seed."""
    if firsts is None:
        firsts = tuple(sweep.scenarios[members[0]] for members in detector_groups(sweep))
    return dataclasses.replace(sweep, scenarios=firsts, seeds=sweep.seeds[:1],
                               r_s=(sweep.baseline_r_s,), kernel=kernel)  # fmt: skip


def study_compile_estimate(*sweeps: Sweep) -> tuple[float, int, str]:
    """What running ``sweeps`` (the parts of a study, as :meth:`dcgame.Study.run` runs them) will
    spend compiling, before it starts: ``(seconds, cold kernels, layout)``.

    The layout is :func:`resolved_kernel` over all of them; the cold kernels are those of their
    component combinations that are neither loaded nor in numba's on-disk cache (counted once
    when parts share one); the seconds are what the compile notice announces for that many
    (:func:`compile_notice_seconds`), 0 when every kernel is compiled. Compiles nothing, and
    generates no source for a kernel never generated (that one is cold; about 0.6 s saved each).
    """
    from ..engine.compose import compile_key, generated
    from ..engine.kernels.lanes import LANE_WIDTHS

    kernel = resolved_kernel(*sweeps)
    if kernel not in LANE_WIDTHS:  # as kernels_cold: an unknown layout never claims a compile
        return 0.0, 0, kernel
    never, generated_before, seen, weight = 0, [], set(), 0.0
    for sweep in sweeps:
        for components in _sweep_components(_warm_up_sweep(sweep, kernel)):
            key = compile_key(components)
            if not _has_compiled_step(components) or key in seen:
                continue  # the numpy path, or a kernel counted already (parts share combinations)
            seen.add(key)
            if generated(components, LANE_WIDTHS[kernel]):
                generated_before.append(components)
            else:
                never += 1
                weight += kernel_weight(components)
    stale = _cold_combinations(kernel, generated_before)
    cold = never + len(stale)
    if not cold:
        return 0.0, 0, kernel
    weight += sum(kernel_weight(generated_before[i]) for i in stale)
    return compile_notice_seconds(kernel, cold, weight), cold, kernel


# A compile helper still running after this long (a cold compile takes 30-80 s) is stopped and
# its kernel compiled here.
_HELPER_TIMEOUT_S = 900.0


def _start_helpers_early(tiny: Sweep, combinations: Sequence[tuple[Any, ...]]) -> dict[int, Any]:
    """On a kernel directory where nothing was generated yet (the first run after installing),
    compile helpers for the compiled ``combinations`` of ``tiny``, started before this process
    generates their source; {combination index: helper}. As many as :func:`_compile_cold` would
    start, one per kernel. Elsewhere none: whether a kernel is cold is known only from its
    source, and :func:`_compile_cold` starts the helpers then."""
    from ..engine import background
    from ..engine.compose import compile_key, nothing_generated
    from ..engine.kernels.lanes import LANE_WIDTHS

    if tiny.kernel not in LANE_WIDTHS or background.helpers_allowed() <= 0 or not nothing_generated():
        return {}
    lanes = LANE_WIDTHS[tiny.kernel]
    kernels: dict[tuple, int] = {}
    for i, components in enumerate(combinations):
        if _has_compiled_step(components):
            kernels.setdefault(compile_key(components), i)  # the same classes and constants: one kernel
    started = {}
    for i in list(kernels.values())[: max(0, _helpers_wanted(lanes, len(kernels)))]:
        helper = background.start(_helper_job(tiny, i))
        if helper is not None:
            started[i] = helper
    return started


def _helpers_wanted(lanes: int, kernels: int) -> int:
    """How many compile helpers ``kernels`` cold kernels of width ``lanes`` want: one per kernel
    up to :func:`~dcgame.engine.background.helpers_allowed`, less the one this process compiles
    when the C callables it would compile meanwhile are compiled already (it would only wait)."""
    from ..engine import background
    from ..engine.compilation import callables_ready

    return min(background.helpers_allowed(), kernels - (1 if callables_ready(lanes) else 0))


def _helper_job(tiny: Sweep, i: int) -> Any:
    """What a compile helper runs for combination ``i`` of ``tiny``: its one scenario."""
    import functools

    return functools.partial(run_sweep, dataclasses.replace(tiny, scenarios=(tiny.scenarios[i],)))


def _compile_cold(
    tiny: Sweep,
    cold: Sequence[int] | None = None,
    combinations: Sequence[tuple[Any, ...]] | None = None,
    started: Mapping[int, Any] | None = None,
) -> None:
    """Compile the kernels of ``tiny`` (one scenario per component combination) that are not
    cached (``cold``: indices into its ``combinations``, found if not given), on this process
    and compile helpers (:mod:`dcgame.engine.background`) at once.

    numba compiles on one thread. A helper compiles a kernel into the on-disk cache while this
    process compiles the C callables every exact kernel calls by symbol (the doubling fallback and
    the lane library, about 15 s once per installation and lane width) or another kernel;
    afterwards ``run_sweep(tiny)`` loads what the helpers cached. With one cold kernel and the
    callables already compiled, this process would only wait, so it compiles the kernel itself;
    likewise without helpers (``DCGAME_COMPILE_HELPERS=0``, one CPU). A helper that fails only
    leaves its kernel to be compiled here, from the same source. ``started``: helpers already
    compiling some of the cold combinations ({index: helper}, :func:`_start_helpers_early`).
    """
    from ..engine import background
    from ..engine.compose import kernel_module
    from ..engine.kernels.lanes import LANE_WIDTHS

    if combinations is None:
        combinations = _sweep_components(tiny)
    if cold is None:
        cold = _cold_combinations(tiny.kernel, combinations)
    lanes = LANE_WIDTHS[tiny.kernel]
    started = dict(started or {})
    helpers_wanted = _helpers_wanted(lanes, len(cold))
    if helpers_wanted <= 0 and not started:
        return  # run_sweep(tiny) compiles them here, one after the other

    # Helpers take kernels from the front, this process from the back; those already started keep theirs.
    queue = [i for i in cold if i not in started]
    helpers = list(started.values())
    for _ in range(max(0, helpers_wanted - len(helpers))):
        if queue:
            helper = background.start(_helper_job(tiny, queue.pop(0)))
            helpers += [helper] if helper else []
    try:
        for i in cold:  # the callables a kernel calls by symbol: compiled here, once
            kernel_module(combinations[i], lanes)
        while queue:
            idle = [h for h in helpers if h.done()]
            if idle and len(queue) > 1:
                helpers.remove(idle[0])
                idle[0].wait()
                helper = background.start(_helper_job(tiny, queue.pop(0)))
                helpers += [helper] if helper else []
            else:
                with contextlib.suppress(NumericalBreakdown):  # compiled all the same
                    _helper_job(tiny, queue.pop())()
        for helper in helpers:
            helper.wait(timeout=_HELPER_TIMEOUT_S)
    finally:
        for helper in helpers:
            helper.stop()


def _stderr_line(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- the campaign


class CampaignInterrupted(KeyboardInterrupt):
    """Ctrl-C during a campaign with a folder: the finished chunks are kept there.

    Attributes: ``folder``, ``chunks_done`` and ``n_chunks``.
    """

    def __init__(self, folder: Path | None, chunks_done: int, n_chunks: int) -> None:
        super().__init__(f"{chunks_done} of {n_chunks} chunks finished")
        self.folder = folder
        self.chunks_done = chunks_done
        self.n_chunks = n_chunks


def check_runner_arguments(chunk_size: Any, workers: Any, scheduler: Any) -> None:
    """Refuse a bad ``chunk_size``, ``workers`` or ``scheduler`` (of :func:`run_campaign` and
    :meth:`dcgame.Study.run`) before any work, as the command line refuses ``--chunk-size``,
    ``--workers`` and ``--scheduler``."""
    from .toml import integer_argument

    for name, value in (("chunk_size", chunk_size), ("workers", workers)):
        integer_argument(name, value, minimum=1, what="a positive integer")
    if scheduler is not None and workers != 1:
        raise DcgameError("workers: the Dask cluster decides the workers; pass workers=1 with a scheduler")
    if isinstance(scheduler, str) and not scheduler.strip():
        raise DcgameError("scheduler: expected a Dask scheduler address such as tcp://127.0.0.1:8786")
    if scheduler is not None and not isinstance(scheduler, str) and not hasattr(scheduler, "map"):
        got = type(scheduler).__name__
        raise DcgameError(f"scheduler: expected a Dask scheduler address or a distributed.Client, got {got}")


def _check_arguments(sweep: Any, chunk_size: Any, workers: Any, scheduler: Any, tables_prefix: Any) -> None:
    if not isinstance(sweep, Sweep):
        raise DcgameError("sweep: expected a dcgame Sweep")
    check_runner_arguments(chunk_size, workers, scheduler)
    if len(set(sweep.seeds)) != len(sweep.seeds):
        dup = pd.Series(sweep.seeds)[pd.Series(sweep.seeds).duplicated()].iloc[0]
        raise DcgameError(f"seeds: seed {dup} appears twice; a campaign counts each seed once")
    if tables_prefix is not None and (not tables_prefix or os.sep in tables_prefix):
        raise DcgameError(f"tables_prefix: expected a file-name prefix, got {tables_prefix!r}")


def run_campaign(
    sweep: Sweep,
    out_dir: str | os.PathLike[str] | None = None,
    *,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    workers: int = 1,
    scheduler: Any = None,
    progress: ProgressArg = True,
    tables_prefix: str | None = "campaign",
    announce: Callable[[str], None] | None = _stderr_line,
) -> CampaignResult:
    """Run ``sweep`` as a chunked campaign; the tables equal ``run_sweep(sweep)`` exactly.

    This is the only way anything runs: ``dcgame run``, ``dcgame reproduce`` and the Python API
    all come here, with a folder (resumable) or without one (inline, nothing written).

    Parameters
    ----------
    sweep : Sweep
        Seeds must be distinct (each seed is counted once).
    out_dir : path, optional
        Campaign folder (created if missing): finished chunks are kept there, and a rerun with
        the same arguments resumes. ``None``: run without files (nothing to resume).
    chunk_size : int
        Seeds per chunk (each chunk is one engine batch of chunk_size × scenarios × r_s
        trajectories). Part of the configuration: resuming needs the same value.
    workers : int
        1: run inline; > 1: a pool of that many spawned processes, one BLAS thread each.
        Does not change any result, and is not part of the configuration. Processes are
        started with the ``spawn`` method, so a script must guard its entry point with
        ``if __name__ == "__main__":`` (as for any multiprocessing or Dask program).
    scheduler : str or dask.distributed.Client, optional
        Address of a Dask scheduler (``"tcp://host:port"``) or a connected client: run the chunks
        there instead (``workers`` must then be 1). The client is closed at the end only if it
        was created here.
    progress : bool or callable
        ``True``: a tqdm bar on stderr counting trajectory-steps; ``False``: silent; a callable is
        called with the number of trajectory-steps just finished (first once with those of the
        chunks found finished). Inline, it hears every time block (from the chunk threads when whole
        chunks run in threads, :func:`chunk_threads`; one call at a time); with workers, every chunk.
    tables_prefix : str or None
        Write the assembled tables as ``<prefix>_runs.parquet`` and ``<prefix>_delays.parquet``
        in ``out_dir``; ``None``: write no assembled table.
    announce : callable or None
        Receives one-line notices (kernel compilation, chunks reused); default: stderr.

    Returns
    -------
    CampaignResult

    Raises
    ------
    DcgameError
        Bad arguments (before anything is written), a folder holding another configuration or a
        running campaign, an unreadable chunk, or a seed lost or counted twice on assembly.
    CampaignInterrupted
        On Ctrl-C (a :class:`KeyboardInterrupt`), saying how many chunks were kept.
    """
    _check_arguments(sweep, chunk_size, workers, scheduler, tables_prefix)
    chunk_size = int(chunk_size)
    chunks = plan_chunks(sweep.seeds, chunk_size)
    config = campaign_config(sweep, chunk_size)
    fingerprint = config_fingerprint(config)
    per_seed = len(sweep.scenarios) * len(sweep.r_s) * sweep.horizon  # trajectory-steps per seed
    by_index = {c.index: c for c in chunks}
    existed = out_dir is not None and os.path.lexists(out_dir)
    folder = None if out_dir is None else _prepare_folder(out_dir)
    lock = contextlib.nullcontext() if folder is None else _folder_lock(folder)
    with lock:
        finished: set[int] = set()
        reused: dict[int, SweepResult] = {}
        if folder is not None:
            chunk_dir = folder / CHUNK_DIR
            _check_or_write_config(folder, config, fingerprint, len(chunks))
            _remove_temporaries(chunk_dir)
            # and those a kill left of this campaign's own files in the folder (io.atomic_open names)
            patterns = [f".{CAMPAIGN_FILE}.*.tmp"]
            if tables_prefix is not None:
                patterns.append(f".{tables_prefix}_*.parquet.*.tmp")
            for leftover in [p for pattern in patterns for p in folder.glob(pattern)]:
                with contextlib.suppress(FileNotFoundError):
                    leftover.unlink()
            finished = {c.index for c in chunks if _chunk_paths(chunk_dir, c)[0].exists()}
            # Verified before any work (configuration, row counts, content digests): a damaged
            # chunk is refused naming its file, never mixed in.
            reused = {i: _load_chunk(chunk_dir, by_index[i], fingerprint, sweep) for i in sorted(finished)}
        todo = [c for c in chunks if c.index not in finished]
        if finished and announce is not None:
            announce(f"resuming from {folder}: reused {len(finished)} of {len(chunks)} chunks")
        runner = dataclasses.replace(sweep, kernel=resolved_kernel(sweep))
        if todo:
            warm_up(runner, announce=announce)  # compile here, before the bar and the workers
        results_in_memory: dict[int, SweepResult] = {}
        total = len(sweep.seeds) * per_seed
        step, close = _progress(progress, total, sum(len(by_index[i].seeds) for i in finished) * per_seed)
        done = len(finished)
        try:
            tasks = [(c.index, runner.with_seeds(c.seeds)) for c in todo]
            inline = False
            if scheduler is not None and tasks:
                results = _run_dask(tasks, scheduler, fingerprint[:12])
            elif workers > 1 and len(tasks) > 1:
                results = _run_processes(tasks, workers)
            else:
                results, inline = _run_inline(tasks, step, chunk_threads(len(tasks))), True
            with contextlib.closing(results):  # stops workers at once on error or Ctrl-C
                for index, result in results:
                    chunk = by_index[index]
                    # Kept in memory as well: the tables are assembled from what this process
                    # computed, and only chunks reused from the folder are read back.
                    results_in_memory[index] = result
                    if folder is not None:
                        runs_path, delays_path = _chunk_paths(chunk_dir, chunk)
                        meta = {"fingerprint": fingerprint, "chunk": index,
                                "seeds": [chunk.seeds[0], chunk.seeds[-1], len(chunk.seeds)],
                                "rows": {"runs": len(result.runs), "delays": len(result.delays)},
                                "digest": {"runs": table_digest(result.runs),
                                           "delays": table_digest(result.delays)}}  # fmt: skip
                        _write_parquet(result.delays, delays_path, meta)
                        _write_parquet(result.runs, runs_path, meta)  # the commit mark: written last
                    done += 1
                    if not inline:
                        step(len(chunk.seeds) * per_seed)
        except KeyboardInterrupt:
            raise CampaignInterrupted(folder, done, len(chunks)) from None
        except DcgameError:
            # A breakdown in the middle of the run: the folder keeps the finished chunks (the
            # campaign resumes from them); one that finished none is left as it was found.
            if folder is not None and done == 0:
                _forget_campaign(folder, remove_folder=not existed)
            raise
        finally:
            close()

        parts = [results_in_memory[c.index] if c.index in results_in_memory else reused[c.index]
                 for c in chunks]  # fmt: skip
        assembled = assemble(parts, sweep)
        files = []
        if tables_prefix is not None and folder is not None:
            # Only the sweep's fingerprint (without chunk_size): the assembled files are then
            # byte-identical whatever the chunk size, the worker count or the executor.
            meta = {"sweep_fingerprint": sweep_fingerprint(sweep)}
            for kind, frame in (("runs", assembled.runs), ("delays", assembled.delays)):
                name = f"{tables_prefix}_{kind}.parquet"
                _write_parquet(frame, folder / name, meta)
                files.append(name)
    return CampaignResult(
        runs=assembled.runs,
        delays=assembled.delays,
        out_dir=folder,
        fingerprint=fingerprint,
        n_chunks=len(chunks),
        chunks_reused=len(finished),
        files=files,
    )


def check_scheduler(address: str, timeout_s: float = 15.0) -> None:
    """Connect to the Dask scheduler once, or raise :class:`DcgameError` naming ``--scheduler``."""
    from distributed import Client

    try:
        Client(address, timeout=timeout_s, set_as_default=False).close()
    except Exception as exc:  # distributed raises OSError, TimeoutError, ValueError, …
        raise DcgameError(
            f"--scheduler: cannot reach a Dask scheduler at {address!r} ({type(exc).__name__})"
        ) from None
