"""Mode schedules θ_k: fixed, periodic, explicit switch times, Markov chain.

A schedule is a small frozen object that produces the mode sequence θ_0..θ_{T-1} on demand.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .checks import check_integer, is_number
from .errors import DcgameError


def _is_index(value: object, minimum: int = 0) -> bool:
    """An integral number (an int, a numpy integer, an integral float) of at least ``minimum``;
    never raises, so that a string or an array gets the schedule's own message."""
    return is_number(value) and float(value).is_integer() and value >= minimum


def _indices(values: object, minimum: int = 0) -> bool:
    """A sequence (not a string) of :func:`_is_index` values."""
    return isinstance(values, Sequence | np.ndarray) and not isinstance(values, str) and all(
        _is_index(v, minimum) for v in values
    )

__all__ = [
    "Schedule",
    "FixedSchedule",
    "PeriodicSchedule",
    "SwitchTimesSchedule",
    "MarkovSchedule",
    "check_transition_matrix",
    "switch_times",
]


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

    def modes_block(self, start: int, stop: int) -> np.ndarray:
        """θ_start..θ_{stop-1}, for engines that stream long horizons block by block.

        The default builds θ_0..θ_{stop-1}; schedules with a closed form override it so that
        memory does not grow with the horizon.
        """
        return self.modes(stop)[start:stop]

    def count_switches(self, horizon: int) -> int:
        """Number of k in 1..T-1 with θ_k ≠ θ_{k-1}."""
        theta = self.modes(horizon)
        return int(np.count_nonzero(theta[1:] != theta[:-1]))


@dataclass(frozen=True)
class FixedSchedule(Schedule):
    """θ_k = ``mode`` for every k."""

    mode: int = 0
    kind = "fixed"

    def __post_init__(self) -> None:
        if not _is_index(self.mode):
            raise DcgameError(f"schedule.mode: expected a mode index >= 0, got {self.mode!r}")

    def modes(self, horizon: int) -> np.ndarray:
        return np.full(horizon, self.mode, dtype=np.int64)

    def modes_block(self, start: int, stop: int) -> np.ndarray:
        return np.full(stop - start, self.mode, dtype=np.int64)

    def count_switches(self, horizon: int) -> int:
        return 0

    def max_mode(self) -> int:
        return int(self.mode)


