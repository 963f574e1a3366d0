"""Study-file parsing and validation: one test per rule, asserting the exact message."""

from __future__ import annotations

import copy
import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from dcgame.errors import DcgameError
from dcgame.experiment.toml import belief_grid, check_model, dumps_toml, load_study_file, parse_study
from dcgame.model import paper_model
from dcgame.schedules import MarkovSchedule

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def base() -> dict:
    """A small valid study on the paper's plant."""
    return {
        "horizon": 40,
        "plant": {
            "W": 0.01, "V": 0.03, "likelihood_cov": 0.12, "Q": 2.0, "x0": [2.0, -1.0, 0.8],
            "modes": [
                {"name": "nominal", "A": [[1.04, 0.1, 0.0], [0.0, 0.96, 0.08], [0.0, 0.0, 0.9]],
                 "B": [[1.0], [0.35], [0.15]], "C": [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]},
                {"name": "compromised", "A": [[1.24, 0.12, 0.0], [0.0, 1.14, 0.11], [0.0, 0.0, 0.96]],
                 "B": [[0.65], [0.2275], [0.0975]], "C": [[0.86, 0.0, 0.0], [0.0, 0.0, 0.9]]},
            ],
        },
        "detector": {"beta": [1, 4]},
        "controller": {"r_s": [0.25, 1.0]},
        "schedules": [
            {"name": "fixed", "kind": "fixed"},
            {"name": "H10", "kind": "periodic", "H": 10},
            {"name": "mk", "kind": "markov", "transition": [[0.9, 0.1], [0.2, 0.8]], "seed": 3},
        ],
        "seeds": [1, 2],
    }  # fmt: skip


def refused(data: dict, message: str) -> None:
    with pytest.raises(DcgameError, match=re.escape(message)):
        parse_study(data)


# ---- accepted input and defaults -------------------------------------------------------------


def test_defaults_are_the_papers() -> None:
    cfg = parse_study(base())
    assert cfg.detector.floor == 1e-12 and cfg.detector.threshold == 0.99
    assert cfg.detector.initial_weight == 0.6 and cfg.detector.transition is None
    assert cfg.divergence_bound == 1e8 and cfg.baseline_r_s == 0.25
    assert cfg.observer.kind == "kalman"
    np.testing.assert_array_equal(cfg.model.W, 0.01 * np.eye(3))
    np.testing.assert_array_equal(cfg.model.Q, np.stack([2.0 * np.eye(3)] * 2))
    names = [s.name for s in cfg.scenarios]
    assert names == ["fixed_beta1", "fixed_beta4", "H10_beta1", "H10_beta4", "mk_beta1", "mk_beta4"]
    (part,) = cfg.parts
    assert part.name == "study" and part.seeds == (1, 2) and part.tables == ("runs", "summary", "delays")


def test_paper_example_builds_the_paper_model() -> None:
    cfg = parse_study(load_study_file(EXAMPLES / "paper.toml"))
    reference = paper_model()
    for attr in ("A", "B", "C", "W", "V", "likelihood_cov", "Q", "x0"):
        np.testing.assert_array_equal(getattr(cfg.model, attr), getattr(reference, attr))
    assert [p.seeds for p in cfg.parts] == [(1,), tuple(range(1018, 1038))]
    assert [s.name for s in cfg.scenarios] == ["fixed_beta1", "H200_beta1", "H200_beta4", "H200_beta6",
                                               "H200_beta8", "H260_beta1", "H300_beta1"]  # fmt: skip


