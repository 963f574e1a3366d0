"""The compiled belief LQR's warm start (issue 13): reuse of P at an unchanged belief, and the predictor.

``BeliefLQR(warm_start="reuse")`` keeps P without any Newton iteration when π_k is bitwise equal
to the belief at which P was accepted; ``"predict"`` also starts Newton from a finite-difference
extrapolation when the belief moved. Checked against independent facts: the belief traces (a
reuse happens exactly at the steps whose belief equals the previous step's), scipy's
``solve_discrete_are`` at each recorded belief, a plant whose two modes are identical (the belief
never moves, so only the first step solves), the numpy reference, and the invariances the engine
promises (a trajectory's numbers do not depend on its batch-mates, the layout or the blocks).
"""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scipy.linalg

from dcgame.components.control import WARM_STARTS, BeliefLQR
from dcgame.engine import TrajectoryBatch, simulate
from dcgame.engine.kernels.lanes import LANE_WIDTHS
from dcgame.errors import DcgameError
from dcgame.model import SwitchedLinearModel
from dcgame.noise import noise_for_seeds
from dcgame.schedules import FixedSchedule, PeriodicSchedule
from dcgame.studies.paper import part1_sweep, part2_sweep
from test_kernel import random_three_mode_model, three_mode_schedules

MOVING = ("reuse", "predict")
LANES = LANE_WIDTHS["lanes"]
T = 300


def paper_mixed_batch() -> tuple[SwitchedLinearModel, TrajectoryBatch]:
    """15 trajectories of the paper plant: fixed and periodic schedules at β from 1e-8 (a belief
    that moves every step) to 200 (a belief that sticks at the floor for long stretches)."""
    model = part1_sweep().model
    schedules = np.stack([FixedSchedule(j).modes(T) for j in (0, 1)] + [PeriodicSchedule(100).modes(T)])
    w, v = noise_for_seeds([1, 2], model.W, model.V, T)
    rows = [(s, b) for s in range(3) for b in (1.0, 8.0, 1e-8, 50.0, 200.0)]
    batch = TrajectoryBatch(
        schedules=schedules, schedule_index=np.array([s for s, _ in rows]), w=w, v=v,
        noise_index=np.arange(len(rows)) % 2, R=np.stack([np.eye(1) * (0.25 + j % 4) for j in range(15)]),
        beta=np.array([b for _, b in rows]),
    )  # fmt: skip
    return model, batch


def three_mode_batch() -> tuple[SwitchedLinearModel, TrajectoryBatch]:
    model = random_three_mode_model(11)
    schedules = three_mode_schedules(150)
    w, v = noise_for_seeds([3, 4], model.W, model.V, 150)
    batch = TrajectoryBatch(
        schedules=schedules, schedule_index=np.array([0, 1, 2, 0, 1, 2]), w=w, v=v,
        noise_index=np.array([0, 0, 1, 1, 0, 1]),
        R=np.stack([np.diag([0.5, 2.0]), np.eye(2), 3 * np.eye(2), np.eye(2), np.diag([1.0, 4.0]),
                    np.eye(2)]),
        beta=np.array([1.0, 2.0, 0.5, 4.0, 1.0, 1.5]),
    )  # fmt: skip
    return model, batch


def subset(batch: TrajectoryBatch, rows) -> TrajectoryBatch:
    rows = np.asarray(rows)
    return TrajectoryBatch(
        schedules=batch.schedules, schedule_index=batch.schedule_index[rows], w=batch.w, v=batch.v,
        noise_index=batch.noise_index[rows], R=batch.R[rows], beta=batch.beta[rows],
    )  # fmt: skip


def run(model, batch, warm_start, **kwargs):
    return simulate(model, batch, backend="numba", control=BeliefLQR(warm_start=warm_start), **kwargs)


def unchanged_steps(belief: np.ndarray) -> np.ndarray:
    """(N, T) mask: step k ≥ 1 whose belief is bitwise the belief of step k − 1 (False at k = 0)."""
    same = np.zeros(belief.shape[:2], dtype=bool)
    same[:, 1:] = np.all(belief[:, 1:] == belief[:, :-1], axis=2)
    return same


