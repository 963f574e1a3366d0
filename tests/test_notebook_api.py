"""The notebook API (issue 28, item 8): what ``dir(dcgame)`` lists, the Study repr, arguments checked
with the study-file reader's messages, covariances given as study files give them, and the
manifest keys of a continuous-time plant."""

from __future__ import annotations

import copy
import dataclasses
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

import dcgame
from dcgame.errors import DcgameError
from dcgame.experiment import api as api_module
from dcgame.experiment.api import Study
from dcgame.experiment.presets import paper_study
from dcgame.experiment.spec import to_plain
from dcgame.experiment.toml import load_study_file, parse_study
from dcgame.model import SwitchedLinearModel, paper_model

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SCHEDULE_KINDS_TEXT = "schedule: expected a Schedule, a scenario or mode name, or a table"


# ---- dir(dcgame) and the lazy public API -----------------------------------------------------


def test_dir_lists_the_public_api_and_every_name_resolves() -> None:
    listed = dir(dcgame)
    public = ("Study", "StudyResult", "trajectory", "Trajectory", "simulate", "SwitchedLinearModel",
              "paper_model", "paper_study", "Sweep", "Scenario", "run_sweep", "run_campaign",
              "DetectorConfig", "PeriodicSchedule", "FixedSchedule", "DcgameError",
              "__version__")  # fmt: skip
    for name in public:
        assert name in listed and name in dcgame.__all__
    assert "annotations" not in listed and "version" not in listed  # no import leftovers
    from dcgame.engine import simulate
    from dcgame.experiment.trajectory import trajectory

    assert dcgame.simulate is simulate and dcgame.trajectory is trajectory and dcgame.Study is Study
    for name in dcgame.__all__:
        assert getattr(dcgame, name) is not None
    assert dcgame.experiment.presets.paper_study is paper_study  # a documented subpackage, no import
    with pytest.raises(AttributeError, match="has no attribute 'nope'"):
        dcgame.nope  # noqa: B018


