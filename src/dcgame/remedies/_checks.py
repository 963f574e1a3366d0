"""Field validators shared by the remedies' parameter dataclasses (one-line DcgameError messages)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..errors import DcgameError

__all__ = ["nonnegative", "positive", "positive_int", "choice"]


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise DcgameError(f"{name}: expected a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise DcgameError(f"{name}: expected a finite number, got {value!r}")
    return number


def nonnegative(name: str, value: Any) -> float:
    """``value`` as a float ≥ 0, else DcgameError naming ``name``."""
    number = _number(name, value)
    if number < 0:
        raise DcgameError(f"{name}: expected a non-negative number, got {value!r}")
    return number


def positive(name: str, value: Any) -> float:
    """``value`` as a float > 0, else DcgameError naming ``name``."""
    number = _number(name, value)
    if number <= 0:
        raise DcgameError(f"{name}: expected a positive number, got {value!r}")
    return number


def positive_int(name: str, value: Any) -> int:
    """``value`` as an int ≥ 1, else DcgameError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise DcgameError(f"{name}: expected a positive integer, got {value!r}")
    return int(value)


def choice(name: str, value: Any, options: tuple[str, ...]) -> str:
    """``value`` if it is one of ``options``, else DcgameError naming ``name``."""
    if value not in options:
        raise DcgameError(f"{name}: expected one of {', '.join(options)}, got {value!r}")
    return str(value)
