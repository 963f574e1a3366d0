"""Context-dependent β policies: their rule by hand, neutral settings, and the engine hook."""

from __future__ import annotations

import numpy as np
import pytest

from dcgame import DcgameError, paper_model
from dcgame.detector import DetectorConfig, initial_belief
from dcgame.engine import simulate
from dcgame.policies import EntropyBeta, WeakEvidenceBeta, evidence, policy_from_name
from dcgame.schedules import PeriodicSchedule
from dcgame.studies.sweep import Scenario, Sweep
from dcgame.theory.bestresponse import log_odds_identity


def run(policy, *, traces=False, floor=1e-12):
    sweep = Sweep(
        paper_model(),
        (Scenario("s", PeriodicSchedule(40), 1.0),),
        (0.25, 4.0),
        (1018, 1019),
        100,
        0.25,
        DetectorConfig(floor=floor),
    )
    batch, _ = sweep.batch()
    return batch, simulate(sweep.model, batch, detector=sweep.detector, beta_policy=policy, traces=traces)


def test_weak_evidence_rule_by_hand():
    policy = WeakEvidenceBeta(window=2, level=1.0, boost=3.0)
    state = policy.initial_state(2)
    base = np.array([1.0, 2.0])
    prior = np.full((2, 2), 0.5)
    spreads = [(0.1, 5.0), (0.2, 0.1), (4.0, 0.1), (0.0, 0.0)]
    seen = []
    expected = []
    for k, (s0, s1) in enumerate(spreads):
        loglik = np.array([[0.0, -s0], [-s1, 0.0]])
        if seen:
            mean = np.mean(seen[-2:], axis=0)
            expected.append(np.where(mean < 1.0, base * 3.0, base))
        else:
            expected.append(base)
        beta, state = policy(k, base, prior, loglik, state)
        np.testing.assert_allclose(beta, expected[-1])
        seen.append(np.array([s0, s1]))
    np.testing.assert_allclose(evidence(np.array([[0.0, -2.5, 1.0]])), [3.5])


def test_entropy_rule_by_hand():
    policy = EntropyBeta(boost=5.0)
    base = np.array([2.0, 2.0, 2.0])
    prior = np.array([[0.5, 0.5], [1.0, 0.0], [0.9, 0.1]])
    beta, _ = policy(0, base, prior, np.zeros((3, 2)), None)
    h = -(0.9 * np.log(0.9) + 0.1 * np.log(0.1)) / np.log(2)
    np.testing.assert_allclose(beta, [2.0, 10.0, 2.0 * (5.0 - 4.0 * h)])


@pytest.mark.parametrize("policy", [WeakEvidenceBeta(boost=1.0), EntropyBeta(boost=1.0)])
def test_neutral_policies_equal_fixed_beta(policy):
    _, fixed = run(None)
    _, adaptive = run(policy)
    np.testing.assert_allclose(adaptive.J_total, fixed.J_total, rtol=1e-10)  # kernels may differ by rounding
    np.testing.assert_array_equal(adaptive.delays, fixed.delays)


def test_policy_beta_is_traced_and_obeys_proposition_1():
    batch, result = run(WeakEvidenceBeta(window=5, level=2.0, boost=4.0), traces=True, floor=0.0)
    tr = result.traces
    assert set(np.unique(tr["beta"])) <= {1.0, 4.0} and (tr["beta"] == 4.0).any()
    init = initial_belief(batch.schedules[batch.schedule_index, 0], 2, DetectorConfig(floor=0.0))
    d = log_odds_identity(tr["belief"][:, :40], tr["loglik"][:, :40], tr["beta"][:, :40], init, 0.0)
    assert not d.floor_active.any()
    assert np.all(d.residual <= 1e-9 * np.maximum(1.0, np.abs(d.z)))


def test_bad_parameters():
    with pytest.raises(DcgameError, match="window: expected a positive integer, got 0"):
        WeakEvidenceBeta(window=0)
    with pytest.raises(DcgameError, match="level: expected a finite value > 0"):
        WeakEvidenceBeta(level=-1.0)
    with pytest.raises(DcgameError, match="boost: expected a finite value >= 1, got 0.5"):
        EntropyBeta(boost=0.5)
    with pytest.raises(DcgameError, match="policy: unknown policy 'x'"):
        policy_from_name("x")
