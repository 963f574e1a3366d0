"""controller.unstabilisable = "mjls": a plant whose belief-averaged pair is not stabilisable (a
reversed actuator: B̄(π) = 0 at π = (½, ½)) is controlled by the belief-weighted Markov-jump LQR
instead of being refused; the region is reported; against a closed loop written here (its own
coupled Riccati solve by value iteration, Kalman bank, tempered Bayes), numpy and compiled."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import make_batch
from dcgame import Study
from dcgame.cli import main
from dcgame.engine import simulate
from dcgame.errors import DcgameError
from dcgame.experiment.toml import dumps_toml, parse_study, study_data
from dcgame.remedies.mjls import MarkovJumpLQR

A = [[1.02, 0.1], [0.0, 0.95]]
B_OK, B_REV = np.array([[0.0], [1.0]]), np.array([[0.0], [-1.0]])  # the second mode reverses the actuator
PI = np.array([[0.98, 0.02], [0.1, 0.9]])
T = 150


def _data(**controller) -> dict:
    return {
        "horizon": T,
        "plant": {"modes": [{"name": "ok", "A": A, "B": B_OK.tolist(), "C": np.eye(2).tolist()},
                            {"name": "reversed", "A": A, "B": B_REV.tolist(), "C": np.eye(2).tolist()}],
                  "W": 0.01, "V": 0.03, "likelihood_cov": 0.12, "x0": [1.0, -1.0]},
        "controller": {"r_s": [0.5, 2.0], "baseline_r_s": 0.5} | controller,
        "scenarios": [{"name": "periodic", "schedule": {"kind": "periodic", "H": 30}}],
        "seeds": {"start": 1018, "count": 2},
    }  # fmt: skip


def _coupled_riccati(model, R, transition, iterations=20000):
    """K_i by value iteration P ← Q + AᵀEA − AᵀEB(R + BᵀEB)⁻¹BᵀEA, E_i = Σ_j Π_ij P_j, from P = 0."""
    M = model.n_modes
    P = [np.zeros((2, 2)) for _ in range(M)]
    for _ in range(iterations):
        E = [sum(transition[i, j] * P[j] for j in range(M)) for i in range(M)]
        K = [np.linalg.solve(R + model.B[i].T @ E[i] @ model.B[i], model.B[i].T @ E[i] @ model.A[i])
             for i in range(M)]  # fmt: skip
        new = [model.Q[i] + model.A[i].T @ E[i] @ model.A[i] - model.A[i].T @ E[i] @ model.B[i] @ K[i]
               for i in range(M)]  # fmt: skip
        change = max(np.max(np.abs(n - p)) for n, p in zip(new, P))
        P = [0.5 * (n + n.T) for n in new]
        if change < 1e-15:
            break
    return K


def _closed_loop(model, modes, r_s, w, v, gains):
    """J_total of the protocol's loop with u_k = −Σ_i π_i K_i x̂_k, x̂_k = Σ_i π_i x̂^(i)_k."""
    M, n = model.n_modes, model.n_states
    x = model.x0.copy()
    xh = [np.zeros(n) for _ in range(M)]
    P = [np.eye(n) for _ in range(M)]
    u = np.zeros(model.n_inputs)
    pi = np.array([0.5, 0.5])
    pi[modes[0]] = 0.6
    pi /= pi.sum()
    J = 0.0
    Sinv = np.linalg.inv(model.likelihood_cov[0])
    for k in range(len(modes)):
        y = model.C[modes[k]] @ x + v[k]
        logw = np.empty(M)
        for i in range(M):
            xp = model.A[i] @ xh[i] + model.B[i] @ u
            Pp = model.A[i] @ P[i] @ model.A[i].T + model.W
            Pp = 0.5 * (Pp + Pp.T)
            r = y - model.C[i] @ xp
            S = model.C[i] @ Pp @ model.C[i].T + model.V
            L = np.linalg.solve(S, model.C[i] @ Pp).T
            xh[i] = xp + L @ r
            IL = np.eye(n) - L @ model.C[i]
            P[i] = IL @ Pp @ IL.T + L @ model.V @ L.T
            P[i] = 0.5 * (P[i] + P[i].T)
            logdet = np.log(np.linalg.det(model.likelihood_cov[i]))
            loglik = -0.5 * (2 * np.log(2 * np.pi) + logdet + r @ Sinv @ r)
            logw[i] = np.log(max(pi[i], 1e-12)) + loglik
        pi = np.exp(logw - logw.max())
        pi /= pi.sum()
        pi = np.maximum(pi, 1e-12)
        pi /= pi.sum()
        estimate = sum(pi[i] * xh[i] for i in range(M))
        u = -sum(pi[i] * gains[i] for i in range(M)) @ estimate
        J += float(x @ x)
        x = model.A[modes[k]] @ x + model.B[modes[k]] @ u + w[k]
    return J