def test_diagonal_and_per_mode_covariances_and_mode_names() -> None:
    data = base()
    data["plant"]["W"] = [0.01, 0.02, 0.03]
    data["plant"]["modes"][1]["likelihood_cov"] = [[0.2, 0.0], [0.0, 0.3]]
    data["schedules"] = [{"name": "c", "kind": "periodic", "H": 5, "cycle": ["compromised", 0]}]
    cfg = parse_study(data)
    np.testing.assert_array_equal(cfg.model.W, np.diag([0.01, 0.02, 0.03]))
    np.testing.assert_array_equal(cfg.model.likelihood_cov[1], np.diag([0.2, 0.3]))
    np.testing.assert_array_equal(cfg.model.likelihood_cov[0], 0.12 * np.eye(2))
    assert cfg.scenarios[0].schedule.cycle == (1, 0)


def test_scenario_detector_override_uses_the_chains_matrix() -> None:
    data = base()
    data["scenarios"] = [{"schedule": "mk", "beta": 2, "name": "imm", "detector": {"transition": "schedule"}}]
    (scenario,) = parse_study(data).scenarios
    np.testing.assert_array_equal(scenario.detector.transition, [[0.9, 0.1], [0.2, 0.8]])
    assert scenario.name == "imm" and scenario.beta == 2.0


def test_toml_writer_round_trips() -> None:
    data = base()
    data["divergence_bound"] = math.inf
    data["title"] = 'a "quoted" title'
    data["scenarios"] = [{"schedule": {"kind": "fixed", "mode": 1}, "detector": {"floor": 0.0}}]
    assert tomllib.loads(dumps_toml(data)) == data


def test_belief_grid_covers_the_simplex() -> None:
    for M in (2, 3, 4):
        grid = belief_grid(M)
        assert len(grid) == math.comb(10 + M - 1, M - 1)
        np.testing.assert_allclose(grid.sum(axis=1), 1.0)
        assert grid.min() >= 0 and len(np.unique(grid, axis=0)) == len(grid)
        assert np.any(np.all(grid == np.eye(M)[0], axis=1))  # the vertices are included
    assert len(belief_grid(8)) <= 5000


# ---- Markov schedule -----------------------------------------------------------------------------


def test_markov_schedule_is_deterministic_and_has_the_transition_frequencies() -> None:
    P = np.array([[0.9, 0.1, 0.0], [0.05, 0.9, 0.05], [0.0, 0.3, 0.7]])
    chain = MarkovSchedule(P, seed=5)
    theta = chain.modes(60_000)
    np.testing.assert_array_equal(theta, MarkovSchedule(P, seed=5).modes(60_000))
    assert not np.array_equal(theta, MarkovSchedule(P, seed=6).modes(60_000))
    assert theta[0] == 0
    counts = np.zeros((3, 3))
    np.add.at(counts, (theta[:-1], theta[1:]), 1)
    visits = counts.sum(axis=1, keepdims=True)
    # Binomial standard error of each empirical transition probability; 5 sigma.
    np.testing.assert_array_less(np.abs(counts / visits - P), 5 * np.sqrt(P * (1 - P) / visits) + 1e-12)
    assert np.all(counts[P == 0] == 0)
    per_seed = chain.for_noise_seed(1018)
    np.testing.assert_array_equal(per_seed.modes(50), chain.for_noise_seed(1018).modes(50))
    assert not np.array_equal(per_seed.modes(500), chain.for_noise_seed(1019).modes(500))


def test_markov_reachable_modes() -> None:
    chain = MarkovSchedule([[1.0, 0.0, 0.0], [0.0, 0.5, 0.5], [0.0, 0.5, 0.5]], seed=1, initial=1)
    assert list(chain.reachable_modes()) == [1, 2] and chain.max_mode() == 2


# ---- validation: one rule per test ---------------------------------------------------------------


def test_shape_of_a_mode_matrix() -> None:
    data = base()
    data["plant"]["modes"][1]["A"] = [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]
    refused(data, "plant.modes[1].A: expected 3x3, got 3x2")