def test_import_dcgame_stays_cheap() -> None:
    """The command line's start-up imports the package: it must not pull in the experiment layer,
    pandas or numba until a name that needs them is asked for."""
    code = (
        "import sys, dcgame; names = dir(dcgame); "
        "print(sorted(m for m in sys.modules if m.startswith('dcgame')), 'pandas' in sys.modules, "
        "'numba' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "['dcgame', 'dcgame.checks', 'dcgame.errors', 'dcgame.model'] False False"


# ---- the Study repr ------------------------------------------------------------------------------


def test_a_study_repr_is_two_lines_that_identify_it() -> None:
    text = repr(Study(paper_study(20)))
    assert text == (
        "Study(\"Detection-control games under hidden modes: the paper's study (Section IV)\"): M=2 modes "
        "(nominal, compromised), n=3, m=1, p=2; T=600; r_s [0.25, 0.5, …, 16] (7 values, baseline 0.25)\n"
        "  7 scenarios fixed_beta1, H200_beta1, H200_beta4, H200_beta6, H200_beta8, …; "
        "parts part1 (seed 1), part2 (20 seeds 1018-1037)"
    )
    data = load_study_file(EXAMPLES / "paper.toml")
    data.update(title="", seeds=[5, 3], controller={"r_s": [1.0, 4.0], "baseline_r_s": 1.0})
    data.pop("parts", None)
    small = repr(Study.from_dict(data))
    assert small.startswith("Study(untitled): M=2 modes") and "r_s [1, 4] (2 values, baseline 1)" in small
    assert small.count("\n") == 1


def test_a_trajectory_repr_is_one_line_with_its_switches() -> None:
    run = dcgame.trajectory(paper_model(), schedule={"kind": "periodic", "H": 40}, seed=2, horizon=100)
    delays = ", ".join("missed" if d != d else f"{d:g}" for d in run.summary["delays"])
    cost = run.summary["J_total"]
    assert repr(run) == (f"Trajectory(T=100, modes nominal, compromised; J_total={cost:.6g}, "
                         f"switches at [40, 80], delays [{delays}])")  # fmt: skip
    fixed = dcgame.trajectory(paper_model(), schedule="compromised", seed=2, horizon=10)
    assert repr(fixed).endswith(", no switch)")


# ---- bad arguments: the study-file reader's message ------------------------------------------


def _study_file_message(change: Callable[[dict], None]) -> str:
    """The message the study-file reader (what `dcgame run` prints) gives for a mistake."""
    data = copy.deepcopy(load_study_file(EXAMPLES / "paper.toml"))
    change(data)
    with pytest.raises(DcgameError) as exc:
        parse_study(data)
    return str(exc.value)


def _problem(message: str) -> str:
    """The message without the field path (the Python argument and the file key differ)."""
    return message.split(": ", 1)[1]


def _set(*path: Any, value: Any) -> Callable[[dict], None]:
    def change(data: dict) -> None:
        target = data
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value

    return change


@pytest.mark.parametrize(
    ("kwargs", "field", "change"),
    [
        ({"r_s": [1, 2]}, "r_s", _set("controller", "baseline_r_s", value=[1, 2])),
        ({"r_s": -1.0}, "r_s", _set("controller", "baseline_r_s", value=-1.0)),
        ({"r_s": "1"}, "r_s", _set("controller", "baseline_r_s", value="1")),
        ({"beta": 0.0}, "beta", _set("detector", "beta", value=0.0)),
        ({"beta": [4.0]}, "beta", _set("scenarios", 0, "beta", value=[[4.0]])),
        ({"seed": -1}, "seed", _set("seeds", value=[-1])),
        ({"seed": 1.5}, "seed", _set("seeds", value=[1.5])),
        ({"seed": "7"}, "seed", _set("seeds", value=["7"])),
        ({"horizon": 0}, "horizon", _set("horizon", value=0)),
        ({"horizon": 2.5}, "horizon", _set("horizon", value=2.5)),
        ({"schedule": 5}, "schedule", _set("schedules", 0, "mode", value=5)),
        ({"schedule": -1}, "schedule", _set("schedules", 0, "mode", value=-1)),
        ({"schedule": "bogus"}, "schedule", _set("schedules", 0, "mode", value="bogus")),
        ({"schedule": {"kind": "periodic", "H": 0}}, "schedule.H", _set("schedules", 1, "H", value=0)),
    ],
)
def test_trajectory_refuses_bad_arguments_as_a_study_file_does(kwargs, field, change) -> None:
    expected = _problem(_study_file_message(change))
    with pytest.raises(DcgameError) as exc:
        dcgame.trajectory(paper_model(), **{"schedule": 0, "horizon": 20, **kwargs})
    assert str(exc.value) == f"{field}: {expected}"
    assert "\n" not in str(exc.value)


def test_trajectory_takes_numpy_scalars_as_the_numbers_they_are() -> None:
    plain = dcgame.trajectory(paper_model(), schedule=1, r_s=2.0, beta=4.0, seed=3, horizon=40)
    numpy = dcgame.trajectory(paper_model(), schedule=np.int64(1), r_s=np.float32(2.0), beta=np.float64(4.0),
                              seed=np.int64(3), horizon=np.int64(40))  # fmt: skip
    assert numpy.summary == plain.summary


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"schedule": [0, 1]}, f"{SCHEDULE_KINDS_TEXT}, got an array"),
        ({"schedule": True}, f"{SCHEDULE_KINDS_TEXT}, got a boolean"),
        ({"detector": "cusum"}, "detector: expected a DetectorConfig, got str"),
    ],
)
def test_trajectory_names_arguments_of_the_wrong_kind(kwargs, message) -> None:
    with pytest.raises(DcgameError) as exc:
        dcgame.trajectory(paper_model(), **{"schedule": 0, "horizon": 20, **kwargs})
    assert str(exc.value) == message


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"chunk_size": 0}, "chunk_size: expected a positive integer, got 0"),
        ({"chunk_size": "50"}, "chunk_size: expected a positive integer, got the string '50'"),
        ({"workers": True}, "workers: expected a positive integer, got a boolean"),
        ({"workers": 1.5}, "workers: expected a positive integer, got the number 1.5"),
        ({"out_dir": 3}, "out_dir: expected a folder path or None, got int"),
        ({"progress": "yes"}, "progress: expected True, False or a callable, got str"),
        ({"announce": 1}, "announce: expected a callable or None, got int"),
        ({"scheduler": 8786},
         "scheduler: expected a Dask scheduler address or a distributed.Client, got int"),
    ],
)
def test_study_run_refuses_bad_arguments_before_any_work(monkeypatch, kwargs, message) -> None:
    def no_work(*args, **kwargs):
        raise AssertionError("the kernels were warmed up before the arguments were checked")

    monkeypatch.setattr(api_module, "warm_up", no_work)
    with pytest.raises(DcgameError) as exc:
        Study(paper_study(2)).run(**kwargs)
    assert str(exc.value) == message


