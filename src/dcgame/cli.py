"""Command-line entry point: glue only, no maths.

Each subcommand lives in :mod:`dcgame.commands` as a module with ``add_parser(subparsers)`` and
``run(args) -> int``. Bad input raises :class:`~dcgame.errors.DcgameError`; here it becomes one
line on stderr and exit status 2, and so does an :class:`OSError` the environment caused (disk full,
read-only file system, permissions, a name too long: :func:`dcgame.preflight.environment_error_line`,
naming the path and the cause). Any other exception is a bug: the last-resort handler of
:func:`main` prints one line ("internal error: … — please report, details in LOG") and exits 1,
with the traceback only in the log file (see :func:`dcgame.preflight.write_error_log`). Warnings
raised while a command runs go through :func:`dcgame.preflight.capture_warnings`: the package's
own warnings become one stderr line each, numpy/scipy warnings are recorded for the manifest.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from .errors import DcgameError

__all__ = ["main", "build_parser", "console_main", "OneLineArgumentParser"]

# Subcommand modules under dcgame.commands, in the order shown by --help.
COMMANDS = ["reproduce", "run", "init", "margin", "codesign"]
COMMANDS.append("explore")  # issue 12: the live explorer
COMMANDS.append("remedies")  # issue 11: the remedies study
COMMANDS.append("check")  # issue 29: a component's numpy and compiled paths agree
COMMANDS.append("compile")  # issue 30: compile ahead of use, by stage


class OneLineArgumentParser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line on stderr and exits with status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The full parser with every registered subcommand, or with subcommand ``only`` alone (what
    :func:`main` builds when the command line names one: the other commands' modules, and what
    they import, are then not imported)."""
    from . import __version__

    parser = OneLineArgumentParser(
        prog="dcgame",
        description="Detection-control games under hidden modes: reproduce the paper, study your system.",
    )
    parser.add_argument("--version", action="version", version=f"dcgame {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineArgumentParser)
    subparsers.required = True
    for name in COMMANDS if only is None else [only]:
        module = importlib.import_module(f"dcgame.commands.{name}")
        command_parser = module.add_parser(subparsers)
        command_parser.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status."""
    from . import preflight

    words = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(words[0] if words and words[0] in COMMANDS else None)
    args = parser.parse_args(words)
    prefix = f"dcgame {args.command}"
    out = getattr(args, "out", None)
    out_existed = out is None or os.path.lexists(out)
    try:
        with preflight.capture_warnings(prefix):
            from .commands import load_plugin_option

            load_plugin_option(args)  # --plugin: before the command reads a study
            return int(args._run(args) or 0)
    except DcgameError as exc:
        print(f"{prefix}: error: {exc}", file=sys.stderr)
        if not out_existed:  # a refusal during the run leaves no empty output folder behind
            preflight.remove_if_empty(out)
        return 2
    except KeyboardInterrupt:
        print(f"{prefix}: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:  # the environment (disk full, read-only, permissions, a name too long)
        line = preflight.environment_error_line(exc, out)
        if line is None:
            return _internal_error(prefix, exc, argv, out)
        print(f"{prefix}: error: {line}", file=sys.stderr)
        if not out_existed:
            preflight.remove_if_empty(out)
        return 2
    except Exception as exc:  # last resort: a bug, never a traceback on the terminal
        return _internal_error(prefix, exc, argv, out)


def _internal_error(prefix: str, exc: BaseException, argv: Sequence[str] | None, out: object) -> int:
    """The last-resort line (exit 1); the traceback goes to the log. Never raises itself."""
    from . import preflight

    try:
        log = preflight.write_error_log(exc, argv if argv is not None else sys.argv[1:], out)
        line = preflight.internal_error_line(exc, log)
    except Exception:  # noqa: BLE001 - the handler of last resort must not fail
        line = f"internal error: {type(exc).__name__} — please report"
    print(f"{prefix}: {line}", file=sys.stderr)
    return 1


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())


def console_main() -> int:
    """The ``dcgame`` console script and ``python -m dcgame``: :func:`main`, then the objects the
    command leaves are frozen out of the cyclic garbage collector (:func:`gc.freeze`), so that the
    interpreter's collections at exit do not walk them again (about 0.2 s after a run that loaded
    numba's kernels; 0.1 s after ``--help`` or a usage error, which leave through argparse's
    ``SystemExit``); the operating system frees the process's memory either way."""
    import gc

    try:
        return main()
    finally:
        gc.freeze()
