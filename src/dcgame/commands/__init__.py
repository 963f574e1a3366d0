"""CLI subcommands: one module each, with ``add_parser(subparsers)`` and ``run(args) -> int``.

A command that reads study files takes ``--plugin`` (:func:`add_plugin_option`);
:func:`dcgame.cli.main` loads the plug-ins it names before the command runs (:func:`load_plugin_option`).
"""

from __future__ import annotations

import argparse
from typing import Any

__all__ = ["add_plugin_option", "load_plugin_option", "plugin_arguments"]


def add_plugin_option(parser: argparse.ArgumentParser) -> None:
    """``--plugin MODULE`` (repeatable): a module name or a ``.py`` path defining components."""
    parser.add_argument("--plugin", action="append", default=[], metavar="MODULE",
                        help="load components from a module (a name importable from the current folder, "
                             "or a path to a .py file) before reading the study; repeatable")  # fmt: skip


def load_plugin_option(args: Any) -> None:
    """Import the plug-ins of ``--plugin`` (from the current directory); one line if one is bad."""
    refs = getattr(args, "plugin", None) or []
    if refs:
        from ..components.plugins import load_plugin

        for ref in refs:
            load_plugin(ref)


def plugin_arguments(args: Any) -> list[str]:
    """The ``--plugin`` words of the command line (for manifests and resume hints)."""
    return [word for ref in getattr(args, "plugin", None) or [] for word in ("--plugin", ref)]
