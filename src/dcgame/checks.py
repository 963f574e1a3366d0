"""Typed readers for plain values, shared by the study-file reader and the Python constructors.

Each raises :class:`~dcgame.errors.DcgameError` with ``"<field>: expected …, got …"``, naming
what it got as a study-file reader would (``the string '7'``, ``an array``, ``a boolean``), so
that a mistake made in Python and the same mistake made in a study file read the same
(:mod:`dcgame.experiment.toml` calls these). numpy scalars are taken as the numbers they are.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from .errors import DcgameError

__all__ = ["type_text", "is_number", "check_number", "check_positive", "check_integer", "numeric_array"]


def type_text(value: Any) -> str:
    """What ``value`` is, in a message: ``the number 2.5``, ``the string 'a'``, ``an array``, …"""
    if isinstance(value, bool | np.bool_):
        return "a boolean"
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, int | float):
        return f"the number {value!r}"
    if isinstance(value, str):
        return f"the string {value!r}"
    if isinstance(value, list | tuple | np.ndarray):
        return "an array"
    if isinstance(value, Mapping):
        return "a table"
    return type(value).__name__


def is_number(value: Any) -> bool:
    """An int or a float (numpy's included), not a boolean."""
    numeric = isinstance(value, int | float | np.integer | np.floating)
    return numeric and not isinstance(value, bool | np.bool_)


def check_number(name: str, value: Any) -> float:
    """A finite number."""
    if not is_number(value):
        raise DcgameError(f"{name}: expected a number, got {type_text(value)}")
    number = float(value)
    if not math.isfinite(number):
        raise DcgameError(f"{name}: expected a finite number, got {value}")
    return number


def check_positive(name: str, value: Any) -> float:
    """A finite number > 0."""
    number = check_number(name, value)
    if number <= 0:
        raise DcgameError(f"{name}: expected a value > 0, got {value}")
    return number


def check_integer(
    name: str, value: Any, *, minimum: int | None = None, maximum: int | None = None, what: str = "an integer"
) -> int:
    """An integer (an integral float such as 3.0 counts) within [minimum, maximum]."""
    if isinstance(value, np.generic) and not isinstance(value, np.bool_):
        value = value.item()
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if not isinstance(value, int) or isinstance(value, bool):
        raise DcgameError(f"{name}: expected {what}, got {type_text(value)}")
    if minimum is not None and value < minimum:
        raise DcgameError(f"{name}: expected {what}, got {value}")
    if maximum is not None and value > maximum:
        raise DcgameError(f"{name}: expected {what} of at most {maximum}, got {value}")
    return value


def numeric_array(name: str, value: Any) -> np.ndarray:
    """A nested list of numbers (or a numeric numpy array) → a finite float array, with messages
    for ragged rows and non-numbers."""

    def shape_of(item: Any, where: str) -> tuple[int, ...]:
        if is_number(item):
            return ()
        if isinstance(item, np.ndarray) and item.dtype.kind in "iuf":
            return item.shape
        if isinstance(item, list | tuple | np.ndarray):
            if not len(item):
                return (0,)
            shapes = [shape_of(x, where) for x in item]
            if any(s != shapes[0] for s in shapes):
                raise DcgameError(f"{where}: rows have different lengths")
            return (len(item), *shapes[0])
        raise DcgameError(f"{where}: expected numbers, got {type_text(item)}")

    shape_of(value, name)
    array = np.array(value, dtype=float)
    if not np.all(np.isfinite(array)):
        raise DcgameError(f"{name}: contains non-finite values (nan or inf)")
    return array
