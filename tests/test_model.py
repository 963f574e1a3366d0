"""dcgame.model: validation messages name the field and the problem; paper model; state-space import."""

from __future__ import annotations

import re
from types import SimpleNamespace

import numpy as np
import pytest

from dcgame.errors import DcgameError
from dcgame.model import SwitchedLinearModel, check_matrix, paper_model


def _fields(**changes):
    base = paper_model().to_dict()
    base.update(changes)
    return base


def test_paper_model_matches_section_iv():
    """Every constant as printed in Section IV of the paper (detection_control_games.tex, the
    equations before eq. J_total_empirical); C_i is printed transposed there."""
    m = paper_model()
    assert (m.n_modes, m.n_states, m.n_inputs, m.n_outputs) == (2, 3, 1, 2)
    np.testing.assert_array_equal(m.A[0], [[1.04, 0.10, 0], [0, 0.96, 0.08], [0, 0, 0.90]])
    np.testing.assert_array_equal(m.A[1], [[1.24, 0.12, 0], [0, 1.14, 0.11], [0, 0, 0.96]])
    np.testing.assert_array_equal(m.B[0], [[1.00], [0.35], [0.15]])
    np.testing.assert_array_equal(m.B[1], [[0.6500], [0.2275], [0.0975]])
    np.testing.assert_allclose(m.B[1], 0.65 * m.B[0], rtol=1e-15)  # reduced actuation: 65 % of B_0
    np.testing.assert_array_equal(m.C[0].T, [[1, 0], [0, 0], [0, 1]])
    np.testing.assert_array_equal(m.C[1].T, [[0.86, 0], [0, 0], [0, 0.9]])
    np.testing.assert_array_equal(m.W, 0.01 * np.eye(3))
    np.testing.assert_array_equal(m.V, 0.03 * np.eye(2))
    np.testing.assert_array_equal(m.likelihood_cov, [0.12 * np.eye(2)] * 2)
    np.testing.assert_array_equal(m.Q, [2 * np.eye(3)] * 2)
    np.testing.assert_array_equal(m.x0, [2.0, -1.0, 0.8])
    assert m.mode_names == ("nominal", "compromised")
    assert not m.A.flags.writeable


def test_round_trip_through_dict():
    m = paper_model()
    again = SwitchedLinearModel(**m.to_dict())
    for name in ("A", "B", "C", "W", "V", "likelihood_cov", "Q", "x0"):
        np.testing.assert_array_equal(getattr(again, name), getattr(m, name))


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"A": np.zeros((0, 3, 3))}, "A: expected at least one mode"),
        ({"A": np.ones((2, 3, 2))}, "A: expected square 3x3 matrices, got 3x2"),
        ({"B": np.ones((2, 2, 1))}, "B: expected 2x3x?, got 2x2x1"),
        ({"C": np.ones((2, 2, 4))}, "C: expected 2x?x3, got 2x2x4"),
        ({"W": np.eye(2)}, "W: expected 3x3, got 2x2"),
        ({"V": np.eye(3)}, "V: expected 2x2, got 3x3"),
        ({"likelihood_cov": np.ones((2, 3, 3))}, "likelihood_cov: expected 2x2x2, got 2x3x3"),
        ({"Q": np.ones((3, 3, 3))}, "Q: expected 2x3x3, got 3x3x3"),
        ({"x0": [1.0, 2.0]}, "x0: expected 3, got 2"),
        ({"x0": 1.0}, "x0: expected 3, got scalar"),
        (
            {"W": [[0.01, 0.0, 0.0], [0.0, np.nan, 0.0], [0.0, 0.0, 0.01]]},
            "W: contains non-finite values (nan or inf)",
        ),
        ({"V": [[0.03, 0.0], [0.0, np.inf]]}, "V: contains non-finite values (nan or inf)"),
        ({"V": [[0.03, 0.01], [0.0, 0.03]]}, "V: not symmetric"),
        ({"V": np.zeros((2, 2))}, "V: not positive definite (smallest eigenvalue 0)"),
        ({"W": -np.eye(3)}, "W: not positive semidefinite (smallest eigenvalue -1)"),
        (
            {"likelihood_cov": [np.eye(2), -np.eye(2)]},
            "likelihood_cov[1]: not positive definite (smallest eigenvalue -1)",
        ),
        ({"Q": [2 * np.eye(3), -np.eye(3)]}, "Q[1]: not positive semidefinite (smallest eigenvalue -1)"),
        ({"mode_names": ("only one",)}, "mode_names: expected 2 names, got 1"),
    ],
)
def test_validation_messages(changes, message):
    """Each refusal is exactly one line naming the field (the whole message, not a part of it)."""
    with pytest.raises(DcgameError, match=f"^{re.escape(message)}$"):
        SwitchedLinearModel(**_fields(**changes))