def test_the_other_constructors_name_what_is_wrong() -> None:
    cases = [
        (lambda: Study(3), "config: expected a StudyConfig (or use Study.from_toml, from_dict, "
                           "from_state_space), got int"),
        (lambda: Study.from_toml(3), "path: expected the path of a study file, got int"),
        (lambda: Study.from_dict({}, model=3), "model: expected a SwitchedLinearModel, got int"),
        (lambda: Study(paper_study(2)).run_part(3), "part: expected a part name, got int"),
        (lambda: Study(paper_study(2)).run_part("nope"), "parts: no part named 'nope'"),
    ]  # fmt: skip
    for call, message in cases:
        with pytest.raises(DcgameError) as exc:
            call()
        assert str(exc.value) == message


def test_simulate_names_arguments_of_the_wrong_kind() -> None:
    sweep = paper_study(1).sweep("part1")
    batch, _ = sweep.batch()
    cases = [
        ((3, batch), {}, "model: expected a SwitchedLinearModel, got int"),
        ((sweep.model, [1]), {}, "batch: expected a TrajectoryBatch or a StreamingBatch, got list"),
        ((sweep.model, batch), {"divergence_bound": "1"},
         "divergence_bound: expected a positive number, got str"),
        ((sweep.model, batch), {"block_steps": "64"}, "block_steps: expected a positive integer, got str"),
        ((sweep.model, batch), {"traces": None}, "traces: expected True or False, got NoneType"),
    ]  # fmt: skip
    for args, kwargs, message in cases:
        with pytest.raises(DcgameError) as exc:
            dcgame.simulate(*args, **kwargs)
        assert str(exc.value) == message


@pytest.mark.parametrize("H", [0, 2.5, "200", [200]])
def test_a_periodic_schedule_refuses_a_bad_period_as_a_study_file(H) -> None:
    expected = _study_file_message(_set("schedules", 1, "H", value=H))
    assert expected.startswith("schedules[1].H: ")
    with pytest.raises(DcgameError) as exc:
        dcgame.PeriodicSchedule(H)
    assert str(exc.value) == f"schedule.H: {_problem(expected)}"


