"""The windowed χ² test and the bias GLR (chi2_window, bias_glr): against a plain implementation
written here on innovations recomputed by a Kalman filter written here, step for step; false-alarm
rates on a no-fault plant against the χ² tail (binomial intervals); numpy against compiled."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats

from conftest import make_batch
from dcgame.changedetection import (
    BiasGLRDetector,
    Chi2WindowDetector,
    bias_glr_init,
    bias_glr_step,
    chi2_window_init,
    chi2_window_step,
)
from dcgame.engine import simulate
from dcgame.errors import DcgameError
from dcgame.model import SwitchedLinearModel
from dcgame.schedules import FixedSchedule, PeriodicSchedule

# ---- independent implementations -------------------------------------------------------------


def _kalman_innovations(model, states, inputs, modes, v):
    """r^(i)_k (T, M, p) of the protocol's mode-matched Kalman filters (x̂_0 = 0, P_0 = I, Joseph
    form), from a trajectory's states, inputs, true modes and measurement noise."""
    T, M = len(modes), model.n_modes
    n = model.n_states
    xh = [np.zeros(n) for _ in range(M)]
    P = [np.eye(n) for _ in range(M)]
    out = np.empty((T, M, model.n_outputs))
    u_prev = np.zeros(model.n_inputs)
    for k in range(T):
        y = model.C[modes[k]] @ states[k] + v[k]
        for i in range(M):
            A, B, C = model.A[i], model.B[i], model.C[i]
            xp = A @ xh[i] + B @ u_prev
            Pp = A @ P[i] @ A.T + model.W
            Pp = 0.5 * (Pp + Pp.T)
            r = y - C @ xp
            S = C @ Pp @ C.T + model.V
            L = np.linalg.solve(S, C @ Pp).T
            xh[i] = xp + L @ r
            I_LC = np.eye(n) - L @ C
            P[i] = I_LC @ Pp @ I_LC.T + L @ model.V @ L.T
            P[i] = 0.5 * (P[i] + P[i].T)
            out[k, i] = r
        u_prev = inputs[k]
    return out


def _whiten(model, r):
    """e = L⁻¹ r with Σ = L Lᵀ the likelihood covariance, per mode: (T, M, p)."""
    e = np.empty_like(r)
    for i in range(model.n_modes):
        chol = np.linalg.cholesky(model.likelihood_cov[i])
        e[:, i] = np.linalg.solve(chol, r[:, i].T).T
    return e


def _plain_rule(kind, e, window, h, d0):
    """The rule on one trajectory's normalised innovations (T, M, p), with Python lists:
    (decision (T,), alarm (T,), statistic (T, M))."""
    T, M, _ = e.shape
    d, since = d0, []  # the entries since the last alarm
    decisions, alarms, stats = [], [], []
    for k in range(T):
        since.append(e[k])
        recent = since[-window:]
        if kind == "chi2":
            stat = [sum(float(x[i] @ x[i]) for x in recent) for i in range(M)]
            ready = len(recent) == window
        else:
            stat = []
            for i in range(M):
                best = -np.inf
                for j in range(len(recent)):
                    total = np.sum([x[i] for x in recent[j:]], axis=0)
                    best = max(best, float(total @ total) / (len(recent) - j))
                stat.append(best)
            ready = True
        alarm = ready and stat[d] >= h
        if alarm:
            d = min((i for i in range(M) if i != d), key=lambda i: (stat[i], i))
            stat = [0.0] * M
            since = []
        decisions.append(d)
        alarms.append(alarm)
        stats.append(stat)
    return np.array(decisions), np.array(alarms), np.array(stats)


# ---- the rules on recorded innovations, step for step ------------------------------------------

RULES = {
    "chi2": (Chi2WindowDetector(h=22.0, window=8), chi2_window_init, chi2_window_step),
    "glr": (BiasGLRDetector(h=9.0, window=12), bias_glr_init, bias_glr_step),
}
T = 300
SCHEDULE = PeriodicSchedule(100).modes(T)
SEEDS = [1018, 1019, 1020]


@pytest.fixture(scope="module")
def paper_runs(model):
    batch = make_batch(model, SCHEDULE[None], SEEDS, [(0, j, 0.5, 1.0) for j in range(len(SEEDS))])
    runs = {}
    for kind, (rule, _, _) in RULES.items():
        runs[kind] = {b: simulate(model, batch, detector=rule, backend=b, traces=True)
                      for b in ("numpy", "numba")}  # fmt: skip
    return batch, runs


@pytest.mark.parametrize("kind", list(RULES))
def test_closed_loop_equals_the_plain_rule_on_recomputed_innovations(model, paper_runs, kind) -> None:
    batch, runs = paper_runs
    rule, init, step = RULES[kind]
    result = runs[kind]["numpy"]
    total_alarms = 0
    for j in range(len(SEEDS)):
        r = _kalman_innovations(model, result.traces["state"][j], result.traces["input"][j], SCHEDULE,
                                batch.v[batch.noise_index[j]])  # fmt: skip
        e = _whiten(model, r)
        decision, alarm, stat = _plain_rule(kind, e, rule.window, rule.h, int(SCHEDULE[0]))
        # the closed loop's decisions are the plain rule's, step for step
        np.testing.assert_array_equal(np.argmax(result.traces["belief"][j], axis=1), decision)
        assert result.extra["alarms"][j] == alarm.sum()
        total_alarms += alarm.sum()
        # the numpy reference's statistic equals the plain one at every step
        extra = () if kind == "chi2" else (model.n_outputs,)
        state = init(np.array([SCHEDULE[0]]), model.n_modes, rule.window, *extra)
        for k in range(T):
            state, raised = step(state, e[None, k], rule.h)
            assert raised[0] == alarm[k]
            np.testing.assert_allclose(state.stat[0], stat[k], rtol=1e-12, atol=1e-12)
    # the cases exercise alarms (true and the restarts after them), not an idle rule
    assert total_alarms >= 2 * len(SEEDS)


