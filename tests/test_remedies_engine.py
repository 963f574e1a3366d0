"""The remedies as step components in the closed loop, through ``dcgame.engine.simulate``.

- numpy reference vs compiled (1 and 16 lanes) to 1e-12, costs included (CostMetrics);
- σ = 0 dither, σ_max = 0 probing and δ_max = 0 active design are bit-identical to no excitation,
  compiled, on the paper's Part II rows of seeds 1018–1037;
- the engine agrees with the per-step numpy oracle of tests/remedies_sim.py;
- the known-mode MJLS controller acting on the true mode's filter has the lowest mean LQ cost on a
  Markov schedule with its Π (10³ seeds, compiled);
- diverged runs are NaN and flagged in every cost, and left out of summaries;
- refusals before any work.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from dcgame.controller import weight_matrices
from dcgame.engine import TrajectoryBatch, simulate
from dcgame.errors import DcgameError
from dcgame.model import SwitchedLinearModel
from dcgame.noise import noise_for_seeds
from dcgame.remedies import (
    COST_FIELDS,
    ActiveDesign,
    BeliefProbing,
    CostMetrics,
    Dither,
    MarkovJumpLQR,
    RobustGain,
    cost_summary,
    dither_for_seeds,
    lq_cost,
)
from dcgame.schedules import MarkovSchedule
from dcgame.studies.paper import part2_sweep

PI = np.array([[0.98, 0.02], [0.04, 0.96]])

REMEDIES = {
    "dither": {"excitation": Dither(sigma=0.1)},
    "entropy": {"excitation": BeliefProbing(sigma_max=0.3)},
    "evidence": {"excitation": BeliefProbing(sigma_max=0.2, trigger="evidence", window=7, scale=3.0)},
    "active": {"excitation": ActiveDesign(delta_max=0.3, weight=0.1)},
    "mjls_oracle": {"control": MarkovJumpLQR(transition=PI, use="oracle")},
    "mjls_map": {"control": MarkovJumpLQR(transition=PI, use="map")},
    "mjls_belief": {"control": MarkovJumpLQR(transition=PI, use="belief")},
    "robust": {"control": RobustGain()},
}


def _load(name: str):
    """A sibling module of tests/ by path (as conftest does for the oracle)."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, Path(__file__).resolve().parent / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def _batch(model, modes: np.ndarray, seeds: list[int], r_s: list[float]) -> TrajectoryBatch:
    """One trajectory per (seed, r_s); trajectory of seed row s uses schedule row s of ``modes``."""
    seed_i, r_i = (a.ravel() for a in np.meshgrid(np.arange(len(seeds)), np.arange(len(r_s)), indexing="ij"))
    w, v = noise_for_seeds(seeds, model.W, model.V, modes.shape[1])
    return TrajectoryBatch(
        schedules=np.asarray(modes, dtype=np.int64), schedule_index=seed_i, w=w, v=v, noise_index=seed_i,
        R=weight_matrices(np.asarray(r_s)[r_i], model.n_inputs), beta=np.ones(len(seed_i)),
        seeds=tuple(seeds),
    )  # fmt: skip


@pytest.fixture(scope="module")
def small(model):
    """3 seeds × 2 r_s, T = 160, a Markov schedule per seed (both modes visited)."""
    seeds, T = [1018, 1019, 1020], 160
    chain = MarkovSchedule(np.array([[0.97, 0.03], [0.05, 0.95]]), seed=3)
    modes = np.stack([chain.for_noise_seed(s).modes(T) for s in seeds])
    return _batch(model, modes, seeds, [0.5, 8.0])


def _assert_close(a, b, rtol=1e-12):
    """Summed metrics and costs to 1e-12 relative; per-step traces to 1e-10 absolute (the numpy and
    compiled DARE solvers differ by rounding, which the closed loop carries: the remedy-free step
    itself shows ~8e-12 on these traces at the Markov switches)."""
    for name in ("J_total", "E_pi", "E_K"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=rtol, err_msg=name)
    for name in COST_FIELDS:
        # A triggered probe's size is a smooth function of π_k or of the windowed evidence, which
        # carry that rounding: its energy agrees to 1e-11 (measured 2e-12 at worst).
        tol = 1e-11 if name == "probe_energy" else rtol
        np.testing.assert_allclose(a.extra[name], b.extra[name], rtol=tol, atol=1e-300, err_msg=name)
    for name in ("state", "input", "belief", "gain", "estimate"):
        np.testing.assert_allclose(a.traces[name], b.traces[name], rtol=0, atol=1e-10, err_msg=name)
    np.testing.assert_array_equal(a.delays, b.delays)


@pytest.mark.parametrize("remedy", list(REMEDIES))
def test_numpy_and_compiled_agree(model, small, remedy):
    options = REMEDIES[remedy] | {"metrics": CostMetrics(), "traces": True}
    reference = simulate(model, small, backend="numpy", **options)
    scalar = simulate(model, small, backend="numba", kernel="scalar", **options)
    _assert_close(scalar, reference)
    assert np.all(np.isfinite(scalar.extra["lq_cost"]))
    probes = scalar.extra["probe_energy"]
    assert np.all(probes > 0) if "excitation" in REMEDIES[remedy] else np.all(probes == 0)


