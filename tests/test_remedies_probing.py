"""Probing: the dither stream (own CRN stream, independent of w/v), σ = 0 exactness, the triggers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dcgame.components.base import build_component
from dcgame.errors import DcgameError
from dcgame.noise import noise_for_seed
from dcgame.remedies.probing import (
    BeliefProbing,
    Dither,
    DitherStream,
    dither_for_seeds,
    dither_noise,
    entropy_trigger,
    evidence_trigger,
    evidence_window_init,
    evidence_window_step,
    excite,
)


def test_dither_leaves_the_noise_stream_untouched(model):
    w0, v0 = noise_for_seed(1018, model.W, model.V, 600)
    xi = dither_noise(1018, 600, 1)
    w1, v1 = noise_for_seed(1018, model.W, model.V, 600)
    assert np.array_equal(w0, w1) and np.array_equal(v0, v1)
    # ξ is not a piece of the seed's own standard-normal stream (the one w and v are made from).
    own = np.random.default_rng(1018).standard_normal(600 * 5 + 600)
    assert not np.any(np.isin(xi[:20, 0], own))


def test_dither_is_independent_of_w_and_v(model):
    """Across 4000 seeds, ξ_k is uncorrelated with w_k and v_k (|r| < 4/√S) and standard normal."""
    seeds = np.arange(1018, 1018 + 4000)
    T = 3
    xi = dither_for_seeds(seeds, T, 1)[:, :, 0]
    wv = [noise_for_seed(int(s), model.W, model.V, T) for s in seeds]
    w = np.stack([a for a, _ in wv])
    v = np.stack([b for _, b in wv])
    bound = 4.0 / np.sqrt(len(seeds))
    for k in range(T):
        for series in (*w[:, k, :].T, *v[:, k, :].T):
            assert abs(np.corrcoef(xi[:, k], series)[0, 1]) < bound
    assert abs(xi.mean()) < 4.0 / np.sqrt(xi.size)
    assert abs(xi.var() - 1.0) < 4.0 * np.sqrt(2.0 / xi.size)


def test_dither_depends_on_the_seed_only():
    a = dither_noise(1019, 200, 2)
    assert np.array_equal(a, dither_noise(1019, 200, 2))
    assert np.array_equal(dither_noise(1019, 80, 2), a[:80])  # a longer horizon extends, never redraws
    assert not np.array_equal(a, dither_noise(1020, 200, 2))
    stream = DitherStream([1019, 1020], 2)
    blocks = np.concatenate([stream.block(0, 50), stream.block(50, 51), stream.block(51, 200)], axis=1)
    assert np.array_equal(blocks, dither_for_seeds([1019, 1020], 200, 2))
    with pytest.raises(ValueError):
        stream.block(0, 10)


def test_zero_sigma_is_bit_identical():
    rng = np.random.default_rng(0)
    u0 = rng.standard_normal((6, 2))
    u0[0, 0] = -0.0
    xi = rng.standard_normal((6, 2))
    out = excite(u0, 0.0, xi)
    assert out.tobytes() == u0.tobytes()
    sigma = np.array([0.0, 0.3, 0.0, 1.0, 0.0, 2.0])
    out = excite(u0, sigma, xi)
    assert out[[0, 2, 4]].tobytes() == u0[[0, 2, 4]].tobytes()
    assert np.array_equal(out[[1, 3, 5]], u0[[1, 3, 5]] + sigma[[1, 3, 5], None] * xi[[1, 3, 5]])
    assert Dither(sigma=0.0).input(u0, xi).tobytes() == u0.tobytes()


@given(st.integers(2, 6), st.integers(0, 2**32 - 1))
def test_entropy_trigger_in_unit_interval(M, seed):
    rng = np.random.default_rng(seed)
    belief = rng.dirichlet(np.full(M, 0.3), 50)
    g = entropy_trigger(belief)
    assert np.all((g >= 0) & (g <= 1))


def test_entropy_trigger_limits():
    for M in (2, 3, 5):
        assert entropy_trigger(np.full((1, M), 1.0 / M))[0] == pytest.approx(1.0, abs=1e-15)
        assert entropy_trigger(np.eye(M)).tolist() == [0.0] * M
        floored = np.full((1, M), 1e-12)
        floored[0, 0] = 1 - (M - 1) * 1e-12
        assert 0 < entropy_trigger(floored)[0] < 1e-10
    # Two modes: the binary entropy in bits.
    p = 0.2
    assert entropy_trigger(np.array([[p, 1 - p]]))[0] == pytest.approx(
        -(p * np.log2(p) + (1 - p) * np.log2(1 - p))
    )
    assert entropy_trigger(np.ones((3, 1))).tolist() == [0.0, 0.0, 0.0]


def test_evidence_trigger_limits():
    assert evidence_trigger(np.array([0.0]), 5.0)[0] == 1.0
    assert evidence_trigger(np.array([5.0]), 5.0)[0] == pytest.approx(np.exp(-1))
    assert evidence_trigger(np.array([1e6]), 5.0)[0] == 0.0
    g = evidence_trigger(np.linspace(0, 50, 101), 2.0)
    assert np.all(np.diff(g) < 0) and np.all((g > 0) | (np.linspace(0, 50, 101) > 1000)) and g.max() <= 1


@pytest.mark.parametrize("M", [2, 3])
def test_evidence_window_matches_plain_loop(M):
    rng = np.random.default_rng(M)
    N, T, W = 4, 37, 5
    loglik = rng.standard_normal((N, T, M)) * 3 - 2
    state = evidence_window_init(N, M, W)
    for k in range(T):
        before = state.buffer.copy()
        state_new, gap = evidence_window_step(state, loglik[:, k])
        assert np.array_equal(state.buffer, before)  # the old state is not modified
        state = state_new
        for n in range(N):
            sums = loglik[n, max(0, k - W + 1) : k + 1].sum(axis=0)
            if M == 2:
                expected = abs(sums[0] - sums[1])  # |Σ_t ℓ_t|, ℓ_t = log 𝓛_t(0) − log 𝓛_t(1)
            else:
                top = sorted(sums)
                expected = top[-1] - top[-2]
            assert gap[n] == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_belief_probing_sigma():
    belief = np.array([[0.5, 0.5], [1 - 1e-12, 1e-12]])
    law = BeliefProbing(sigma_max=0.4, trigger="entropy")
    sigma, state = law.sigma(belief, np.zeros((2, 2)), law.initial_state(2, 2))
    assert state is None and sigma[0] == pytest.approx(0.4, abs=1e-15) and 0 < sigma[1] < 1e-10
    law = BeliefProbing(sigma_max=0.4, trigger="evidence", window=3, scale=2.0)
    state = law.initial_state(2, 2)
    loglik = np.array([[-1.0, -1.0], [-1.0, -5.0]])
    for _ in range(5):
        sigma, state = law.sigma(belief, loglik, state)
    assert sigma[0] == 0.4  # no evidence: full probing
    assert sigma[1] == pytest.approx(0.4 * np.exp(-12.0 / 2.0))  # 3 steps × 4 nats
    assert np.array_equal(BeliefProbing(sigma_max=0.0).sigma(belief, loglik, None)[0], [0.0, 0.0])


def test_parameters_are_validated():
    with pytest.raises(DcgameError, match=r"^dither\.sigma: expected a non-negative number, got -0\.5$"):
        Dither(sigma=-0.5)
    with pytest.raises(DcgameError, match=r"^dither\.sigma: expected a number, got '1'$"):
        Dither(sigma="1")
    with pytest.raises(
        DcgameError, match=r"^belief_probing\.sigma_max: expected a non-negative number, got -1$"
    ):
        BeliefProbing(sigma_max=-1)
    with pytest.raises(
        DcgameError, match=r"^belief_probing\.trigger: expected one of entropy, evidence, got 'kl'$"
    ):
        BeliefProbing(trigger="kl")
    with pytest.raises(DcgameError, match=r"^belief_probing\.window: expected a positive integer, got 0$"):
        BeliefProbing(window=0)
    with pytest.raises(DcgameError, match=r"^belief_probing\.scale: expected a positive number, got 0$"):
        BeliefProbing(scale=0)
    assert build_component("excitation", "dither", {"sigma": 0.2}) == Dither(0.2)
    assert build_component("excitation", "belief_probing", {"trigger": "evidence"}).trigger == "evidence"
