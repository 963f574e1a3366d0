"""The IMM with mixing in closed loop (``rule = "imm"``): against a plain per-step loop built on
filterpy's IMMEstimator and scipy's DARE, compiled layouts against the numpy reference, Π = I
against the observer bank, the observer brought by the detector, and the refusals."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import scipy.linalg

from dcgame.changedetection import IMMBank, IMMDetector, imm_transition
from dcgame.cli import main
from dcgame.components.observers import KalmanBank
from dcgame.controller import weight_matrices
from dcgame.detector import DetectorConfig
from dcgame.engine import TrajectoryBatch, resolve_components, simulate
from dcgame.errors import DcgameError
from dcgame.experiment.api import Study
from dcgame.experiment.runner import _batch, step_components
from dcgame.experiment.toml import dumps_toml, load_study_file
from dcgame.model import SwitchedLinearModel, paper_model
from dcgame.noise import noise_for_seeds
from dcgame.observers import kalman_gain_sequence, observer_step
from imm_plants import random_two_mode

filterpy_kalman = pytest.importorskip("filterpy.kalman")

FLOOR = 1e-12


def random_plant(seed: int) -> SwitchedLinearModel:
    """The IMM tests' random plant (n = 3, m = 1, p = 2), with Q₁ = 2·I."""
    return random_two_mode(np.random.default_rng(seed), mode1_weight=2.0)


