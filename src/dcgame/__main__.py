"""``python -m dcgame``: the same entry point as the ``dcgame`` console script."""

from .cli import console_main

raise SystemExit(console_main())