def test_refused_without_the_choice_in_one_line(tmp_path: Path, capsys) -> None:
    path = tmp_path / "lost.toml"
    path.write_text(dumps_toml(_data()))
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "plant: the belief-averaged model (A_bar, B_bar) is not stabilisable" in err[0]


def test_the_choice_runs_the_mjls_law_and_reports_the_region() -> None:
    study = Study.from_dict(_data(unstabilisable="mjls", mjls_transition=PI.tolist()))
    law = study.config.scenarios[0].control
    assert isinstance(law, MarkovJumpLQR) and law.use == "belief"
    np.testing.assert_array_equal(law.transition, PI)
    # B̄(π) = (π_ok − π_reversed)·[0, 1]ᵀ reaches the unstable state through A unless π_ok = π_reversed
    np.testing.assert_array_equal(study.config.control_fallback.region, [[0.5, 0.5]])
    resolved = study.to_manifest()
    assert resolved["control_fallback"]["region"] == [[0.5, 0.5]]
    assert resolved["control_fallback"]["transition"] == PI.tolist()
    again = parse_study(study_data(study.config))
    assert again.scenarios[0].control == law
    np.testing.assert_array_equal(again.control_fallback.transition, PI)
    default = Study.from_dict(_data(unstabilisable="mjls")).config.control_fallback.transition
    np.testing.assert_array_equal(default, [[0.995, 0.005], [0.005, 0.995]])


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_closed_loop_equals_the_loop_written_here(backend) -> None:
    study = Study.from_dict(_data(unstabilisable="mjls", mjls_transition=PI.tolist()))
    model = study.model
    modes = study.config.scenarios[0].schedule.modes(T)
    cases = [(0, 0, 0.5, 1.0), (0, 1, 2.0, 1.0)]  # (schedule, seed, r_s, β)
    batch = make_batch(model, modes[None], [1018, 1019], cases)
    result = simulate(model, batch, backend=backend, control=study.config.scenarios[0].control)
    for j, (_, z, r_s, _) in enumerate(cases):
        gains = _coupled_riccati(model, r_s * np.eye(1), PI)
        ref = _closed_loop(model, modes, r_s, batch.w[z], batch.v[z], gains)
        np.testing.assert_allclose(result.J_total[j], ref, rtol=1e-10)
    assert np.all(np.isfinite(result.J_total))


@pytest.mark.parametrize(
    ("controller", "message"),
    [
        ({"unstabilisable": "hold"}, "controller.unstabilisable: expected 'refuse' or 'mjls', got 'hold'"),
        ({"mjls_transition": PI.tolist()}, "controller.mjls_transition: only with controller.unstabilisable"),
        ({"unstabilisable": "mjls", "mjls_transition": [[0.5, 0.5]]}, "controller.mjls_transition: "),
        ({"unstabilisable": "mjls", "mjls_transition": [[0.9, 0.2], [0.1, 0.9]]},
         "controller.mjls_transition"),
        ({"unstabilisable": "mjls", "gain_table": {"intervals": 4, "degree": 4}}, "controller.gain_table"),
    ],
)
def test_bad_choices_one_line_naming_the_field(tmp_path: Path, capsys, controller, message) -> None:
    with pytest.raises(DcgameError, match="^" + message.replace("(", r"\(").replace(")", r"\)")):
        Study.from_dict(_data(**controller))
    path = tmp_path / "bad.toml"
    path.write_text(dumps_toml(_data(**controller)))
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"dcgame run: error: {message}")