def periodic_batch(model: SwitchedLinearModel, T: int, H: int, seeds, r_s, beta=1.0) -> TrajectoryBatch:
    """Rows (seed, r_s) on θ_k = ⌊k/H⌋ mod 2, common noise per seed."""
    schedule = ((np.arange(T) // H) % 2).astype(np.int64)[None]
    w, v = noise_for_seeds(seeds, model.W, model.V, T)
    cases = [(z, rs) for z in range(len(seeds)) for rs in r_s]
    return TrajectoryBatch(
        schedules=schedule, schedule_index=np.zeros(len(cases), dtype=np.int64), w=w, v=v,
        noise_index=np.array([z for z, _ in cases], dtype=np.int64),
        R=weight_matrices(np.array([rs for _, rs in cases]), model.n_inputs),
        beta=np.full(len(cases), float(beta)), seeds=tuple(seeds),
    )  # fmt: skip


def oracle_run(model: SwitchedLinearModel, batch: TrajectoryBatch, row: int, transition: np.ndarray) -> dict:
    """One trajectory by a plain loop: filterpy's IMMEstimator for the mode-matched filters, the
    mixing and μ (floored at ε as the engine documents), x̂ = Σ μ_j x̂^(j), the belief-LQR gain of
    μ from scipy's DARE on (Σ μ_i A_i, Σ μ_i B_i, Σ μ_i Q_i, R), u fed back, the batch's noise."""
    A, B, C = model.A, model.B, model.C
    M, n = A.shape[0], A.shape[1]
    modes = batch.schedules[batch.schedule_index[row]]
    w, v = batch.w[batch.noise_index[row]], batch.v[batch.noise_index[row]]
    R = batch.R[row]
    filters = []
    for j in range(M):
        f = filterpy_kalman.KalmanFilter(dim_x=n, dim_z=model.n_outputs, dim_u=model.n_inputs)
        f.x, f.P = np.zeros(n), np.eye(n)
        f.F, f.B, f.H = A[j].copy(), B[j].copy(), C[j].copy()
        f.Q, f.R = model.W.copy(), model.V.copy()
        filters.append(f)
    mu0 = np.full(M, 1.0 / M)
    mu0[modes[0]] = 0.6
    imm = filterpy_kalman.IMMEstimator(filters, mu0 / mu0.sum(), transition.copy())
    x, u = model.x0.copy(), np.zeros(model.n_inputs)
    out = {"belief": [], "estimate": [], "input": [], "state": [], "J": 0.0}
    for k in range(len(modes)):
        th = modes[k]
        y = C[th] @ x + v[k]
        imm.predict(u)
        imm.update(y)
        mu = np.maximum(imm.mu, FLOOR)
        mu = mu / mu.sum()
        imm.mu = mu
        xhat = sum(mu[j] * imm.filters[j].x for j in range(M))
        Ab = sum(mu[i] * A[i] for i in range(M))
        Bb = sum(mu[i] * B[i] for i in range(M))
        Qb = sum(mu[i] * model.Q[i] for i in range(M))
        P = scipy.linalg.solve_discrete_are(Ab, Bb, Qb, R)
        K = np.linalg.solve(R + Bb.T @ P @ Bb, Bb.T @ P @ Ab)
        u = -K @ xhat
        for name, value in (("belief", mu), ("estimate", xhat), ("input", u), ("state", x)):
            out[name].append(np.array(value, dtype=float))
        out["J"] += float(x @ x)
        x = A[th] @ x + B[th] @ u + w[k]
    return {k: (np.array(val) if k != "J" else val) for k, val in out.items()}


CASES = {
    # plant, T, H, seeds, r_s
    "random": (lambda: random_plant(20261218), 240, 60, (3, 4), (0.5, 4.0)),
    "paper": (paper_model, 400, 200, (1018, 1019), (0.25, 16.0)),
}


@pytest.mark.parametrize("case", list(CASES))
def test_closed_loop_equals_a_filterpy_and_scipy_loop(case):
    make_model, T, H, seeds, r_s = CASES[case]
    model = make_model()
    batch = periodic_batch(model, T, H, seeds, r_s)
    result = simulate(model, batch, detector=IMMDetector(), backend="numpy", traces=True)
    transition = imm_transition(2)
    np.testing.assert_array_equal(transition, [[0.995, 0.005], [0.005, 0.995]])
    for row in range(batch.size):
        oracle = oracle_run(model, batch, row, transition)
        for name in ("belief", "estimate", "input", "state"):
            np.testing.assert_allclose(
                result.traces[name][row], oracle[name], rtol=0, atol=1e-10, err_msg=name
            )
        np.testing.assert_allclose(result.J_total[row], oracle["J"], rtol=1e-10)
        # Not a comparison of saturated beliefs, and the run does switch its belief.
        belief = oracle["belief"][:, 1]
        assert np.mean((belief > 1e-6) & (belief < 1 - 1e-6)) > 0.5
        assert belief[: H - 1].mean() < 0.5 < belief[H + 20 : 2 * H - 1].mean()


@pytest.fixture(scope="module")
def paper_batch():
    """Paper plant, T = 600, H = 200: three seeds at r_s = 0.25, 16 and β = 1 (the IMM's own μ)."""
    model = paper_model()
    return model, periodic_batch(model, 600, 200, (1018, 1019, 1020), (0.25, 16.0))


@pytest.fixture(scope="module")
def reference(paper_batch):
    model, batch = paper_batch
    return simulate(model, batch, detector=IMMDetector(), backend="numpy", traces=True)


@pytest.mark.parametrize("layout", ["scalar", "lanes"])
def test_compiled_layouts_equal_the_numpy_reference(paper_batch, reference, layout):
    model, batch = paper_batch
    compiled = simulate(model, batch, detector=IMMDetector(), backend="numba", kernel=layout, traces=True)
    np.testing.assert_allclose(compiled.J_total, reference.J_total, rtol=1e-12)
    np.testing.assert_allclose(compiled.traces["belief"], reference.traces["belief"], rtol=0, atol=1e-12)
    for name in ("state", "estimate", "input", "gain", "loglik"):
        scale = max(1.0, float(np.max(np.abs(reference.traces[name]))))
        np.testing.assert_allclose(
            compiled.traces[name], reference.traces[name], rtol=0, atol=1e-12 * scale, err_msg=name
        )
    for name in ("E_pi", "E_K"):
        np.testing.assert_allclose(getattr(compiled, name), getattr(reference, name), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(compiled.delays, reference.delays)


def _bank_estimates(model, batch, traces, gains):
    """Σ_i π_i x̂^(i) of the observer bank with ``gains``, run offline on the run's own y_k, u_{k−1}."""
    N, T = batch.size, batch.horizon
    modes = batch.schedules[batch.schedule_index]
    x_bank = np.zeros((N, model.n_modes, model.n_states))
    u = np.zeros((N, model.n_inputs))
    out = np.empty((N, T, model.n_states))
    for k in range(T):
        y = (model.C[modes[:, k]] @ traces["state"][:, k, :, None])[..., 0] + batch.v[batch.noise_index, k]
        x_bank, _ = observer_step(x_bank, u, y, model.A, model.B, model.C, gains[min(k, len(gains) - 1)])
        out[:, k] = np.einsum("ni,nia->na", traces["belief"][:, k], x_bank)
        u = traces["input"][:, k]
    return out


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_with_the_identity_transition_the_observer_is_the_kalman_bank(paper_batch, backend):
    # Π = I mixes nothing: each mode-matched filter is docs/protocol.md's time-varying Kalman filter.
    model, batch = paper_batch
    run = simulate(model, batch, detector=IMMDetector(transition=np.eye(2)), backend=backend, traces=True)
    gains = kalman_gain_sequence(model, batch.horizon)
    expected = _bank_estimates(model, batch, run.traces, gains)
    np.testing.assert_allclose(run.traces["estimate"], expected, rtol=0, atol=1e-9)
    # …and with mixing (the default Π) it is not.
    mixed = simulate(model, batch, detector=IMMDetector(), backend="numpy", traces=True)
    unmixed = _bank_estimates(model, batch, mixed.traces, gains)
    assert np.max(np.abs(mixed.traces["estimate"] - unmixed)) > 1e-3


def test_the_observer_component_with_the_identity_transition_is_the_bank_for_any_belief(model):
    rng = np.random.default_rng(7)
    N, T = 5, 40
    from dcgame.components.kinds import RunInfo

    run = RunInfo(N, T, np.ones((N, 1, 1)), np.ones(N), np.zeros(N, dtype=np.int64), 0)
    imm, bank = IMMBank(transition=np.eye(2)), KalmanBank()
    s_imm, s_bank = imm.setup(model, run), bank.setup(model, run)
    s_imm.normalise(N)
    s_bank.normalise(N)
    st_imm, st_bank = imm.reference_state(s_imm), bank.reference_state(s_bank)
    x_imm = x_bank = np.zeros((N, 2, 3))
    u = np.zeros((N, 1))
    for k in range(T):
        y, belief = rng.standard_normal((N, 2)), rng.dirichlet([1.0, 1.0], size=N)
        loglik = np.full((N, 2), np.nan)
        x_imm, r_imm, st_imm = imm.reference_step(k, s_imm, st_imm, y, u, x_imm, belief, loglik)
        x_bank, r_bank, st_bank = bank.reference_step(k, s_bank, st_bank, y, u, x_bank, belief, loglik.copy())
        np.testing.assert_allclose(x_imm, x_bank, rtol=0, atol=1e-10)
        np.testing.assert_allclose(r_imm, r_bank, rtol=0, atol=1e-10)
        assert np.all(np.isfinite(loglik))  # the IMM observer wrote its log-likelihoods
        u = rng.standard_normal((N, 1))


def test_beta_tempers_the_imm_probability(paper_batch):
    # π_k ∝ (π_{k−1}Π)_j 𝓛_j^β, floored and renormalised: recomputed here from the traces.
    model, batch = paper_batch
    batch = TrajectoryBatch(**{**batch.__dict__, "beta": np.linspace(0.5, 3.0, batch.size)})
    run = simulate(model, batch, detector=IMMDetector(), backend="numpy", traces=True)
    Pi = imm_transition(2)
    prev = IMMDetector().initial_belief(np.zeros(batch.size, dtype=np.int64), 2)
    for k in range(batch.horizon):
        logw = np.log(prev @ Pi) + batch.beta[:, None] * run.traces["loglik"][:, k]
        post = np.exp(logw - logw.max(axis=1, keepdims=True))
        post = np.maximum(post / post.sum(axis=1, keepdims=True), FLOOR)
        post /= post.sum(axis=1, keepdims=True)
        np.testing.assert_allclose(run.traces["belief"][:, k], post, rtol=0, atol=1e-13)
        prev = run.traces["belief"][:, k]


# --- the observer comes with the detector; what does not fit is refused ------------------------


def test_the_detector_brings_its_observer_with_its_transition():
    model = paper_model()
    Pi = np.array([[0.9, 0.1], [0.3, 0.7]])
    observer, detector, *_ = resolve_components(model, detector=IMMDetector(transition=Pi))
    assert isinstance(observer, IMMBank) and isinstance(detector, IMMDetector)
    np.testing.assert_array_equal(observer.transition_matrix(2), Pi)
    assert isinstance(resolve_components(model)[0], KalmanBank)
    given = IMMBank(transition=Pi)
    assert resolve_components(model, detector=IMMDetector(transition=Pi), observer=given)[0] is given


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"detector": IMMDetector(), "observer": KalmanBank()},
         "observer: the imm detector needs the imm observer (its log-likelihoods and mixing), got 'kalman'"),
        ({"detector": IMMDetector(), "observer": IMMBank(transition=[[0.9, 0.1], [0.1, 0.9]])},
         "observer.transition: differs from the imm detector's transition"),
        ({"detector": DetectorConfig(), "observer": IMMBank()},
         "observer: the imm observer writes its own log-likelihoods for a detector that reads them; "
         "detector 'tempered_bayes' does not"),
        ({"detector": IMMDetector(), "observer_gains": np.zeros((1, 2, 3, 2))},
         "observer_gains: the imm detector runs its own observer (imm), which takes no observer gains"),
        ({"detector": IMMDetector(transition=[[0.9, 0.2], [0.1, 0.9]])},
         "detector.transition: row 0 sums to 1.1, expected 1"),
        ({"detector": IMMDetector(transition=[[1.1, -0.1], [0.1, 0.9]])},
         "detector.transition: entry [0][1] is negative (-0.1)"),
        ({"detector": IMMDetector(transition=np.eye(3))},
         "detector.transition: expected 2x2 (one row and column per mode of the plant), got 3x3"),
        ({"detector": IMMDetector(transition=[[1.0, 0.0], [1.0, 0.0]])},
         "detector.transition: column 1 is zero (mode 1 can never be entered)"),
        ({"detector": IMMDetector(floor=0.0)},
         "detector.floor: expected a value in (0, 1/M) = (0, 0.5), got 0.0"),
        ({"detector": IMMDetector(initial_weight=-1.0)},
         "detector.initial_weight: expected a positive number, got -1.0"),
    ],
)  # fmt: skip
def test_what_does_not_fit_is_refused_with_one_line(kwargs, message):
    with pytest.raises(DcgameError) as info:
        resolve_components(paper_model(), **kwargs)
    assert str(info.value) == message


