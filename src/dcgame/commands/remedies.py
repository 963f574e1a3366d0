"""``dcgame remedies``: rank the control-side remedies for resilience-induced blindness (issue 11).

Every remedy of the set (:mod:`dcgame.remedies.study`; a study file's ``[[remedies]]`` table or
the default set) runs on every base scenario (schedule, β) × r_s × seed, on the same noise
(common random numbers), through the one runner (chunked, resumable, workers or Dask, progress
on stderr; the chunks are kept in ``OUT/remedies_campaign/`` until the run completes). Then it
writes ``remedies_runs.parquet``, ``remedies_summary.csv``, ``figure_remedies.png/.pdf`` and,
last, ``manifest.json``, and prints the verdict per r_s. Glue only: the tables are
:mod:`dcgame.remedies.tables`, the figure :mod:`dcgame.remedies.figure`.

Everything is validated before any work: the study file, the remedies' parameters, and the
designs that depend on the plant (Π's size, the coupled Riccati equations of the MJLS gains and
the robust gain, for every r_s), with one line naming the field and exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .. import preflight
from ..errors import DcgameError
from ..experiment.presets import PART2_SEED_START, paper_study
from ..experiment.runner import DEFAULT_CHUNK_SIZE, run_campaign, sweep_plugins
from ..experiment.spec import StudyConfig, Sweep
from ..io import package_versions, prepare_output_dir, write_csv, write_json, write_parquet
from ..remedies.study import Remedy, check_remedies, default_remedies, remedies_from_table, remedy_scenarios
from ..remedies.tables import remedies_runs, remedies_summary, remedy_delays, verdict
from . import add_plugin_option, plugin_arguments
from .runner_options import (
    add_runner_options,
    announce,
    check_runner_options,
    int_at_least,
    positive_int,
    resume_hint,
    runner_command,
)

__all__ = ["add_parser", "run", "remedies", "RemediesOutcome", "remedies_sweep", "DEFAULT_SCENARIOS"]

#: The paper's base scenarios of the study (Part II's fixed mode and periodic H = 200, β = 1).
DEFAULT_SCENARIOS = ("fixed_beta1", "H200_beta1")
RUNS_FILE = "remedies_runs.parquet"
SUMMARY_FILE = "remedies_summary.csv"
FIGURE_STEM = "figure_remedies"
MANIFEST_FILE = "manifest.json"
CAMPAIGN_DIR = "remedies_campaign"
DEFAULT_MC = 1000

_non_negative_int = int_at_least(0, "an integer >= 0")


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``dcgame remedies``."""
    parser = subparsers.add_parser(
        "remedies",
        help="rank the control-side remedies (dither, probing, active design, MJLS, robust)",
        description=(
            "Run every remedy (a study file's [[remedies]] table, or the default set) on the same noise "
            "over seeds SEED_START..SEED_START+MC-1, the r_s grid and the base scenarios (default: the "
            "paper plant, fixed and periodic H = 200 schedules, beta = 1), through the resumable runner. "
            "Writes remedies_runs.parquet, remedies_summary.csv, figure_remedies.png/.pdf and "
            "manifest.json to DIR, and prints per r_s which remedy restores the baseline's detection "
            "delay at the lowest extra LQ cost."
        ),
    )
    parser.add_argument("--study", default=None, metavar="FILE",
                        help="a study file (plant, r_s grid, horizon, scenarios of its last part, "
                             "optional [[remedies]]); default: the paper plant, Part II")  # fmt: skip
    add_plugin_option(parser)
    parser.add_argument("--out", default="results/remedies", metavar="DIR",
                        help="output folder, created if missing (default: results/remedies)")  # fmt: skip
    parser.add_argument("--mc", type=positive_int, default=DEFAULT_MC, metavar="N",
                        help=f"number of Monte Carlo seeds (default: {DEFAULT_MC})")  # fmt: skip
    parser.add_argument("--seed-start", type=_non_negative_int, default=PART2_SEED_START, metavar="S",
                        help=f"first seed (default: {PART2_SEED_START})")  # fmt: skip
    parser.add_argument("--no-figures", action="store_true", help="write the tables and manifest only")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace a different finished run in DIR, or write into a folder that holds "
                             "other files (default: refuse)")  # fmt: skip
    add_runner_options(parser)
    return parser


@dataclass
class RemediesOutcome:
    """What :func:`remedies` produced."""

    out: Path
    runs: pd.DataFrame
    summary: pd.DataFrame
    verdict: list[str]
    files: list[str]
    elapsed_s: float
    chunks_reused: int = 0
    remedies: tuple[Remedy, ...] = field(default_factory=tuple)
    precheck: list[str] = field(default_factory=list)
    complete: bool = False  # the folder held this very run, finished: nothing was done


