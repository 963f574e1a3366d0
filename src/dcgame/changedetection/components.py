"""The change detectors as registered ``detector`` components: their parameters and checks.

Each class holds only parameters (the base :class:`~dcgame.components.base.Component` contract)
and names the pure step functions of :mod:`dcgame.changedetection.statistics` that implement it,
so a study file can already name ``cusum``, ``shiryaev_roberts``, ``window_glr`` or ``oracle``
and have bad values refused before any work. Plugging them into the simulated step (compiled
form, the belief handed to the controller) waits for the pluggable step of the engine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..components.base import Component
from ..errors import DcgameError
from . import statistics

__all__ = [
    "ChangeDetector",
    "CusumDetector",
    "ShiryaevRobertsDetector",
    "WindowGLRDetector",
    "OracleDetector",
]


def _check_positive(field: str, value: Any) -> None:
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not math.isfinite(value)
        or value <= 0
    ):
        raise DcgameError(f"{field}: expected a positive number, got {value!r}")


def _check_floor(field: str, value: Any, n_modes: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0.0 <= value < 1.0 / n_modes:
        raise DcgameError(f"{field}: expected a value in [0, 1/M) = [0, {1.0 / n_modes:.4g}), got {value!r}")


@dataclass(frozen=True)
class ChangeDetector(Component):
    """Base of the decision rules: a decided mode handed to the controller as a floored one-hot belief.

    Parameters
    ----------
    floor : float
        ε of :func:`~dcgame.changedetection.statistics.decision_belief`; paper preset 1e-12.
    """

    kind: ClassVar[str] = "detector"
    floor: float = 1e-12

    def validate(self, model: Any, field: str = "detector") -> None:
        """Refuse a plant with one mode and out-of-range parameters, naming ``field.param``."""
        n_modes = int(model.n_modes)
        if n_modes < 2:
            raise DcgameError(
                f"{field}: a {type(self).name} detector needs at least two modes, the plant has 1"
            )
        _check_floor(f"{field}.floor", self.floor, n_modes)

    def init(self, initial_modes: np.ndarray, n_modes: int) -> Any:
        """The step state before step 0 (d = θ_0)."""
        raise NotImplementedError  # pragma: no cover - abstract

    def step(self, state: Any, loglik: np.ndarray) -> tuple[Any, np.ndarray]:
        """Advance a batch (N, M) of log-likelihoods by one step: (state, alarm (N,))."""
        raise NotImplementedError  # pragma: no cover - abstract


@dataclass(frozen=True)
class CusumDetector(ChangeDetector):
    """Page's CUSUM against the decided mode, one statistic per alternative, threshold ``h``."""

    name: ClassVar[str] = "cusum"
    h: float = 5.0

    def validate(self, model: Any, field: str = "detector") -> None:
        super().validate(model, field)
        _check_positive(f"{field}.h", self.h)

    def init(self, initial_modes: np.ndarray, n_modes: int) -> statistics.CusumState:
        return statistics.cusum_init(initial_modes, n_modes)

    def step(self, state: statistics.CusumState, loglik: np.ndarray):
        return statistics.cusum_step(state, loglik, self.h)


@dataclass(frozen=True)
class ShiryaevRobertsDetector(ChangeDetector):
    """Shiryaev–Roberts (``rho = 0``) or Bayesian Shiryaev with geometric prior ``rho``; ``h`` = log A."""

    name: ClassVar[str] = "shiryaev_roberts"
    h: float = 5.0
    rho: float = 0.0

    def validate(self, model: Any, field: str = "detector") -> None:
        super().validate(model, field)
        _check_positive(f"{field}.h", self.h)
        if isinstance(self.rho, bool) or not isinstance(self.rho, int | float) or not 0.0 <= self.rho < 1.0:
            raise DcgameError(f"{field}.rho: expected a probability in [0, 1), got {self.rho!r}")

    def init(self, initial_modes: np.ndarray, n_modes: int) -> statistics.ShiryaevState:
        return statistics.shiryaev_init(initial_modes, n_modes)

    def step(self, state: statistics.ShiryaevState, loglik: np.ndarray):
        return statistics.shiryaev_step(state, loglik, self.h, self.rho)


@dataclass(frozen=True)
class WindowGLRDetector(ChangeDetector):
    """Window-limited GLR (``statistic = "glr"``) or sliding-window LR (``"sum"``) of ``window`` steps."""

    name: ClassVar[str] = "window_glr"
    h: float = 5.0
    window: int = 20
    statistic: str = "glr"

    def validate(self, model: Any, field: str = "detector") -> None:
        super().validate(model, field)
        _check_positive(f"{field}.h", self.h)
        if isinstance(self.window, bool) or not isinstance(self.window, int) or self.window < 1:
            raise DcgameError(f"{field}.window: expected a positive integer, got {self.window!r}")
        if self.statistic not in ("glr", "sum"):
            raise DcgameError(f"{field}.statistic: expected 'glr' or 'sum', got {self.statistic!r}")

    def init(self, initial_modes: np.ndarray, n_modes: int) -> statistics.WindowState:
        return statistics.window_glr_init(initial_modes, n_modes, self.window)

    def step(self, state: statistics.WindowState, loglik: np.ndarray):
        return statistics.window_glr_step(state, loglik, self.h, self.statistic)


@dataclass(frozen=True)
class OracleDetector(ChangeDetector):
    """The true mode handed to the controller (a lower bound on cost and delay); needs the step's θ_k."""

    name: ClassVar[str] = "oracle"
