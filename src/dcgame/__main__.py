"""``python -m dcgame``: the same entry point as the ``dcgame`` console script."""

from .cli import main

raise SystemExit(main())