def scipy_gain(model, belief: np.ndarray, R: np.ndarray) -> np.ndarray:
    """K(π) = (R + B̄ᵀPB̄)⁻¹B̄ᵀPĀ with P from scipy's DARE on the belief-averaged plant."""
    A = np.einsum("i,ijk->jk", belief, model.A)
    B = np.einsum("i,ijk->jk", belief, model.B)
    Q = np.einsum("i,ijk->jk", belief, model.Q)
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def identical_modes_model() -> SwitchedLinearModel:
    """The paper plant's mode 0 twice: equal likelihoods, so π_k = π_0 bitwise at every step."""
    paper = part1_sweep().model
    twice = lambda a: np.stack([a[0], a[0]])  # noqa: E731
    return SwitchedLinearModel(
        A=twice(paper.A), B=twice(paper.B), C=twice(paper.C), W=paper.W, V=paper.V,
        likelihood_cov=twice(paper.likelihood_cov), Q=twice(paper.Q), x0=paper.x0,
    )  # fmt: skip


@pytest.fixture(scope="module")
def mixed():
    return paper_mixed_batch()


@pytest.mark.parametrize("warm_start", MOVING)
def test_reuse_happens_exactly_at_the_steps_whose_belief_did_not_move(mixed, warm_start):
    model, batch = mixed
    result = run(model, batch, warm_start, traces=True)
    reused = unchanged_steps(result.traces["belief"]).sum(axis=1)
    np.testing.assert_array_equal(result.dare_stats[:, 2], reused)
    # Both kinds of trajectory are there, and the first lane group of eight mixes them.
    assert (reused == 0).any() and (reused > 100).any()
    assert len(set(reused[:8] > 0)) == 2
    # Every step is counted once: Newton-solved, doubled or reused (Newton steps have ≥ 1 iteration).
    assert np.all(result.dare_stats[:, 1] + result.dare_stats[:, 2] <= T)
    assert np.all(result.dare_stats[:, 0] >= T - result.dare_stats[:, 1] - result.dare_stats[:, 2])


def test_the_plain_warm_start_reuses_nothing(mixed):
    model, batch = mixed
    result = run(model, batch, "previous")
    np.testing.assert_array_equal(result.dare_stats[:, 2], 0)


@pytest.mark.parametrize("warm_start", ["previous", *MOVING])
def test_a_belief_that_never_moves_is_solved_once(warm_start):
    model = identical_modes_model()
    w, v = noise_for_seeds([5], model.W, model.V, 120)
    batch = TrajectoryBatch(
        schedules=np.zeros((1, 120), dtype=np.int64), schedule_index=np.zeros(3, np.int64), w=w, v=v,
        noise_index=np.zeros(3, np.int64), R=np.stack([np.eye(1) * r for r in (0.25, 1, 16)]),
        beta=np.ones(3),
    )  # fmt: skip
    result = run(model, batch, warm_start, traces=True)
    belief = result.traces["belief"]
    assert np.all(belief == belief[:, :1]) and not np.all(belief == 0.5)
    if warm_start == "previous":  # one doubling at k = 0, then one Newton iteration per step
        np.testing.assert_array_equal(result.dare_stats, [[119, 1, 0]] * 3)
    else:  # the doubling at k = 0, then P kept: no iteration at all
        np.testing.assert_array_equal(result.dare_stats, [[0, 1, 119]] * 3)
    for t in range(3):
        K = scipy_gain(model, belief[t, 0], batch.R[t])
        gains = result.traces["gain"][t]
        np.testing.assert_allclose(gains, np.broadcast_to(K, gains.shape), rtol=1e-10, atol=0)
        if warm_start != "previous":  # the same P every step, so the same K bit for bit
            assert np.all(gains == gains[:1])


