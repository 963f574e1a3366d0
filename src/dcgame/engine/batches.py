"""Batches of trajectories: which schedule, noise, R and β each trajectory uses.

Schedules and noise realisations are stored once and referenced by index, because many
trajectories share them (every r_s of a seed sees the same noise). A :class:`StreamingBatch`
produces its schedules and noise block by block, so a long horizon needs memory O(N + block).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import DcgameError
from ..model import SwitchedLinearModel
from ..noise import NoiseStream
from ..schedules import Schedule

__all__ = ["TrajectoryBatch", "StreamingBatch"]


@dataclass(frozen=True)
class TrajectoryBatch:
    """N trajectories to simulate together.

    Schedules and noise realisations are stored once and referenced by index, because many
    trajectories share them (every r_s of a seed sees the same noise).

    Parameters
    ----------
    schedules : array (S, T) of int
        Distinct mode sequences θ_0..θ_{T-1}.
    schedule_index : array (N,) of int
        Row of ``schedules`` used by each trajectory.
    w : array (Z, T, n)
        Distinct process-noise sequences.
    v : array (Z, T, p)
        Distinct measurement-noise sequences (paired with ``w``).
    noise_index : array (N,) of int
        Row of ``w``/``v`` used by each trajectory.
    R : array (N, m, m)
        Control weight of each trajectory (R = r_s·I in the paper).
    beta : array (N,)
        Detector sensitivity β > 0 of each trajectory.
    seeds : tuple of int, optional
        The noise seed of each row of ``w``/``v`` (:func:`~dcgame.noise.noise_for_seeds`); needed
        only by an excitation that draws from the dither stream of the seed (remedies).
    """

    schedules: np.ndarray
    schedule_index: np.ndarray
    w: np.ndarray
    v: np.ndarray
    noise_index: np.ndarray
    R: np.ndarray
    beta: np.ndarray
    seeds: tuple[int, ...] | None = None

    @property
    def size(self) -> int:
        """N, the number of trajectories."""
        return len(self.beta)

    @property
    def horizon(self) -> int:
        """T, the number of steps."""
        return self.schedules.shape[1]

    def initial_modes(self) -> np.ndarray:
        """θ_0 of each trajectory, (N,)."""
        return self.schedules[self.schedule_index, 0]

    def max_switches(self) -> int:
        """The largest number of switches of any schedule."""
        return int(np.max(np.sum(self.schedules[:, 1:] != self.schedules[:, :-1], axis=1), initial=0))

    def schedule_block(self, start: int, stop: int) -> np.ndarray:
        """θ for steps start..stop-1 of every distinct schedule, (S, stop-start)."""
        return self.schedules[:, start:stop]

    def noise_blocks(self):
        """A callable giving (w, v) for steps start..stop-1, (Z, ·, n) and (Z, ·, p)."""
        return lambda start, stop: (self.w[:, start:stop], self.v[:, start:stop])

    def validate(self, model: SwitchedLinearModel) -> None:
        """Raise :class:`DcgameError` if shapes or values do not fit ``model``."""
        _validate_indices(self)
        N, T = self.size, self.horizon
        n, m, p = model.n_states, model.n_inputs, model.n_outputs
        checks = [
            ("schedule_index", self.schedule_index.shape, (N,)),
            ("noise_index", self.noise_index.shape, (N,)),
            ("R", self.R.shape, (N, m, m)),
            ("w", self.w.shape[1:], (T, n)),
            ("v", self.v.shape[1:], (T, p)),
        ]
        for name, got, want in checks:
            if tuple(got) != want:
                raise DcgameError(f"batch.{name}: expected shape {want}, got {tuple(got)}")
        if self.w.shape[0] != self.v.shape[0]:
            raise DcgameError("batch.v: expected as many noise rows as batch.w")
        if self.seeds is not None and len(self.seeds) != self.w.shape[0]:
            rows = self.w.shape[0]
            raise DcgameError(f"batch.seeds: expected one seed per noise row ({rows}), got {len(self.seeds)}")
        if np.any(self.schedules < 0) or np.any(self.schedules >= model.n_modes):
            raise DcgameError(f"batch.schedules: modes must lie in 0..{model.n_modes - 1}")
        _validate_weights(self.R, self.beta)
        for name, index, rows in (
            ("schedule_index", self.schedule_index, len(self.schedules)),
            ("noise_index", self.noise_index, len(self.w)),
        ):
            if N and (index.min() < 0 or index.max() >= rows):
                raise DcgameError(f"batch.{name}: indices must lie in 0..{rows - 1}")


def _validate_indices(batch: TrajectoryBatch | StreamingBatch) -> None:
    """Integer index arrays, one β per trajectory, at least one trajectory and one step."""
    N = len(batch.beta)
    if N < 1:
        raise DcgameError("batch: expected at least one trajectory")
    if np.shape(batch.beta) != (N,):
        raise DcgameError(f"batch.beta: expected shape ({N},), got {np.shape(batch.beta)}")
    if batch.horizon < 1:
        raise DcgameError(f"horizon: expected a positive integer, got {batch.horizon}")
    arrays = [("schedule_index", batch.schedule_index), ("noise_index", batch.noise_index)]
    if isinstance(batch, TrajectoryBatch):
        arrays.append(("schedules", batch.schedules))
    for name, array in arrays:
        if not np.issubdtype(np.asarray(array).dtype, np.integer):
            raise DcgameError(f"batch.{name}: expected integers, got dtype {np.asarray(array).dtype}")


def _validate_weights(R: np.ndarray, beta: np.ndarray) -> None:
    if not np.all(np.isfinite(beta)) or np.any(beta <= 0):
        raise DcgameError("batch.beta: expected finite values > 0")
    if not np.all(np.isfinite(R)):
        raise DcgameError("batch.R: contains non-finite values")
    if np.any(np.linalg.eigvalsh(0.5 * (R + np.swapaxes(R, -1, -2))) <= 0):
        raise DcgameError("batch.R: expected positive definite control weights (r_s > 0)")


@dataclass(frozen=True)
class StreamingBatch:
    """Like :class:`TrajectoryBatch`, but schedules and noise are produced block by block.

    For long horizons: the schedules are :class:`~dcgame.schedules.Schedule` objects and the
    noise comes from seeds through :class:`~dcgame.noise.NoiseStream`, giving exactly the
    numbers a :class:`TrajectoryBatch` built from the same seeds would hold, without storing
    O(T) arrays. Compiled backend only (the numpy reference path materialises it).

    Parameters
    ----------
    schedules : tuple of Schedule
    schedule_index : array (N,) of int
    seeds : tuple of int
        Noise seeds, one per noise row.
    noise_index : array (N,) of int
    R : array (N, m, m)
    beta : array (N,)
    horizon : int
    """

    schedules: tuple[Schedule, ...]
    schedule_index: np.ndarray
    seeds: tuple[int, ...]
    noise_index: np.ndarray
    R: np.ndarray
    beta: np.ndarray
    horizon: int

    @property
    def size(self) -> int:
        """N, the number of trajectories."""
        return len(self.beta)

    def initial_modes(self) -> np.ndarray:
        """θ_0 of each trajectory, (N,)."""
        first = np.array([s.modes_block(0, 1)[0] for s in self.schedules], dtype=np.int64)
        return first[self.schedule_index]

    def max_switches(self) -> int:
        """The largest number of switches of any schedule."""
        return max((s.count_switches(self.horizon) for s in self.schedules), default=0)

    def schedule_block(self, start: int, stop: int) -> np.ndarray:
        """θ for steps start..stop-1 of every schedule, (S, stop-start)."""
        return np.stack([s.modes_block(start, stop) for s in self.schedules]).astype(np.int64)

    def noise_blocks_for(self, model: SwitchedLinearModel):
        """A callable giving (w, v) for consecutive blocks, drawn on demand from the seeds."""
        return NoiseStream(self.seeds, model.W, model.V, self.horizon).block

    def materialise(self, model: SwitchedLinearModel) -> TrajectoryBatch:
        """The equivalent :class:`TrajectoryBatch` (memory O(T))."""
        from ..noise import noise_for_seeds

        w, v = noise_for_seeds(self.seeds, model.W, model.V, self.horizon)
        return TrajectoryBatch(
            schedules=np.stack([s.modes(self.horizon) for s in self.schedules]).astype(np.int64),
            schedule_index=self.schedule_index, w=w, v=v, noise_index=self.noise_index,
            R=self.R, beta=self.beta, seeds=self.seeds,
        )  # fmt: skip

    def validate(self, model: SwitchedLinearModel) -> None:
        """Raise :class:`DcgameError` if shapes or values do not fit ``model``."""
        _validate_indices(self)
        if any(int(s) != s or s < 0 for s in self.seeds):
            raise DcgameError(f"batch.seeds: expected integers >= 0, got {list(self.seeds)}")
        N, m = self.size, model.n_inputs
        if int(self.horizon) != self.horizon or self.horizon <= 0:
            raise DcgameError(f"horizon: expected a positive integer, got {self.horizon}")
        for name, got, want in (
            ("schedule_index", self.schedule_index.shape, (N,)),
            ("noise_index", self.noise_index.shape, (N,)),
            ("R", self.R.shape, (N, m, m)),
        ):
            if tuple(got) != want:
                raise DcgameError(f"batch.{name}: expected shape {want}, got {tuple(got)}")
        for i, schedule in enumerate(self.schedules):
            if schedule.max_mode() >= model.n_modes:
                raise DcgameError(f"batch.schedules[{i}]: modes must lie in 0..{model.n_modes - 1}")
        _validate_weights(self.R, self.beta)
        for name, index, rows in (
            ("schedule_index", self.schedule_index, len(self.schedules)),
            ("noise_index", self.noise_index, len(self.seeds)),
        ):
            if N and (index.min() < 0 or index.max() >= rows):
                raise DcgameError(f"batch.{name}: indices must lie in 0..{rows - 1}")
