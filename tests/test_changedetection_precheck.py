"""The detectability pre-check against engine simulations of the same closed loop."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from dcgame.changedetection.precheck import (
    UndetectableSwitchWarning,
    bayes_evidence_needed,
    closed_loop,
    detectability,
    evidence_path,
    warn_undetectable,
)
from dcgame.controller import belief_gain, weight_matrices
from dcgame.detector import DetectorConfig
from dcgame.engine import TrajectoryBatch, simulate
from dcgame.errors import DcgameError
from dcgame.noise import noise_for_seeds
from dcgame.observers import steady_state_kalman_gains


def _held_loop_run(model, plant, believed, r_s, seeds, T):
    """Engine run with the plant fixed in ``plant`` and the belief pinned on ``believed``.

    β = 1e-9 keeps the belief where it starts, so the controller applies the believed mode's LQR
    gain throughout and the log-likelihood traces are those of the pre-check's closed loop.
    """
    N = len(seeds)
    w, v = noise_for_seeds(seeds, model.W, model.V, T)
    batch = TrajectoryBatch(
        schedules=np.full((1, T), plant, dtype=np.int64), schedule_index=np.zeros(N, dtype=np.int64),
        w=w, v=v, noise_index=np.arange(N), R=weight_matrices(np.full(N, r_s), model.n_inputs),
        beta=np.full(N, 1e-9),
    )  # fmt: skip
    weight = 1e9 if believed == plant else 1e-9  # initial belief: 1 on θ_0, or 1 on the other mode
    result = simulate(
        model, batch, traces=True, detector=DetectorConfig(initial_weight=weight),
        observer_gains=steady_state_kalman_gains(model),
    )  # fmt: skip
    assert np.all(np.abs(result.traces["belief"][:, :, believed] - 1.0) < 1e-6)
    return result.traces["loglik"]


@pytest.mark.parametrize(("believed", "r_s"), [(0, 0.25), (1, 16.0)])
def test_stationary_drift_and_sd_match_simulation(model, believed, r_s):
    (report,) = detectability(model, [r_s], switches=[(believed, believed)])
    assert report.stable and report.drift < 0  # the false-alarm side: evidence against the alternative
    loglik = _held_loop_run(model, believed, believed, r_s, list(range(1, 25)), 1200)
    alternative = 1 - believed
    llr = loglik[:, 200:, alternative] - loglik[:, 200:, believed]
    per_seed = llr.mean(axis=1)
    se = per_seed.std(ddof=1) / np.sqrt(per_seed.size)
    assert abs(per_seed.mean() - report.drift) < 4 * se
    assert llr.std() == pytest.approx(report.llr_sd, rel=0.05)


@pytest.mark.parametrize(("believed", "plant", "r_s"), [(0, 1, 0.25), (1, 0, 16.0)])
def test_transient_evidence_from_the_state_at_the_switch_matches_simulation(model, believed, plant, r_s):
    # The engine starts at x_0 with every x̂ = 0 and u_{-1} = 0: that is z_0 = (x_0, 0, 0).
    z0 = np.concatenate([model.x0, np.zeros(model.n_states * model.n_modes)])
    (report,) = detectability(model, [r_s], switches=[(believed, plant)], initial_state=z0, horizon=12)
    assert not report.stable and report.spectral_radius > 1.0
    loglik = _held_loop_run(model, plant, believed, r_s, list(range(100, 700)), 12)
    llr = loglik[:, :, plant] - loglik[:, :, believed]
    se = llr.std(axis=0, ddof=1) / np.sqrt(llr.shape[0])
    assert np.all(np.abs(llr.mean(axis=0) - report.transient) < 4 * se + 1e-9)


def test_closed_loop_spectral_radius_is_the_state_feedback_loop_when_observers_are_exact(model):
    # With C_l = C_i, A_l = A_i for every l (a one-mode plant duplicated) the loop is separable:
    # its eigenvalues are those of A − BK and of the observer error dynamics (I − LC)A.
    from dcgame.model import SwitchedLinearModel

    twin = SwitchedLinearModel(
        A=np.stack([model.A[0]] * 2), B=np.stack([model.B[0]] * 2), C=np.stack([model.C[0]] * 2),
        W=model.W, V=model.V, likelihood_cov=model.likelihood_cov, Q=model.Q, x0=model.x0,
    )  # fmt: skip
    L = steady_state_kalman_gains(twin)[0]
    K = belief_gain(np.array([[1.0, 0.0]]), twin, np.array([[[1.0]]]))[0][0]
    loop = closed_loop(twin, 0, K, 0, L)
    expected = np.concatenate(
        [np.linalg.eigvals(twin.A[0] - twin.B[0] @ K)]
        + [np.linalg.eigvals((np.eye(3) - L[0] @ twin.C[0]) @ twin.A[0])] * 2
    )
    np.testing.assert_allclose(
        np.sort_complex(np.linalg.eigvals(loop.F)), np.sort_complex(expected), atol=1e-9
    )
    # Identical modes with identical starting estimates give identical innovations: no evidence.
    start = np.array([2.0, -1.0, 0.8, 0.3, 0.1, -0.2, 0.3, 0.1, -0.2])
    path = evidence_path(loop, twin, 1, 0, start, np.zeros((9, 9)), 5)
    np.testing.assert_allclose(path, 0.0, atol=1e-12)


def test_undetectable_switches_warn(model):
    reports = detectability(model, [16.0], switches=[(0, 1)], h=1e30, dwell=20)
    assert reports[0].undetectable
    with pytest.warns(UndetectableSwitchWarning, match=r"switch 0->1 at r_s=16: mean evidence over 20 steps"):
        flagged = warn_undetectable(reports)
    assert flagged == reports
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert warn_undetectable(detectability(model, [16.0], switches=[(0, 1)], dwell=200)) == []


def test_bayes_evidence_needed_is_the_log_odds_distance():
    # From log-odds log((1-ε)/ε) for the old mode to log(c/(1-c)) for the new one, over β.
    assert bayes_evidence_needed(1e-12, 0.99, 2.0) == pytest.approx((np.log(1e12 - 1) + np.log(99)) / 2)


def test_bad_arguments(model):
    with pytest.raises(DcgameError, match=r"^r_s: expected a positive number, got -1$"):
        detectability(model, [-1])
    with pytest.raises(DcgameError, match=r"^dwell: expected a positive integer, got 0$"):
        detectability(model, [1.0], dwell=0)


def test_the_undetectable_flag_predicts_missed_switches_in_closed_loop(model):
    # One 0 -> 1 switch after a long nominal stretch, lasting `dwell` steps, at r_s = 16: the
    # pre-check flags dwell = 8 (the mean evidence needs 16 steps to reach 32.2 nats) and not 40.
    from dcgame.changedetection.metrics import belief_holds, detection_records
    from dcgame.schedules import SwitchTimesSchedule

    seeds = list(range(1, 121))
    missed = {}
    for dwell in (8, 40):
        (report,) = detectability(model, [16.0], switches=[(0, 1)], dwell=dwell)
        modes = SwitchTimesSchedule((300, 300 + dwell), (1, 0)).modes(300 + dwell + 50)
        N = len(seeds)
        w, v = noise_for_seeds(seeds, model.W, model.V, modes.size)
        batch = TrajectoryBatch(
            schedules=modes[None], schedule_index=np.zeros(N, dtype=np.int64), w=w, v=v,
            noise_index=np.arange(N), R=weight_matrices(np.full(N, 16.0), 1), beta=np.ones(N),
        )  # fmt: skip
        result = simulate(model, batch, traces=True)
        switches, _ = detection_records(belief_holds(result.traces["belief"], 0.99), result.traces["mode"])
        first = switches.index == 0
        missed[dwell] = (report.undetectable, float(np.mean(switches.missed[first])))
    assert missed[8][0] and missed[8][1] > 0.9
    assert not missed[40][0] and missed[40][1] < 0.1