def test_a_one_mode_plant_is_refused():
    m = paper_model()
    one = SwitchedLinearModel(A=m.A[:1], B=m.B[:1], C=m.C[:1], W=m.W, V=m.V,
                              likelihood_cov=m.likelihood_cov[:1], Q=m.Q[:1], x0=m.x0)  # fmt: skip
    tail = "needs at least two modes, the plant has 1$"
    with pytest.raises(DcgameError, match=rf"^detector: an imm detector {tail}"):
        resolve_components(one, detector=IMMDetector())
    with pytest.raises(DcgameError, match=rf"^observer: an imm observer {tail}"):
        IMMBank().validate(one)


# --- study files ---------------------------------------------------------------------------------

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def study_data(detectors: list[dict[str, Any]] | None = None, **top: Any) -> dict[str, Any]:
    """examples/detectors.toml, T = 200, two seeds, with ``detectors`` (default: none)."""
    data = load_study_file(EXAMPLES / "detectors.toml")
    data.pop("detectors")
    data["horizon"] = 200
    data["seeds"] = {"start": 1, "count": 2}
    if detectors is not None:
        data["detectors"] = copy.deepcopy(detectors)
    data.update(copy.deepcopy(top))
    return data


def test_an_imm_entry_runs_as_the_direct_simulate_call():
    study = Study.from_dict(study_data([{"name": "bayes", "rule": "tempered_bayes"},
                                        {"name": "imm", "rule": "imm", "beta": 2.0}]))  # fmt: skip
    result = study.run()
    assert list(result["study_detectors"]["detector"]) == ["bayes", "imm"]
    sweep = study.config.sweep("study")
    runs = result.runs
    for scenario in (s for s in sweep.scenarios if s.name.endswith("@imm")):
        assert isinstance(scenario.rule, IMMDetector) and scenario.beta == 2.0
        batch, labels = _batch(sweep, [scenario])
        direct = simulate(sweep.model, batch, **step_components(sweep, scenario))
        mine = runs[runs["scenario"] == scenario.name.split("@")[0]]
        mine = mine[mine["detector"] == "imm"]
        np.testing.assert_array_equal(np.sort(mine["J_total"].to_numpy()), np.sort(direct.J_total))


