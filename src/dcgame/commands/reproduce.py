"""``dcgame reproduce``: the paper's whole numerical study (Section IV, Figs. 2 and 3) from one command.

Runs the packaged preset :func:`dcgame.experiment.presets.paper_study` — Part I (seed 1, seven
scenarios) and Part II (paired Monte Carlo, five scenarios, seeds ``seed_start .. seed_start +
mc − 1``) — through the one runner, exactly as ``dcgame run examples/paper.toml`` does, writes the
four tidy tables, the full Part II tables, the two figures and a manifest, and prints whether the
fixed-mode cost ordering reverses under switching. Glue only.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import preflight
from ..errors import DcgameError
from ..experiment.api import CAMPAIGN_SUFFIX, Study, StudyResult
from ..experiment.findings import scenario_findings
from ..experiment.presets import PART2_SEED_START, paper_study
from ..experiment.runner import DEFAULT_CHUNK_SIZE
from ..experiment.tables import PAPER_BASELINE_R_S, PaperTables, reversal_report
from ..io import package_versions, prepare_output_dir, write_json
from .runner_options import (
    add_runner_options,
    announce,
    check_runner_options,
    int_at_least,
    positive_int,
    resume_hint,
    runner_command,
)

__all__ = [
    "add_parser",
    "run",
    "reproduce",
    "ReproduceOutcome",
    "TABLE_FILES",
    "PARQUET_FILES",
    "FIGURE_FILES",
]

TABLE_FILES = ("part1_costs.csv", "part1_delays.csv", "part2_runs.csv", "part2_summary.csv")
PARQUET_FILES = ("part2_runs.parquet", "part2_delays.parquet")  # every column, every switch
FIGURE_FILES = ("figure_part1.png", "figure_part1.pdf", "figure_part2.png", "figure_part2.pdf")
MANIFEST_FILE = "manifest.json"
CAMPAIGN_DIR = f"part2{CAMPAIGN_SUFFIX}"  # resumable Part II chunks while a run is unfinished
DEFAULT_GAIN_TABLE = (16, 8)  # intervals, Chebyshev degree: K error ~1e-13 on the paper plant


_non_negative_int = int_at_least(0, "an integer >= 0")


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
    parser.add_argument("--mc", type=positive_int, default=20, metavar="N",
                        help="number of Monte Carlo seeds in Part II (default: 20)")  # fmt: skip
    parser.add_argument("--seed-start", type=_non_negative_int, default=PART2_SEED_START, metavar="S",
                        help=f"first Part II seed (default: {PART2_SEED_START})")  # fmt: skip
    parser.add_argument("--no-figures", action="store_true", help="write the tables and manifest only")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace a different finished run in DIR, or write into a folder that holds "
                             "other files (default: refuse)")  # fmt: skip
    parser.add_argument("--gain-table", action="store_true",
                        help="approximate K(pi) by an interpolated gain table instead of solving the DARE "
                             "each step (faster; its maximum gain error is reported)")  # fmt: skip
    add_runner_options(parser)
    return parser


@dataclass
class ReproduceOutcome:
    """What :func:`reproduce` produced."""

    out: Path
    tables: PaperTables | None  # None when ``complete``
    files: list[str]
    elapsed_s: float
    part1_reversal: list[str] = field(default_factory=list)
    part2_reversal: list[str] = field(default_factory=list)
    gain_table: dict[str, Any] | None = None
    result: StudyResult | None = None
    complete: bool = False  # the folder held this very run, finished: nothing was done


def reproduce(
    out: str | Path,
    *,
    n_seeds: int = 20,
    seed_start: int = PART2_SEED_START,
    figures: bool = True,
    progress: bool = True,
    command: Sequence[str] | None = None,
    gain_table: tuple[int, int] | None = None,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    workers: int = 1,
    scheduler: Any = None,
    announce: Callable[[str], None] | None = None,
    overwrite: bool = False,
) -> ReproduceOutcome:
    """Run the paper preset and write every output file to ``out``.

    Files are written atomically (temporary name, then rename); ``manifest.json`` is written last,
    so a folder holding a manifest holds a complete run. Finished chunks are kept in
    ``out/<part>_campaign/`` until the run completes, so a rerun resumes. The folder is checked
    first (:func:`dcgame.preflight.check_output_folder`): another finished run or other files
    there are refused unless ``overwrite``; this very run, finished, is returned as ``complete``
    without any work.

    Parameters
    ----------
    out : path
        Output folder (checked, and created, before any simulation).
    n_seeds, seed_start : int
        Part II seeds ``seed_start .. seed_start + n_seeds − 1``.
    figures : bool
        Write ``figure_part1`` and ``figure_part2`` (PNG and PDF).
    progress : bool
        Show a progress bar (trajectory-steps) on stderr.
    command : sequence of str, optional
        The command line recorded in the manifest.
    gain_table : (intervals, degree), optional
        Run both parts with the interpolated gain table of :mod:`dcgame.gaintable` (an
        approximation); its measured maximum gain error goes to the manifest and the outcome.
    chunk_size, workers, scheduler
        As for :func:`~dcgame.experiment.runner.run_campaign`; they never change a number.
    overwrite : bool
        Replace a different finished run in ``out``, or write into a folder holding other files.
    """
    started = time.perf_counter()
    if n_seeds < 1:
        raise DcgameError(f"--mc: expected a positive integer, got {n_seeds}")
    if seed_start < 0:
        raise DcgameError(f"--seed-start: expected an integer >= 0, got {seed_start}")
    if seed_start + n_seeds - 1 > 2**63 - 1:
        raise DcgameError(f"--seed-start: the last seed {seed_start + n_seeds - 1} exceeds 2^63 - 1")
    study = Study(paper_study(n_seeds, seed_start=seed_start, gain_table=gain_table))
    parts = [part.name for part in study.config.parts]
    run_id = preflight.run_fingerprint(study.to_manifest(), figures=figures)
    if preflight.check_output_folder(out, parts=parts, run_id=run_id, overwrite=overwrite) == "complete":
        return ReproduceOutcome(Path(out), None, [], time.perf_counter() - started, complete=True)
    folder = prepare_output_dir(out)
    table_report = None
    if gain_table is not None:
        sweep2 = study.config.sweep("part2")
        absolute, relative = sweep2.build_gain_table().max_gain_error(sweep2.model)
        table_report = {"intervals": gain_table[0], "degree": gain_table[1],
                        "max_abs_gain_error": absolute, "max_rel_gain_error": relative}  # fmt: skip
    result = study.run(folder, chunk_size=chunk_size, workers=workers, scheduler=scheduler,
                       progress=progress, announce=announce)  # fmt: skip
    part1, part2 = result.parts["part1"], result.parts["part2"]
    tables = PaperTables(result["part1_costs"], result["part1_delays"], result["part2_runs"],
                         result["part2_summary"], part2.runs, part2.delays)  # fmt: skip
    del part1
    files = result.to_files(folder, figures=figures)
    part1_reversal = reversal_report(tables.part1_costs)
    part2_reversal = reversal_report(tables.part2_summary, value="cost_median")
    elapsed = time.perf_counter() - started
    manifest = {
        "command": list(command) if command is not None else None,
        "run_fingerprint": run_id,
        "resolved": study.to_manifest(),
        "chunk_size": chunk_size,
        "chunks_reused": result.chunks_reused,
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
    preflight.finish_output_folder(folder, parts)  # complete: the chunks are in the tables now
    return ReproduceOutcome(folder, tables, files, elapsed, part1_reversal, part2_reversal, table_report,
                            result)  # fmt: skip


def _command_line(args: argparse.Namespace) -> list[str]:
    line = ["dcgame", "reproduce", "--out", str(args.out), "--mc", str(args.mc),
            "--seed-start", str(args.seed_start)]  # fmt: skip
    line += runner_command(args)  # only where not the default (they never change the numbers)
    line += ["--gain-table"] if args.gain_table else []
    return line + (["--no-figures"] if args.no_figures else [])


def summary_lines(outcome: ReproduceOutcome) -> list[str]:
    """The short stdout summary: where the files are and whether the cost ordering reverses."""
    if outcome.complete or outcome.tables is None:
        return [f"{outcome.out}: holds this run, complete ({MANIFEST_FILE}); nothing to do "
                "(--overwrite runs it again)"]  # fmt: skip
    n_seeds = int(outcome.tables.part2_summary["n_seeds"].max())
    lines = [f"wrote {len(outcome.files)} files to {outcome.out}/ in {outcome.elapsed_s:.1f} s: "
             + ", ".join(outcome.files)]  # fmt: skip
    lines.append(
        "Part I (seed 1): does switching reverse the fixed-mode cost ordering "
        "(fixed_beta1 >= 100% while the switching scenario < 100%)?"
    )
    lines += [f"  {line}" for line in outcome.part1_reversal]
    lines.append(f"Part II ({n_seeds} seeds): the same on the median relative cost; per seed, the share "
                 "that reverses beside its noise-only reference; the switches detected")  # fmt: skip
    summary = outcome.tables.part2_summary
    switching = [s for s in summary["scenario"].unique() if s != "fixed_beta1"]
    lines += scenario_findings(summary, outcome.part2_reversal, switching, baseline_r_s=PAPER_BASELINE_R_S,
                               fixed="fixed_beta1")  # fmt: skip
    if outcome.gain_table is not None:
        t = outcome.gain_table
        lines.append(f"gain table ({t['intervals']} intervals x degree {t['degree']}): max |K error| "
                     f"{t['max_abs_gain_error']:.2e} (relative {t['max_rel_gain_error']:.2e})")  # fmt: skip
    return lines


def run(args: argparse.Namespace) -> int:
    """Entry point of ``dcgame reproduce``; raises :class:`DcgameError` on bad input."""
    check_runner_options(args)  # before any work or any file
    _, notes = preflight.check_reproduce_run(
        n_seeds=args.mc, chunk_size=args.chunk_size, workers=args.workers, figures=not args.no_figures
    )
    for note in notes:
        print(f"dcgame reproduce: {note}", file=sys.stderr)
    command = _command_line(args)
    try:
        outcome = reproduce(
            args.out,
            n_seeds=args.mc,
            seed_start=args.seed_start,
            figures=not args.no_figures,
            command=command,
            gain_table=DEFAULT_GAIN_TABLE if args.gain_table else None,
            chunk_size=args.chunk_size,
            workers=args.workers,
            scheduler=args.scheduler,
            announce=announce,
            overwrite=args.overwrite,
        )
    except KeyboardInterrupt as exc:  # CampaignInterrupted knows how many chunks are kept
        print(resume_hint(command, Path(args.out), exc), file=sys.stderr)
        raise
    print("\n".join(summary_lines(outcome)))
    return 0