def test_a_non_numeric_field_is_named():
    with pytest.raises(DcgameError, match=r"^A: not a numeric array \(could not convert string to float: "):
        SwitchedLinearModel(**_fields(A="not a matrix"))


def test_check_matrix_says_scalar_for_a_shape_without_axes():
    with pytest.raises(DcgameError, match=r"^r: expected scalar, got 2$"):
        check_matrix("r", [1.0, 2.0], ())
    assert check_matrix("r", 2, ()).shape == ()


def test_from_state_space_accepts_any_object_with_the_attributes():
    m = paper_model()
    systems = [SimpleNamespace(A=m.A[i], B=m.B[i], C=m.C[i], D=np.zeros((2, 1)), dt=1) for i in range(2)]
    built = SwitchedLinearModel.from_state_space(
        systems, W=m.W, V=m.V, likelihood_cov=0.12 * np.eye(2), Q=2 * np.eye(3), x0=m.x0
    )
    np.testing.assert_array_equal(built.A, m.A)
    np.testing.assert_array_equal(built.likelihood_cov, m.likelihood_cov)
    with pytest.raises(DcgameError, match=r"systems\[0\].dt: expected a discrete-time system"):
        SwitchedLinearModel.from_state_space(
            [SimpleNamespace(A=m.A[0], B=m.B[0], C=m.C[0], D=0, dt=0)], W=m.W, V=m.V,
            likelihood_cov=np.eye(2), Q=np.eye(3), x0=m.x0,
        )  # fmt: skip
    with pytest.raises(DcgameError, match=r"systems\[1\]: has no attribute 'dt'"):
        SwitchedLinearModel.from_state_space(
            [systems[0], SimpleNamespace(A=1, B=1, C=1, D=0)], W=m.W, V=m.V,
            likelihood_cov=np.eye(2), Q=np.eye(3), x0=m.x0,
        )  # fmt: skip


def test_python_control_state_space_works():
    control = pytest.importorskip("control")
    m = paper_model()
    systems = [control.ss(m.A[i], m.B[i], m.C[i], np.zeros((2, 1)), 1) for i in range(2)]
    built = SwitchedLinearModel.from_state_space(
        systems, W=m.W, V=m.V, likelihood_cov=m.likelihood_cov, Q=m.Q, x0=m.x0
    )
    np.testing.assert_array_equal(built.B, m.B)


def test_modes_with_different_sample_times_are_refused():
    control = pytest.importorskip("control")
    from dcgame.errors import DcgameError
    from dcgame.model import SwitchedLinearModel

    fast = control.ss([[0.9]], [[1.0]], [[1.0]], [[0.0]], 0.1)
    slow = control.ss([[0.8]], [[1.0]], [[1.0]], [[0.0]], 0.2)
    with pytest.raises(DcgameError, match=r"systems: modes have different sample times dt \[0.1, 0.2\]"):
        SwitchedLinearModel.from_state_space(
            [fast, slow], W=[[0.1]], V=[[0.1]], likelihood_cov=[[0.1]], Q=[[1.0]], x0=[0.0]
        )


def _systems(dt=(1, 1), D=None, n=(3, 3)):
    m = paper_model()
    return [
        SimpleNamespace(A=m.A[i][:k, :k], B=m.B[i][:k], C=m.C[i][:, :k],
                        D=np.zeros((2, 1)) if D is None else D, dt=dt[i])
        for i, k in enumerate(n)
    ]  # fmt: skip


def _from(systems, **extra):
    m = paper_model()
    return SwitchedLinearModel.from_state_space(
        systems, W=m.W, V=m.V, likelihood_cov=0.12 * np.eye(2), Q=2 * np.eye(3), x0=m.x0, **extra
    )


@pytest.mark.parametrize("dt", [None, False, 0, 0.0])
def test_from_state_space_refuses_a_continuous_time_system_by_its_dt(dt):
    """python-control marks a continuous-time system with dt = 0 (and unspecified time base with
    None); False is refused too. Each is named with its index and its value."""
    message = f"systems[1].dt: expected a discrete-time system, got {dt!r}"
    with pytest.raises(DcgameError, match=f"^{re.escape(message)}$"):
        _from(_systems(dt=(1, dt)))


def test_from_state_space_keeps_the_mode_names():
    assert _from(_systems(), mode_names=("nominal", "attacked")).mode_names == ("nominal", "attacked")
    assert _from(_systems()).mode_names == ("mode0", "mode1")


