"""Mode schedules θ_k: fixed, periodic, explicit switch times.

A schedule is a small frozen object that produces the mode sequence θ_0..θ_{T-1} on demand.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .errors import DcgameError

__all__ = ["Schedule", "FixedSchedule", "PeriodicSchedule", "SwitchTimesSchedule", "switch_times"]


class Schedule:
    """Base class: ``modes(T)`` returns θ_0..θ_{T-1} as an int array (T,)."""

    kind: str = ""

    def modes(self, horizon: int) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def period(self) -> int | None:
        """H for periodic schedules, else None."""
        return None

    def max_mode(self) -> int:
        """The largest mode index the schedule can visit."""
        raise NotImplementedError  # pragma: no cover - abstract


@dataclass(frozen=True)
class FixedSchedule(Schedule):
    """θ_k = ``mode`` for every k."""

    mode: int = 0
    kind = "fixed"

    def __post_init__(self) -> None:
        if int(self.mode) != self.mode or self.mode < 0:
            raise DcgameError(f"schedule.mode: expected a mode index >= 0, got {self.mode}")

    def modes(self, horizon: int) -> np.ndarray:
        return np.full(horizon, self.mode, dtype=np.int64)

    def max_mode(self) -> int:
        return int(self.mode)


@dataclass(frozen=True)
class PeriodicSchedule(Schedule):
    """θ_k = cycle[⌊k/H⌋ mod len(cycle)]; the paper's θ_k = ⌊k/H⌋ mod 2 is cycle (0, 1)."""

    H: int
    cycle: tuple[int, ...] = (0, 1)
    kind = "periodic"

    def __post_init__(self) -> None:
        if int(self.H) != self.H or self.H <= 0:
            raise DcgameError(f"schedule.H: expected a positive integer, got {self.H}")
        if len(self.cycle) < 1 or any(int(c) != c or c < 0 for c in self.cycle):
            raise DcgameError(f"schedule.cycle: expected mode indices >= 0, got {self.cycle}")

    @property
    def period(self) -> int:
        return int(self.H)

    def modes(self, horizon: int) -> np.ndarray:
        cycle = np.asarray(self.cycle, dtype=np.int64)
        return cycle[(np.arange(horizon) // self.H) % len(cycle)]

    def max_mode(self) -> int:
        return int(max(self.cycle))


@dataclass(frozen=True)
class SwitchTimesSchedule(Schedule):
    """θ_k = modes[j] for times[j-1] ≤ k < times[j]: ``initial`` before the first switch.

    Parameters
    ----------
    times : sequence of int
        Strictly increasing switch times k_s ≥ 1.
    modes : sequence of int
        The mode entered at each switch time (same length as ``times``).
    initial : int
        θ_0.
    """

    times: tuple[int, ...]
    modes_after: tuple[int, ...]
    initial: int = 0
    kind = "switch_times"

    def __post_init__(self) -> None:
        times = tuple(int(t) for t in self.times)
        if len(times) != len(self.modes_after):
            raise DcgameError("schedule.modes: expected one mode per switch time")
        if any(t < 1 for t in times) or any(b <= a for a, b in zip(times, times[1:])):
            raise DcgameError(f"schedule.times: expected strictly increasing times >= 1, got {list(times)}")
        if any(int(m) != m or m < 0 for m in (*self.modes_after, self.initial)):
            raise DcgameError("schedule.modes: expected mode indices >= 0")

    def modes(self, horizon: int) -> np.ndarray:
        theta = np.full(horizon, self.initial, dtype=np.int64)
        for t, mode in zip(self.times, self.modes_after):
            theta[t:] = mode
        return theta

    def max_mode(self) -> int:
        return int(max((*self.modes_after, self.initial)))


def switch_times(modes: Sequence[int] | np.ndarray) -> np.ndarray:
    """The k_s ≥ 1 with θ_{k_s} ≠ θ_{k_s − 1}, for a mode sequence (T,)."""
    theta = np.asarray(modes)
    return np.flatnonzero(theta[1:] != theta[:-1]) + 1