def _sweep(**changes: Any) -> dcgame.Sweep:
    model = changes.pop("model", paper_model())
    scenarios = changes.pop("scenarios", [dcgame.Scenario("fixed", dcgame.FixedSchedule(0))])
    settings = {"r_s": [1.0], "seeds": [1], "horizon": 10, "baseline_r_s": 1.0, **changes}
    return dcgame.Sweep(model, scenarios, **settings)


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: dcgame.FixedSchedule("a"), "schedule.mode: expected a mode index >= 0, got 'a'"),
        (lambda: dcgame.PeriodicSchedule(200, cycle=(0, "x")),
         "schedule.cycle: expected mode indices >= 0, got (0, 'x')"),
        (lambda: dcgame.SwitchTimesSchedule((5, 10), (1, "x")), "schedule.modes: expected mode indices >= 0"),
        (lambda: dcgame.SwitchTimesSchedule((10, 5), (1, 0)),
         "schedule.times: expected strictly increasing times >= 1, got [10, 5]"),
        (lambda: dcgame.MarkovSchedule([[0.5, 0.5], [0.5, 0.5]], seed="a"),
         "schedule.seed: expected a non-negative integer, got 'a'"),
        (lambda: dcgame.DetectorConfig(floor="a"), "detector.floor: expected a number, got the string 'a'"),
        (lambda: dcgame.DetectorConfig(threshold=[0.9]),
         "detector.threshold: expected a number, got an array"),
        (lambda: dcgame.Scenario(3, dcgame.FixedSchedule(0)),
         "scenario.name: expected a non-empty string, got the number 3"),
        (lambda: dcgame.Scenario("x", 3), "scenario 'x': schedule: expected a Schedule, got the number 3"),
        (lambda: dcgame.Scenario("x", dcgame.FixedSchedule(0), beta=[1, 2]),
         "scenario 'x': beta: expected a number, got an array"),
        (lambda: dcgame.Scenario("x", dcgame.FixedSchedule(0), beta=0.0),
         "scenario 'x': beta: expected a value > 0, got 0.0"),
        (lambda: _sweep(model=3), "model: expected a SwitchedLinearModel, got the number 3"),
        (lambda: _sweep(scenarios=3), "scenarios: expected a sequence of scenarios, got the number 3"),
        (lambda: _sweep(scenarios=["fixed"]), "scenarios[0]: expected a Scenario, got the string 'fixed'"),
        (lambda: _sweep(r_s=1.0), "r_s: expected a sequence of numbers, got the number 1.0"),
        (lambda: _sweep(r_s=["1"]), "r_s[0]: expected a number, got the string '1'"),
        (lambda: _sweep(seeds=5), "seeds: expected a sequence of seeds, got the number 5"),
        (lambda: _sweep(seeds=[1.5]), "seeds[0]: expected an integer, got the number 1.5"),
        (lambda: _sweep(horizon="10"), "horizon: expected a positive integer, got '10'"),
        (lambda: _sweep(baseline_r_s="1"), "baseline_r_s: expected a number, got the string '1'"),
        (lambda: _sweep(detector=0.99), "detector: expected a DetectorConfig, got the number 0.99"),
        (lambda: dcgame.run_sweep("sweep"), "sweep: expected a dcgame Sweep"),
        (lambda: dcgame.paper_study(0), "n_seeds: expected a positive integer, got 0"),
        (lambda: dcgame.paper_study("20"), "n_seeds: expected a positive integer, got the string '20'"),
        (lambda: dcgame.paper_study(2, seed_start=-1), "seed_start: expected a non-negative integer, got -1"),
    ],
)
def test_the_public_constructors_name_what_is_wrong(build, message) -> None:
    with pytest.raises(DcgameError) as exc:
        build()
    assert str(exc.value) == message


def test_a_sweep_takes_numpy_seeds_and_a_generator_of_r_s() -> None:
    sweep = _sweep(r_s=(r for r in [1.0, 4.0]), seeds=np.arange(1018, 1021))
    assert sweep.r_s == (1.0, 4.0) and sweep.seeds == (1018, 1019, 1020)
    assert all(type(seed) is int for seed in sweep.seeds)