@pytest.mark.parametrize("kind", list(RULES))
def test_numpy_and_compiled_agree(paper_runs, kind) -> None:
    _, runs = paper_runs
    ref, fast = runs[kind]["numpy"], runs[kind]["numba"]
    np.testing.assert_allclose(fast.J_total, ref.J_total, rtol=1e-12)
    np.testing.assert_allclose(fast.traces["belief"], ref.traces["belief"], rtol=1e-12, atol=1e-15)
    scale = np.max(np.abs(ref.traces["loglik"]))  # log-likelihoods cross 0: relative to their scale
    np.testing.assert_allclose(fast.traces["loglik"], ref.traces["loglik"], rtol=0, atol=1e-12 * scale)
    np.testing.assert_array_equal(fast.extra["alarms"], ref.extra["alarms"])
    np.testing.assert_array_equal(fast.extra["decision"], ref.extra["decision"])


# ---- false alarms on a no-fault plant against the χ² tail ---------------------------------------


def _no_fault_model() -> SwitchedLinearModel:
    """y_k = x_k + v_k, x_{k+1} = B_i u_k with A_i = 0 and W = 0: the LQR gain is 0, so u = 0 and
    every filter's innovation is v_k exactly; with Σ_i = V the normalised innovations are i.i.d.
    N(0, I), under either mode."""
    eye = np.eye(2)
    return SwitchedLinearModel(A=np.zeros((2, 2, 2)), B=np.stack([eye, 0.5 * eye]), C=np.stack([eye, eye]),
                               W=0.0, V=0.04, likelihood_cov=0.04)  # fmt: skip


def _binomial_interval(n: int, p: float, level: float = 1e-4) -> tuple[float, float]:
    return scipy.stats.binom.ppf(level / 2, n, p), scipy.stats.binom.isf(level / 2, n, p)


def _no_fault_run(rule, N, horizon):
    model = _no_fault_model()
    modes = FixedSchedule(0).modes(horizon)
    batch = make_batch(model, modes[None], list(range(N)), [(0, j, 1.0, 1.0) for j in range(N)])
    return simulate(model, batch, detector=rule, backend="numpy", traces=True)


@pytest.mark.parametrize("rule", [Chi2WindowDetector(h=6.0, window=1), BiasGLRDetector(h=6.0, window=1)])
def test_one_step_windows_alarm_at_the_chi2_tail_rate(rule) -> None:
    """With one-step windows each step alarms on its own ‖e_k‖² ~ χ²(2): the alarms over N·T steps
    are binomial with the χ²(2) tail P(χ² ≥ h) = e^{−h/2}."""
    N, horizon = 400, 50
    result = _no_fault_run(rule, N, horizon)
    tail = scipy.stats.chi2.sf(rule.h, df=2)
    low, high = _binomial_interval(N * horizon, tail)
    assert low <= result.extra["alarms"].sum() <= high


def test_the_first_full_chi2_window_alarms_at_the_tail_rate() -> None:
    """The first full window (step W − 1) alarms with probability P(χ²(p·W) ≥ h)."""
    N, window = 3000, 5
    rule = Chi2WindowDetector(h=float(scipy.stats.chi2.isf(0.05, df=2 * window)), window=window)
    result = _no_fault_run(rule, N, window)
    first = (np.argmax(result.traces["belief"][:, -1], axis=1) != 0).sum()
    assert np.all(np.argmax(result.traces["belief"][:, :-1], axis=2) == 0)  # no alarm before a full window
    low, high = _binomial_interval(N, 0.05)
    assert low <= first <= high


def test_the_glr_alarms_at_its_first_step_at_the_chi2_p_rate() -> None:
    """At step 0 the window holds one innovation: 2 log GLR = ‖e_0‖² ~ χ²(p)."""
    N = 3000
    rule = BiasGLRDetector(h=float(scipy.stats.chi2.isf(0.05, df=2)), window=6)
    result = _no_fault_run(rule, N, 1)
    low, high = _binomial_interval(N, 0.05)
    assert low <= result.extra["alarms"].sum() <= high


# ---- bad parameters ---------------------------------------------------------------------------


@pytest.mark.parametrize("cls", [Chi2WindowDetector, BiasGLRDetector])
@pytest.mark.parametrize(
    ("params", "message"),
    [
        ({"h": 0.0}, "detector.h: expected a positive number, got 0.0"),
        ({"h": float("nan")}, "detector.h: expected a positive number, got nan"),
        ({"window": 0}, "detector.window: expected a positive integer, got 0"),
        ({"window": 2.5}, "detector.window: expected a positive integer, got 2.5"),
        ({"window": True}, "detector.window: expected a positive integer, got True"),
    ],
)
def test_bad_parameters_name_the_field(model, cls, params, message) -> None:
    with pytest.raises(DcgameError) as err:
        cls(**params).validate(model)
    assert str(err.value) == message


def test_no_replay_on_log_likelihoods() -> None:
    from dcgame.changedetection import replay_rule

    with pytest.raises(DcgameError, match="^detector: the bias_glr rule watches normalised innovations"):
        replay_rule(BiasGLRDetector(), np.zeros((1, 5, 2)), np.zeros(1, dtype=np.int64))
