"""The change detectors as ``detector`` components of the step: parameters, checks, both forms.

Each rule keeps a decided mode d_k and hands the belief-dependent controller the floored one-hot
belief of it (:func:`~dcgame.changedetection.statistics.decision_belief`: 1/(1 + (M−1)ε) on d, ε/(1 +
(M−1)ε) elsewhere, exactly what a saturated tempered Bayes posterior gives). Its log-likelihoods
are the tempered Bayes rule's, log N(r^(i)_k; 0, Σ_i) with Σ_i = ``model.likelihood_cov``.

- numpy reference: the batched step functions of :mod:`dcgame.changedetection.statistics` (the
  same ``init``/``step`` that :func:`~dcgame.changedetection.replay.replay_rule` runs on recorded
  traces, so a closed-loop decision sequence equals the replay of its own log-likelihoods);
- compiled form: :mod:`dcgame.changedetection.compiled`, the same recursions per lane.

State carried by the driver (compiled and numpy): the statistic, the decision and an alarm count,
reported after the run as ``result.extra["alarms"]`` (N,) (alarms raised, right or wrong) and
``result.extra["decision"]`` (N,) (d at the last step). The oracle reads the true mode θ_k, which
the driver hands every detector (see :mod:`dcgame.components.kinds`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..components.detectors import gaussian_loglik_lanes
from ..components.kinds import DetectorRule, RunInfo, Setup
from ..detector import GaussianLikelihood
from ..errors import DcgameError
from . import compiled, statistics

__all__ = [
    "ChangeDetector",
    "CusumDetector",
    "ShiryaevRobertsDetector",
    "WindowGLRDetector",
    "Chi2WindowDetector",
    "BiasGLRDetector",
    "OracleDetector",
]

_COMMON = (
    gaussian_loglik_lanes,
    compiled.changedetection_onehot_lanes,
    compiled.changedetection_alarm_lane,
    compiled.changedetection_logaddexp0,
)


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
class ChangeDetector(DetectorRule):
    """Base of the decision rules: a decided mode handed to the controller as a floored one-hot belief.

    Parameters
    ----------
    floor : float
        ε of :func:`~dcgame.changedetection.statistics.decision_belief`; paper preset 1e-12.

    Subclasses give ``init``/``step`` (the numpy recursion), the compiled hook, and
    ``_rule_const`` / ``_pack`` (the kernel's constants and the state as (N, F), (N, G) arrays).
    """

    compiled_workspace = compiled.changedetection_workspace
    compiled_functions = _COMMON
    # Row of the alarm count in the integer state (after the decision and any rule rows).
    alarm_row: ClassVar[int] = compiled.ALARMS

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

    def _rule_const(self) -> tuple:
        """The rule's constants after (whitener, log_norm) in the kernel's ``const``."""
        return (float(self.h), float(self.floor))  # type: ignore[attr-defined]

    def _pack(self, state: Any) -> tuple[np.ndarray, np.ndarray]:
        """The kernel's per-trajectory state: statistic (N, M); decision and alarm count (N, 2)."""
        N = state.decision.shape[0]
        return state.stat, np.stack([state.decision, np.zeros(N, dtype=np.int64)], axis=1)

    # -- the detector contract (dcgame.components.kinds) ------------------------------------------

    def initial_belief(self, initial_modes: np.ndarray, n_modes: int) -> np.ndarray:
        """π_{−1}: the floored one-hot belief of d_{−1} = θ_0 (the rule starts on the initial mode)."""
        return statistics.decision_belief(initial_modes, n_modes, self.floor)

    def setup(self, model: Any, run: RunInfo) -> Setup:
        likelihood = GaussianLikelihood(model.likelihood_cov)
        modes = np.asarray(run.initial_modes, dtype=np.int64)
        fstate, istate = self._pack(self.init(modes, model.n_modes))
        f64 = np.ascontiguousarray
        const = (f64(likelihood.whitener), f64(likelihood.log_norm), *self._rule_const())
        data = {"likelihood": likelihood, "initial_modes": modes, "n_modes": int(model.n_modes)}
        return Setup(const=const, fstate=fstate, istate=istate, data=data)

    def reference_state(self, setup: Setup) -> Any:
        modes = setup.data["initial_modes"]
        alarms = np.zeros(len(modes), dtype=np.int64)
        return {"rule": self.init(modes, setup.data["n_modes"]), "alarms": alarms}

    def reference_step(self, k, setup, state, innovation, modes, belief):
        """π_k: the floored one-hot belief of d_k, after one step of the rule on log 𝓛_k (N, M);
        π_{k−1} and the true modes are not used."""
        loglik = setup.data["likelihood"](innovation)
        state["rule"], alarm = self.step(state["rule"], loglik)
        state["alarms"] += alarm
        return statistics.decision_belief(state["rule"].decision, loglik.shape[1], self.floor), loglik, state

    def reference_finish(self, setup: Setup, state: Any) -> dict[str, Any]:
        return {"alarms": state["alarms"].copy(), "decision": state["rule"].decision.copy()}

    def finish(self, setup: Setup, fstate: np.ndarray, istate: np.ndarray) -> dict[str, Any]:
        return {"alarms": istate[:, self.alarm_row].copy(), "decision": istate[:, 0].copy()}


@dataclass(frozen=True)
class CusumDetector(ChangeDetector):
    """Page's CUSUM against the decided mode, one statistic per alternative, threshold ``h``."""

    name: ClassVar[str] = "cusum"
    compiled_step = compiled.cusum_step_lanes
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
    compiled_step = compiled.shiryaev_step_lanes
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

    def _rule_const(self) -> tuple:
        # log(1 − ρ) by the same numpy call as the reference's, so both subtract the same number.
        return (float(self.h), float(self.floor), float(np.log1p(-float(self.rho))))


@dataclass(frozen=True)
class WindowGLRDetector(ChangeDetector):
    """Window-limited GLR (``statistic = "glr"``) or sliding-window LR (``"sum"``) of ``window`` steps."""

    name: ClassVar[str] = "window_glr"
    compiled_step = compiled.window_glr_step_lanes
    alarm_row: ClassVar[int] = 2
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

    def _rule_const(self) -> tuple:
        return (float(self.h), float(self.floor), int(self.window), self.statistic == "sum")

    def _pack(self, state: statistics.WindowState) -> tuple[np.ndarray, np.ndarray]:
        """statistic, C, ring (slot-major) as (N, 2M + W·M); decision, position, alarms (N, 3)."""
        N = state.decision.shape[0]
        fstate = np.concatenate([state.stat, state.cum, state.ring.reshape(N, -1)], axis=1)
        position = np.full(N, state.position, dtype=np.int64)
        return fstate, np.stack([state.decision, position, np.zeros(N, dtype=np.int64)], axis=1)


def _check_window(field: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise DcgameError(f"{field}: expected a positive integer, got {value!r}")


@dataclass(frozen=True)
class InnovationDetector(ChangeDetector):
    """Base of the rules on normalised innovations e^(i) = L_i⁻¹ r^(i) (Σ_i = L_i L_iᵀ the likelihood
    covariance): one statistic per mode's filter over a window of ``window`` steps; an alarm on
    the decided mode's statistic decides the alternative with the smallest one."""

    compiled_functions = (compiled.changedetection_consistent_lane, compiled.changedetection_whiten_lane)
    alarm_row: ClassVar[int] = 3
    # h bounds a χ²-type statistic, not log-likelihood-ratio evidence: the pre-check has no level
    llr_threshold: ClassVar[bool] = False
    h: float = 5.0
    window: int = 10

    def validate(self, model: Any, field: str = "detector") -> None:
        super().validate(model, field)
        _check_positive(f"{field}.h", self.h)
        _check_window(f"{field}.window", self.window)

    def _rule_const(self) -> tuple:
        return (float(self.h), float(self.floor), int(self.window))

    def _pack(self, state: statistics.InnovationWindowState) -> tuple[np.ndarray, np.ndarray]:
        """statistic and ring as (N, M + ring size); decision, position, count, alarms (N, 4)."""
        N = state.decision.shape[0]
        fstate = np.concatenate([state.stat, state.ring.reshape(N, -1)], axis=1)
        position = np.full(N, state.position, dtype=np.int64)
        zeros = np.zeros(N, dtype=np.int64)
        return fstate, np.stack([state.decision, position, state.count, zeros], axis=1)

    def setup(self, model: Any, run: RunInfo) -> Setup:
        likelihood = GaussianLikelihood(model.likelihood_cov)
        modes = np.asarray(run.initial_modes, dtype=np.int64)
        fstate, istate = self._pack(self._init(modes, model.n_modes, model.n_outputs))
        f64 = np.ascontiguousarray
        const = (f64(likelihood.whitener), f64(likelihood.log_norm), *self._rule_const())
        data = {"likelihood": likelihood, "initial_modes": modes, "n_modes": int(model.n_modes),
                "n_outputs": int(model.n_outputs)}  # fmt: skip
        return Setup(const=const, fstate=fstate, istate=istate, data=data)

    def reference_state(self, setup: Setup) -> Any:
        modes = setup.data["initial_modes"]
        alarms = np.zeros(len(modes), dtype=np.int64)
        return {"rule": self._init(modes, setup.data["n_modes"], setup.data["n_outputs"]), "alarms": alarms}

    def reference_step(self, k, setup, state, innovation, modes, belief):
        """π_k: the floored one-hot belief of d_k after one step of the rule on the normalised
        innovations (N, M, p); log 𝓛_k is returned for the traces."""
        likelihood = setup.data["likelihood"]
        loglik = likelihood(innovation)
        white = statistics.normalised_innovations(likelihood.whitener, innovation)
        state["rule"], alarm = self.step(state["rule"], white)
        state["alarms"] += alarm
        return statistics.decision_belief(state["rule"].decision, loglik.shape[1], self.floor), loglik, state

    def init(self, initial_modes: np.ndarray, n_modes: int) -> Any:
        """Refused: the rule watches innovations, so it cannot be replayed on log-likelihoods."""
        raise DcgameError(
            f"detector: the {type(self).name} rule watches normalised innovations, not log-likelihoods; "
            "it has no replay on log-likelihood traces (run it in closed loop)"
        )

    def _init(self, initial_modes: np.ndarray, n_modes: int, n_outputs: int) -> Any:
        raise NotImplementedError  # pragma: no cover - abstract


@dataclass(frozen=True)
class Chi2WindowDetector(InnovationDetector):
    """Windowed χ² test on the decided mode's normalised innovations: alarm when
    Σ over the last ``window`` steps of ‖e_t‖² ≥ ``h`` (χ²(p·window) under that mode)."""

    name: ClassVar[str] = "chi2_window"
    compiled_step = compiled.chi2_window_step_lanes
    h: float = 30.0

    def _init(self, initial_modes, n_modes, n_outputs):
        return statistics.chi2_window_init(initial_modes, n_modes, self.window)

    def step(self, state, white):
        return statistics.chi2_window_step(state, white, self.h)


@dataclass(frozen=True)
class BiasGLRDetector(InnovationDetector):
    """Window-limited GLR (Willsky–Jones) for an additive bias of unknown magnitude in the decided
    mode's normalised innovations: alarm when max over onsets in the last ``window`` steps of
    ‖Σ e_t‖²/(steps) ≥ ``h`` (each onset's term χ²(p) under that mode)."""

    name: ClassVar[str] = "bias_glr"
    compiled_step = compiled.bias_glr_step_lanes
    compiled_workspace = compiled.bias_glr_workspace
    compiled_functions = (compiled.bias_glr_lane_stat,)
    h: float = 15.0

    def _init(self, initial_modes, n_modes, n_outputs):
        return statistics.bias_glr_init(initial_modes, n_modes, self.window, n_outputs)

    def step(self, state, white):
        return statistics.bias_glr_step(state, white, self.h)


@dataclass(frozen=True)
class OracleDetector(ChangeDetector):
    """The true mode θ_k handed to the controller as a floored one-hot belief: the lower bound on
    cost and delay (its delays are 0). It reads the true modes the driver hands every detector."""

    name: ClassVar[str] = "oracle"
    compiled_step = compiled.oracle_step_lanes

    def _rule_const(self) -> tuple:
        return (float(self.floor),)

    def setup(self, model: Any, run: RunInfo) -> Setup:
        likelihood = GaussianLikelihood(model.likelihood_cov)
        f64 = np.ascontiguousarray
        const = (f64(likelihood.whitener), f64(likelihood.log_norm), float(self.floor))
        return Setup(const=const, data={"likelihood": likelihood})

    def reference_state(self, setup: Setup) -> Any:
        return {}

    def reference_step(self, k, setup, state, innovation, modes, belief):
        loglik = setup.data["likelihood"](innovation)
        return statistics.decision_belief(modes, loglik.shape[1], self.floor), loglik, state

    def reference_finish(self, setup: Setup, state: Any) -> dict[str, Any]:
        return {}

    def finish(self, setup: Setup, fstate: np.ndarray, istate: np.ndarray) -> dict[str, Any]:
        return {}