def test_shape_of_B_C_and_x0() -> None:
    data = base()
    data["plant"]["modes"][1]["B"] = [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]
    refused(data, "plant.modes[1].B: expected 3x1, got 3x2")
    data = base()
    data["plant"]["modes"][0]["C"] = [[1.0, 0.0], [0.0, 1.0]]
    refused(data, "plant.modes[0].C: expected ?x3, got 2x2")
    data = base()
    data["plant"]["x0"] = [1.0, 2.0]
    refused(data, "plant.x0: expected 3, got 2")


def test_ragged_rows_and_non_numbers() -> None:
    data = base()
    data["plant"]["modes"][0]["A"] = [[1.0, 0.0, 0.0], [0.0, 1.0], [0.0, 0.0, 1.0]]
    refused(data, "plant.modes[0].A: rows have different lengths")
    data = base()
    data["plant"]["modes"][0]["B"] = [[1.0], ["x"], [0.0]]
    refused(data, "plant.modes[0].B: expected numbers, got the string 'x'")


def test_non_finite_numbers() -> None:
    data = base()
    data["plant"]["modes"][1]["A"][2][2] = math.nan
    refused(data, "plant.modes[1].A: contains non-finite values (nan or inf)")
    data = base()
    data["plant"]["V"] = math.inf
    refused(data, "plant.V: expected a finite number, got inf")
    data = base()
    data["divergence_bound"] = math.nan
    refused(data, "divergence_bound: expected a finite number, got nan")


def test_covariance_not_symmetric() -> None:
    data = base()
    data["plant"]["W"] = [[0.01, 0.001, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.01]]
    refused(data, "plant.W: not symmetric")


