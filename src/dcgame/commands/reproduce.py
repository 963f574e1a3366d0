"""``dcgame reproduce``: the paper's whole numerical study (Section IV, Figs. 2 and 3) from one command.

Runs Part I (seed 1, seven scenarios) and Part II (paired Monte Carlo, five scenarios, seeds
``seed_start .. seed_start + mc − 1``), writes the four tidy tables, the two figures and a manifest
of the full configuration, and prints whether the fixed-mode cost ordering reverses under
switching. Glue only: the study is :mod:`dcgame.studies.paper`, the maths the engine.

The orchestration is :func:`reproduce`; its Part II runner is a parameter (``part2_runner``), so a
campaign backend (local processes, Dask) can replace :func:`run_in_chunks` without touching the rest.
"""

from __future__ import annotations

import argparse
import platform
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from .. import preflight
from ..errors import DcgameError
from ..io import package_versions, prepare_output_dir, write_csv, write_json, write_parquet
from ..studies.campaign import DEFAULT_CHUNK_SIZE, run_campaign
from ..studies.paper import (
    PART2_SEED_START,
    PaperTables,
    part1_sweep,
    part1_tables,
    part2_sweep,
    part2_tables,
    reversal_report,
)
from ..studies.sweep import Sweep, SweepResult, run_sweep

__all__ = [
    "add_parser",
    "run",
    "reproduce",
    "run_in_chunks",
    "campaign_runner",
    "ReproduceOutcome",
    "Part2Runner",
    "sweep_config",
    "TABLE_FILES",
    "PARQUET_FILES",
    "FIGURE_FILES",
]

TABLE_FILES = ("part1_costs.csv", "part1_delays.csv", "part2_runs.csv", "part2_summary.csv")
PARQUET_FILES = ("part2_runs.parquet", "part2_delays.parquet")  # every column, every switch
FIGURE_FILES = ("figure_part1.png", "figure_part1.pdf", "figure_part2.png", "figure_part2.pdf")
MANIFEST_FILE = "manifest.json"
CAMPAIGN_DIR = "part2_campaign"  # resumable Part II chunks while a run is unfinished
DEFAULT_CHUNK_SEEDS = 10
DEFAULT_GAIN_TABLE = (16, 8)  # intervals, Chebyshev degree: K error ~1e-13 on the paper plant

# A Part II runner takes the sweep and a progress callback (called with the number of
# trajectories just finished) and returns the sweep's tables, identical to ``run_sweep(sweep)``.
Part2Runner = Callable[[Sweep, Callable[[int], None]], SweepResult]


def _int_at_least(minimum: int, what: str) -> Callable[[str], int]:
    """An argparse type: an integer >= ``minimum``, else an error saying ``what`` was expected."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < minimum:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return value

    return parse


_positive_int = _int_at_least(1, "a positive integer")
_non_negative_int = _int_at_least(0, "an integer >= 0")


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``dcgame reproduce``."""
    parser = subparsers.add_parser(
        "reproduce",
        help="run the paper's numerical study (Parts I and II) and write tables, figures, manifest",
        description=(
            "Reproduce the paper's Section IV: Part I (seed 1) and Part II (paired Monte Carlo over "
            "seeds SEED_START..SEED_START+MC-1). Writes part1_costs.csv, part1_delays.csv, "
            "part2_runs.csv, part2_summary.csv, figure_part1/2.png/.pdf and manifest.json."
        ),
    )
    parser.add_argument("--out", default="results", metavar="DIR",
                        help="output folder, created if missing (default: results)")  # fmt: skip
    parser.add_argument("--mc", type=_positive_int, default=20, metavar="N",
                        help="number of Monte Carlo seeds in Part II (default: 20)")  # fmt: skip
    parser.add_argument("--seed-start", type=_non_negative_int, default=PART2_SEED_START, metavar="S",
                        help=f"first Part II seed (default: {PART2_SEED_START})")  # fmt: skip
    parser.add_argument("--no-figures", action="store_true", help="write the tables and manifest only")
    parser.add_argument("--workers", type=_positive_int, default=1, metavar="N",
                        help="local worker processes for Part II (default: 1, in this process)")  # fmt: skip
    parser.add_argument("--chunk-size", type=_positive_int, default=DEFAULT_CHUNK_SIZE, metavar="N",
                        help=f"Part II seeds per chunk; finished chunks survive an interruption in "
                             f"OUT/{CAMPAIGN_DIR}/ and a rerun of the same command resumes "
                             f"(default: {DEFAULT_CHUNK_SIZE})")  # fmt: skip
    parser.add_argument("--gain-table", action="store_true",
                        help="approximate K(pi) by an interpolated gain table instead of solving the DARE "
                             "each step (faster; its maximum gain error is reported)")  # fmt: skip
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="run Part II chunks on an existing Dask cluster (tcp://host:8786)")  # fmt: skip
    return parser