def _study_parts(path: str | None, n_seeds: int, seed_start: int) -> tuple[StudyConfig, Any, list[str]]:
    """(config, the raw [[remedies]] table or None, base scenario names)."""
    if path is None:
        return paper_study(n_seeds, seed_start=seed_start), None, list(DEFAULT_SCENARIOS)
    from ..experiment.toml import load_study_file, parse_study

    data = dict(load_study_file(path))
    table = data.pop("remedies", None)
    config = parse_study(data, base=Path(path).resolve().parent)
    return config, table, list(config.parts[-1].scenarios)


def remedies_sweep(
    config: StudyConfig,
    remedy_set: Sequence[Remedy],
    scenarios: Sequence[str],
    seeds: Sequence[int],
) -> tuple[Sweep, pd.DataFrame]:
    """The study's sweep (base scenarios × remedies × r_s × seeds) and its design frame.

    The plant, r_s grid, horizon, detector and observer are the study's (its last part's sweep);
    the remedies are checked against the plant for every r_s first (:func:`check_remedies`).
    """
    base_sweep = config.sweep(config.parts[-1])
    check_remedies(remedy_set, config.model, base_sweep.weights(np.asarray(base_sweep.r_s)))
    base = [config.scenario(name) for name in scenarios]
    threshold = base_sweep.detector.threshold
    runs_scenarios, design = remedy_scenarios(base, remedy_set, threshold=threshold)
    sweep = dataclasses.replace(base_sweep, scenarios=runs_scenarios, seeds=tuple(seeds))
    return sweep, design


def _excluded(remedy_set: Sequence[Remedy]) -> list[str]:
    """Names of the remedies that are bounds, not candidates: MJLS acting on the true mode."""
    return [
        r.name for r in remedy_set if r.component is not None and getattr(r.component, "use", "") == "oracle"
    ]