@pytest.mark.parametrize("warm_start", MOVING)
@pytest.mark.parametrize("plant", ["paper", "three modes"])
def test_gains_equal_scipy_dare_at_the_recorded_belief(mixed, warm_start, plant):
    model, batch = mixed if plant == "paper" else three_mode_batch()
    rows = [0, 3, 4, 6, 7, 12] if plant == "paper" else range(batch.size)
    batch = subset(batch, rows)
    result = run(model, batch, warm_start, traces=True)
    belief, gains = result.traces["belief"], result.traces["gain"]
    same = unchanged_steps(belief)
    if plant == "paper":
        assert same.sum() > 300  # reused steps are among those checked
    worst = worst_reused = 0.0
    for t in range(batch.size):
        for k in range(belief.shape[1]):
            K = scipy_gain(model, belief[t, k], batch.R[t])
            err = np.linalg.norm(gains[t, k] - K) / np.linalg.norm(K)
            worst = max(worst, err)
            if same[t, k]:
                worst_reused = max(worst_reused, err)
    assert worst <= 1e-10, worst
    assert worst_reused <= 1e-10, worst_reused
    assert result.dare_stats[:, 0].sum() > 0


@pytest.mark.parametrize("warm_start", MOVING)
def test_a_trajectory_does_not_depend_on_its_batch_mates(mixed, warm_start):
    model, batch = mixed
    whole = run(model, batch, warm_start)
    order = np.random.default_rng(13).permutation(batch.size)
    mixed_up = run(model, subset(batch, order), warm_start)
    fields = ("J_total", "E_pi", "E_K", "delays", "switch_times", "dare_stats")
    for name in fields:
        np.testing.assert_array_equal(getattr(mixed_up, name), getattr(whole, name)[order], err_msg=name)
    # A trajectory that reuses P, alone and among lanes that never reuse (and the other way round).
    reusing = int(np.flatnonzero(whole.dare_stats[:, 2] > 0)[0])
    moving = np.flatnonzero(whole.dare_stats[:, 2] == 0)
    for t, mates in ((reusing, moving), (int(moving[0]), np.flatnonzero(whole.dare_stats[:, 2] > 0))):
        alone = run(model, subset(batch, [t]), warm_start)
        among = run(model, subset(batch, [*mates[:3], t, *mates[3:7]]), warm_start)
        for name in fields:
            np.testing.assert_array_equal(getattr(alone, name)[0], getattr(whole, name)[t], err_msg=name)
            np.testing.assert_array_equal(getattr(among, name)[3], getattr(whole, name)[t], err_msg=name)


@pytest.mark.parametrize("warm_start", MOVING)
def test_layouts_and_blocks_give_the_same_bits(mixed, warm_start):
    model, batch = mixed
    lanes = run(model, batch, warm_start, kernel="lanes")
    fields = ("J_total", "E_pi", "E_K", "delays", "switch_times", "dare_stats")
    others = [run(model, batch, warm_start, kernel="scalar")]
    others += [run(model, batch, warm_start, block_steps=steps) for steps in (1, 7)]
    for other in others:
        for name in fields:
            np.testing.assert_array_equal(getattr(other, name), getattr(lanes, name), err_msg=name)


@pytest.mark.parametrize("warm_start", MOVING)
def test_compiled_equals_the_numpy_reference(warm_start):
    sweep = part2_sweep(2)
    batch, _ = sweep.batch()
    cases = [(sweep.model, batch), three_mode_batch()]
    for model, b in cases:
        fast = run(model, b, warm_start)
        slow = simulate(model, b, backend="numpy")
        for name in ("J_total", "E_pi", "E_K"):
            np.testing.assert_allclose(getattr(fast, name), getattr(slow, name), rtol=1e-10, err_msg=name)
        np.testing.assert_array_equal(fast.delays, slow.delays)
        np.testing.assert_array_equal(fast.switch_times, slow.switch_times)


def test_the_predictor_lowers_the_iterations_where_the_belief_moves():
    sweep = part2_sweep(2)
    batch, _ = sweep.batch()
    stats = {ws: run(sweep.model, batch, ws).dare_stats.sum(axis=0) for ws in ("previous", *MOVING)}
    # Reuse takes the unchanged steps out of the Newton count one for one; the predictor then
    # saves second iterations at steps where the belief moved (measured 1.25 -> 1.12 -> 0.99 per step).
    assert stats["reuse"][0] < stats["previous"][0]
    assert stats["predict"][0] < 0.95 * stats["reuse"][0]