def test_from_state_space_refuses_modes_of_different_sizes_in_one_line():
    with pytest.raises(DcgameError, match=r"^systems: modes have different state, input or output sizes$"):
        _from(_systems(n=(3, 2)))


def test_from_state_space_sample_times_ignore_dt_true():
    """dt = True (python-control: discrete, unspecified sample time) matches any sample time,
    even 1.0 against 0.5: float(True) = 1.0 must not enter the comparison."""
    assert _from(_systems(dt=(True, 0.5))).n_modes == 2
    with pytest.raises(DcgameError, match=r"^systems: modes have different sample times dt \[0\.5, 1\.0\]$"):
        _from(_systems(dt=(1.0, 0.5)))


# Survivors of the mutmut run on dcgame.model (moved from test_mutation_killers.py) -----------


def test_a_model_from_lists_holds_read_only_float_arrays_and_allows_one_mode_and_one_output() -> None:
    model = SwitchedLinearModel(
        A=[[[0.5, 0.0], [0.0, 0.2]]], B=[[[1], [0]]], C=[[[1, 1]]], W=[[0.1, 0], [0, 0.1]], V=[[0.2]],
        likelihood_cov=[[[0.3]]], Q=[[[1.0, 0.0], [0.0, 0.0]]], x0=[1, 2],
    )  # fmt: skip
    assert (model.n_modes, model.n_states, model.n_inputs, model.n_outputs) == (1, 2, 1, 1)
    for name in ("A", "B", "C", "W", "V", "likelihood_cov", "Q", "x0"):
        value = getattr(model, name)
        assert isinstance(value, np.ndarray) and value.dtype == float and not value.flags.writeable, name
    assert model.mode_names == ("mode0",)
    with pytest.raises(DcgameError, match=r"^B, C: need at least one input and one output$"):
        SwitchedLinearModel(A=model.A, B=np.zeros((1, 2, 0)), C=model.C, W=model.W, V=model.V,
                            likelihood_cov=model.likelihood_cov, Q=model.Q, x0=model.x0)  # fmt: skip


def test_covariance_checks_at_their_tolerances() -> None:
    from dcgame.model import check_covariance

    S = np.array([[2.0, 1.0], [1.0 + 1e-13, 2.0]])
    check_covariance("S", S, definite=True)  # asymmetric within 1e-12 * max(1, max|S|)
    with pytest.raises(DcgameError, match=r"^S: not symmetric$"):
        check_covariance("S", np.array([[2.0, 1.0], [1.0 + 1e-9, 2.0]]), definite=True)
    big = 1e6 * np.array([[1.0, 0.5], [0.5, 1.0]])
    big[1, 0] += 1e-7  # the tolerance scales with the entries: 1e-12 * 1e6
    check_covariance("S", big, definite=True)
    check_covariance("Q", np.diag([1.0, -1e-13]), definite=False)  # rounding below zero is PSD
    check_covariance("Q", np.diag([1e6, -1e-7]), definite=False)  # ... relative to the entries
    with pytest.raises(DcgameError, match=r"^Q: not positive semidefinite \(smallest eigenvalue -1e-09\)$"):
        check_covariance("Q", np.diag([1.0, -1e-9]), definite=False)
    check_covariance("Q", np.diag([1.0, 0.0]), definite=False)
    with pytest.raises(DcgameError, match=r"^V: not positive definite \(smallest eigenvalue 0\)$"):
        check_covariance("V", np.diag([1.0, 0.0]), definite=True)


def test_from_state_space_accepts_dt_true_and_refuses_feedthrough_in_one_line() -> None:
    from types import SimpleNamespace

    m = paper_model()

    def system(i, dt=0.1, D=None):
        return SimpleNamespace(A=m.A[i], B=m.B[i], C=m.C[i], D=np.zeros((2, 1)) if D is None else D, dt=dt)

    common = dict(W=m.W, V=m.V, likelihood_cov=0.12 * np.eye(2), Q=2.0 * np.eye(3), x0=m.x0)
    model = SwitchedLinearModel.from_state_space([system(0, dt=True), system(1, dt=0.1)], **common)
    np.testing.assert_array_equal(model.Q, m.Q)
    np.testing.assert_array_equal(model.likelihood_cov, m.likelihood_cov)
    with pytest.raises(DcgameError, match=r"^systems\[1\]\.D: feedthrough is not supported, expected zero$"):
        SwitchedLinearModel.from_state_space([system(0), system(1, D=np.ones((2, 1)))], **common)
    with pytest.raises(DcgameError, match=r"^systems: expected at least one mode$"):
        SwitchedLinearModel.from_state_space([], **common)