def remedies(
    out: str | Path,
    *,
    study: str | None = None,
    n_seeds: int = DEFAULT_MC,
    seed_start: int = PART2_SEED_START,
    figures: bool = True,
    progress: bool | Callable[[int], None] = True,
    command: Sequence[str] | None = None,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    workers: int = 1,
    scheduler: Any = None,
    announce: Callable[[str], None] | None = None,
    remedy_set: Sequence[Remedy] | None = None,
    overwrite: bool = False,
) -> RemediesOutcome:
    """Run the remedies study and write its files to ``out``.

    Parameters
    ----------
    out : path
        Output folder (checked, and created, after validation and before any simulation).
    study : path, optional
        A study file; default the paper's plant and Part II settings (:data:`DEFAULT_SCENARIOS`).
    n_seeds, seed_start : int
        Seeds ``seed_start .. seed_start + n_seeds − 1``.
    figures : bool
        Write ``figure_remedies.png`` and ``.pdf``.
    remedy_set : sequence of Remedy, optional
        Overrides the study file's ``[[remedies]]`` table and the default set.
    chunk_size, workers, scheduler
        As for :func:`~dcgame.experiment.runner.run_campaign`; they never change a number.
    """
    started = time.perf_counter()
    if n_seeds < 1:
        raise DcgameError(f"--mc: expected a positive integer, got {n_seeds}")
    if seed_start < 0:
        raise DcgameError(f"--seed-start: expected an integer >= 0, got {seed_start}")
    if seed_start + n_seeds - 1 > 2**63 - 1:
        raise DcgameError(f"--seed-start: the last seed {seed_start + n_seeds - 1} exceeds 2^63 - 1")
    config, table, base = _study_parts(study, n_seeds, seed_start)
    if remedy_set is None:
        if table is not None:
            remedy_set = remedies_from_table(table)
        else:
            M = config.model.n_modes
            from ..remedies.study import default_transition

            remedy_set = default_remedies(default_transition(200.0, M))
    remedy_set = tuple(remedy_set)
    seeds = tuple(range(seed_start, seed_start + n_seeds))
    sweep, design = remedies_sweep(config, remedy_set, base, seeds)
    from ..experiment.precheck import precheck_table, undetectable_lines

    table_pre, notes = precheck_table(config)  # before any simulation: what the detector can see
    precheck = [*notes, *undetectable_lines(table_pre, config.model.mode_names)]
    if announce is not None:
        for line in precheck:
            announce(line)
    described = [{"name": r.name, "remedy": "none" if r.component is None else type(r.component).name,
                  "params": dict(r.params)} for r in remedy_set]  # fmt: skip
    run_id = preflight.run_fingerprint({"resolved": config.to_plain(), "base_scenarios": base,
                                        "remedies": described, "seeds": [seeds[0], seeds[-1], len(seeds)]},
                                       figures=figures)  # fmt: skip
    state = preflight.check_output_folder(out, parts=["remedies"], run_id=run_id, overwrite=overwrite)
    if state == "complete":
        empty = pd.DataFrame()
        return RemediesOutcome(Path(out), empty, empty, [], [], time.perf_counter() - started,
                               remedies=remedy_set, complete=True)  # fmt: skip
    folder = prepare_output_dir(out)
    result = run_campaign(
        sweep, folder / CAMPAIGN_DIR, chunk_size=chunk_size, workers=workers, scheduler=scheduler,
        progress=progress, tables_prefix=None, announce=announce,
    )  # fmt: skip
    runs = remedies_runs(result.runs, result.delays, design, baseline_r_s=sweep.baseline_r_s,
                         horizon=sweep.horizon)  # fmt: skip
    summary = remedies_summary(runs, delays=remedy_delays(result.delays, design))
    lines = verdict(summary, baseline_r_s=sweep.baseline_r_s, exclude=_excluded(remedy_set))
    write_parquet(runs, folder / RUNS_FILE)
    write_csv(summary, folder / SUMMARY_FILE)
    files = [RUNS_FILE, SUMMARY_FILE]
    if figures:
        from ..plotting import save_figure
        from ..remedies.figure import figure_remedies

        files += save_figure(figure_remedies(summary, bounds=_excluded(remedy_set)), folder, FIGURE_STEM)
    elapsed = time.perf_counter() - started
    manifest = {
        "command": list(command) if command is not None else None,
        "run_fingerprint": run_id,
        "study_file": None if study is None else str(Path(study).resolve()),
        "resolved": config.to_plain(),
        "base_scenarios": base,
        "remedies": described,
        "seeds": [seeds[0], seeds[-1], len(seeds)],
        "chunk_size": chunk_size,
        "chunks_reused": result.chunks_reused,
        "campaign_fingerprint": result.fingerprint,
        "plugins": sweep_plugins(sweep),
        "n_diverged": int(np.sum(runs["diverged_at"].to_numpy(dtype=float) >= 0)),
        "verdict": lines,
        "precheck": precheck,
        "numerical_warnings": preflight.recorded_warnings(),
        "files": files,
        "versions": package_versions(),
        "platform": platform.platform(),
        "elapsed_s": elapsed,
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    write_json(manifest, folder / MANIFEST_FILE)
    files.append(MANIFEST_FILE)
    preflight.finish_output_folder(folder, ["remedies"])  # complete: the chunks are in the tables
    return RemediesOutcome(folder, runs, summary, lines, files, elapsed, result.chunks_reused, remedy_set,
                           precheck)  # fmt: skip


def _command_line(args: argparse.Namespace) -> list[str]:
    line = ["dcgame", "remedies"] + (["--study", str(args.study)] if args.study else [])
    line += ["--out", str(args.out), "--mc", str(args.mc), "--seed-start", str(args.seed_start)]
    line += runner_command(args) + plugin_arguments(args)
    return line + (["--no-figures"] if args.no_figures else [])


def run(args: argparse.Namespace) -> int:
    """Entry point of ``dcgame remedies``; raises :class:`DcgameError` on bad input."""
    check_runner_options(args)  # before any work or any file
    command = _command_line(args)
    try:
        outcome = remedies(
            args.out, study=args.study, n_seeds=args.mc, seed_start=args.seed_start,
            figures=not args.no_figures, command=command, chunk_size=args.chunk_size,
            workers=args.workers, scheduler=args.scheduler, announce=announce, overwrite=args.overwrite,
        )  # fmt: skip
    except KeyboardInterrupt as exc:  # CampaignInterrupted knows how many chunks are kept
        print(resume_hint(command, Path(args.out) / CAMPAIGN_DIR, exc), file=sys.stderr)
        raise
    if outcome.complete:
        print(f"{outcome.out}: holds this run, complete ({MANIFEST_FILE}); nothing to do "
              "(--overwrite runs it again)")  # fmt: skip
        return 0
    n_div = int(np.sum(outcome.runs["diverged_at"].to_numpy(dtype=float) >= 0))
    print(f"wrote {len(outcome.files)} files to {outcome.out}/ in {outcome.elapsed_s:.1f} s: "
          + ", ".join(outcome.files))  # fmt: skip
    if outcome.chunks_reused:
        print(f"resumed: reused {outcome.chunks_reused} finished chunks")
    if n_div:
        print(
            f"{n_div} runs diverged (flagged by diverged_at; counted in n_diverged, left out of every median)"
        )
    print("Which remedy restores the baseline's detection at the lowest extra LQ cost?")
    print("\n".join(outcome.verdict))
    if outcome.precheck:
        print("pre-check (before the simulation):")
        print("\n".join(f"  {line}" for line in outcome.precheck))
    return 0
