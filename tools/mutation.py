"""Mutation testing of dcgame's core modules with mutmut, one module group at a time (not in CI).

    python tools/mutation.py                  # every group of tools/mutation.toml
    python tools/mutation.py model metrics    # some groups
    python tools/mutation.py --list
    python tools/mutation.py preflight --sample 120 --seed 1   # a random sample of the mutants

Each group is run in a scratch copy of the repository (the working tree is never touched): the
copy gets a ``[tool.mutmut]`` section that mutates only the group's modules and runs only its
tests, then ``mutmut run`` and ``mutmut results --all true`` are called there. The script prints,
per group, the mutants by status (killed, survived, timeout, no tests, skipped), the score
(killed + timeout) / (killed + survived + timeout), and the diff of every survivor, and writes the same as
JSON beside the scratch copy.

``--sample N`` (or ``sample = N`` in a group of tools/mutation.toml) runs a uniform random sample of
N of the group's mutants, drawn with ``random.Random(seed)`` from the sorted list of every mutant
mutmut generated: mutmut first generates the mutants and collects which tests cover which
function (``mutmut run`` with a name that matches no mutant), then runs only the sampled names.
The score is then over the sampled mutants, and the report says how many were generated.

Needs mutmut (``pip install -e .[mutation]``). The compiled kernels are excluded (mutmut's
trampolines cannot enter numba-compiled functions); see docs/hardening.md.
"""

from __future__ import annotations

import argparse
import json
import os
import random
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
_IGNORE_ANYWHERE = shutil.ignore_patterns(
    ".git", ".venv", "mutants", "__pycache__", "*.egg-info", ".ruff_cache"
)
_IGNORE_AT_TOP = shutil.ignore_patterns("results*")  # output folders, not src/dcgame/engine/results.py


def IGNORE(folder: str, names: list[str]) -> set[str]:
    """What the scratch copy leaves out: caches everywhere, output folders at the top only."""
    ignored = set(_IGNORE_ANYWHERE(folder, names))
    if Path(folder).resolve() == ROOT:
        ignored |= set(_IGNORE_AT_TOP(folder, names))
    return ignored


def load_groups(path: Path = CONFIG) -> dict[str, dict[str, list[str]]]:
    """The module groups of ``tools/mutation.toml``: name -> {modules, tests[, sample]}."""
    with path.open("rb") as handle:
        groups = tomllib.load(handle)["groups"]
    for name, group in groups.items():
        for key in ("modules", "tests"):
            if not isinstance(group.get(key), list) or not group[key]:
                raise SystemExit(f"{path}: groups.{name}.{key}: expected a non-empty list of paths")
        sample = group.get("sample")
        if sample is not None and (isinstance(sample, bool) or not isinstance(sample, int) or sample < 1):
            raise SystemExit(f"{path}: groups.{name}.sample: expected a positive integer, got {sample!r}")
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
        'do_not_mutate = ["src/dcgame/engine/kernels/*"]',
        f"pytest_add_cli_args_test_selection = {_toml_list(spec['tests'])}",
        'pytest_add_cli_args = ["-p", "no:cacheprovider", "-q"]',
        'also_copy = ["tests", "examples", "pyproject.toml"]',
        "",
    ])  # fmt: skip
    with (dest / "pyproject.toml").open("a", encoding="utf-8") as handle:
        handle.write(section)
    return dest


def _env(dest: Path | None = None) -> dict[str, str]:
    """The environment of mutmut in the scratch copy ``dest``: the mutated sources first on the
    path, for the test process (mutmut does that itself) and for the processes a test starts
    (the runner's kill-and-resume tests run ``dcgame`` in a subprocess, which would otherwise
    import whatever dcgame the virtual environment holds)."""
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    if dest is not None:
        env["PYTHONPATH"] = str(dest / "mutants" / "src")
    env.setdefault("NUMBA_NUM_THREADS", "1")
    return env


