"""What the experiment layer accepts: continuous-time plants with a sample time, the Python API
taking what study files take, and files with a UTF-8 BOM or CRLF line endings."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.linalg import expm

from dcgame.cli import main
from dcgame.errors import DcgameError
from dcgame.experiment.api import Study
from dcgame.experiment.toml import dumps_study, load_study_file, parse_study

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

# The DC motor of examples/motor.toml in continuous time: J = 0.01, b = 0.1, K = 0.1, R = 1, L = 0.5.
A_C = np.array([[0.0, 1.0, 0.0], [0.0, -10.0, 10.0], [0.0, -0.2, -2.0]])
B_C = np.array([[0.0], [0.0], [2.0]])
C_MOTOR = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
DT = 0.05


def _zoh_oracle(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """exp([[A, B], [0, 0]]·dt) = [[A_d, B_d], [0, I]] (Van Loan), independent of scipy.signal."""
    n, m = B.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n], block[:n, n:] = A, B
    E = expm(block * dt)
    return E[:n, :n], E[:n, n:]


def _continuous_study() -> dict:
    data = load_study_file(EXAMPLES / "motor.toml")
    data["plant"]["dt"] = DT
    for mode, scale, c in zip(data["plant"]["modes"], (1.0, 0.3, 1.0), (1.0, 1.0, -0.5)):
        mode["A"] = A_C.tolist()
        mode["B"] = (scale * B_C).tolist()
        mode["C"] = [[c, 0.0, 0.0], [0.0, 0.0, 1.0]]
    data["seeds"] = {"start": 1, "count": 2}
    data["horizon"] = 100
    return data


def test_a_continuous_time_plant_is_sampled_with_a_zero_order_hold() -> None:
    config = parse_study(_continuous_study())
    Ad, Bd = _zoh_oracle(A_C, B_C, DT)
    np.testing.assert_allclose(config.model.A[0], Ad, rtol=0, atol=1e-13)
    np.testing.assert_allclose(config.model.B[0], Bd, rtol=0, atol=1e-13)
    np.testing.assert_allclose(config.model.B[1], 0.3 * Bd, rtol=0, atol=1e-13)
    # The matrices written in examples/motor.toml are this sampling, to their 6 printed digits.
    motor = parse_study(load_study_file(EXAMPLES / "motor.toml"))
    np.testing.assert_allclose(motor.model.A[0], Ad, atol=1e-6)
    np.testing.assert_allclose(motor.model.B[0], Bd, atol=1e-6)
    assert config.continuous_time.dt == DT and config.sampled is config.continuous_time  # the 0.2 name
    np.testing.assert_array_equal(config.continuous_time.A[0], A_C)
    np.testing.assert_array_equal(config.continuous_time.B[1], 0.3 * B_C)
    again = parse_study(tomllib.loads(dumps_study(config)))  # the file keeps A_c, B_c and dt
    assert again == config
    assert tomllib.loads(dumps_study(config))["plant"]["dt"] == DT


def test_the_manifest_holds_the_sampled_and_the_continuous_matrices(tmp_path: Path) -> None:
    from dcgame.experiment.toml import dumps_toml

    study = tmp_path / "ct.toml"
    data = _continuous_study()
    data["outputs"] = {"figures": False}
    study.write_text(dumps_toml(data))
    assert main(["run", str(study), "--out", str(tmp_path / "out"), "--no-figures"]) == 0
    resolved = json.loads((tmp_path / "out" / "manifest.json").read_text())["resolved"]
    Ad, _ = _zoh_oracle(A_C, B_C, DT)
    np.testing.assert_allclose(resolved["model"]["A"][0], Ad, atol=1e-13)
    np.testing.assert_allclose(resolved["model"]["B"][1], 0.3 * _zoh_oracle(A_C, B_C, DT)[1], atol=1e-13)
    # The continuous-time matrices under their own key, beside the sampled ones of the model.
    continuous = resolved["continuous_time"]
    assert continuous["dt"] == DT and continuous["A"][0] == A_C.tolist()
    assert continuous["B"][1] == (0.3 * B_C).tolist()
    assert "sampled" not in resolved


def test_the_api_takes_continuous_systems_scalar_and_diagonal_covariances_and_mode_names() -> None:
    data = _continuous_study()
    plant = data.pop("plant")
    systems = [SimpleNamespace(A=np.array(m["A"]), B=np.array(m["B"]), C=np.array(m["C"]), D=np.zeros((2, 1)),
                               dt=0) for m in plant["modes"]]  # fmt: skip
    names = [m["name"] for m in plant["modes"]]
    covariances = {
        "W": plant["W"],
        "V": plant["V"],
        "likelihood_cov": plant["likelihood_cov"],
        "Q": plant["Q"],
    }
    study = Study.from_state_space(systems, data, **covariances, x0=plant["x0"], mode_names=names, dt=DT)
    assert study.config == parse_study({**data, "plant": plant})
    assert study.model.mode_names == tuple(names)
    scalar = Study.from_state_space(systems, data, W=0.01, V=[1e-4, 2e-4], likelihood_cov=4e-4, Q=1.0,
                                    x0=[1.0, 0.0, 0.0], mode_names=names, dt=DT)  # fmt: skip
    np.testing.assert_array_equal(scalar.model.W, 0.01 * np.eye(3))
    np.testing.assert_array_equal(scalar.model.V, np.diag([1e-4, 2e-4]))
    np.testing.assert_array_equal(scalar.model.likelihood_cov, np.broadcast_to(4e-4 * np.eye(2), (3, 2, 2)))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"dt": None}, "dt: the systems are continuous-time; give the sample time dt > 0"),
        ({"dt": -0.1}, "plant.dt: expected a value > 0, got -0.1"),
        ({"dt": DT, "V": -1.0}, "plant.V: not positive definite (smallest eigenvalue -1)"),
        ({"dt": DT, "mode_names": ["a"]}, "mode_names: expected 3 names, got 1"),
    ],
)
def test_the_api_refuses_what_a_study_file_refuses(kwargs, message) -> None:
    data = _continuous_study()
    plant = data.pop("plant")
    systems = [SimpleNamespace(A=np.array(m["A"]), B=np.array(m["B"]), C=np.array(m["C"]), D=np.zeros((2, 1)),
                               dt=0) for m in plant["modes"]]  # fmt: skip
    names = [m["name"] for m in plant["modes"]]
    args = {"W": 0.01, "V": 1e-4, "likelihood_cov": 4e-4, "Q": 1.0, "x0": [1.0, 0.0, 0.0],
            "mode_names": names, **kwargs}  # fmt: skip
    with pytest.raises(DcgameError) as exc:
        Study.from_state_space(systems, data, **args)
    assert str(exc.value) == message


@pytest.mark.parametrize(("bom", "newline"), [(True, "\n"), (False, "\r\n"), (True, "\r\n")],
                         ids=["bom", "crlf", "bom+crlf"])  # fmt: skip
def test_a_file_with_a_bom_or_crlf_reads_like_any_other(tmp_path: Path, bom: bool, newline: str) -> None:
    text = (EXAMPLES / "motor.toml").read_text(encoding="utf-8")
    path = tmp_path / "windows.toml"
    path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + text.replace("\n", newline).encode("utf-8"))
    assert load_study_file(path) == load_study_file(EXAMPLES / "motor.toml")
    assert Study.from_toml(path).config == Study.from_toml(EXAMPLES / "motor.toml").config


def test_a_file_that_is_not_utf8_is_refused_in_one_line(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes('title = "Müller"\n'.encode("latin-1"))
    with pytest.raises(DcgameError, match=r"latin1.toml: not UTF-8 text$"):
        load_study_file(path)