def test_covariance_not_positive_semidefinite() -> None:
    data = base()
    data["plant"]["W"] = [0.01, -0.01, 0.01]
    refused(data, "plant.W: not positive semidefinite (smallest eigenvalue -0.01)")
    data = base()
    data["plant"]["modes"][0]["Q"] = [[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    refused(data, "plant.modes[0].Q: not positive semidefinite (smallest eigenvalue -1)")


def test_covariance_not_positive_definite() -> None:
    data = base()
    data["plant"]["V"] = [0.03, 0.0]
    refused(data, "plant.V: not positive definite (smallest eigenvalue 0)")
    data = base()
    data["plant"]["modes"][1]["likelihood_cov"] = [[0.1, 0.2], [0.2, 0.1]]
    refused(data, "plant.modes[1].likelihood_cov: not positive definite (smallest eigenvalue -0.1)")
    data = base()
    data["controller"]["R"] = 0.0
    refused(data, "controller.R: not positive definite (smallest eigenvalue 0)")


def test_beta_must_be_positive() -> None:
    data = base()
    data["detector"]["beta"] = 0
    refused(data, "detector.beta: expected a value > 0, got 0")
    data = base()
    data["scenarios"] = [{"schedule": "fixed", "beta": [1, 2, -1]}]
    refused(data, "scenarios[0].beta[2]: expected a value > 0, got -1")


def test_r_s_must_be_positive() -> None:
    data = base()
    data["controller"]["r_s"] = [0.25, 0.0]
    refused(data, "controller.r_s[1]: expected a value > 0, got 0.0")


def test_period_must_be_positive() -> None:
    data = base()
    data["schedules"][1]["H"] = 0
    refused(data, "schedules[1].H: expected a positive integer, got 0")
    data["schedules"][1]["H"] = 2.5
    refused(data, "schedules[1].H: expected a positive integer, got the number 2.5")


def test_horizon_must_be_positive() -> None:
    data = base()
    data["horizon"] = 0
    refused(data, "horizon: expected a positive integer, got 0")
    data["horizon"] = -3
    refused(data, "horizon: expected a positive integer, got -3")


def test_threshold_in_open_unit_interval() -> None:
    for bad in (0.0, 1.0, 1.5):
        data = base()
        data["detector"]["threshold"] = bad
        refused(data, f"detector.threshold: expected a value in (0, 1), got {bad:g}")


def test_floor_in_zero_to_one_over_M() -> None:
    data = base()
    data["detector"]["floor"] = 0.5
    refused(data, "detector.floor: expected a value in [0, 1/M) = [0, 0.5), got 0.5")
    data["detector"]["floor"] = -1e-9
    refused(data, "detector.floor: expected a value in [0, 1/M) = [0, 0.5), got -1e-09")
    data = base()
    data["scenarios"] = [{"schedule": "fixed", "detector": {"floor": 0.7}}]
    refused(data, "scenarios[0].detector.floor: expected a value in [0, 1/M) = [0, 0.5), got 0.7")


def test_transition_rows_must_sum_to_one() -> None:
    data = base()
    data["detector"]["transition"] = [[0.9, 0.2], [0.5, 0.5]]
    refused(data, "detector.transition: row 0 sums to 1.1, expected 1")
    data = base()
    data["schedules"][2]["transition"] = [[0.9, 0.1], [0.3, 0.6]]
    refused(data, "schedules[2].transition: row 1 sums to 0.9, expected 1")
    data["schedules"][2]["transition"] = [[0.9, 0.1, 0.0], [0.3, 0.7, 0.0]]
    refused(data, "schedules[2].transition: expected 2x2, got 2x3")
    data["schedules"][2]["transition"] = [[1.1, -0.1], [0.3, 0.7]]
    refused(data, "schedules[2].transition: entry [0][1] is negative (-0.1)")


def one_state_plant(b0: float, b1: float, a: float = 2.0) -> dict:
    data = base()
    data["plant"] = {
        "W": 0.01, "V": 0.03, "likelihood_cov": 0.1,
        "modes": [{"A": [[a]], "B": [[b0]], "C": [[1.0]]}, {"A": [[a]], "B": [[b1]], "C": [[1.0]]}],
    }  # fmt: skip
    data["schedules"] = [{"name": "fixed", "kind": "fixed"}]
    return data


def test_averaged_model_not_stabilisable_names_the_belief() -> None:
    # Each mode alone is controllable, but at π = (½, ½) the averaged input gain B̄ = 0 while Ā = 2.
    parse_study(one_state_plant(1.0, -0.5))  # B̄ ≠ 0 on every grid belief: accepted
    refused(
        one_state_plant(1.0, -1.0),
        "plant: the belief-averaged model (A_bar, B_bar) is not stabilisable at belief (0.5, 0.5) "
        "(eigenvalue 2 cannot be moved by B_bar)",
    )
    # A stable Ā needs no input: B̄ = 0 is then fine (stabilisable, not controllable).
    parse_study(one_state_plant(1.0, -1.0, a=0.5))


def test_unobservable_mode() -> None:
    data = base()
    data["plant"]["modes"][1]["A"] = [[1.1, 0.0, 0.0], [0.0, 0.9, 0.0], [0.0, 0.0, 0.5]]
    data["plant"]["modes"][1]["C"] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    refused(data, "plant.modes[1]: (A, C) is not observable (the eigenvalue 0.5 of A is invisible through C)")


def test_observability_verdict_agrees_with_the_observability_matrix() -> None:
    control = pytest.importorskip("control")
    rng = np.random.default_rng(0)
    model = paper_model()
    for _ in range(20):
        A = rng.normal(size=(3, 3))
        C = rng.normal(size=(1, 3)) * (rng.random(3) > 0.4)
        A[:, rng.integers(3)] *= rng.random() > 0.5  # sometimes hide a state
        observable = np.linalg.matrix_rank(control.obsv(A, C)) == 3
        trial = type(model)(A=np.stack([A, A]), B=np.stack([np.eye(3)] * 2), C=np.stack([C, C]),
                            W=np.eye(3), V=np.eye(1), likelihood_cov=np.stack([np.eye(1)] * 2),
                            Q=np.stack([np.eye(3)] * 2), x0=np.zeros(3))  # fmt: skip
        if observable:
            check_model(trial)
        else:
            with pytest.raises(DcgameError, match=r"modes\[0\]: \(A, C\) is not observable"):
                check_model(trial)


def test_unknown_keys_suggest_the_likely_typo() -> None:
    data = base()
    data["horizn"] = 600
    refused(data, "horizn: unknown key; did you mean 'horizon'?")
    data = base()
    data["detector"]["treshold"] = 0.9
    refused(data, "detector.treshold: unknown key; did you mean 'threshold'?")
    data = base()
    data["plant"]["modes"][1]["likelihood_cv"] = 0.1
    refused(data, "plant.modes[1].likelihood_cv: unknown key; did you mean 'likelihood_cov'?")
    data = base()
    data["schedules"][1]["period"] = 3
    refused(data, "schedules[1].period: unknown key; expected one of name, kind, H, cycle")


def test_unknown_names_suggest_the_likely_typo() -> None:
    data = base()
    data["scenarios"] = [{"schedule": "H1O"}]
    refused(data, "scenarios[0].schedule: no schedule named 'H1O'; did you mean 'H10'?")
    data = base()
    data["schedules"][1]["cycle"] = ["nominal", "compromized"]
    refused(data, "schedules[1].cycle[1]: no mode named 'compromized'; did you mean 'compromised'?")
    data = base()
    data["schedules"][0]["kind"] = "fixd"
    refused(data, "schedules[0].kind: expected one of 'fixed', 'periodic', 'switch_times', 'markov', "
                  "got 'fixd'; did you mean 'fixed'?")  # fmt: skip
    data = base()
    data["parts"] = [{"scenarios": ["fixd_beta1"]}]
    refused(data, "parts[0].scenarios[0]: no scenario named 'fixd_beta1'; did you mean 'fixed_beta1'?")


def test_other_consistency_rules() -> None:
    data = base()
    data["controller"]["baseline_r_s"] = 0.5
    refused(data, "controller.baseline_r_s: 0.5 is not in r_s [0.25, 1.0]")
    data = base()
    data["seeds"] = [1, 1]
    refused(data, "seeds: contains duplicate seeds")
    data = base()
    data["seeds"] = {"start": -1, "count": 2}
    refused(data, "seeds.start: expected a non-negative integer, got -1")
    data = base()
    data["schedules"].append({"name": "sw", "kind": "switch_times", "times": [10, 50], "modes": [1, 0]})
    refused(data, "schedules[3].times[1]: switch time 50 is not below the horizon 40")
    data = base()
    data["schedules"][0]["mode"] = 2
    refused(data, "schedules[0].mode: mode index 2 is out of range 0..1")
    data = base()
    data["parts"] = [{"figure": "costs"}]
    refused(data, "parts[0].figure: 'costs' plots a single seed, this part has 2; use 'summary'")
    data = base()
    data["plant"]["modes"] = data["plant"]["modes"][:1]
    refused(data, "plant.modes: expected at least 2 modes, got 1")
    data = base()
    data["observer"] = {"kind": "fixed", "L": np.zeros((2, 3, 2)).tolist()}
    refused(data, "observer.L[0]: (I - L C) A is not Schur stable (spectral radius 1.04)")


def test_file_level_errors(tmp_path: Path) -> None:
    with pytest.raises(DcgameError, match=re.escape(f"{tmp_path / 'none.toml'}: no such study file")):
        load_study_file(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("horizon = = 3\n")
    with pytest.raises(DcgameError, match=re.escape(f"{bad}: invalid TOML")):
        load_study_file(bad)


def test_base_is_not_mutated_by_parsing() -> None:
    data = base()
    snapshot = copy.deepcopy(data)
    parse_study(data)
    assert data == snapshot


def test_horizon_and_seeds_have_upper_bounds() -> None:
    refused(base() | {"horizon": 1e300}, "horizon: expected a positive integer of at most 1000000000")
    refused(base() | {"seeds": [1, 2**63]}, "seeds: seeds must be at most 9223372036854775807 (2^63 - 1)")