def test_an_unknown_warm_start_is_refused_in_one_line(mixed):
    model, batch = mixed
    with pytest.raises(DcgameError) as err:
        run(model, subset(batch, [0]), "fast")
    assert str(err.value) == (
        "control.warm_start: expected one of 'previous', 'reuse', 'predict', 'table', got 'fast'"
    )


def test_a_study_file_chooses_the_warm_start_and_a_bad_one_exits_2(tmp_path, capsys):
    from dcgame.cli import main
    from dcgame.experiment.toml import dumps_toml, load_study_file

    data = load_study_file(Path(__file__).resolve().parents[1] / "examples" / "paper.toml")
    data["parts"][1]["seeds"] = {"start": 1018, "count": 1}
    for scenario in data["scenarios"]:
        scenario["control"] = {"name": "belief_lqr", "warm_start": "predict"}
    good = tmp_path / "good.toml"
    good.write_text(dumps_toml(data))
    assert main(["run", str(good), "--no-figures", "--out", str(tmp_path / "out")]) == 0
    runs = pd.read_csv(tmp_path / "out" / "part2_runs.csv")
    assert len(runs) == 35 and runs["J_total"].notna().all()
    data["scenarios"][1]["control"]["warm_start"] = "guess"
    bad = tmp_path / "bad.toml"
    bad.write_text(dumps_toml(data))
    capsys.readouterr()
    assert main(["run", str(bad), "--out", str(tmp_path / "never")]) == 2
    assert capsys.readouterr().err == (
        "dcgame run: error: scenarios[1].control.warm_start: expected one of 'previous', 'reuse', 'predict', "
        "'table', got 'guess'\n"
    )
    assert not (tmp_path / "never").exists()


def test_the_default_warm_start_leaves_study_fingerprints_as_they_were():
    from dcgame.experiment.spec import to_plain

    # Before the parameter existed a named belief LQR fingerprinted as {"name", "params": {}}.
    assert to_plain(BeliefLQR(), for_fingerprint=True) == {"name": "belief_lqr", "params": {}}
    chosen = to_plain(BeliefLQR(warm_start="predict"), for_fingerprint=True)
    assert chosen == {"name": "belief_lqr", "params": {"warm_start": "predict"}}
    # The manifest's resolved specification still names the default.
    assert to_plain(BeliefLQR()) == {"name": "belief_lqr", "params": {"warm_start": "previous"}}


# --------------------------------------------------------------------------- one kernel per code path


@dataclasses.dataclass(frozen=True, eq=False)
class HistoryCompiledIn(BeliefLQR):
    """ "previous" run on the kernel that keeps the warm-start history (the code of before the
    default kernel was pruned): the history is compiled in and switched off by the options."""

    def compiled_constants(self) -> dict[str, bool]:
        return {"BELIEF_LQR_HISTORY": True, "BELIEF_LQR_TABLE": False}


def components_with(control):
    from dcgame.engine import resolve_components

    return resolve_components(part1_sweep().model, control=control)


def run_block_names(source: str) -> set[str]:
    (run_block,) = [f for f in ast.parse(source).body if getattr(f, "name", "") == "run_block"]
    return {n.id for n in ast.walk(run_block) if isinstance(n, ast.Name)}


