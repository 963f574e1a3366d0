"""``dcgame run STUDY.toml --out DIR``: run a study file and write its tables, figures and manifest.

The study is read and validated completely before anything is written: a bad file gives one
line on stderr naming the field, exit status 2, and no output folder. Then the output folder is
checked and the study runs through the one runner (progress in trajectory-steps on stderr), with
the finished chunks of each part kept in ``DIR/<part>_campaign/`` until the run completes: an
interrupted run resumes when started again with the same command. The files are written
atomically: ``<part>_<table>.csv`` (or ``.parquet``), ``figure_<part>.png``/``.pdf`` and, last,
``manifest.json`` (so a folder holding a manifest holds a complete run; the campaign folders are
removed after it). The folder policy is :func:`dcgame.preflight.check_output_folder`: a folder
holding another finished run, or other files, is refused unless ``--overwrite``; the same
finished run is reported complete.
``examples/paper.toml`` gives exactly the files of ``dcgame reproduce``.

Every study first runs the detectability pre-check for every detector rule it runs (no
simulation; each practically undetectable switch and each rule it cannot check to a line on stderr,
repeated in the console summary and the manifest; with ``[[detectors]]`` its table goes to
``precheck.csv``). A study with
``[[detectors]]`` then runs every scenario once per detector; the tables get a ``detector`` column
and ``<part>_detectors``. The console summary gives, per scenario, the median reversal, the
per-seed reversal share beside its noise-only reference, and the switches detected, pre-held and
missed.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path
from typing import Any

from .. import preflight
from ..experiment.api import Study, StudyResult
from ..io import package_versions, prepare_output_dir, write_json
from . import add_plugin_option, plugin_arguments
from .runner_options import add_runner_options, announce, check_runner_options, resume_hint, runner_command

__all__ = ["add_parser", "run"]

MANIFEST_FILE = "manifest.json"


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``dcgame run``."""
    parser = subparsers.add_parser(
        "run",
        help="run a study of your own system from a TOML study file",
        description=(
            "Run the study described by STUDY (a TOML file; start from `dcgame init`) and write its "
            "tables (<part>_<table>.csv), figures (figure_<part>.png/.pdf) and manifest.json to DIR. "
            "The file is validated first: errors name the field and nothing is written. An "
            "interrupted run resumes when the same command is started again."
        ),
    )
    parser.add_argument("study", metavar="STUDY.toml", help="the study file")
    parser.add_argument("--out", default="results", metavar="DIR",
                        help="output folder, created if missing (default: results)")  # fmt: skip
    parser.add_argument("--no-figures", action="store_true", help="write tables and manifest only")
    add_plugin_option(parser)
    parser.add_argument("--overwrite", action="store_true",
                        help="replace a different finished run in DIR, or write into a folder that holds "
                             "other files (default: refuse)")  # fmt: skip
    parser.add_argument("--check", action="store_true",
                        help="validate the study file, describe it, and write nothing")  # fmt: skip
    add_runner_options(parser)
    return parser


def _reversal_lines(result: StudyResult) -> list[str]:
    """Per part (and detector), per scenario: the median reversal, the per-seed reversal share
    with its noise-only reference, and what the detector did with the switches
    (:func:`dcgame.experiment.findings.scenario_findings`)."""
    from ..experiment.findings import scenario_findings
    from ..experiment.tables import reversal_report

    cfg = result.study.config
    fixed = [s.name for s in cfg.scenarios if s.schedule.kind == "fixed"]
    lines = []
    for part in cfg.parts:
        reference = next((name for name in fixed if name in part.scenarios), None)
        part_result = result.parts[part.name]
        summary = part_result.table("summary")
        if len(part.seeds) == 1:
            table, value, what = part_result.table("costs", "paper"), "relative_cost_pct", "relative cost"
        else:
            table, value, what = summary, "cost_median", "median relative cost"
        others = [s for s in part.scenarios if s not in fixed]
        for detector in [d.name for d in cfg.detectors] or [None]:
            rows = table if detector is None else table[table["detector"] == detector]
            mine = summary if detector is None else summary[summary["detector"] == detector]
            label = "" if detector is None else f", detector {detector}"
            versus = f", {what} vs {reference}" if reference is not None else ", no fixed-mode reference"
            lines.append(f"part {part.name} ({len(part.seeds)} seed(s){label}{versus}):")
            report = []
            if reference is not None and others:
                report = reversal_report(rows, value=value, fixed=reference, baseline_r_s=cfg.baseline_r_s,
                                         scenarios=others)  # fmt: skip
            lines += scenario_findings(mine, report, others, baseline_r_s=cfg.baseline_r_s, fixed=reference)
    return lines


