"""``dcgame run STUDY.toml --out DIR``: run a study file and write its tables, figures and manifest.

The study is read and validated completely before anything is written: a bad file gives one
line on stderr naming the field, exit status 2, and no output folder. Then the output folder is
checked, the study runs (progress on stderr), and the files are written atomically:
``<part>_<table>.csv`` (or ``.parquet``), ``figure_<part>.png``/``.pdf`` and, last,
``manifest.json`` (removed first, so a folder holding a manifest holds a complete run).
``examples/paper.toml`` gives exactly the files of ``dcgame reproduce``.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path
from typing import Any

from .. import preflight
from ..io import package_versions, prepare_output_dir, write_csv, write_json, write_parquet
from ..study import Study, StudyResult

__all__ = ["add_parser", "run", "run_study", "write_outputs"]

MANIFEST_FILE = "manifest.json"


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``dcgame run``."""
    parser = subparsers.add_parser(
        "run",
        help="run a study of your own system from a TOML study file",
        description=(
            "Run the study described by STUDY (a TOML file; start from `dcgame init`) and write its "
            "tables (<part>_<table>.csv), figures (figure_<part>.png/.pdf) and manifest.json to DIR. "
            "The file is validated first: errors name the field and nothing is written."
        ),
    )
    parser.add_argument("study", metavar="STUDY.toml", help="the study file")
    parser.add_argument("--out", default="results", metavar="DIR",
                        help="output folder, created if missing (default: results)")  # fmt: skip
    parser.add_argument("--no-figures", action="store_true", help="write tables and manifest only")
    parser.add_argument("--check", action="store_true",
                        help="validate the study file, describe it, and write nothing")  # fmt: skip
    return parser


def _progress_bar(total: int, enabled: bool) -> Any:
    from tqdm.auto import tqdm

    return tqdm(total=total, unit="scenario", desc="dcgame run", file=sys.stderr, disable=not enabled,
                dynamic_ncols=True, leave=False)  # fmt: skip


def run_study(study: Study, *, progress: bool = True) -> StudyResult:
    """Run ``study`` with a progress bar (scenario batches finished) on stderr."""
    total = sum(len(p.scenarios) for p in study.config.parts)
    bar = _progress_bar(total, progress)
    try:
        return study.run(progress=bar.update)
    finally:
        bar.close()


def write_outputs(result: StudyResult, folder: Path, *, figures: bool = True) -> list[str]:
    """Write the tables and figures of ``result`` into ``folder`` (atomically); return the file names."""
    cfg = result.study.config
    files = []
    for name, frame in result.tables.items():
        if cfg.outputs.format == "parquet":
            write_parquet(frame, folder / f"{name}.parquet")
            files.append(f"{name}.parquet")
        else:
            write_csv(frame, folder / f"{name}.csv")
            files.append(f"{name}.csv")
    for part in cfg.parts:
        # The large tables in full (every column, every switch) beside the CSVs, as reproduce does.
        if "runs" in part.tables and cfg.outputs.format != "parquet":
            part_result = result.parts[part.name]
            for kind, frame in (("runs", part_result.runs), ("delays", part_result.delays)):
                write_parquet(frame.reset_index(drop=True), folder / f"{part.name}_{kind}.parquet")
                files.append(f"{part.name}_{kind}.parquet")
    if figures and cfg.outputs.figures:
        from ..plotting import figure_part1, figure_part2, save_figure

        for part in cfg.parts:
            part_result = result.parts[part.name]
            if part.figure == "costs":
                fig = figure_part1(part_result.table("costs", "paper"), part_result.table("delays", "paper"))
            elif part.figure == "summary":
                fig = figure_part2(part_result.table("summary", "extended"))
            else:
                continue
            files += save_figure(fig, folder, f"figure_{part.name}")
    return files


def _reversal_lines(result: StudyResult) -> list[str]:
    from ..studies.paper import reversal_report

    cfg = result.study.config
    fixed = [s.name for s in cfg.scenarios if s.schedule.kind == "fixed"]
    lines = []
    for part in cfg.parts:
        reference = next((name for name in fixed if name in part.scenarios), None)
        if reference is None or len(part.scenarios) < 2:
            continue
        part_result = result.parts[part.name]
        if len(part.seeds) == 1:
            table, value, what = part_result.table("costs", "paper"), "relative_cost_pct", "relative cost"
        else:
            table, value, what = part_result.table("summary"), "cost_median", "median relative cost"
        lines.append(f"part {part.name} ({len(part.seeds)} seed(s), {what} vs {reference}):")
        others = [s for s in part.scenarios if s not in fixed]
        report = reversal_report(table, value=value, fixed=reference, baseline_r_s=cfg.baseline_r_s,
                                 scenarios=others)  # fmt: skip
        lines += [f"  {line}" for line in report]
    return lines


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
        print(f"estimate: {estimate.describe()}")
        print("study file is valid")
        return 0
    folder = prepare_output_dir(args.out)
    (folder / MANIFEST_FILE).unlink(missing_ok=True)
    result = run_study(study)
    files = write_outputs(result, folder, figures=not args.no_figures)
    elapsed = time.perf_counter() - started
    manifest = {
        "command": ["dcgame", "run", str(args.study), "--out", str(args.out)]
        + (["--no-figures"] if args.no_figures else []),
        "study_file": str(Path(args.study).resolve()),
        "study": study.config.source,
        "resolved": study.to_manifest(),
        "n_diverged": result.n_diverged,
        "numerical_warnings": preflight.recorded_warnings(),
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
    print(f"wrote {len(files)} files to {folder}/ in {elapsed:.1f} s: " + ", ".join(files))
    if result.n_diverged:
        print(f"{result.n_diverged} trajectories diverged (see diverged_at / n_diverged in the tables)")
    print("\n".join(_reversal_lines(result)))
    return 0