@pytest.mark.parametrize(
    ("names", "message"),
    [
        ("ab", "mode_names: expected a sequence of 2 names, got a string"),
        ([1, 2], "mode_names[0]: expected a non-empty string, got the number 1"),
        (["a", "a"], "mode_names: mode names must be unique"),
    ],
)
def test_mode_names_are_checked(names, message) -> None:
    model = paper_model()
    with pytest.raises(DcgameError) as exc:
        SwitchedLinearModel(model.A, model.B, model.C, 0.01, 0.03, 0.12, mode_names=names)
    assert str(exc.value) == message


# ---- covariances as study files give them ----------------------------------------------------


def _paper_plant(**forms: Any) -> dict[str, Any]:
    """The paper's [plant] with the given covariance and weight forms."""
    plant = copy.deepcopy(load_study_file(EXAMPLES / "paper.toml")["plant"])
    plant.update(forms)
    return plant


def _from_file(plant: dict[str, Any]) -> SwitchedLinearModel:
    data = load_study_file(EXAMPLES / "paper.toml")
    data["plant"] = plant
    return parse_study(data).model


def _from_python(plant: dict[str, Any]) -> SwitchedLinearModel:
    stack = {k: np.array([m[k] for m in plant["modes"]]) for k in ("A", "B", "C")}
    names = tuple(m["name"] for m in plant["modes"])
    extra = {k: plant[k] for k in ("Q", "x0") if k in plant}
    return SwitchedLinearModel(**stack, W=plant["W"], V=plant["V"], likelihood_cov=plant["likelihood_cov"],
                               mode_names=names, **extra)  # fmt: skip


def _same_model(a: SwitchedLinearModel, b: SwitchedLinearModel) -> None:
    for name, value in a.to_dict().items():
        assert value == b.to_dict()[name], name  # exactly, float for float


@pytest.mark.parametrize(
    "forms",
    [
        {"W": 0.01, "V": 0.03, "likelihood_cov": 0.12, "Q": 2.0},
        {"W": [0.01, 0.01, 0.01], "V": [0.03, 0.03], "likelihood_cov": [0.12, 0.12], "Q": [2.0, 2.0, 2.0]},
        {"W": [0.01, 0.02, 0.03], "V": [[0.03, 0.01], [0.01, 0.04]], "likelihood_cov": [0.1, 0.2], "Q": 1},
        {"W": 0, "V": 0.03, "likelihood_cov": 0.12},  # no Q: I, as in a study file
    ],
)
def test_constructor_takes_scalar_and_diagonal_covariances_as_a_study_file(forms) -> None:
    plant = _paper_plant(**forms)
    if "Q" not in forms:
        plant.pop("Q")
    _same_model(_from_python(plant), _from_file(plant))


def test_a_scalar_covariance_is_exactly_c_times_the_identity() -> None:
    scalar = _from_python(_paper_plant())  # examples/paper.toml gives W = 0.01, V = 0.03, Σ_i = 0.12, Q = 2
    _same_model(scalar, paper_model())
    full = dataclasses.replace(paper_model(), likelihood_cov=0.12 * np.eye(2), W=np.diag([0.01] * 3))
    _same_model(full, paper_model())
    # The same numbers: a trajectory of each plant is the same trajectory.
    settings = {"schedule": {"kind": "periodic", "H": 30}, "r_s": 2.0, "beta": 4.0, "seed": 5, "horizon": 90}
    a, b = dcgame.trajectory(scalar, **settings), dcgame.trajectory(paper_model(), **settings)
    assert a.summary == b.summary and a.frame.equals(b.frame)


def test_the_model_defaults_are_the_study_files() -> None:
    plant = _paper_plant()
    plant.pop("Q")
    plant.pop("x0")
    model = _from_python(plant)
    _same_model(model, _from_file(plant))
    np.testing.assert_array_equal(model.Q, np.broadcast_to(np.eye(3), (2, 3, 3)))
    np.testing.assert_array_equal(model.x0, np.zeros(3))
    assert not model.W.flags.writeable and not model.Q.flags.writeable


