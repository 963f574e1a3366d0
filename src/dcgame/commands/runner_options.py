"""The options every running command shares (``--workers``, ``--chunk-size``, ``--scheduler``),
their one check, and the line that says how to resume. Translation only: the runner validates."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from ..errors import DcgameError
from ..experiment.api import CAMPAIGN_SUFFIX
from ..experiment.runner import DEFAULT_CHUNK_SIZE, CampaignInterrupted, check_scheduler

__all__ = ["int_at_least", "positive_int", "add_runner_options", "check_runner_options", "runner_command",
           "resume_hint", "announce"]  # fmt: skip


def int_at_least(minimum: int, what: str) -> Callable[[str], int]:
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


positive_int = int_at_least(1, "a positive integer")


def add_runner_options(parser: argparse.ArgumentParser) -> None:
    """``--workers``, ``--chunk-size`` and ``--scheduler`` (they never change a number)."""
    parser.add_argument("--workers", type=positive_int, default=1, metavar="N",
                        help="local worker processes (default: 1, in this process)")  # fmt: skip
    parser.add_argument("--chunk-size", type=positive_int, default=DEFAULT_CHUNK_SIZE, metavar="N",
                        help=f"seeds per chunk; finished chunks survive an interruption in "
                             f"OUT/<part>{CAMPAIGN_SUFFIX}/ and a rerun of the same command resumes "
                             f"(default: {DEFAULT_CHUNK_SIZE})")  # fmt: skip
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="run the chunks on an existing Dask cluster (tcp://host:8786)")  # fmt: skip


def check_runner_options(args: argparse.Namespace) -> None:
    """Refuse ``--workers`` with ``--scheduler`` and an unreachable scheduler, before any work."""
    if args.scheduler is not None and args.workers != 1:
        raise DcgameError("--workers: the Dask cluster decides the workers; do not combine with --scheduler")
    if args.scheduler is not None and not args.scheduler.strip():
        raise DcgameError("--scheduler: expected a Dask scheduler address such as tcp://127.0.0.1:8786")
    if args.scheduler is not None:
        check_scheduler(args.scheduler)


def runner_command(args: argparse.Namespace) -> list[str]:
    """The runner options of a command line, only where not the default."""
    line = ["--workers", str(args.workers)] if args.workers != 1 else []
    line += ["--chunk-size", str(args.chunk_size)] if args.chunk_size != DEFAULT_CHUNK_SIZE else []
    return line + (["--scheduler", args.scheduler] if args.scheduler else [])


def resume_hint(command: Sequence[str], folder: Path, exc: KeyboardInterrupt) -> str:
    """The line printed on Ctrl-C: what is kept and how to resume."""
    again = f"run `{' '.join(command)}` again to resume"
    if isinstance(exc, CampaignInterrupted):
        kept = f"{exc.chunks_done} of {exc.n_chunks} chunks of this part"
        return f"interrupted: {kept} are kept under {folder}/; {again}"
    return f"interrupted: the chunks finished so far are kept under {folder}/; {again}"


def announce(line: str) -> None:
    """One notice on stderr that a progress bar on the same stream does not overwrite."""
    from tqdm.auto import tqdm

    tqdm.write(line, file=sys.stderr)
