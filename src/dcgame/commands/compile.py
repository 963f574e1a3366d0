"""``dcgame compile [STUDY.toml ...]``: compile ahead of use, by stage, with estimates and timings.

Compiles, in each layout (``--kernel``, default both), the C callables every exact kernel calls by
symbol and then the kernels of the paper's default components (exact and with the gain table) and
of each study file given, through the runner's warm-up (:func:`dcgame.engine.compilation.
compile_installation`). Each stage prints its estimate before it starts and its measured time
after; the last line sums them up. What is compiled stays in the user's cache folder
(:func:`dcgame.engine.compilation.cache_root`, ``$DCGAME_CACHE_DIR`` to move it) and later runs
load it. A stage already compiled costs a look at the cache.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from typing import Any

__all__ = ["add_parser", "run", "default_combinations"]


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``dcgame compile``."""
    parser = subparsers.add_parser(
        "compile",
        help="compile the kernels ahead of use (once per installation)",
        description=(
            "Compile the C callables and the kernels of the paper's components (exact and gain table) "
            "and of any study files given, in both layouts, into the user's cache folder "
            "($DCGAME_CACHE_DIR to move it); each stage prints its estimate and its measured time."
        ),
    )
    parser.add_argument(
        "studies", nargs="*", metavar="STUDY.toml", help="study files whose kernels to compile too"
    )
    parser.add_argument("--kernel", choices=("both", "scalar", "lanes"), default="both",
                        help="the layouts to compile (default both)")  # fmt: skip
    return parser


def default_combinations() -> list[tuple[str, Any]]:
    """(label, sweep) of the paper's default components, exact and with the gain table."""
    from ..studies.paper import part2_sweep

    exact = dataclasses.replace(part2_sweep(1), seeds=(1018,))
    return [("paper (exact)", exact), ("paper (gain table)", dataclasses.replace(exact, gain_table=(16, 8)))]


def run(args: argparse.Namespace) -> int:
    from ..engine import compilation
    from ..experiment.api import Study

    combinations = default_combinations()
    for path in args.studies:
        config = Study.from_toml(path).config
        for part in config.parts:
            combinations.append((f"{path} [{part}]", config.sweep(part)))
    layouts = ("scalar", "lanes") if args.kernel == "both" else (args.kernel,)

    def say(line: str) -> None:
        print(f"dcgame compile: {line}", file=sys.stderr, flush=True)

    say(f"cache folder {compilation.cache_root()}")
    begin = time.perf_counter()
    records = compilation.compile_installation(combinations, layouts, say=say)
    total = time.perf_counter() - begin
    estimated = sum(r["estimate_s"] for r in records)
    cold = [r for r in records if r["cold"]]
    if cold:
        print(f"compiled {len(cold)} stage(s) in {total:.1f} s (estimated {estimated:.0f} s)")
    else:
        print(f"nothing to compile: every kernel is cached ({total:.1f} s)")
    return 0
