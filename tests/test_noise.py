"""The noise draws equal numpy's ``multivariate_normal`` bit for bit (docs/protocol.md's stream),
with the covariance factor computed once instead of once per seed and block."""

from __future__ import annotations

import numpy as np
import pytest

from dcgame.noise import NoiseStream, draw_gaussian, gaussian_factor, noise_for_seed, noise_for_seeds


def _protocol(seed: int, W: np.ndarray, V: np.ndarray, T: int) -> tuple[np.ndarray, np.ndarray]:
    """docs/protocol.md, literally: one generator per seed, w then v."""
    g = np.random.default_rng(seed)
    w = g.multivariate_normal(np.zeros(W.shape[0]), W, size=T)
    return w, g.multivariate_normal(np.zeros(V.shape[0]), V, size=T)


def _random_covariance(rng: np.random.Generator, n: int, kind: int) -> np.ndarray:
    A = rng.standard_normal((n, n)) * 10.0 ** rng.uniform(-6, 4)
    cov = A @ A.T
    if kind == 1 and n > 1:  # singular: one direction without noise
        cov[:, -1] = cov[-1, :] = 0.0
    if kind == 2:  # diagonal, as most study files write it
        cov = np.diag(np.abs(np.diag(cov)) + 1e-3)
    return cov


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and np.array_equal(a.view(np.int64), b.view(np.int64))


def test_draw_gaussian_is_multivariate_normal_bit_for_bit():
    rng = np.random.default_rng(20261218)
    for trial in range(200):
        n, size = int(rng.integers(1, 6)), int(rng.integers(1, 900))
        cov = _random_covariance(rng, n, trial % 3)
        seed = int(rng.integers(0, 2**31))
        expected = np.random.default_rng(seed).multivariate_normal(np.zeros(n), cov, size=size)
        got = draw_gaussian(np.random.default_rng(seed), cov, gaussian_factor(cov), size)
        assert _same_bits(got, expected), (trial, n, size)


def test_a_covariance_numpy_calls_indefinite_is_left_to_numpy_with_its_warning():
    cov = np.array([[1.0, 2.0], [2.0, 1.0]])  # eigenvalues 3 and −1
    assert gaussian_factor(cov) is None
    with pytest.warns(RuntimeWarning, match="positive-semidefinite"):
        expected = np.random.default_rng(5).multivariate_normal(np.zeros(2), cov, size=50)
    with pytest.warns(RuntimeWarning, match="positive-semidefinite"):
        got = draw_gaussian(np.random.default_rng(5), cov, None, 50)
    assert _same_bits(got, expected)


@pytest.mark.parametrize("n, p", [(2, 1), (4, 2), (1, 3)])
def test_noise_for_seeds_is_the_protocol_draw(n, p):
    rng = np.random.default_rng(n * 10 + p)
    W, V = _random_covariance(rng, n, 0), _random_covariance(rng, p, 1)
    seeds = [0, 1, 1018, 2**31 - 1]
    w, v = noise_for_seeds(seeds, W, V, 333)
    for row, seed in enumerate(seeds):
        ew, ev = _protocol(seed, W, V, 333)
        assert _same_bits(w[row], ew) and _same_bits(v[row], ev)
    one_w, one_v = noise_for_seed(1018, W, V, 333)
    assert _same_bits(one_w, w[2]) and _same_bits(one_v, v[2])


@pytest.mark.parametrize("bounds", [((0, 700),), ((0, 1), (1, 333), (333, 700)), ((0, 699), (699, 700))])
def test_noise_stream_blocks_are_numpys_draws_of_those_blocks(bounds):
    """Each block is numpy's own draw of that block from the seed's stream (v from a generator
    that skipped w's normals, or, for one whole-horizon block, from the one that drew w): bit for
    bit. One whole-horizon block is therefore the protocol's draw exactly; split blocks agree with
    it to rounding (numpy's product of a block of standard normals by the factor rounds row by row
    like the whole draw's except where BLAS takes another path for another block size)."""
    rng = np.random.default_rng(7)
    W, V = _random_covariance(rng, 3, 0), _random_covariance(rng, 2, 0)
    stream = NoiseStream([3, 1018], W, V, 700, skip_chunk=101)
    blocks = [stream.block(a, b) for a, b in bounds]
    for row, seed in enumerate([3, 1018]):
        gw = np.random.default_rng(seed)
        gv = np.random.default_rng(seed)
        gv.standard_normal(700 * 3)
        for (a, b), (w, v) in zip(bounds, blocks, strict=True):
            assert _same_bits(w[row], gw.multivariate_normal(np.zeros(3), W, size=b - a))
            assert _same_bits(v[row], gv.multivariate_normal(np.zeros(2), V, size=b - a))
        ew, ev = _protocol(seed, W, V, 700)
        got_w = np.concatenate([w[row] for w, _ in blocks])
        got_v = np.concatenate([v[row] for _, v in blocks])
        if len(bounds) == 1:
            assert _same_bits(got_w, ew) and _same_bits(got_v, ev)
        np.testing.assert_allclose(got_w, ew, rtol=0, atol=1e-15 * np.abs(ew).max())
        np.testing.assert_allclose(got_v, ev, rtol=0, atol=1e-15 * np.abs(ev).max())