def _precheck(study: Study, folder: Path) -> tuple[list[str], list[str]]:
    """The detectability pre-check of every detector the study runs (before any simulation; the
    default rule too, dcgame.experiment.precheck): a line on stderr per practically undetectable
    switch and per rule it could not check and, for a study with ``[[detectors]]``, its table to
    ``precheck.csv`` (or ``.parquet``). Returns the files and those lines (the console summary
    and the manifest repeat them)."""
    from ..experiment.precheck import precheck_table, undetectable_lines
    from ..io import write_csv, write_parquet

    table, notes = precheck_table(study.config)
    lines = [*notes, *undetectable_lines(table, study.config.model.mode_names)]
    for line in lines:
        _stderr(f"dcgame run: {line}")
    if not study.config.detectors:  # the paper's file set (examples/paper.toml = reproduce)
        return [], lines
    if study.config.outputs.format == "parquet":
        write_parquet(table, folder / "precheck.parquet")
        return ["precheck.parquet"], lines
    write_csv(table, folder / "precheck.csv")
    return ["precheck.csv"], lines


def _command_line(args: argparse.Namespace) -> list[str]:
    line = ["dcgame", "run", str(args.study), "--out", str(args.out), *runner_command(args)]
    line += plugin_arguments(args)
    return line + (["--no-figures"] if args.no_figures else [])


def _plugin_sources(study: Study) -> dict[str, dict[str, str]]:
    """File and SHA-256 of each plug-in module defining a component the study runs (empty if none)."""
    from ..experiment.runner import sweep_plugins

    sources: dict[str, dict[str, str]] = {}
    for part in study.config.parts:
        sources.update(sweep_plugins(study.config.sweep(part)))
    return dict(sorted(sources.items()))


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    """Entry point of ``dcgame run``; raises :class:`~dcgame.errors.DcgameError` on bad input."""
    started = time.perf_counter()
    study = Study.from_toml(args.study)  # validates everything before anything is written
    figures = study.config.outputs.figures and not args.no_figures
    estimate, notes = preflight.check_study_run(study.config, figures=figures)  # memory, time
    for note in notes:
        print(f"dcgame run: {note}", file=sys.stderr)
    if args.check:
        print(study.describe())
        compiling, _ = study.compile_estimate()  # cold kernels: the compile notice's ~N s
        print(f"estimate: {estimate.describe(compiling=compiling)}")
        print("study file is valid")
        return 0
    check_runner_options(args)  # before any work or any file
    parts = [part.name for part in study.config.parts]
    run_id = preflight.run_fingerprint(study.to_manifest(), figures=figures)
    state = preflight.check_output_folder(args.out, parts=parts, run_id=run_id, overwrite=args.overwrite)
    if state == "complete":
        print(f"{args.out}: holds this run, complete ({MANIFEST_FILE}); nothing to do "
              "(--overwrite runs it again)")  # fmt: skip
        return 0
    folder = prepare_output_dir(args.out)
    precheck_files, precheck_lines = _precheck(study, folder)
    command = _command_line(args)
    try:
        result = study.run(folder, chunk_size=args.chunk_size, workers=args.workers, scheduler=args.scheduler,
                           progress=True, announce=announce)  # fmt: skip
    except KeyboardInterrupt as exc:  # CampaignInterrupted knows how many chunks are kept
        _stderr(resume_hint(command, folder, exc))
        raise
    files = precheck_files + result.to_files(folder, figures=not args.no_figures)
    elapsed = time.perf_counter() - started
    manifest = {
        "command": command,
        "run_fingerprint": run_id,
        "study_file": str(Path(args.study).resolve()),
        "study": study.config.source,
        "resolved": study.to_manifest(),
        "plugins": _plugin_sources(study),
        "chunk_size": args.chunk_size,
        "chunks_reused": result.chunks_reused,
        "n_diverged": result.n_diverged,
        "numerical_warnings": preflight.recorded_warnings(),
        "precheck": precheck_lines,
        "estimate": {"peak_bytes": estimate.peak_bytes, "seconds": estimate.seconds},
        "files": files,
        "versions": package_versions(),
        "platform": platform.platform(),
        "elapsed_s": elapsed,
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    if study.config.outputs.manifest:
        write_json(manifest, folder / MANIFEST_FILE)
        files.append(MANIFEST_FILE)
    preflight.finish_output_folder(folder, parts)  # complete: the chunks are in the tables now
    print(f"wrote {len(files)} files to {folder}/ in {elapsed:.1f} s: " + ", ".join(files))
    if result.chunks_reused:
        print(f"resumed: reused {result.chunks_reused} finished chunks")
    if result.n_diverged:
        print(f"{result.n_diverged} trajectories diverged (see diverged_at / n_diverged in the tables)")
    print("\n".join(_reversal_lines(result)))
    if precheck_lines:
        print("pre-check (before the simulation; precheck table):")
        print("\n".join(f"  {line}" for line in precheck_lines))
    return 0
