"""The six tests issue 14's hand-made mutation run found missing; each fails on the mutant named.

1. relative cost normalised by the first r_s of the grid instead of ``baseline_r_s``;
2. ``>=`` changed to ``>`` at the detection threshold in either compiled kernel;
3. the per-chunk configuration check skipped when resuming a campaign;
4. ``observer.P0`` in a study file accepted without its positive-semidefinite check;
5. the Joseph-form covariance update replaced by (I − LC)P;
6. the belief-weighted Q̄ replaced by Q₀ (numpy controller and both compiled kernels).
"""

from __future__ import annotations

import shutil
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from conftest import make_batch
from dcgame.controller import belief_gain
from dcgame.detector import DetectorConfig
from dcgame.engine import simulate
from dcgame.errors import DcgameError
from dcgame.model import SwitchedLinearModel, paper_model
from dcgame.observers import kalman_gain_sequence
from dcgame.schedules import FixedSchedule, PeriodicSchedule
from dcgame.studies.campaign import CHUNK_DIR, plan_chunks, run_campaign
from dcgame.studies.sweep import Scenario, Sweep, run_sweep
from dcgame.study import Study
from dcgame.studyfile import load_study_file

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


# 1 ------------------------------------------------------------------ relative cost and baseline_r_s


def _check_relative_to_baseline(runs, baseline: float) -> None:
    """𝒥(r_s) = 100·J(r_s)/J(baseline) within each (seed, scenario), from the J_total column."""
    for _, group in runs.groupby(["seed", "scenario"]):
        J_base = group.loc[group["r_s"] == baseline, "J_total"].to_numpy()
        assert J_base.shape == (1,)
        expected = 100.0 * group["J_total"].to_numpy() / J_base[0]
        np.testing.assert_allclose(group["relative_cost_pct"].to_numpy(), expected, rtol=1e-15)
        assert group.loc[group["r_s"] == baseline, "relative_cost_pct"].item() == 100.0


def test_relative_cost_uses_the_baseline_not_the_first_r_s_of_the_grid() -> None:
    scenarios = (Scenario("fixed", FixedSchedule(0), 1.0), Scenario("H10", PeriodicSchedule(10), 4.0))
    sweep = Sweep(paper_model(), scenarios, (4.0, 0.25, 1.0), (1018, 1019), 40, 0.25)
    runs = run_sweep(sweep).runs
    _check_relative_to_baseline(runs, 0.25)
    assert not np.allclose(runs.loc[runs["r_s"] == 4.0, "relative_cost_pct"], 100.0)


def test_a_study_file_whose_baseline_is_not_first_normalises_by_the_baseline() -> None:
    data = load_study_file(EXAMPLES / "paper.toml")
    data.update(horizon=40)
    data["controller"] = {"r_s": [2.0, 0.25, 8.0], "baseline_r_s": 0.25}
    data["parts"][1]["seeds"] = {"start": 1018, "count": 2}
    result = Study.from_dict(data).run()
    _check_relative_to_baseline(result.parts["part2"].runs, 0.25)


# 2 ------------------------------------------------------------------ threshold equality, compiled kernels


def _twin_mode_model() -> SwitchedLinearModel:
    """Two identical modes: every likelihood ratio is 1, so the belief never moves from π_0."""
    m = paper_model()
    return SwitchedLinearModel(A=np.stack([m.A[0]] * 2), B=np.stack([m.B[0]] * 2), C=np.stack([m.C[0]] * 2),
                               W=m.W, V=m.V, likelihood_cov=m.likelihood_cov, Q=m.Q, x0=m.x0)  # fmt: skip


@pytest.mark.parametrize("kernel", ["scalar", "lanes"])
def test_a_belief_exactly_at_the_threshold_counts_as_detected_in_the_compiled_kernels(kernel: str) -> None:
    model = _twin_mode_model()
    schedule = np.array([[0] * 10 + [1] * 10])  # one switch, at k = 10, to mode 1
    batch = make_batch(model, schedule, [7], [(0, 0, 1.0, 1.0)])
    first = simulate(model, batch, traces=True, backend="numba", kernel=kernel)
    at_switch = float(first.traces["belief"][0, 10, 1])  # π_{10, θ_10}
    assert 0.0 < at_switch < 1.0
    detector = DetectorConfig(threshold=at_switch)  # the belief equals the threshold exactly
    result = simulate(model, batch, detector=detector, backend="numba", kernel=kernel)
    assert result.delays[0, 0] == 0.0  # docs/protocol.md: the first k with π_{k,θ_k} >= threshold
    numpy_result = simulate(model, batch, detector=detector, backend="numpy")
    assert numpy_result.delays[0, 0] == 0.0


