"""plant.noise: continuous-time noise sampled by Van Loan's method (W) and V_c/dt (V), against
scipy's expm of the block matrix written here, quadrature, closed forms and the per-step oracle."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.signal

from conftest import make_batch
from dcgame import Study
from dcgame.cli import main
from dcgame.engine import simulate
from dcgame.errors import DcgameError
from dcgame.experiment.spec import van_loan
from dcgame.experiment.toml import dumps_toml, parse_study, study_data
from dcgame.model import SwitchedLinearModel
from dcgame.schedules import PeriodicSchedule

DT = 0.05
A_C = np.array([[0.0, 1.0, 0.0], [0.0, -10.0, 10.0], [0.0, -0.2, -2.0]])
B_C = np.array([[0.0], [0.0], [2.0]])
C = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
W_C = np.array([[1e-3, 2e-4, 0.0], [2e-4, 4e-2, 1e-3], [0.0, 1e-3, 2e-3]])
V_C = [1e-5, 2e-5]


def _data(**plant) -> dict:
    modes = [{"name": "nominal", "A": A_C.tolist(), "B": B_C.tolist(), "C": C},
             {"name": "actuator", "A": A_C.tolist(), "B": (0.3 * B_C).tolist(), "C": C}]  # fmt: skip
    return {
        "horizon": 120,
        "plant": {"modes": modes, "W": W_C.tolist(), "V": V_C, "likelihood_cov": 4e-4, "x0": [1.0, 0.0, 0.0],
                  "dt": DT, "noise": "continuous"} | plant,  # fmt: skip
        "scenarios": [{"name": "periodic", "schedule": {"kind": "periodic", "H": 40}}],
        "seeds": {"start": 1018, "count": 2},
    }


def _block_oracle(A: np.ndarray, W: np.ndarray, dt: float) -> np.ndarray:
    """Van Loan's second form: expm([[A, W], [0, −Aᵀ]]·dt) = [[e^{A dt}, G], [0, e^{−Aᵀ dt}]],
    W_d = G·e^{Aᵀ dt} (a different block matrix from the one the library exponentiates)."""
    n = A.shape[0]
    F = scipy.linalg.expm(np.block([[A, W], [np.zeros((n, n)), -A.T]]) * dt)
    return F[:n, n:] @ F[:n, :n].T


def test_van_loan_equals_the_block_matrix_and_the_integral() -> None:
    rng = np.random.default_rng(4)
    A = rng.standard_normal((3, 3))
    G = rng.standard_normal((3, 3))
    W = G @ G.T
    Ad, Wd = van_loan(A, W, 0.3)
    np.testing.assert_allclose(Ad, scipy.linalg.expm(0.3 * A), rtol=1e-12)
    np.testing.assert_allclose(Wd, _block_oracle(A, W, 0.3), rtol=1e-12, atol=1e-14)
    integral, _ = scipy.integrate.quad_vec(
        lambda s: scipy.linalg.expm(A * s) @ W @ scipy.linalg.expm(A.T * s), 0.0, 0.3,
        epsabs=1e-14, epsrel=1e-13,
    )  # fmt: skip
    np.testing.assert_allclose(Wd, integral, rtol=1e-10)
    assert np.array_equal(Wd, Wd.T) and np.linalg.eigvalsh(Wd).min() > 0


@pytest.mark.parametrize("a", [0.0, -0.7, 1.3])
def test_scalar_closed_forms(a: float) -> None:
    q, dt = 0.4, 0.25
    _, Wd = van_loan(np.array([[a]]), np.array([[q]]), dt)
    closed = q * dt if a == 0.0 else q * np.expm1(2.0 * a * dt) / (2.0 * a)  # ∫_0^dt q e^{2as} ds
    np.testing.assert_allclose(Wd[0, 0], closed, rtol=1e-13)


def test_double_integrator_closed_form() -> None:
    q, dt = 2.0, 0.1
    _, Wd = van_loan(np.array([[0.0, 1.0], [0.0, 0.0]]), np.diag([0.0, q]), dt)
    closed = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    np.testing.assert_allclose(Wd, closed, rtol=1e-13)


def test_study_file_samples_the_noise_and_the_manifest_holds_both() -> None:
    study = Study.from_dict(_data())
    W_d = _block_oracle(A_C, W_C, DT)
    np.testing.assert_allclose(study.model.W, W_d, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(study.model.V, np.diag(V_C) / DT, rtol=1e-15)
    resolved = study.to_manifest()
    assert resolved["continuous_time"]["noise"] == "continuous"
    assert resolved["continuous_time"]["W"] == W_C.tolist()
    assert resolved["continuous_time"]["V"] == np.diag(V_C).tolist()
    assert resolved["model"]["W"] == study.model.W.tolist()
    assert resolved["model"]["V"] == study.model.V.tolist()
    # The study file written back holds the continuous-time intensities and reads back to the same plant.
    again = parse_study(study_data(study.config))
    assert again.continuous_time.noise == "continuous"
    np.testing.assert_array_equal(again.model.W, study.model.W)
    np.testing.assert_array_equal(again.model.V, study.model.V)
    # The API's keyword gives the same plant.
    from types import SimpleNamespace

    systems = [SimpleNamespace(A=A_C, B=s * B_C, C=np.array(C), D=np.zeros((2, 1)), dt=0) for s in (1.0, 0.3)]
    api = Study.from_state_space(systems, {k: v for k, v in _data().items() if k != "plant"}, W=W_C, V=V_C,
                                 likelihood_cov=4e-4, dt=DT, noise="continuous")  # fmt: skip
    np.testing.assert_array_equal(api.model.W, study.model.W)


def test_sampled_is_the_default_and_changes_nothing() -> None:
    plant = _data()["plant"]
    del plant["noise"]
    default = Study.from_dict(_data() | {"plant": plant})
    explicit = Study.from_dict(_data(noise="sampled"))
    for study in (default, explicit):
        np.testing.assert_array_equal(study.model.W, W_C)
        np.testing.assert_array_equal(study.model.V, np.diag(V_C))
        assert set(study.to_manifest()["continuous_time"]) == {"A", "B", "dt"}
    assert "noise" not in study_data(default.config)["plant"]


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_closed_loop_equals_the_oracle_on_the_van_loan_plant(backend, oracle) -> None:
    """The per-step oracle on a plant sampled here (scipy's ZOH, the block matrix above) equals
    the engine on the study's plant, to 1e-10."""
    study = Study.from_dict(_data())
    Ad, Bd = [], []
    for scale in (1.0, 0.3):
        system = (A_C, scale * B_C, np.eye(3), np.zeros((3, 1)))
        a, b, *_ = scipy.signal.cont2discrete(system, DT, method="zoh")
        Ad.append(a)
        Bd.append(b)
    mine = SwitchedLinearModel(A=np.stack(Ad), B=np.stack(Bd), C=np.stack([C, C]),
                               W=_block_oracle(A_C, W_C, DT), V=np.diag(V_C) / DT, likelihood_cov=4e-4,
                               x0=[1.0, 0.0, 0.0])  # fmt: skip
    modes = PeriodicSchedule(40).modes(120)
    refs = [oracle.simulate_one(mine, modes, 0.5, 1.0, seed) for seed in (1018, 1019)]
    batch = make_batch(study.model, modes[None], [1018, 1019], [(0, 0, 0.5, 1.0), (0, 1, 0.5, 1.0)])
    result = simulate(study.model, batch, backend=backend)
    for j, ref in enumerate(refs):
        np.testing.assert_allclose(result.J_total[j], ref["J_total"], rtol=1e-10)
        np.testing.assert_allclose(result.E_pi[j], ref["E_pi"], rtol=1e-10)


@pytest.mark.parametrize(
    ("plant", "message"),
    [
        ({"noise": "white"}, "plant.noise: expected 'sampled' or 'continuous', got 'white'"),
        ({"noise": 1}, "plant.noise: expected 'sampled' or 'continuous', got 1"),
        ({"dt": None}, "plant.noise: needs plant.dt (the covariances of a discrete-time plant are per"),
        ({"modes": "A differ"}, "plant.noise: 'continuous' gives mode 1 another sampled W than mode"),
        ({"W": -1.0}, "plant.W: not positive semidefinite"),
    ],
)
def test_bad_noise_one_line_naming_the_field(tmp_path, capsys, plant, message) -> None:
    data = _data()
    if plant.get("dt", 0) is None:
        del data["plant"]["dt"]
    elif plant.get("modes") == "A differ":
        data["plant"]["modes"][1]["A"] = (A_C - 0.5 * np.eye(3)).tolist()
    else:
        data["plant"].update(plant)
    with pytest.raises(DcgameError, match="^" + message.replace("(", r"\(").replace(")", r"\)")):
        Study.from_dict(data)
    path = tmp_path / "bad.toml"
    path.write_text(dumps_toml(data))
    out = tmp_path / "never"
    assert main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"dcgame run: error: {message}") and err.count("\n") == 1
    assert not out.exists()
