"""The ``detection`` metric component: the paper's metrics plus false alarms, counted in the step.

The false-alarm definition is :mod:`dcgame.changedetection.metrics`' (there computed from
recorded traces, here accumulated step by step so that a campaign of any size needs no traces).
The detector *holds* mode i at step k when π_{k,i} ≥ c (c the delay threshold); the decided mode
d_k is the mode last held (d_k = d_{k−1} while it is still held or nothing is held; else the
lowest held mode), d_{−1} = θ_0. A **false alarm** at k is d_{k−1} = θ_k, d_k ≠ θ_k, with no switch
of θ after the step at which d_{k−1} was adopted (a switch at the very step of adoption counts as
before it).

Per trajectory it reports ``n_false_alarms`` and ``first_false_alarm`` (the step of the first,
−1 if none) in :attr:`dcgame.engine.SimulationResult.extra`; the runner makes them columns of the
runs table. The steps after a trajectory diverges are not counted.

State: the paper metrics' (:mod:`dcgame.components.metrics`), then six integers: d, the step d
was adopted, the last switch, the alarm count, the first alarm, the previous true mode.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import numpy as np

from ..components.kinds import RunInfo, Setup
from ..components.metrics import PaperMetrics, paper_metrics_step, paper_metrics_workspace

__all__ = ["DetectionMetrics", "FALSE_ALARM_FIELDS"]

#: The result fields (``SimulationResult.extra``) :class:`DetectionMetrics` adds.
FALSE_ALARM_FIELDS = ("n_false_alarms", "first_false_alarm")

DECIDED, ADOPTED, LAST_SWITCH, ALARMS, FIRST_ALARM, PREVIOUS = range(6)


def detection_metrics_workspace(const):
    """The paper metrics' scratch."""
    return paper_metrics_workspace(const[0])


def detection_metrics_step(k, x, mode, belief, K, u, delta, div, const, fs, is_, ws):
    """Compiled: the paper's accumulators, then the false-alarm counter in is_[off : off + 6]."""
    paper_const, off = const
    paper_metrics_step(k, x, mode, belief, K, u, delta, div, paper_const, fs, is_, ws)
    threshold = paper_const[0]
    M = belief.shape[0]
    for q in range(x.shape[1]):
        if div[q] >= 0:
            continue
        theta = mode[q]
        if theta != is_[off + 5, q]:
            is_[off + 2, q] = k
            is_[off + 5, q] = theta
        d = is_[off, q]
        new = d
        if not belief[d, q] >= threshold:
            for i in range(M):
                if belief[i, q] >= threshold:
                    new = i
                    break
        if d == theta and new != theta and is_[off + 2, q] <= is_[off + 1, q]:
            is_[off + 3, q] += 1
            if is_[off + 4, q] < 0:
                is_[off + 4, q] = k
        if new != d:
            is_[off + 1, q] = k
            is_[off, q] = new


@dataclasses.dataclass(frozen=True, eq=False)
class DetectionMetrics(PaperMetrics):
    """J_total, E_π, E_K, per-switch delays (the paper's) and false alarms per trajectory.

    Parameters
    ----------
    threshold : float
        c: the delay threshold of the paper's metrics, and the level at which the detector holds
        a mode for the false-alarm count. Paper preset 0.99.
    """

    name: ClassVar[str] = "detection"
    compiled_step = detection_metrics_step
    compiled_workspace = detection_metrics_workspace
    compiled_functions = (paper_metrics_step, paper_metrics_workspace)

    def setup(self, model: Any, run: RunInfo) -> Setup:
        setup = super().setup(model, run)
        N = run.n_trajectories
        off = setup.istate.shape[1]
        modes = np.asarray(run.initial_modes, dtype=np.int64)
        extra = np.empty((N, 6), dtype=np.int64)
        extra[:, DECIDED] = modes
        extra[:, ADOPTED] = -1
        extra[:, LAST_SWITCH] = -1
        extra[:, ALARMS] = 0
        extra[:, FIRST_ALARM] = -1
        extra[:, PREVIOUS] = modes
        setup.istate = np.concatenate([setup.istate, extra], axis=1)
        setup.const = (setup.const, off)
        setup.data.update(offset=off, initial_modes=modes)
        return setup

    def reference_state(self, setup: Setup) -> Any:
        state = super().reference_state(setup)
        modes = setup.data["initial_modes"]
        N = len(modes)
        return state | {
            "decided": modes.copy(), "adopted": np.full(N, -1), "last_switch": np.full(N, -1),
            "alarms": np.zeros(N, dtype=np.int64), "first": np.full(N, -1), "previous": modes.copy(),
        }  # fmt: skip

    def reference_step(self, k, setup, state, x, modes, belief, K, u, delta, alive):
        state = super().reference_step(k, setup, state, x, modes, belief, K, u, delta, alive)
        rows = np.arange(len(modes))
        switched = alive & (modes != state["previous"])
        state["last_switch"] = np.where(switched, k, state["last_switch"])
        state["previous"] = np.where(alive, modes, state["previous"])
        d = state["decided"]
        holds = belief >= self.threshold
        new = np.where(holds[rows, d], d, np.where(holds.any(axis=1), np.argmax(holds, axis=1), d))
        alarm = alive & (d == modes) & (new != modes) & (state["last_switch"] <= state["adopted"])
        state["alarms"] += alarm
        state["first"] = np.where(alarm & (state["first"] < 0), k, state["first"])
        changed = alive & (new != d)
        state["adopted"] = np.where(changed, k, state["adopted"])
        state["decided"] = np.where(alive, new, d)
        return state

    def reference_finish(self, setup: Setup, state: Any) -> dict[str, Any]:
        return super().reference_finish(setup, state) | {
            "n_false_alarms": state["alarms"].copy(),
            "first_false_alarm": state["first"].copy(),
        }

    def finish(self, setup: Setup, fstate: np.ndarray, istate: np.ndarray) -> dict[str, Any]:
        off = setup.data["offset"]
        return super().finish(setup, fstate, istate) | {
            "n_false_alarms": istate[:, off + ALARMS].copy(),
            "first_false_alarm": istate[:, off + FIRST_ALARM].copy(),
        }