def test_the_default_kernel_has_no_history_code_and_the_options_share_one_kernel():
    from dcgame.engine.compose import compile_status, kernel_source

    default = kernel_source(components_with(BeliefLQR()), LANES)
    chosen = {ws: kernel_source(components_with(BeliefLQR(warm_start=ws)), LANES) for ws in MOVING}
    assert chosen["reuse"] == chosen["predict"] != default  # predict is a run-time option of that kernel
    table = kernel_source(components_with(BeliefLQR(warm_start="table")), LANES)
    assert table not in (default, chosen["reuse"])
    for name in ("BELIEF_LQR_HISTORY", "BELIEF_LQR_TABLE"):  # folded in, never left to numba
        assert name not in default + chosen["reuse"] + table
    assert "_table_gain_lanes" in run_block_names(table)
    assert "_table_gain_lanes" not in run_block_names(default) | run_block_names(chosen["reuse"])
    # The predictor's bound appears in the entry point only where the history is compiled in.
    assert "PREDICT_MAX_RATIO" not in run_block_names(default)
    assert "PREDICT_MAX_RATIO" in run_block_names(chosen["predict"])
    status = {ws: compile_status(components_with(BeliefLQR(warm_start=ws)), LANES) for ws in WARM_STARTS}
    paths = {ws: s["path"] for ws, s in status.items()}
    assert paths["reuse"] == paths["predict"] != paths["previous"]
    assert len({paths["previous"], paths["reuse"], paths["table"]}) == 3
    # A class stands for its default parameters.
    classes = [type(c) for c in components_with(BeliefLQR())]
    assert kernel_source(classes, LANES) == default
    assert BeliefLQR().compiled_key() != BeliefLQR(warm_start="reuse").compiled_key()
    assert BeliefLQR(warm_start="reuse").compiled_key() == BeliefLQR(warm_start="predict").compiled_key()


@pytest.mark.parametrize("kernel", ["lanes", "scalar"])
def test_the_pruned_default_kernel_gives_the_bits_of_the_kernel_with_the_history(mixed, kernel):
    from dcgame.engine.compose import compile_status

    model, batch = mixed
    pruned, full = BeliefLQR(), HistoryCompiledIn()
    paths = [compile_status(components_with(c), LANES)["path"] for c in (pruned, full)]
    assert paths[0] != paths[1]
    a = simulate(model, batch, backend="numba", control=pruned, kernel=kernel, traces=True)
    b = simulate(model, batch, backend="numba", control=full, kernel=kernel, traces=True)
    fields = ("J_total", "E_pi", "E_K", "delays", "switch_times", "dare_stats", "diverged_at")
    for name in fields:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    for name in ("state", "input", "estimate", "belief", "loglik", "gain", "mode"):
        np.testing.assert_array_equal(a.traces[name], b.traces[name], err_msg=name)
    assert a.dare_stats[:, 2].sum() == 0  # "previous" reuses nothing on either kernel


def test_two_components_with_one_constant_name_are_refused():
    from dcgame.components.excitation import NoExcitation
    from dcgame.engine.compose import kernel_source

    @dataclasses.dataclass(frozen=True, eq=False)
    class Clashing(NoExcitation):
        def compiled_constants(self) -> dict[str, bool]:
            return {"BELIEF_LQR_HISTORY": False}

    components = list(components_with(BeliefLQR()))
    components[3] = Clashing()
    with pytest.raises(DcgameError) as err:
        kernel_source(components, LANES)
    assert str(err.value) == (
        "excitation: compiled constant 'BELIEF_LQR_HISTORY' of Clashing is already used by another "
        "component; prefix it with the component's name"
    )


# --------------------------------------------------------------------------- the P-table start


def imm_batch(seeds: int = 2):
    from dcgame.changedetection import IMMDetector

    sweep = part2_sweep(seeds)
    batch, _ = sweep.batch()
    return sweep.model, batch, IMMDetector()


def test_the_table_start_takes_one_newton_iteration_where_the_imm_belief_moves():
    model, batch, imm = imm_batch()
    stats = {ws: run(model, batch, ws, detector=imm).dare_stats.sum(axis=0) for ws in ("previous", "table")}
    steps = batch.size * part2_sweep(2).horizon
    # Under the IMM rule the belief moves by about 1e-2 per step: from P_{k-1} Newton needs about
    # 3.8 iterations; from the tabulated P(π_k) one, and no doubling from scratch at the first step.
    assert stats["previous"][0] > 3 * steps
    assert stats["table"][0] <= 1.01 * steps
    assert stats["table"][1] == 0 and stats["previous"][1] >= batch.size