def _statuses(dest: Path) -> dict[str, str]:
    """mutant name -> status, from ``mutmut results --all true`` in ``dest``."""
    listing = subprocess.run(["mutmut", "results", "--all", "true"], cwd=dest, env=_env(dest),
                             capture_output=True, text=True).stdout  # fmt: skip
    status: dict[str, str] = {}
    for line in listing.splitlines():
        match = re.match(r"^\s*(\S+):\s*(.+?)\s*$", line)
        if match:
            status[match.group(1)] = match.group(2)
    return status


def sample_names(names: list[str], size: int, seed: int) -> list[str]:
    """``size`` names drawn uniformly without replacement from the sorted ``names`` (all if fewer)."""
    ordered = sorted(names)
    if size >= len(ordered):
        return ordered
    return sorted(random.Random(seed).sample(ordered, size))


def run_group(
    group: str, spec: dict, workdir: Path, children: int, sample: int | None = None, seed: int = 0
) -> dict[str, object]:
    """Run mutmut for one group (all mutants, or a random ``sample`` of them); return counts,
    score, survivors (name and diff), the number generated and sampled, and the time taken."""
    dest = prepare(group, spec, workdir)
    started = time.perf_counter()
    sample = sample or spec.get("sample")
    command = ["mutmut", "run", "--max-children", str(children)]
    generated = None
    # Generate the mutants and collect the test coverage first; the name matches no mutant. Needed
    # for every group: mutmut 3.10's first run after generating records no coverage ("Stopping
    # early, because we could not find any test case for any mutant"), the second one does.
    first = subprocess.run([*command, "no-such-mutant-dcgame"], cwd=dest, env=_env(dest),
                           capture_output=True, text=True)  # fmt: skip
    log = first.stdout + first.stderr
    if sample:
        names = list(_statuses(dest))
        generated = len(names)
        command += sample_names(names, sample, seed)
    run = subprocess.run(command, cwd=dest, env=_env(dest), capture_output=True, text=True)
    (dest / "mutmut-run.log").write_text(log + run.stdout + run.stderr)
    status = {name: value for name, value in _statuses(dest).items() if value != "not checked"}
    counts: dict[str, int] = {}
    for value in status.values():
        counts[value] = counts.get(value, 0) + 1
    survivors = []
    for name, value in status.items():
        if value == "survived":
            diff = subprocess.run(["mutmut", "show", name], cwd=dest, env=_env(dest), capture_output=True,
                                  text=True).stdout  # fmt: skip
            survivors.append({"name": name, "diff": diff})
    killed, survived = counts.get("killed", 0), counts.get("survived", 0)
    timeout = counts.get("timeout", 0)
    scored = killed + survived + timeout
    return {
        "group": group, "modules": spec["modules"], "tests": spec["tests"], "counts": counts,
        "score": (killed + timeout) / scored if scored else None, "survivors": survivors,
        "generated": generated, "sample": sample, "seed": seed if sample else None,
        "seconds": time.perf_counter() - started, "returncode": run.returncode, "folder": str(dest),
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("groups", nargs="*", help="groups of tools/mutation.toml (default: all)")
    parser.add_argument("--list", action="store_true", help="list the groups and exit")
    parser.add_argument("--children", type=int, default=2, help="parallel mutmut workers (default 2)")
    parser.add_argument("--workdir", default=None, help="scratch folder (default: a new temporary one)")
    parser.add_argument("--sample", type=int, default=None, help="run a random sample of N mutants per group")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sample (default 0)")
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
        report = run_group(name, groups[name], workdir, args.children, args.sample, args.seed)
        reports.append(report)
        score = "n/a" if report["score"] is None else f"{100 * report['score']:.1f} %"
        sampled = "" if report["generated"] is None else f" (sample of {report['generated']} generated)"
        took = f"in {report['seconds']:.0f} s ({report['folder']})"
        print(f"{name}: {report['counts']}{sampled} score {score} {took}")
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
