"""dcgame.detector: the tempered update in log space (paper eq. temp_bayes_general) by hand."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats

from dcgame.detector import (
    DetectorConfig,
    GaussianLikelihood,
    initial_belief,
    predict_belief,
    tempered_update,
)
from dcgame.errors import DcgameError


def test_beta_one_is_bayes_rule():
    prior = np.array([[0.3, 0.7], [0.5, 0.5], [0.9, 0.1]])
    lik = np.array([[0.2, 0.05], [1.3, 2.0], [0.01, 0.4]])  # likelihood values, not logs
    by_hand = prior * lik / np.sum(prior * lik, axis=1, keepdims=True)
    out = tempered_update(prior, np.log(lik), np.ones(3), floor=0.0)
    np.testing.assert_allclose(out, by_hand, rtol=1e-14)
    # the paper's floor of 1e-12 changes nothing when no entry is near it
    np.testing.assert_allclose(tempered_update(prior, np.log(lik), np.ones(3), 1e-12), by_hand, rtol=1e-14)


def test_tempering_raises_the_likelihood_to_beta():
    prior = np.array([[0.4, 0.6], [0.4, 0.6]])
    lik = np.array([[0.3, 0.1], [0.3, 0.1]])
    beta = np.array([4.0, 0.5])
    by_hand = prior * lik ** beta[:, None]
    by_hand /= by_hand.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(tempered_update(prior, np.log(lik), beta, 0.0), by_hand, rtol=1e-14)


def test_three_modes_bayes_rule():
    prior = np.array([[0.2, 0.3, 0.5]])
    lik = np.array([[0.5, 0.1, 0.9]])
    by_hand = prior * lik / np.sum(prior * lik)
    np.testing.assert_allclose(tempered_update(prior, np.log(lik), np.array([1.0]), 0.0), by_hand, rtol=1e-14)


@pytest.mark.parametrize("beta", [1e-6, 1e-10, 1e-14])
def test_beta_to_zero_leaves_the_belief_unchanged(beta):
    prior = np.array([[0.3, 0.7], [6 / 11, 5 / 11]])
    loglik = np.array([[-5.0, 3.0], [-40.0, 1.0]])
    out = tempered_update(prior, loglik, np.full(2, beta), 1e-12)
    np.testing.assert_allclose(out, prior, rtol=100 * beta)


def test_very_negative_log_likelihoods_stay_finite():
    prior = np.array([[0.5, 0.5], [0.5, 0.5], [0.2, 0.8]])
    loglik = np.array([[-1e4, -1e4 + 1.0], [-1e4, -1e4], [-1e4, -2e4]])
    out = tempered_update(prior, loglik, np.ones(3), 1e-12)
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out[0], [1 / (1 + np.e), np.e / (1 + np.e)], rtol=1e-14)
    np.testing.assert_allclose(out[1], [0.5, 0.5], rtol=1e-15)
    # exp(-1e4) underflows: the loser sits at the floor, renormalised
    np.testing.assert_allclose(out[2], [1 / (1 + 1e-12), 1e-12 / (1 + 1e-12)], rtol=1e-12)


def test_floor_bounds_the_belief_and_the_log_odds():
    floor = 1e-12
    belief = np.array([[0.5, 0.5]])
    for _ in range(50):  # overwhelming evidence for mode 0, step after step
        belief = tempered_update(belief, np.array([[0.0, -50.0]]), np.ones(1), floor)
        assert belief[0, 1] >= floor / (1 + floor) * (1 - 1e-12)
        np.testing.assert_allclose(belief.sum(), 1.0, rtol=1e-15)
    log_odds = np.log(belief[0, 0] / belief[0, 1])
    np.testing.assert_allclose(log_odds, np.log(1 / floor), rtol=1e-9)
    # from the floor, evidence of 40 nats for mode 1 moves the belief to mode 1 in one step
    back = tempered_update(belief, np.array([[0.0, 40.0]]), np.ones(1), floor)
    assert back[0, 1] > 0.99


def test_zero_floor_allows_exact_zero():
    out = tempered_update(np.array([[1.0, 0.0]]), np.array([[-3.0, 5.0]]), np.ones(1), 0.0)
    np.testing.assert_array_equal(out, [[1.0, 0.0]])


def test_gaussian_likelihood_matches_scipy():
    rng = np.random.default_rng(5)
    G = rng.standard_normal((2, 2, 2))
    cov = G @ np.swapaxes(G, -1, -2) + 0.1 * np.eye(2)
    innovation = rng.standard_normal((4, 2, 2))
    out = GaussianLikelihood(cov)(innovation)
    assert out.shape == (4, 2)
    for n in range(4):
        for i in range(2):
            ref = scipy.stats.multivariate_normal(np.zeros(2), cov[i]).logpdf(innovation[n, i])
            np.testing.assert_allclose(out[n, i], ref, rtol=1e-13)


def test_initial_belief_is_six_elevenths_on_the_initial_mode():
    b = initial_belief(np.array([0, 1]), 2, DetectorConfig())
    np.testing.assert_allclose(b, [[6 / 11, 5 / 11], [5 / 11, 6 / 11]], rtol=1e-15)
    b3 = initial_belief(np.array([2]), 3, DetectorConfig(initial_weight=0.6))
    np.testing.assert_allclose(b3, [[1 / 3, 1 / 3, 0.6]] / np.sum([1 / 3, 1 / 3, 0.6]), rtol=1e-15)


def test_predict_belief_with_transition_rows_from_columns_to():
    P = np.array([[0.9, 0.1], [0.2, 0.8]])
    np.testing.assert_allclose(predict_belief(np.array([[1.0, 0.0]]), P), [[0.9, 0.1]])
    b = np.array([[0.3, 0.7]])
    assert predict_belief(b, None) is b


@pytest.mark.parametrize(
    ("config", "message"),
    [
        (DetectorConfig(floor=0.5), r"detector.floor: expected a value in \[0, 1/M\)"),
        (DetectorConfig(floor=-1e-3), "detector.floor"),
        (DetectorConfig(threshold=1.0), r"detector.threshold: expected a value in \(0, 1\), got 1.0"),
        (DetectorConfig(initial_weight=0.0), "detector.initial_weight: expected a positive number"),
        (
            DetectorConfig(transition=np.array([[0.9, 0.2], [0.5, 0.5]])),
            "detector.transition: row 0 sums to 1.1",
        ),
        (DetectorConfig(transition=np.eye(3)), "detector.transition: expected 2x2, got 3x3"),
    ],
)
def test_detector_config_validation_messages(config, message):
    with pytest.raises(DcgameError, match=message):
        config.validate(2)