def test_table_gains_equal_scipy_dare_at_the_recorded_belief(mixed):
    model, batch = mixed  # beta from 1e-8 (a belief that moves every step) to 200
    result = run(model, batch, "table", traces=True)
    belief, gains = result.traces["belief"], result.traces["gain"]
    worst = 0.0
    for t in range(batch.size):
        for k in range(0, belief.shape[1], 3):
            K = scipy_gain(model, belief[t, k], batch.R[t])
            worst = max(worst, np.linalg.norm(gains[t, k] - K) / np.linalg.norm(K))
    assert worst <= 1e-10, worst
    assert np.all(result.dare_stats[:, 0] >= T) and np.all(result.dare_stats[:, 1:] == 0)


def test_the_table_start_equals_the_numpy_reference_and_the_plain_start():
    model, batch, imm = imm_batch()
    for detector in (None, imm):
        kwargs = {"detector": detector} if detector is not None else {}
        table = run(model, batch, "table", **kwargs)
        plain = run(model, batch, "previous", **kwargs)
        for other in (plain, simulate(model, batch, backend="numpy", **kwargs)):
            for name in ("J_total", "E_pi", "E_K"):
                got, want = getattr(table, name), getattr(other, name)
                np.testing.assert_allclose(got, want, rtol=1e-8, err_msg=name)
            np.testing.assert_array_equal(table.delays, other.delays)


def test_the_table_start_does_not_depend_on_batch_mates_layout_or_blocks(mixed):
    model, batch = mixed
    whole = run(model, batch, "table")
    order = np.random.default_rng(5).permutation(batch.size)
    others = [(run(model, subset(batch, order), "table"), order)]
    others += [(run(model, subset(batch, [4]), "table"), [4])]
    others += [(run(model, batch, "table", kernel="scalar"), slice(None))]
    others += [(run(model, batch, "table", block_steps=7), slice(None))]
    for other, rows in others:
        for name in ("J_total", "E_pi", "E_K", "delays", "switch_times", "dare_stats"):
            np.testing.assert_array_equal(getattr(other, name), getattr(whole, name)[rows], err_msg=name)


def test_the_table_start_is_refused_on_a_three_mode_plant():
    model, batch = three_mode_batch()
    with pytest.raises(DcgameError) as err:
        run(model, batch, "table")
    assert str(err.value) == (
        "control.warm_start: 'table' needs a two-mode plant (its P table is a function of π_0), "
        "this model has 3 modes"
    )


def test_a_dare_that_breaks_down_while_the_table_is_built_is_reported_in_one_line(mixed, monkeypatch):
    import dcgame.components.control as control

    def breaks_down(*args, **kwargs):
        raise DcgameError("DARE: doubling overflowed; is (A, B) stabilisable and (A, Q) detectable?")

    monkeypatch.setattr(control, "build_gain_table", breaks_down)
    monkeypatch.setattr(control, "_P_TABLES", {})
    model, batch = mixed
    with pytest.raises(DcgameError) as err:
        run(model, subset(batch, [0]), "table")
    assert str(err.value) == (
        "control.warm_start: 'table' tabulates P(π) on all of π_0 ∈ [0, 1], and the averaged DARE has no "
        "stabilising solution somewhere there (DARE: doubling overflowed; is (A, B) stabilisable and (A, Q) "
        "detectable?); use another warm start"
    )


def test_the_table_start_survives_a_plant_whose_averaged_input_vanishes_inside_the_interval():
    # B_1 = -B_0: each mode alone is stabilisable, the averaged input matrix is zero at π_0 = 1/2,
    # and the tabulated P is huge near it: Newton still solves, or the doubling fallback does.
    paper = part1_sweep().model
    model = dataclasses.replace(paper, B=np.stack([paper.B[0], -paper.B[0]]))
    _, batch = paper_mixed_batch()
    batch = subset(batch, [0, 2, 7, 12])
    table = run(model, batch, "table", traces=True)
    belief, gains = table.traces["belief"], table.traces["gain"]
    for t in range(batch.size):
        for k in range(0, belief.shape[1], 25):
            K = scipy_gain(model, belief[t, k], batch.R[t])
            np.testing.assert_allclose(gains[t, k], K, rtol=1e-8, atol=0)
