"""``dcgame init [PATH]``: write a commented study-file template to start from."""

from __future__ import annotations

import argparse
import sys
from importlib import resources
from pathlib import Path
from typing import Any

from ..errors import DcgameError
from ..io import atomic_open

__all__ = ["add_parser", "run", "template_text"]


def template_text() -> str:
    """The packaged template ``dcgame/templates/study_template.toml``."""
    return resources.files("dcgame").joinpath("templates/study_template.toml").read_text(encoding="utf-8")


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``dcgame init``."""
    parser = subparsers.add_parser(
        "init",
        help="write a commented study-file template (then edit it and `dcgame run` it)",
        description=(
            "Write a commented, runnable study-file template to PATH (default study.toml; '-' for stdout)."
        ),
    )
    parser.add_argument("path", nargs="?", default="study.toml", metavar="PATH", help="file to write")
    parser.add_argument("--force", action="store_true", help="overwrite PATH if it exists")
    return parser


def run(args: argparse.Namespace) -> int:
    """Entry point of ``dcgame init``."""
    text = template_text()
    if args.path == "-":
        sys.stdout.write(text)
        return 0
    path = Path(args.path)
    if path.is_dir():
        raise DcgameError(f"{path}: is a folder, expected a file name such as {path / 'study.toml'}")
    if path.exists() and not args.force:
        raise DcgameError(f"{path}: already exists (use --force to overwrite)")
    if not path.parent.is_dir():
        raise DcgameError(f"{path}: folder {str(path.parent)!r} does not exist")
    try:
        with atomic_open(path, "w", encoding="utf-8") as handle:
            handle.write(text)
    except OSError as exc:
        raise DcgameError(f"{path}: cannot write ({exc.strerror})") from None
    print(f"wrote {path}: edit it, then run `dcgame run {path} --out results`")
    return 0