@dataclass
class ReproduceOutcome:
    """What :func:`reproduce` produced."""

    out: Path
    tables: PaperTables
    files: list[str]
    elapsed_s: float
    part1_reversal: list[str] = field(default_factory=list)
    part2_reversal: list[str] = field(default_factory=list)
    gain_table: dict[str, Any] | None = None


def run_in_chunks(
    sweep: Sweep,
    progress: Callable[[int], None] | None = None,
    *,
    chunk_seeds: int = DEFAULT_CHUNK_SEEDS,
) -> SweepResult:
    """Run a sweep seed-chunk by seed-chunk in this process; identical to ``run_sweep(sweep)``.

    Rows of a sweep are seed-major and every relative cost is normalised within its own seed, so
    concatenating the chunks in seed order gives the one-batch tables exactly.

    Parameters
    ----------
    sweep : Sweep
    progress : callable, optional
        Called with the number of trajectories of each finished chunk.
    chunk_seeds : int
        Seeds per engine batch.
    """
    if chunk_seeds < 1:
        raise DcgameError(f"chunk_seeds: expected a positive integer, got {chunk_seeds}")
    seeds = sweep.seeds
    runs, delays = [], []
    per_seed = len(sweep.scenarios) * len(sweep.r_s)
    for start in range(0, len(seeds), chunk_seeds):
        chunk = seeds[start : start + chunk_seeds]
        result = run_sweep(sweep.with_seeds(chunk))
        runs.append(result.runs)
        delays.append(result.delays)
        if progress is not None:
            progress(len(chunk) * per_seed)
    return SweepResult(
        runs=pd.concat(runs, ignore_index=True),
        delays=pd.concat(delays, ignore_index=True),
    )


def campaign_runner(
    folder: str | Path,
    *,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    workers: int = 1,
    scheduler: str | None = None,
) -> Part2Runner:
    """A Part II runner that goes through :func:`~dcgame.studies.campaign.run_campaign` in ``folder``.

    Chunks are written atomically to ``folder`` as they finish, so an interrupted run resumes;
    the tables are identical to ``run_sweep(sweep)`` whatever ``chunk_size``, ``workers`` or
    ``scheduler``.
    """

    def runner(sweep: Sweep, step: Callable[[int], None]) -> SweepResult:
        result = run_campaign(sweep, folder, chunk_size=chunk_size, workers=workers, scheduler=scheduler,
                              progress=step, tables_prefix=None)  # fmt: skip
        return result.sweep_result()

    return runner


def _schedule_config(schedule: Any) -> dict[str, Any]:
    config: dict[str, Any] = {"kind": schedule.kind}
    for name in ("mode", "H", "cycle", "times", "modes_after", "initial"):
        if hasattr(schedule, name):
            config[name] = getattr(schedule, name)
    return config


def sweep_config(sweep: Sweep) -> dict[str, Any]:
    """The full configuration of a sweep as plain data (for the manifest)."""
    detector = sweep.detector
    return {
        "scenarios": [
            {"name": s.name, "beta": s.beta, "schedule": _schedule_config(s.schedule)}
            for s in sweep.scenarios
        ],
        "r_s": list(sweep.r_s),
        "baseline_r_s": sweep.baseline_r_s,
        "seeds": list(sweep.seeds),
        "horizon": sweep.horizon,
        "detector": {
            "floor": detector.floor,
            "threshold": detector.threshold,
            "initial_weight": detector.initial_weight,
            "transition": detector.transition,
        },
        "observer": (
            "time-varying Kalman filter per mode, x_hat_0 = 0, P_0 = I, true Sigma_w and Sigma_v"
            if sweep.observer_gains is None
            else {"gains": sweep.observer_gains}
        ),
        "noise": "numpy.random.default_rng(seed): w = multivariate_normal(0, W, T), then v = (0, V, T)",
    }


def _progress_bar(total: int, enabled: bool) -> Any:
    from tqdm.auto import tqdm

    return tqdm(total=total, unit="traj", desc="dcgame reproduce", file=sys.stderr, disable=not enabled,
                dynamic_ncols=True, leave=False)  # fmt: skip


