"""Mutation testing of dcgame's core modules with mutmut, one module group at a time (not in CI).

    python tools/mutation.py                  # every group of tools/mutation.toml
    python tools/mutation.py model metrics    # some groups
    python tools/mutation.py --list

Each group is run in a scratch copy of the repository (the working tree is never touched): the
copy gets a ``[tool.mutmut]`` section that mutates only the group's modules and runs only its
tests, then ``mutmut run`` and ``mutmut results --all true`` are called there. The script prints,
per group, the mutants by status (killed, survived, timeout, no tests, skipped), the score
killed / (killed + survived + timeout), and the diff of every survivor, and writes the same as
JSON beside the scratch copy.

Needs mutmut (``pip install -e .[mutation]``). The compiled kernels are excluded (mutmut's
trampolines cannot enter numba-compiled functions); see docs/hardening.md.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "tools" / "mutation.toml"
IGNORE = shutil.ignore_patterns(
    ".git", ".venv", "mutants", "__pycache__", "*.egg-info", "results*", ".ruff_cache"
)


def load_groups(path: Path = CONFIG) -> dict[str, dict[str, list[str]]]:
    """The module groups of ``tools/mutation.toml``: name -> {modules, tests}."""
    with path.open("rb") as handle:
        groups = tomllib.load(handle)["groups"]
    for name, group in groups.items():
        for key in ("modules", "tests"):
            if not isinstance(group.get(key), list) or not group[key]:
                raise SystemExit(f"{path}: groups.{name}.{key}: expected a non-empty list of paths")
    return groups


def _toml_list(items: list[str]) -> str:
    return "[" + ", ".join(json.dumps(item) for item in items) + "]"


def prepare(group: str, spec: dict[str, list[str]], workdir: Path) -> Path:
    """A scratch copy of the repository configured to mutate ``spec['modules']`` only."""
    dest = workdir / group
    shutil.copytree(ROOT, dest, ignore=IGNORE)
    section = "\n".join([
        "", "[tool.mutmut]",
        'source_paths = ["src/dcgame"]',
        f"only_mutate = {_toml_list(spec['modules'])}",
        'do_not_mutate = ["src/dcgame/kernel.py", "src/dcgame/kernel_lanes.py"]',
        f"pytest_add_cli_args_test_selection = {_toml_list(spec['tests'])}",
        'pytest_add_cli_args = ["-p", "no:cacheprovider", "-q"]',
        'also_copy = ["tests", "examples", "pyproject.toml"]',
        "",
    ])  # fmt: skip
    with (dest / "pyproject.toml").open("a", encoding="utf-8") as handle:
        handle.write(section)
    return dest


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)  # mutmut puts its mutated copy first on the path itself
    env.setdefault("NUMBA_NUM_THREADS", "1")
    return env


def run_group(group: str, spec: dict[str, list[str]], workdir: Path, children: int) -> dict[str, object]:
    """Run mutmut for one group; return counts, score, survivors (name and diff) and the time taken."""
    dest = prepare(group, spec, workdir)
    started = time.perf_counter()
    run = subprocess.run(["mutmut", "run", "--max-children", str(children)], cwd=dest, env=_env(),
                         capture_output=True, text=True)  # fmt: skip
    (dest / "mutmut-run.log").write_text(run.stdout + run.stderr)
    listing = subprocess.run(["mutmut", "results", "--all", "true"], cwd=dest, env=_env(),
                             capture_output=True, text=True).stdout  # fmt: skip
    status: dict[str, str] = {}
    for line in listing.splitlines():
        match = re.match(r"^\s*(\S+):\s*(.+?)\s*$", line)
        if match:
            status[match.group(1)] = match.group(2)
    counts: dict[str, int] = {}
    for value in status.values():
        counts[value] = counts.get(value, 0) + 1
    survivors = []
    for name, value in status.items():
        if value == "survived":
            diff = subprocess.run(["mutmut", "show", name], cwd=dest, env=_env(), capture_output=True,
                                  text=True).stdout  # fmt: skip
            survivors.append({"name": name, "diff": diff})
    killed, survived = counts.get("killed", 0), counts.get("survived", 0)
    timeout = counts.get("timeout", 0)
    scored = killed + survived + timeout
    return {
        "group": group, "modules": spec["modules"], "tests": spec["tests"], "counts": counts,
        "score": (killed + timeout) / scored if scored else None, "survivors": survivors,
        "seconds": time.perf_counter() - started, "returncode": run.returncode, "folder": str(dest),
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("groups", nargs="*", help="groups of tools/mutation.toml (default: all)")
    parser.add_argument("--list", action="store_true", help="list the groups and exit")
    parser.add_argument("--children", type=int, default=2, help="parallel mutmut workers (default 2)")
    parser.add_argument("--workdir", default=None, help="scratch folder (default: a new temporary one)")
    args = parser.parse_args(argv)
    groups = load_groups()
    if args.list:
        for name, spec in groups.items():
            print(f"{name}: {', '.join(spec['modules'])} <- {', '.join(spec['tests'])}")
        return 0
    if shutil.which("mutmut") is None:
        print("mutmut is not installed: pip install -e .[mutation]", file=sys.stderr)
        return 2
    chosen = args.groups or list(groups)
    unknown = [g for g in chosen if g not in groups]
    if unknown:
        print(f"unknown group(s) {', '.join(unknown)}; groups: {', '.join(groups)}", file=sys.stderr)
        return 2
    workdir = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix="dcgame-mutation-"))
    workdir.mkdir(parents=True, exist_ok=True)
    reports = []
    for name in chosen:
        report = run_group(name, groups[name], workdir, args.children)
        reports.append(report)
        score = "n/a" if report["score"] is None else f"{100 * report['score']:.1f} %"
        print(f"{name}: {report['counts']} score {score} in {report['seconds']:.0f} s ({report['folder']})")
        for survivor in report["survivors"]:
            print(
                f"  survived {survivor['name']}\n"
                + "\n".join(f"    {line}" for line in survivor["diff"].splitlines())
            )
        (workdir / "mutation-report.json").write_text(json.dumps(reports, indent=2))
    print(f"report: {workdir / 'mutation-report.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