# 3 ------------------------------------------------------------------ per-chunk check on resume


def test_a_chunk_from_another_configuration_is_refused_when_resuming(tmp_path: Path) -> None:
    seeds = tuple(range(1018, 1024))
    scenarios = (
        Scenario("fixed_beta1", FixedSchedule(0), 1.0),
        Scenario("H20_beta4", PeriodicSchedule(20), 4.0),
    )

    def sweep(horizon: int) -> Sweep:
        return Sweep(paper_model(), scenarios, (0.25, 1.0), seeds, horizon, 0.25)

    run_campaign(sweep(40), tmp_path / "a", chunk_size=3, progress=False)
    run_campaign(sweep(50), tmp_path / "b", chunk_size=3, progress=False)  # same seeds, rows and names
    name = plan_chunks(seeds, 3)[1].name
    for kind in ("runs", "delays"):  # the folder-level campaign.json of "a" still matches
        shutil.copy(tmp_path / "b" / CHUNK_DIR / f"{name}.{kind}.parquet",
                    tmp_path / "a" / CHUNK_DIR / f"{name}.{kind}.parquet")  # fmt: skip
    with pytest.raises(
        DcgameError, match=r"written by another campaign configuration; delete it to recompute$"
    ):
        run_campaign(sweep(40), tmp_path / "a", chunk_size=3, progress=False)


# 4 ------------------------------------------------------------------ observer.P0 must be PSD


