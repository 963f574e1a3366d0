"""Validation study in numpy (tests/remedies_sim.py): the oracle simulation agrees with the engine,
zero-size remedies are bit-identical to none, and the known-mode MJLS controller has the lowest mean
LQ cost on a Markov schedule with the Π it was designed for (10³ seeds)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from dcgame.controller import weight_matrices
from dcgame.engine import TrajectoryBatch, simulate
from dcgame.noise import noise_for_seeds
from dcgame.remedies import ActiveDesign, BeliefProbing, Dither, dither_for_seeds, lq_cost, probe_energy
from dcgame.schedules import MarkovSchedule, PeriodicSchedule

PI = np.array([[0.98, 0.02], [0.04, 0.96]])


def _load(name: str):
    """A sibling module of tests/ by path, whether or not tests/ is a package (as conftest does)."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, Path(__file__).resolve().parent / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


_sim = _load("remedies_sim")
CONTROLS, simulate_closed_loop = _sim.CONTROLS, _sim.simulate_closed_loop


def periodic(T, N):
    return np.tile(PeriodicSchedule(H=50).modes(T), (N, 1))


def test_sim_matches_the_engine_without_remedy(model):
    T, seeds = 150, [1018, 1019, 1020]
    modes = periodic(T, 3)
    out = simulate_closed_loop(model, seeds, modes, 2.0)
    w, v = noise_for_seeds(seeds, model.W, model.V, T)
    batch = TrajectoryBatch(
        schedules=modes[:1], schedule_index=np.zeros(3, dtype=np.int64), w=w, v=v,
        noise_index=np.arange(3), R=weight_matrices(np.full(3, 2.0), 1), beta=np.ones(3),
    )  # fmt: skip
    ref = simulate(model, batch, traces=True, backend="numpy").traces
    assert np.allclose(out["state"], ref["state"], rtol=1e-9, atol=1e-10)
    assert np.allclose(out["input"], ref["input"], rtol=1e-9, atol=1e-10)
    assert np.allclose(out["belief"], ref["belief"], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize(
    "remedy",
    [
        Dither(sigma=0.0),
        BeliefProbing(sigma_max=0.0),
        BeliefProbing(sigma_max=0.0, trigger="evidence"),
        ActiveDesign(delta_max=0.0),
    ],  # fmt: skip
    ids=["dither", "entropy", "evidence", "active"],
)
def test_zero_remedy_is_bit_identical(model, remedy):
    T, seeds = 120, [1018, 1030]
    modes = periodic(T, 2)
    none = simulate_closed_loop(model, seeds, modes, 1.0)
    zero = simulate_closed_loop(model, seeds, modes, 1.0, remedy=remedy)
    for key in ("state", "input", "belief"):
        assert zero[key].tobytes() == none[key].tobytes()
    assert np.all(zero["probe"] == 0)


def test_remedies_probe_and_pay(model):
    """σ > 0 dither probes with δ_k = σ ξ_k; the active design's probe stays in its ball; both
    change the trajectory."""
    T, seeds = 120, [1018, 1030]
    modes = periodic(T, 2)
    none = simulate_closed_loop(model, seeds, modes, 1.0)
    dither = simulate_closed_loop(model, seeds, modes, 1.0, remedy=Dither(sigma=0.1))
    assert np.array_equal(dither["probe"], 0.1 * dither_for_seeds(seeds, T, 1))
    active = simulate_closed_loop(model, seeds, modes, 1.0, remedy=ActiveDesign(delta_max=0.2, weight=0.1))
    assert np.all(np.linalg.norm(active["probe"], axis=-1) <= 0.2 * (1 + 1e-12))
    assert np.all(probe_energy(active["probe"]) > 0)
    for run in (dither, active):
        assert not np.array_equal(run["state"], none["state"])


@pytest.mark.slow
def test_known_mode_mjls_has_the_lowest_mean_lq_cost(model):
    """10³ seeds, T = 200, Markov schedule with Π (one chain realisation per seed), r_s = 1.

    For every other controller c the paired difference J_c − J_oracle has a mean above
    −2·(its standard error): none is detectably cheaper than the oracle."""
    N, T = 1000, 200
    seeds = list(range(1018, 1018 + N))
    chain = MarkovSchedule(PI, seed=7)
    modes = np.stack([chain.for_noise_seed(s).modes(T) for s in seeds])
    assert 0.15 < modes.mean() < 0.5  # both modes visited
    costs = {}
    for control in CONTROLS:
        out = simulate_closed_loop(model, seeds, modes, 1.0, control=control, transition=PI)
        costs[control] = lq_cost(out["state"], out["input"], out["mode"], model.Q, np.eye(1))
        assert np.all(np.isfinite(costs[control]))
    oracle = costs["mjls_oracle"]
    for control in CONTROLS:
        if control == "mjls_oracle":
            continue
        diff = costs[control] - oracle
        se = diff.std(ddof=1) / np.sqrt(N)
        assert diff.mean() > -2.0 * se, (control, diff.mean(), se)
    assert oracle.mean() == min(c.mean() for c in costs.values())
