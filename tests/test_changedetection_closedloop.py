"""The change detectors in closed loop on the paper plant: numpy reference against both compiled
layouts, decisions against an open-loop replay of the same log-likelihoods, the controller fed the
floored one-hot belief of the decision, and the oracle's lower bound."""

from __future__ import annotations

import numpy as np
import pytest

from dcgame.changedetection import (
    CusumDetector,
    OracleDetector,
    ShiryaevRobertsDetector,
    WindowGLRDetector,
    replay_rule,
)
from dcgame.controller import belief_gain
from dcgame.engine import simulate
from dcgame.studies.paper import part1_sweep

DETECTORS = {
    "cusum": CusumDetector(h=4.0),
    "shiryaev_roberts": ShiryaevRobertsDetector(h=5.0, rho=0.01),
    "window_glr": WindowGLRDetector(h=4.0, window=5),
    "window_sum": WindowGLRDetector(h=3.0, window=6, statistic="sum"),
    "oracle": OracleDetector(),
}
# Kernels are per component class: window_sum shares window_glr's compiled code.
COMPILED = ("cusum", "shiryaev_roberts", "window_glr", "oracle")


@pytest.fixture(scope="module")
def paper():
    sweep = part1_sweep()
    batch, _ = sweep.batch()
    return sweep.model, batch


@pytest.fixture(scope="module")
def reference_runs(paper):
    model, batch = paper
    return {
        name: simulate(model, batch, detector=det, backend="numpy", traces=True)
        for name, det in DETECTORS.items()
    }


def decisions(result) -> np.ndarray:
    """d_k (N, T) read back from the one-hot beliefs."""
    return np.argmax(result.traces["belief"], axis=2)


@pytest.mark.parametrize("layout", ["scalar", "lanes"])
@pytest.mark.parametrize("name", [*COMPILED, "window_sum"])
def test_compiled_layouts_agree_with_the_numpy_reference(paper, reference_runs, name, layout):
    model, batch = paper
    reference = reference_runs[name]
    compiled = simulate(model, batch, detector=DETECTORS[name], backend="numba", kernel=layout, traces=True)
    np.testing.assert_allclose(compiled.J_total, reference.J_total, rtol=1e-12)
    # E_π and E_K of a run that holds the true mode are sums of ε-sized terms (TV of a floored
    # one-hot belief; ‖K(π) − K_true‖ with π ε away from e_θ) whose last digits differ between the
    # compiled and numpy forms of the metric and of the DARE: compared to 1e-10 absolute.
    for field in ("E_pi", "E_K"):
        np.testing.assert_allclose(
            getattr(compiled, field), getattr(reference, field), rtol=1e-12, atol=1e-10, err_msg=field
        )
    # The decision rule itself is exact: same decisions, so bit-identical one-hot beliefs.
    np.testing.assert_array_equal(compiled.traces["belief"], reference.traces["belief"])
    # The rest carries the rounding of the shared bank/DARE/plant path over 600 closed-loop steps
    # (~1e-12 of max(|value|, 1), as for the tempered rule; log 𝓛 is a difference of O(10) terms).
    for field in ("loglik", "state", "input", "gain", "estimate"):
        np.testing.assert_allclose(
            compiled.traces[field], reference.traces[field], rtol=1e-11, atol=1e-11, err_msg=field
        )
    np.testing.assert_array_equal(decisions(compiled), decisions(reference))
    np.testing.assert_array_equal(compiled.delays, reference.delays)
    assert compiled.extra.keys() == reference.extra.keys()
    for key in compiled.extra:
        np.testing.assert_array_equal(compiled.extra[key], reference.extra[key], err_msg=key)


@pytest.mark.parametrize("name", ["cusum", "shiryaev_roberts", "window_glr", "window_sum"])
def test_closed_loop_decisions_equal_the_replay_of_their_own_logliks(paper, reference_runs, name):
    """The rule in the loop makes exactly the decisions its open-loop replay makes on the recorded
    log 𝓛_k: the closed loop changes the evidence, never the rule."""
    model, batch = paper
    run = reference_runs[name]
    compiled = simulate(model, batch, detector=DETECTORS[name], backend="numba", kernel="scalar", traces=True)
    initial = batch.initial_modes()
    for result in (run, compiled):
        replay = replay_rule(DETECTORS[name], result.traces["loglik"], initial)
        np.testing.assert_array_equal(decisions(result), replay.decision)
        np.testing.assert_array_equal(result.extra["alarms"], replay.alarm.sum(axis=1))
        np.testing.assert_array_equal(result.extra["decision"], replay.decision[:, -1])
    # The comparison is not vacuous: the rule switches its decision on most switching rows.
    assert np.sum(run.extra["alarms"] > 0) > run.n_switches.astype(bool).sum() // 2


@pytest.mark.parametrize("name", ["cusum", "oracle"])
def test_the_controller_acts_on_the_floored_one_hot_belief(paper, reference_runs, name):
    model, batch = paper
    run = reference_runs[name]
    eps = DETECTORS[name].floor
    d = decisions(run)
    # 1/(1 + ε) on the decided mode, ε/(1 + ε) on the other (M = 2), as decision_belief documents.
    expected = np.where(np.arange(2)[None, None, :] == d[..., None], 1.0, eps) / (1.0 + eps)
    np.testing.assert_allclose(run.traces["belief"], expected, rtol=1e-15)
    rows, ks = np.array([3, 12, 30, 45]), np.array([0, 150, 301, 599])
    K_exact, _ = belief_gain(run.traces["belief"][rows, ks], model, batch.R[rows])
    np.testing.assert_allclose(run.traces["gain"][rows, ks], K_exact, rtol=1e-10)


def test_the_oracle_holds_the_true_mode_with_zero_delay(reference_runs):
    run = reference_runs["oracle"]
    np.testing.assert_array_equal(decisions(run), run.traces["mode"])
    real = np.arange(run.delays.shape[1])[None, :] < run.n_switches[:, None]
    assert real.sum() > 50
    np.testing.assert_array_equal(run.delays[real], 0.0)
    assert (run.outcomes[real] == 0).all()  # every switch detected (none pre-held: it follows θ)
    # the only per-run outputs are the default metric set's false alarms: none, for the oracle
    assert set(run.extra) == {"n_false_alarms", "first_false_alarm"}
    assert (run.extra["n_false_alarms"] == 0).all() and (run.extra["first_false_alarm"] == -1).all()
