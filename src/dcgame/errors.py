"""The package's one exception type for bad input."""

from __future__ import annotations


class DcgameError(ValueError):
    """Bad input to dcgame: the message names the field and what is wrong.

    The CLI turns it into one line on stderr and exit status 2.
    """