@pytest.mark.parametrize("remedy", ["dither", "mjls_map"])
def test_eight_lanes_equal_one_lane(model, small, remedy):
    options = REMEDIES[remedy] | {"metrics": CostMetrics(), "traces": True}
    scalar = simulate(model, small, backend="numba", kernel="scalar", **options)
    lanes = simulate(model, small, backend="numba", kernel="lanes", **options)
    for name in ("J_total", "E_pi", "E_K"):
        assert getattr(lanes, name).tobytes() == getattr(scalar, name).tobytes(), name
    for name in COST_FIELDS:
        assert lanes.extra[name].tobytes() == scalar.extra[name].tobytes(), name
    for name in ("state", "input", "belief"):
        assert lanes.traces[name].tobytes() == scalar.traces[name].tobytes(), name


def test_dither_probe_is_sigma_xi_of_the_seed(model, small):
    """The applied input minus the remedy-free law's input is σ ξ_k of the trajectory's seed: the
    probing energy is σ² Σ_k ξ_k² and the control energy Σ‖u‖² of the applied input."""
    out = simulate(
        model, small, excitation=Dither(sigma=0.1), metrics=CostMetrics(), traces=True, kernel="scalar"
    )
    xi = dither_for_seeds(small.seeds, small.horizon, 1)[small.noise_index]
    np.testing.assert_allclose(out.extra["probe_energy"], np.sum((0.1 * xi) ** 2, axis=(1, 2)), rtol=1e-13)
    u = out.traces["input"]
    np.testing.assert_allclose(out.extra["control_energy"], np.sum(u * u, axis=(1, 2)), rtol=1e-12)
    R = small.R
    lq = lq_cost(out.traces["state"], u, out.traces["mode"], model.Q, R)
    np.testing.assert_allclose(out.extra["lq_cost"], lq, rtol=1e-12)


@pytest.fixture(scope="module")
def part2_rows():
    """The paper's Part II rows (20 seeds from 1018) and their remedy-free compiled run."""
    sweep = part2_sweep(20)
    batch, _ = sweep.streaming_batch()
    return sweep.model, batch, simulate(sweep.model, batch, kernel="scalar")


@pytest.mark.parametrize(
    "excitation",
    [
        Dither(sigma=0.0),
        BeliefProbing(sigma_max=0.0),
        BeliefProbing(sigma_max=0.0, trigger="evidence"),
        ActiveDesign(delta_max=0.0),
    ],  # fmt: skip
    ids=["dither", "entropy", "evidence", "active"],
)
def test_zero_remedy_is_bit_identical_on_the_paper_rows(part2_rows, excitation):
    model, batch, none = part2_rows
    zero = simulate(model, batch, excitation=excitation, metrics=CostMetrics(), kernel="scalar")
    for name in ("J_total", "E_pi", "E_K", "delays", "switch_times", "diverged_at"):
        assert getattr(zero, name).tobytes() == getattr(none, name).tobytes(), name
    assert np.all(zero.extra["probe_energy"] == 0)
    free = simulate(model, batch, metrics=CostMetrics(), kernel="scalar")
    for name in ("control_energy", "lq_cost"):
        assert zero.extra[name].tobytes() == free.extra[name].tobytes(), name


@pytest.mark.parametrize(
    ("control", "options"),
    [
        ("belief_lqr", {"excitation": Dither(sigma=0.1)}),
        ("belief_lqr", {"excitation": BeliefProbing(sigma_max=0.2, trigger="evidence")}),
        ("belief_lqr", {"excitation": ActiveDesign(delta_max=0.3, weight=0.1)}),
        ("mjls_oracle", {"control": MarkovJumpLQR(transition=PI, use="oracle")}),
        ("mjls_map", {"control": MarkovJumpLQR(transition=PI, use="map")}),
        ("robust", {"control": RobustGain()}),
    ],  # fmt: skip
    ids=["dither", "evidence", "active", "mjls_oracle", "mjls_map", "robust"],
)
def test_engine_agrees_with_the_per_step_oracle(model, control, options):
    sim = _load("remedies_sim")
    seeds, T = [1018, 1025], 150
    chain = MarkovSchedule(PI, seed=11)
    modes = np.stack([chain.for_noise_seed(s).modes(T) for s in seeds])
    remedy = options.get("excitation")
    oracle = sim.simulate_closed_loop(model, seeds, modes, 2.0, control=control, transition=PI, remedy=remedy)
    out = simulate(model, _batch(model, modes, seeds, [2.0]), traces=True, kernel="scalar",
                   metrics=CostMetrics(), **options)  # fmt: skip
    for name in ("state", "input", "belief"):
        np.testing.assert_allclose(out.traces[name], oracle[name], rtol=1e-9, atol=1e-10, err_msg=name)
    probe = np.sum(oracle["probe"] ** 2, axis=(1, 2))
    np.testing.assert_allclose(out.extra["probe_energy"], probe, rtol=1e-9, atol=1e-12)


