"""``dcgame explore``: serve the live explorer (a local web page over the engine) and wait.

Glue only: the views are computed by :mod:`dcgame.explore.compute`, served by
:mod:`dcgame.explore.server`. Binds to loopback by default; everything the page needs (script,
style, the vendored uPlot) is package data, so it works offline.
"""

from __future__ import annotations

import argparse
import sys
import threading
from typing import Any

from ..errors import DcgameError
from . import add_plugin_option

__all__ = ["add_parser", "run"]


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port number from 0 to 65535, got {text!r}")
    return value


DEFAULT_CACHE_MB = 256  # dcgame.explore.compute.DEFAULT_RUN_CACHE_BYTES


def _megabytes(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 1 <= value <= 1 << 20:
        raise argparse.ArgumentTypeError(f"expected a number of megabytes from 1 to 1048576, got {text!r}")
    return value


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``dcgame explore``."""
    parser = subparsers.add_parser(
        "explore",
        help="serve a live explorer in the browser: move beta, H, seeds, r_s; the Monte Carlo redraws",
        description=(
            "Serve a local web page that recomputes the paired Monte Carlo (fixed mode against a "
            "switching schedule) through the engine whenever a control moves, and shows the command "
            "line that reproduces the view. Without --study: the paper's plant (Section IV)."
        ),
    )
    parser.add_argument("--study", default=None, metavar="FILE",
                        help="explore the plant, detector and schedules of this study file")  # fmt: skip
    add_plugin_option(parser)
    parser.add_argument(
        "--host", default="127.0.0.1", help="interface to bind (default: 127.0.0.1, loopback)"
    )
    parser.add_argument("--port", type=_port, default=8765, help="port (default: 8765; 0: any free port)")
    parser.add_argument("--open", action="store_true", help="open the page in the default web browser")
    parser.add_argument("--no-warmup", action="store_true",
                        help="do not compile the engine before the first request")  # fmt: skip
    parser.add_argument("--no-prefetch", action="store_true",
                        help="do not compute the views one slider step away while idle")  # fmt: skip
    parser.add_argument("--cache-mb", type=_megabytes, default=DEFAULT_CACHE_MB, metavar="MB",
                        help=f"memory for finished chunks (and an eighth more for finished views) "
                             f"(default: {DEFAULT_CACHE_MB})")  # fmt: skip
    parser.add_argument("--allow-host", action="append", default=[], metavar="NAME",
                        help="a host name the page may be reached by besides loopback names, IP "
                             "addresses and this machine's name (repeatable)")  # fmt: skip
    parser.add_argument("--verbose", action="store_true", help="log every request on stderr")
    return parser


def run(args: argparse.Namespace) -> int:
    """Entry point of ``dcgame explore``; serves until Ctrl-C."""
    from ..explore.compute import paper_base, study_base
    from ..explore.server import ExplorerServer, is_loopback

    if not args.host.strip():
        raise DcgameError("--host: expected an interface address such as 127.0.0.1")
    base = study_base(args.study) if args.study else paper_base()
    server = ExplorerServer(base, args.host, args.port, verbose=args.verbose,
                            prefetch=not args.no_prefetch, cache_bytes=args.cache_mb * 2**20,
                            allow_hosts=tuple(args.allow_host))  # fmt: skip
    if not is_loopback(args.host):
        print(f"dcgame explore: warning: listening on {args.host}, not loopback: anyone who can reach "
              "this machine can use the page", file=sys.stderr)  # fmt: skip
    if not args.no_warmup:
        # Compile in the background: the page loads at once and its first view waits for it.
        threading.Thread(target=server.warm_up, name="explore-warmup", daemon=True).start()
    print(f"dcgame explore: serving {server.url} (Ctrl-C to stop)", flush=True)
    if args.open:
        import webbrowser

        webbrowser.open(server.url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        print("dcgame explore: stopped", file=sys.stderr)
    finally:
        server.httpd.server_close()
    return 0