@dataclass(frozen=True)
class PeriodicSchedule(Schedule):
    """θ_k = cycle[⌊k/H⌋ mod len(cycle)]; the paper's θ_k = ⌊k/H⌋ mod 2 is cycle (0, 1)."""

    H: int
    cycle: tuple[int, ...] = (0, 1)
    kind = "periodic"

    def __post_init__(self) -> None:
        check_integer("schedule.H", self.H, minimum=1, what="a positive integer")  # as a study file's H
        if not _indices(self.cycle) or len(self.cycle) < 1:
            raise DcgameError(f"schedule.cycle: expected mode indices >= 0, got {self.cycle!r}")

    @property
    def period(self) -> int:
        return int(self.H)

    def modes(self, horizon: int) -> np.ndarray:
        return self.modes_block(0, horizon)

    def modes_block(self, start: int, stop: int) -> np.ndarray:
        cycle = np.asarray(self.cycle, dtype=np.int64)
        return cycle[(np.arange(start, stop) // self.H) % len(cycle)]

    def count_switches(self, horizon: int) -> int:
        cycle = np.asarray(self.cycle, dtype=np.int64)
        changes = cycle != np.roll(cycle, 1)  # entering cycle slot j changes the mode
        slots = np.arange(1, (horizon - 1) // self.H + 1)  # the boundaries j·H < T, j ≥ 1
        return int(np.count_nonzero(changes[slots % len(cycle)]))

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
    modes_after: tuple[int, ...] = field(metadata={"toml": "modes"})  # the study-file key
    initial: int = 0
    kind = "switch_times"

    def __post_init__(self) -> None:
        if not _indices(self.times, 1):
            shown = list(self.times) if isinstance(self.times, Sequence | np.ndarray) else self.times
            raise DcgameError(f"schedule.times: expected strictly increasing times >= 1, got {shown!r}")
        if not _indices(self.modes_after) or not _is_index(self.initial):
            raise DcgameError("schedule.modes: expected mode indices >= 0")
        times = tuple(int(t) for t in self.times)
        if len(times) != len(self.modes_after):
            raise DcgameError("schedule.modes: expected one mode per switch time")
        if any(b <= a for a, b in zip(times, times[1:])):
            raise DcgameError(f"schedule.times: expected strictly increasing times >= 1, got {list(times)}")

    def modes(self, horizon: int) -> np.ndarray:
        theta = np.full(horizon, self.initial, dtype=np.int64)
        for t, mode in zip(self.times, self.modes_after):
            theta[t:] = mode
        return theta

    def max_mode(self) -> int:
        return int(max((*self.modes_after, self.initial)))


def check_transition_matrix(name: str, matrix: Sequence[Sequence[float]] | np.ndarray) -> np.ndarray:
    """Return a validated row-stochastic matrix Π (M, M) (rows *from*, columns *to*).

    Raises :class:`DcgameError` naming ``name`` for a non-square or non-finite matrix, a
    negative entry, or a row that does not sum to 1 (tolerance 1e-9).
    """
    try:
        P = np.array(matrix, dtype=float)
    except (TypeError, ValueError):
        raise DcgameError(f"{name}: expected a square matrix of probabilities") from None
    if P.ndim != 2 or P.shape[0] != P.shape[1] or P.shape[0] < 1:
        got = "x".join(map(str, P.shape)) or "scalar"
        raise DcgameError(f"{name}: expected a square MxM matrix, got {got}")
    if not np.all(np.isfinite(P)):
        raise DcgameError(f"{name}: contains non-finite values")
    if np.any(P < 0):
        row, col = np.argwhere(P < 0)[0]
        raise DcgameError(f"{name}: entry [{row}][{col}] is negative ({P[row, col]:.6g})")
    sums = P.sum(axis=1)
    bad = np.flatnonzero(np.abs(sums - 1.0) > 1e-9)
    if bad.size:
        raise DcgameError(f"{name}: row {bad[0]} sums to {sums[bad[0]]:.6g}, expected 1")
    P.setflags(write=False)
    return P


@dataclass(frozen=True, eq=False)
class MarkovSchedule(Schedule):
    """θ_k a Markov chain: θ_0 = ``initial``, P(θ_{k+1} = j | θ_k = i) = Π[i, j].

    The realisation is a deterministic function of ``seed``: step k ≥ 1 draws one uniform
    number u_k from ``numpy.random.default_rng(seed)`` and moves to the first j with
    u_k < Σ_{l≤j} Π[θ_{k−1}, l] (inverse-CDF sampling). The chain has its own seed, separate
    from the noise seeds, so that the same switching realisation can be paired across noise seeds
    (or redrawn per noise seed with :meth:`for_noise_seed`).

    Parameters
    ----------
    transition : array (M, M)
        Row-stochastic transition matrix Π (rows *from*, columns *to*, rows sum to 1).
    seed : int or tuple of int
        Seed of the chain's generator (a tuple is passed to ``default_rng`` as entropy).
    initial : int
        θ_0.
    """

    transition: np.ndarray
    seed: int | tuple[int, ...]
    initial: int = 0
    kind = "markov"

    def __post_init__(self) -> None:
        P = check_transition_matrix("schedule.transition", self.transition)
        object.__setattr__(self, "transition", P)
        if not _is_index(self.initial) or not self.initial < P.shape[0]:
            raise DcgameError(
                f"schedule.initial: expected a mode index in 0..{P.shape[0] - 1}, got {self.initial!r}"
            )
        seeds = self.seed if isinstance(self.seed, tuple) else (self.seed,)
        if not _indices(seeds):
            raise DcgameError(f"schedule.seed: expected a non-negative integer, got {self.seed!r}")

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, MarkovSchedule)
            and self.seed == other.seed
            and self.initial == other.initial
            and np.array_equal(self.transition, other.transition)
        )

    def __hash__(self) -> int:
        return hash((self.seed, self.initial, self.transition.tobytes()))

    def modes(self, horizon: int) -> np.ndarray:
        seed = list(self.seed) if isinstance(self.seed, tuple) else self.seed
        uniforms = np.random.default_rng(seed).random(max(horizon - 1, 0))
        cumulative = np.cumsum(self.transition, axis=1)
        cumulative[:, -1] = np.inf  # rounding in the row sum can never push u past the last mode
        theta = np.empty(horizon, dtype=np.int64)
        if horizon == 0:
            return theta
        state = int(self.initial)
        theta[0] = state
        rows = cumulative.tolist()
        for k, u in enumerate(uniforms.tolist(), start=1):
            row = rows[state]
            state = next(j for j, c in enumerate(row) if u < c)
            theta[k] = state
        return theta

    def modes_block(self, start: int, stop: int) -> np.ndarray:
        """θ_start..θ_{stop-1}; consecutive blocks continue one generator, so memory is O(block).

        Blocks requested in order (each starting where the previous stopped, the first at 0)
        draw the same uniforms, in the same order, as :meth:`modes`; any other request falls
        back to :meth:`modes`.
        """
        cursor = self.__dict__.get("_cursor")
        if start == 0:
            seed = list(self.seed) if isinstance(self.seed, tuple) else self.seed
            cursor = (0, int(self.initial), np.random.default_rng(seed))
        if cursor is None or cursor[0] != start:
            return self.modes(stop)[start:stop]
        _, state, generator = cursor
        cumulative = np.cumsum(self.transition, axis=1)
        cumulative[:, -1] = np.inf
        rows = cumulative.tolist()
        theta = np.empty(stop - start, dtype=np.int64)
        first = 0
        if start == 0 and stop > 0:
            theta[0] = state
            first = 1
        for k, u in enumerate(generator.random(stop - start - first).tolist(), start=first):
            row = rows[state]
            state = next(j for j, c in enumerate(row) if u < c)
            theta[k] = state
        object.__setattr__(self, "_cursor", (stop, state, generator))
        return theta

    def reachable_modes(self) -> np.ndarray:
        """Indices of the modes the chain can visit from ``initial`` (sorted)."""
        M = self.transition.shape[0]
        seen = np.zeros(M, dtype=bool)
        seen[self.initial] = True
        frontier = [int(self.initial)]
        while frontier:
            i = frontier.pop()
            for j in np.flatnonzero(self.transition[i] > 0):
                if not seen[j]:
                    seen[j] = True
                    frontier.append(int(j))
        return np.flatnonzero(seen)

    def max_mode(self) -> int:
        return int(self.reachable_modes().max())

    def for_noise_seed(self, noise_seed: int) -> MarkovSchedule:
        """The same chain with its generator seeded by (seed, noise_seed): one realisation per noise seed."""
        base = self.seed if isinstance(self.seed, tuple) else (self.seed,)
        return MarkovSchedule(self.transition, (*base, int(noise_seed)), self.initial)


def switch_times(modes: Sequence[int] | np.ndarray) -> np.ndarray:
    """The k_s ≥ 1 with θ_{k_s} ≠ θ_{k_s − 1}, for a mode sequence (T,)."""
    theta = np.asarray(modes)
    return np.flatnonzero(theta[1:] != theta[:-1]) + 1