def test_known_mode_mjls_has_the_lowest_mean_lq_cost(model):
    """10³ seeds, T = 200, a Markov schedule with Π per seed, r_s = 1, compiled. For every other
    controller c the paired difference J_c − J_oracle has a mean above −2 standard errors, and the
    oracle's mean LQ cost is the smallest."""
    N, T = 1000, 200
    seeds = list(range(1018, 1018 + N))
    chain = MarkovSchedule(PI, seed=7)
    modes = np.stack([chain.for_noise_seed(s).modes(T) for s in seeds])
    assert 0.15 < modes.mean() < 0.5
    batch = _batch(model, modes, seeds, [1.0])
    controls = {"belief_lqr": None} | {name: REMEDIES[name]["control"] for name in
                                       ("mjls_oracle", "mjls_map", "mjls_belief", "robust")}  # fmt: skip
    costs = {}
    for name, control in controls.items():
        out = simulate(model, batch, control=control, metrics=CostMetrics(), kernel="scalar")
        assert not np.any(out.diverged)
        costs[name] = out.extra["lq_cost"]
    oracle = costs["mjls_oracle"]
    for name, cost in costs.items():
        if name != "mjls_oracle":
            diff = cost - oracle
            assert diff.mean() > -2.0 * diff.std(ddof=1) / np.sqrt(N), name
    assert oracle.mean() == min(c.mean() for c in costs.values())


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_diverged_runs_are_nan_and_flagged(model, small, backend):
    out = simulate(model, small, excitation=Dither(sigma=0.1), metrics=CostMetrics(), backend=backend,
                   kernel="scalar", divergence_bound=7.0)  # fmt: skip
    gone = out.diverged
    assert gone.any() and not gone.all()
    for name, values in [("J_total", out.J_total), *((name, out.extra[name]) for name in COST_FIELDS)]:
        assert np.all(np.isnan(values[gone])) and np.all(np.isfinite(values[~gone])), name
    summary = cost_summary(out.extra["lq_cost"], gone)
    assert summary["n_diverged"] == gone.sum() and summary["n"] == (~gone).sum()
    assert summary["median"] == np.median(out.extra["lq_cost"][~gone])


def test_refusals_before_any_work(model, small):
    no_seeds = dataclasses.replace(small, seeds=None)
    with pytest.raises(DcgameError, match=r"^batch\.seeds: the excitation draws from the dither stream"):
        simulate(model, no_seeds, excitation=Dither(sigma=0.1))
    with pytest.raises(DcgameError, match=r"^mjls\.transition: expected 2x2 for 2 modes, got 3x3$"):
        simulate(model, small, control=MarkovJumpLQR(transition=np.full((3, 3), 1 / 3)))
    with pytest.raises(DcgameError, match=r"^dither\.sigma: expected a non-negative number, got -0\.1$"):
        Dither(sigma=-0.1)


def _three_mode_two_input_model():
    rng = np.random.default_rng(11)
    n, m, p, M = 3, 2, 2, 3
    A = np.stack([0.3 * rng.standard_normal((n, n)) + np.diag(rng.uniform(0.7, 1.2, n)) for _ in range(M)])
    return SwitchedLinearModel(
        A=A, B=rng.standard_normal((M, n, m)), C=rng.standard_normal((M, p, n)), W=0.02 * np.eye(n),
        V=0.05 * np.eye(p), likelihood_cov=np.stack([0.1 * np.eye(p), 0.2 * np.eye(p), 0.15 * np.eye(p)]),
        Q=np.stack([np.eye(n), 2 * np.eye(n), np.diag([1.0, 2.0, 3.0])]), x0=np.array([1.0, -0.5, 0.3]),
    )  # fmt: skip


PI3 = np.array([[0.95, 0.03, 0.02], [0.04, 0.9, 0.06], [0.05, 0.05, 0.9]])


@pytest.mark.parametrize(
    "options",
    [
        {"excitation": ActiveDesign(delta_max=0.4, weight=0.05)},
        {"excitation": ActiveDesign(delta_max=0.2, weight=2.0)},
        {"control": MarkovJumpLQR(transition=PI3, use="map")},
        {"excitation": BeliefProbing(sigma_max=0.2)},
    ],  # fmt: skip
    ids=["active_wide", "active_dear", "mjls_map", "entropy"],
)
def test_two_inputs_three_modes_numpy_and_compiled_agree(options):
    """m = 2: the compiled active design runs the exact trust-region solve (eigh + secular
    equation) lane by lane; it must agree with the batched numpy solver."""
    model = _three_mode_two_input_model()
    seeds, T = [5, 6], 120
    chain = MarkovSchedule(PI3, seed=2)
    modes = np.stack([chain.for_noise_seed(s).modes(T) for s in seeds])
    batch = _batch(model, modes, seeds, [0.5, 4.0])
    options = options | {"metrics": CostMetrics(), "traces": True}
    reference = simulate(model, batch, backend="numpy", **options)
    compiled = simulate(model, batch, backend="numba", kernel="scalar", **options)
    _assert_close(compiled, reference)
    assert np.all(reference.extra["probe_energy"] > 0) or "control" in options