def test_an_indefinite_observer_P0_in_a_study_file_is_refused() -> None:
    data = load_study_file(EXAMPLES / "paper.toml")
    data["observer"] = {"kind": "kalman", "P0": [[1.0, 0.0, 0.0], [0.0, -0.5, 0.0], [0.0, 0.0, 1.0]]}
    with pytest.raises(
        DcgameError, match=r"^observer\.P0: not positive semidefinite \(smallest eigenvalue -0\.5\)$"
    ):
        Study.from_dict(data)
    data["observer"]["P0"] = [[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]  # eigenvalues 3, -1, 1
    with pytest.raises(
        DcgameError, match=r"^observer\.P0: not positive semidefinite \(smallest eigenvalue -1\)$"
    ):
        Study.from_dict(data)


# 5 ------------------------------------------------------------------ Joseph form vs an exact oracle


def _exact_kalman_gains(model: SwitchedLinearModel, P0: np.ndarray, steps: int, mode: int) -> np.ndarray:
    """The Kalman gains in exact rational arithmetic (fractions): P = (I − LC)P⁻ is exact there."""

    def mat(a):
        return [[Fraction(float(x)) for x in row] for row in np.atleast_2d(a)]

    def mul(X, Y):
        return [
            [sum(X[i][k] * Y[k][j] for k in range(len(Y))) for j in range(len(Y[0]))] for i in range(len(X))
        ]

    def add(X, Y, sign=1):
        return [[a + sign * b for a, b in zip(r, s)] for r, s in zip(X, Y)]

    def tr(X):
        return [list(r) for r in zip(*X)]

    def inv2(S):
        (a, b), (c, d) = S
        det = a * d - b * c
        return [[d / det, -b / det], [-c / det, a / det]]

    A, C, W, V, P = mat(model.A[mode]), mat(model.C[mode]), mat(model.W), mat(model.V), mat(P0)
    eye = [[Fraction(int(i == j)) for j in range(len(A))] for i in range(len(A))]
    gains = []
    for _ in range(steps):
        P_pred = add(mul(mul(A, P), tr(A)), W)
        L = mul(mul(P_pred, tr(C)), inv2(add(mul(mul(C, P_pred), tr(C)), V)))
        P = mul(add(eye, mul(L, C), -1), P_pred)
        gains.append([[float(x) for x in row] for row in L])
    return np.array(gains)


def test_kalman_gains_match_exact_arithmetic_on_an_ill_conditioned_filter() -> None:
    # Tiny Σ_v against a large P_0: the simple form (I − LC)P⁻ loses about 7e-11 (relative) of the
    # gains here within six steps, the Joseph form keeps 3e-13.
    m = paper_model()
    model = SwitchedLinearModel(A=m.A, B=m.B, C=m.C, W=m.W, V=1e-8 * np.eye(2),
                                likelihood_cov=m.likelihood_cov, Q=m.Q, x0=m.x0)  # fmt: skip
    P0 = 1e4 * np.eye(3)
    steps = 6
    gains = kalman_gain_sequence(model, steps, P0=P0)
    exact = np.stack([_exact_kalman_gains(model, P0, steps, i) for i in range(2)], axis=1)
    error = np.max(np.abs(gains - exact)) / np.max(np.abs(exact))
    assert error < 1e-11


# 6 ------------------------------------------------------------------ the belief-weighted Q̄


def _distinct_Q_model() -> SwitchedLinearModel:
    m = paper_model()
    Q = np.stack([2.0 * np.eye(3), np.diag([8.0, 0.5, 3.0])])  # Q_0 ≠ Q_1
    return SwitchedLinearModel(A=m.A, B=m.B, C=m.C, W=m.W, V=m.V, likelihood_cov=m.likelihood_cov, Q=Q,
                               x0=m.x0, mode_names=m.mode_names)  # fmt: skip


def _scipy_gain(model: SwitchedLinearModel, pi: np.ndarray, R: np.ndarray) -> np.ndarray:
    A, B, Q = (np.einsum("m,mij->ij", pi, X) for X in (model.A, model.B, model.Q))
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def test_belief_gain_uses_the_belief_weighted_state_weight() -> None:
    model = _distinct_Q_model()
    beliefs = np.array([[1.0, 0.0], [0.3, 0.7], [0.0, 1.0]])
    R = np.stack([0.5 * np.eye(1)] * 3)
    K, _ = belief_gain(beliefs, model, R)
    for k, pi in enumerate(beliefs):
        np.testing.assert_allclose(K[k], _scipy_gain(model, pi, R[k]), rtol=1e-9)


@pytest.mark.parametrize("backend, kernel", [("numba", "scalar"), ("numba", "lanes"), ("numpy", "auto")])
def test_the_engine_gain_is_the_lqr_gain_of_the_belief_weighted_model(backend: str, kernel: str) -> None:
    model = _distinct_Q_model()
    schedule = np.array([[0] * 15 + [1] * 15])
    batch = make_batch(model, schedule, [3], [(0, 0, 0.5, 0.02)])  # slow detector: mixed beliefs
    result = simulate(model, batch, traces=True, backend=backend, kernel=kernel)
    belief, gain = result.traces["belief"][0], result.traces["gain"][0]
    mixed = [k for k in range(30) if 0.05 < belief[k, 1] < 0.95]
    assert len(mixed) >= 2  # steps where Q̄ differs from both Q_0 and Q_1
    for k in mixed + [0, 29]:
        np.testing.assert_allclose(gain[k], _scipy_gain(model, belief[k], 0.5 * np.eye(1)), rtol=1e-8)


# Survivors of the mutmut run on dcgame.metrics (benchmarks/results/mutation.md) ---------------------


def test_belief_error_of_three_modes_is_the_total_variation_per_trajectory() -> None:
    from dcgame.metrics import belief_error_step

    belief = np.array([[0.2, 0.5, 0.3], [0.1, 0.1, 0.8]])
    # TV(π, e_θ) = ½ Σ_i |π_i − 1[θ = i]|: ½(0.2 + 0.5 + 0.3) and ½(0.1 + 0.1 + 0.2)
    np.testing.assert_allclose(belief_error_step(belief, np.array([1, 2])), [0.5, 0.2], rtol=1e-15)


def test_the_delay_tracker_keeps_its_own_copy_of_the_modes() -> None:
    from dcgame.metrics import DelayTracker

    tracker = DelayTracker(1, 2, 0.9)
    buffer = np.array([0])
    for k, (mode, pi) in enumerate([(0, 1.0), (1, 0.5), (1, 0.95)]):
        buffer[0] = mode  # the caller reuses one buffer for θ_k, as a block loop would
        tracker.update(k, buffer, np.array([pi]))
    assert tracker.n_switches[0] == 1 and tracker.switch_times[0, 0] == 1 and tracker.delays[0, 0] == 1.0


def test_detection_delays_has_one_column_per_switch_of_the_busiest_trajectory() -> None:
    from dcgame.metrics import detection_delays

    modes = np.array([[0, 0, 1, 1, 1, 1], [0, 1, 1, 0, 0, 0]])  # 1 and 2 switches
    pi = np.ones_like(modes, dtype=float)
    times, delays = detection_delays(modes, pi, 0.99)
    assert times.shape == (2, 2) and delays.shape == (2, 2)
    np.testing.assert_array_equal(times, [[2, -1], [1, 3]])
    np.testing.assert_array_equal(delays, [[0.0, np.nan], [0.0, 0.0]])


def test_a_failed_switch_makes_only_its_own_trajectory_nan() -> None:
    from dcgame.metrics import aggregate_delay

    np.testing.assert_array_equal(aggregate_delay(np.array([[1.0, np.nan], [2.0, 3.0]])), [np.nan, 5.0])
    np.testing.assert_array_equal(
        aggregate_delay(np.array([[1.0, np.nan], [2.0, np.nan]]), n_switches=np.array([1, 2])), [1.0, np.nan]
    )


# Survivors of the mutmut run on dcgame.controller --------------------------------------------


def test_true_mode_gains_with_two_inputs_and_repeated_weights_match_scipy() -> None:
    from dcgame.controller import true_mode_gains

    m = paper_model()
    B = np.stack([np.column_stack([m.B[i][:, 0], [0.0, 1.0, 0.2]]) for i in range(2)])  # m = 2 inputs
    model = SwitchedLinearModel(A=m.A, B=B, C=m.C, W=m.W, V=m.V, likelihood_cov=m.likelihood_cov, Q=m.Q,
                                x0=m.x0)  # fmt: skip
    R = np.array([np.diag([1.0, 2.0]), [[2.0, 0.5], [0.5, 1.0]], np.diag([1.0, 2.0]), np.diag([2.0, 1.0])])
    K = true_mode_gains(model, R)
    assert K.shape == (4, 2, 2, 3)
    for n, Rn in enumerate(R):
        for i in range(2):
            P = scipy.linalg.solve_discrete_are(model.A[i], model.B[i], model.Q[i], Rn)
            expected = np.linalg.solve(Rn + model.B[i].T @ P @ model.B[i], model.B[i].T @ P @ model.A[i])
            np.testing.assert_allclose(K[n, i], expected, rtol=1e-9, atol=1e-12)


# Survivors of the mutmut run on dcgame.detector ----------------------------------------------


def test_detector_config_accepts_its_boundary_values_and_refuses_the_rest_in_one_line() -> None:
    ok = np.array([[1.0, 0.0, 0.0], [0.5, 0.5, 0.0], [0.0, 0.25, 0.75]])  # zeros are probabilities too
    DetectorConfig(floor=0.0, transition=ok).validate(3)
    DetectorConfig().validate(2)  # the paper preset: ε = 1e-12, threshold 0.99, initial weight 0.6
    cases = [
        (DetectorConfig(transition=np.array([[1.2, -0.2], [0.0, 1.0]])),
         "detector.transition: expected finite, non-negative probabilities"),
        (DetectorConfig(transition=np.array([[0.5, 0.4], [0.0, 1.0]])),
         "detector.transition: row 0 sums to 0.9, expected 1"),
        (DetectorConfig(floor=0.5), "detector.floor: expected a value in [0, 1/M) = [0, 0.5), got 0.5"),
        (DetectorConfig(threshold=0.0), "detector.threshold: expected a value in (0, 1), got 0.0"),
        (DetectorConfig(initial_weight=np.inf),
         "detector.initial_weight: expected a positive number, got inf"),
        (DetectorConfig(initial_weight=0.0), "detector.initial_weight: expected a positive number, got 0.0"),
    ]  # fmt: skip
    for config, message in cases:
        with pytest.raises(DcgameError) as info:
            config.validate(2)
        assert str(info.value) == message


def test_a_zero_floor_with_a_zero_belief_stays_zero_without_a_warning() -> None:
    import warnings

    from dcgame.detector import tempered_update

    belief = np.array([[0.0, 1.0], [0.5, 0.5]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # log 0 = −inf is intended here, not a numerical accident
        posterior = tempered_update(belief, np.array([[0.0, -1.0], [0.0, -1.0]]), np.array([1.0, 1.0]), 0.0)
    assert posterior[0, 0] == 0.0 and posterior[0, 1] == 1.0
    np.testing.assert_allclose(posterior[1], [1 / (1 + np.exp(-1.0)), np.exp(-1.0) / (1 + np.exp(-1.0))])


def test_initial_beliefs_of_a_batch_are_normalised_row_by_row() -> None:
    from dcgame.detector import initial_belief

    belief = initial_belief(np.array([0, 2]), 3, DetectorConfig(initial_weight=0.6))
    third = 1.0 / 3.0
    np.testing.assert_allclose(
        belief, np.array([[0.6, third, third], [third, third, 0.6]]) / (0.6 + 2 * third)
    )
