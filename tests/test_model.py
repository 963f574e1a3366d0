"""dcgame.model: validation messages name the field and the problem; paper model; state-space import."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from dcgame.errors import DcgameError
from dcgame.model import SwitchedLinearModel, paper_model


def _fields(**changes):
    base = paper_model().to_dict()
    base.update(changes)
    return base


def test_paper_model_matches_section_iv():
    m = paper_model()
    assert (m.n_modes, m.n_states, m.n_inputs, m.n_outputs) == (2, 3, 1, 2)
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
        ({"B": np.ones((2, 2, 1))}, r"B: expected 2x3x\?, got 2x2x1"),
        ({"C": np.ones((2, 2, 4))}, r"C: expected 2x\?x3, got 2x2x4"),
        ({"A": np.ones((2, 3, 2))}, "A: expected square 3x3 matrices, got 3x2"),
        ({"x0": [1.0, 2.0]}, "x0: expected 3, got 2"),
        ({"W": [[0.01, 0.0, 0.0], [0.0, np.nan, 0.0], [0.0, 0.0, 0.01]]}, "W: contains non-finite values"),
        ({"V": [[0.03, 0.01], [0.0, 0.03]]}, "V: not symmetric"),
        ({"V": np.zeros((2, 2))}, "V: not positive definite"),
        ({"W": -np.eye(3)}, "W: not positive semidefinite"),
        ({"likelihood_cov": [np.eye(2), -np.eye(2)]}, r"likelihood_cov\[1\]: not positive definite"),
        ({"Q": np.ones((3, 3, 3))}, "Q: expected 2x3x3, got 3x3x3"),
        ({"mode_names": ("only one",)}, "mode_names: expected 2 names, got 1"),
        ({"A": "not a matrix"}, "A: not a numeric array"),
    ],
)
def test_validation_messages(changes, message):
    with pytest.raises(DcgameError, match=message):
        SwitchedLinearModel(**_fields(**changes))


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