def _one_mode(data: dict[str, Any]) -> dict[str, Any]:
    data["plant"]["modes"] = data["plant"]["modes"][:1]
    data["schedules"] = [s for s in data["schedules"] if s["kind"] == "fixed"]
    return data


def _imm_scenario(data: dict[str, Any]) -> dict[str, Any]:
    data["scenarios"] = [{"name": "imm", "schedule": "H100",
                          "rule": {"name": "imm", "transition": [[0.99, 0.01], [0.02, 0.99]]}}]  # fmt: skip
    return data


def _steady(data: dict[str, Any]) -> dict[str, Any]:
    data["observer"] = {"kind": "steady_kalman"}
    return data


@pytest.mark.parametrize(
    ("detectors", "edit", "message"),
    [
        ([{"rule": "imm", "transition": [[0.9, 0.2], [0.1, 0.9]]}], None,
         "detectors[0].transition: row 0 sums to 1.1, expected 1"),
        ([{"rule": "imm", "transition": [[1.1, -0.1], [0.1, 0.9]]}], None,
         "detectors[0].transition: entry [0][1] is negative (-0.1)"),
        ([{"rule": "imm", "transition": [[1.0]]}], None,
         "detectors[0].transition: expected 2x2 (one row and column per mode of the plant), got 1x1"),
        ([{"rule": "imm"}], _one_mode,
         "detectors[0]: an imm detector needs at least two modes, the plant has 1"),
        ([{"rule": "imm", "floor": 0.0}], None, "detectors[0].floor: expected a value in (0, 1/M)"),
        ([{"rule": "imm"}], _steady, "observer.kind: the imm detector of detectors[0] runs its own observer"),
        (None, _imm_scenario, "scenarios[0].rule.transition: row 1 sums to 1.01, expected 1"),
    ],
)  # fmt: skip
def test_bad_imm_study_files_are_refused_before_any_work(tmp_path: Path, capsys, detectors, edit, message):
    data = study_data(detectors)
    if edit is not None:
        data = edit(data)
    path = tmp_path / "study.toml"
    path.write_text(dumps_toml(data), encoding="utf-8")
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not out.exists()