def reproduce(
    out: str | Path,
    *,
    n_seeds: int = 20,
    seed_start: int = PART2_SEED_START,
    figures: bool = True,
    part2_runner: Part2Runner | None = None,
    chunk_seeds: int = DEFAULT_CHUNK_SEEDS,
    progress: bool = True,
    command: Sequence[str] | None = None,
    gain_table: tuple[int, int] | None = None,
) -> ReproduceOutcome:
    """Run Parts I and II of the paper and write every output file to ``out``.

    Files are written atomically (temporary name, then rename); ``manifest.json`` is written last
    and removed first, so a folder holding a manifest holds a complete run.

    Parameters
    ----------
    out : path
        Output folder (checked, and created, before any simulation).
    n_seeds, seed_start : int
        Part II seeds ``seed_start .. seed_start + n_seeds − 1``.
    figures : bool
        Write ``figure_part1`` and ``figure_part2`` (PNG and PDF).
    part2_runner : callable, optional
        ``(sweep, progress) -> SweepResult``; default :func:`run_in_chunks`.
    chunk_seeds : int
        Seeds per chunk for the default runner.
    progress : bool
        Show a progress bar on stderr.
    command : sequence of str, optional
        The command line recorded in the manifest.
    gain_table : (intervals, degree), optional
        Run both parts with the interpolated gain table of :mod:`dcgame.gaintable` (an
        approximation); its measured maximum gain error goes to the manifest and the outcome.
    """
    started = time.perf_counter()
    if n_seeds < 1:
        raise DcgameError(f"--mc: expected a positive integer, got {n_seeds}")
    if seed_start < 0:
        raise DcgameError(f"--seed-start: expected an integer >= 0, got {seed_start}")
    if seed_start + n_seeds - 1 > 2**63 - 1:
        raise DcgameError(f"--seed-start: the last seed {seed_start + n_seeds - 1} exceeds 2^63 - 1")
    folder = prepare_output_dir(out)
    (folder / MANIFEST_FILE).unlink(missing_ok=True)
    sweep1 = part1_sweep(gain_table=gain_table)
    sweep2 = part2_sweep(n_seeds, seed_start=seed_start, gain_table=gain_table)
    table_report = None
    if gain_table is not None:
        absolute, relative = sweep2.build_gain_table().max_gain_error(sweep2.model)
        table_report = {"intervals": gain_table[0], "degree": gain_table[1],
                        "max_abs_gain_error": absolute, "max_rel_gain_error": relative}  # fmt: skip
    runner = part2_runner or (lambda sweep, step: run_in_chunks(sweep, step, chunk_seeds=chunk_seeds))

    n1 = len(sweep1.seeds) * len(sweep1.scenarios) * len(sweep1.r_s)
    n2 = len(sweep2.seeds) * len(sweep2.scenarios) * len(sweep2.r_s)
    bar = _progress_bar(n1 + n2, progress)
    try:
        bar.set_postfix_str("Part I")
        part1 = run_sweep(sweep1)
        bar.update(n1)
        bar.set_postfix_str("Part II")
        part2 = runner(sweep2, bar.update)
    finally:
        bar.close()
    tables = PaperTables(*part1_tables(part1), *part2_tables(part2), part2.runs, part2.delays)

    files = []
    for name, frame in zip(TABLE_FILES, (tables.part1_costs, tables.part1_delays, tables.part2_runs,
                                         tables.part2_summary)):  # fmt: skip
        write_csv(frame, folder / name)
        files.append(name)
    for name, frame in zip(PARQUET_FILES, (tables.part2_runs_full, tables.part2_delays)):
        write_parquet(frame.reset_index(drop=True), folder / name)
        files.append(name)
    if figures:
        from ..plotting import figure_part1, figure_part2, save_figure

        files += save_figure(figure_part1(tables.part1_costs, tables.part1_delays), folder, "figure_part1")
        files += save_figure(figure_part2(tables.part2_summary), folder, "figure_part2")

    part1_reversal = reversal_report(tables.part1_costs)
    part2_reversal = reversal_report(tables.part2_summary, value="cost_median")
    elapsed = time.perf_counter() - started
    manifest = {
        "command": list(command) if command is not None else None,
        "model": sweep1.model.to_dict(),
        "part1": sweep_config(sweep1),
        "part2": sweep_config(sweep2),
        "part2_chunk_seeds": chunk_seeds if part2_runner is None else None,
        "gain_table": table_report,
        "numerical_warnings": preflight.recorded_warnings(),
        "reversal": {"part1": part1_reversal, "part2_median": part2_reversal},
        "files": files,
        "versions": package_versions(),
        "platform": platform.platform(),
        "elapsed_s": elapsed,
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    write_json(manifest, folder / MANIFEST_FILE)
    files.append(MANIFEST_FILE)
    return ReproduceOutcome(folder, tables, files, elapsed, part1_reversal, part2_reversal, table_report)


def _command_line(args: argparse.Namespace) -> list[str]:
    line = ["dcgame", "reproduce", "--out", str(args.out), "--mc", str(args.mc),
            "--seed-start", str(args.seed_start)]  # fmt: skip
    # Campaign options only when not the default (they never change the numbers).
    line += ["--workers", str(args.workers)] if args.workers != 1 else []
    line += ["--chunk-size", str(args.chunk_size)] if args.chunk_size != DEFAULT_CHUNK_SIZE else []
    line += ["--scheduler", args.scheduler] if args.scheduler else []
    line += ["--gain-table"] if args.gain_table else []
    return line + (["--no-figures"] if args.no_figures else [])


def summary_lines(outcome: ReproduceOutcome) -> list[str]:
    """The short stdout summary: where the files are and whether the cost ordering reverses."""
    n_seeds = int(outcome.tables.part2_summary["n_seeds"].max())
    lines = [f"wrote {len(outcome.files)} files to {outcome.out}/ in {outcome.elapsed_s:.1f} s: "
             + ", ".join(outcome.files)]  # fmt: skip
    lines.append(
        "Part I (seed 1): does switching reverse the fixed-mode cost ordering "
        "(fixed_beta1 >= 100% while the switching scenario < 100%)?"
    )
    lines += [f"  {line}" for line in outcome.part1_reversal]
    lines.append(f"Part II ({n_seeds} seeds): the same on the median relative cost")
    lines += [f"  {line}" for line in outcome.part2_reversal]
    if outcome.gain_table is not None:
        t = outcome.gain_table
        lines.append(f"gain table ({t['intervals']} intervals x degree {t['degree']}): max |K error| "
                     f"{t['max_abs_gain_error']:.2e} (relative {t['max_rel_gain_error']:.2e})")  # fmt: skip
    return lines


def _check_scheduler(address: str, timeout_s: float = 15.0) -> None:
    """Connect to the Dask scheduler once, or raise :class:`DcgameError` naming ``--scheduler``."""
    from distributed import Client

    try:
        Client(address, timeout=timeout_s, set_as_default=False).close()
    except Exception as exc:  # distributed raises OSError, TimeoutError, ValueError, …
        raise DcgameError(
            f"--scheduler: cannot reach a Dask scheduler at {address!r} ({type(exc).__name__})"
        ) from None


def run(args: argparse.Namespace) -> int:
    """Entry point of ``dcgame reproduce``; raises :class:`DcgameError` on bad input."""
    if args.scheduler is not None and args.workers != 1:
        raise DcgameError("--workers: the Dask cluster decides the workers; do not combine with --scheduler")
    if args.scheduler is not None and not args.scheduler.strip():
        raise DcgameError("--scheduler: expected a Dask scheduler address such as tcp://127.0.0.1:8786")
    if args.scheduler is not None:
        _check_scheduler(args.scheduler)  # before any work or any file
    _, notes = preflight.check_reproduce_run(
        n_seeds=args.mc, chunk_size=args.chunk_size, workers=args.workers, figures=not args.no_figures
    )
    for note in notes:
        print(f"dcgame reproduce: {note}", file=sys.stderr)
    campaign = Path(args.out) / CAMPAIGN_DIR
    runner = campaign_runner(
        campaign, chunk_size=args.chunk_size, workers=args.workers, scheduler=args.scheduler
    )
    outcome = reproduce(
        args.out,
        n_seeds=args.mc,
        seed_start=args.seed_start,
        figures=not args.no_figures,
        part2_runner=runner,
        chunk_seeds=args.chunk_size,
        command=_command_line(args),
        gain_table=DEFAULT_GAIN_TABLE if args.gain_table else None,
    )
    shutil.rmtree(campaign, ignore_errors=True)  # complete: the chunks are in the tables now
    print("\n".join(summary_lines(outcome)))
    return 0