@pytest.mark.parametrize(
    "forms",
    [
        {"W": [0.01, 0.01]},
        {"W": float("nan")},
        {"W": [0.01, float("inf"), 0.01]},
        {"V": -1.0},
        {"V": [[0.03, 0.01], [0.0, 0.03]]},
        {"likelihood_cov": [[0.12, 0, 0], [0, 0.12, 0], [0, 0, 0.12]]},
        {"likelihood_cov": [0.12, 0.0]},
        {"Q": -2.0},
        {"W": [[0.01, 0.0], [0.0, 0.01], [0.0, 0.0]]},
        {"W": True},
        {"W": "0.01"},
        {"W": [0.01, "0.01", 0.01]},
        {"W": [[0.01, 0.0, 0.0], [0.0, 0.01], [0.0, 0.0, 0.01]]},
    ],
)
def test_constructor_refuses_what_a_study_file_refuses_with_the_same_words(forms) -> None:
    plant = _paper_plant(**forms)
    with pytest.raises(DcgameError) as from_file:
        _from_file(plant)
    with pytest.raises(DcgameError) as from_python:
        _from_python(plant)
    (key,) = forms
    assert str(from_file.value).startswith(f"plant.{key}: ")
    assert str(from_python.value).startswith(f"{key}")
    assert _problem(str(from_python.value)) == _problem(str(from_file.value))


def test_from_state_space_takes_the_same_forms() -> None:
    model = paper_model()
    systems = [SimpleNamespace(A=model.A[i], B=model.B[i], C=model.C[i], D=np.zeros((2, 1)), dt=1.0)
               for i in range(2)]  # fmt: skip
    again = SwitchedLinearModel.from_state_space(systems, W=0.01, V=[0.03, 0.03], likelihood_cov=0.12, Q=2.0,
                                                 x0=model.x0, mode_names=model.mode_names)  # fmt: skip
    _same_model(again, model)
    covariances = [0.12 * np.eye(2), 0.5 * np.eye(2)]
    per_mode = SwitchedLinearModel.from_state_space(systems, W=0.01, V=0.03, likelihood_cov=covariances)
    np.testing.assert_array_equal(per_mode.likelihood_cov[1], 0.5 * np.eye(2))
    np.testing.assert_array_equal(per_mode.Q, np.broadcast_to(np.eye(3), (2, 3, 3)))


# ---- the manifest of a continuous-time plant -------------------------------------------------


def test_the_manifest_names_the_continuous_and_the_sampled_matrices() -> None:
    A_c = np.array([[0.0, 1.0, 0.0], [0.0, -10.0, 10.0], [0.0, -0.2, -2.0]])
    B_c = np.array([[0.0], [0.0], [2.0]])
    C = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    systems = [SimpleNamespace(A=A_c, B=scale * B_c, C=C, D=np.zeros((2, 1)), dt=0) for scale in (1.0, 0.3)]
    data = {"horizon": 50, "scenarios": [{"name": "fixed", "schedule": {"kind": "fixed"}}]}
    study = Study.from_state_space(systems, data, W=1e-4, V=1e-4, likelihood_cov=4e-4, dt=0.05)
    resolved = study.to_manifest()
    assert resolved["continuous_time"] == {"A": [A_c.tolist(), A_c.tolist()],
                                           "B": [B_c.tolist(), (0.3 * B_c).tolist()], "dt": 0.05}  # fmt: skip
    assert resolved["model"]["A"] == study.model.A.tolist() and resolved["model"]["A"][0] != A_c.tolist()
    assert "sampled" not in resolved
    # Fingerprints keep the field's 0.2 key, so older campaign folders and manifests still compare.
    plain = to_plain(study.config, for_fingerprint=True)
    assert plain["sampled"] == resolved["continuous_time"] and "continuous_time" not in plain
    discrete = to_plain(paper_study(1), for_fingerprint=True)
    assert discrete["sampled"] is None
