"""The plant: an M-mode switched linear-Gaussian system (paper eqs. true-dynamics, true-output).

    x_{k+1} = A_{θ_k} x_k + B_{θ_k} u_k + w_k,   w_k ~ N(0, Σ_w)
    y_k     = C_{θ_k} x_k + v_k,                 v_k ~ N(0, Σ_v)

Per-mode matrices are stacked on a leading mode axis. The detector's likelihood covariances Σ_i
are separate from the true noise covariances because the paper's detector uses Σ_i = 0.12 I,
not the innovation covariance.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .checks import check_number, is_number, numeric_array, type_text
from .errors import DcgameError

__all__ = ["SwitchedLinearModel", "paper_model", "check_matrix", "check_covariance", "square_matrix",
           "per_mode_matrices"]


def _float_array(name: str, value: Any) -> np.ndarray:
    try:
        return np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise DcgameError(f"{name}: not a numeric array ({exc})") from None


def check_matrix(name: str, value: Any, shape: tuple[int | None, ...]) -> np.ndarray:
    """Return ``value`` as a finite float array of the given shape, or raise :class:`DcgameError`.

    ``None`` in ``shape`` accepts any length on that axis.
    """
    array = _float_array(name, value)
    if array.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(array.shape, shape)
    ):
        want_text = "x".join("?" if s is None else str(s) for s in shape) or "scalar"
        got_text = "x".join(str(s) for s in array.shape) or "scalar"
        raise DcgameError(f"{name}: expected {want_text}, got {got_text}")
    if not np.all(np.isfinite(array)):
        raise DcgameError(f"{name}: contains non-finite values (nan or inf)")
    array.setflags(write=False)
    return array


def square_matrix(name: str, value: Any, dim: int) -> np.ndarray:
    """A dim×dim matrix given as a study file gives one: a number c (c·I), a list of dim numbers
    (a diagonal) or a dim×dim matrix; else :class:`DcgameError` naming ``name``.

    The study-file reader (:mod:`dcgame.experiment.toml`) and the Python constructors both read
    covariances and weights through this function, so they accept the same forms, build the same
    matrices and refuse the same mistakes with the same words.
    """
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value.item()
    if is_number(value):
        return check_number(name, value) * np.eye(dim)
    array = numeric_array(name, value)  # a boolean, a string, ragged rows: named as in a study file
    if array.ndim == 1:
        if array.shape != (dim,):
            raise DcgameError(f"{name}: expected a diagonal of {dim} numbers, got {array.shape[0]}")
        return np.diag(array)
    return np.array(check_matrix(name, array, (dim, dim)))


def per_mode_matrices(name: str, value: Any, n_modes: int, dim: int) -> np.ndarray:
    """(n_modes, dim, dim) from one matrix per mode (a 3-D array), or from one shared
    :func:`square_matrix` form (a number, a diagonal or a matrix) repeated for every mode."""
    array = value if is_number(value) else numeric_array(name, value)
    if np.ndim(array) == 3:
        return np.array(check_matrix(name, array, (n_modes, dim, dim)))
    return np.broadcast_to(square_matrix(name, array, dim), (n_modes, dim, dim)).copy()


def check_covariance(name: str, matrix: np.ndarray, *, definite: bool) -> None:
    """Raise :class:`DcgameError` unless ``matrix`` is symmetric positive (semi)definite."""
    scale = max(1.0, float(np.max(np.abs(matrix))))
    if not np.allclose(matrix, matrix.T, rtol=0.0, atol=1e-12 * scale):
        raise DcgameError(f"{name}: not symmetric")
    smallest = float(np.linalg.eigvalsh(matrix).min())
    if definite and smallest <= 0.0:
        raise DcgameError(f"{name}: not positive definite (smallest eigenvalue {smallest:.3g})")
    if not definite and smallest < -1e-12 * scale:
        raise DcgameError(f"{name}: not positive semidefinite (smallest eigenvalue {smallest:.3g})")


@dataclass(frozen=True)
class SwitchedLinearModel:
    """Frozen, validated description of an M-mode switched linear-Gaussian plant.

    Parameters
    ----------
    A : array (M, n, n)
        Per-mode state matrices A_i.
    B : array (M, n, m)
        Per-mode input matrices B_i.
    C : array (M, p, n)
        Per-mode output matrices C_i.
    W : array (n, n), (n,) or number
        True process-noise covariance Σ_w (positive semidefinite).
    V : array (p, p), (p,) or number
        True measurement-noise covariance Σ_v (positive definite).
    likelihood_cov : array (M, p, p), (p, p), (p,) or number
        Σ_i, the covariance of the detector's Gaussian likelihood 𝓛_k(i) (positive definite).
    Q : array (M, n, n), (n, n), (n,) or number, optional
        Per-mode state weights Q_i of the LQR cost (positive semidefinite); the controller uses
        the belief-weighted Q̄ = Σ_i π_i Q_i. Default I, as in a study file.
    x0 : array (n,), optional
        Initial state x_0; default 0, as in a study file.
    mode_names : tuple of str, optional
        Human-readable mode names, default ``("mode0", "mode1", ...)``.

    The covariances and weights take the forms a study file's ``[plant]`` takes
    (:func:`square_matrix`): a number c is c·I, a 1-D array is a diagonal, a matrix is itself; a
    2-D ``likelihood_cov`` or ``Q`` is shared by every mode, a 3-D one is given per mode. The
    attributes always hold the full arrays (shapes above).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    W: np.ndarray
    V: np.ndarray
    likelihood_cov: np.ndarray
    Q: np.ndarray = None  # type: ignore[assignment]  # None: I (per mode)
    x0: np.ndarray = None  # type: ignore[assignment]  # None: the origin
    mode_names: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        A = check_matrix("A", self.A, (None, None, None))
        n_modes, n, n2 = A.shape
        if n_modes < 1:
            raise DcgameError("A: expected at least one mode")
        if n != n2:
            raise DcgameError(f"A: expected square {n}x{n} matrices, got {n}x{n2}")
        B = check_matrix("B", self.B, (n_modes, n, None))
        m = B.shape[2]
        C = check_matrix("C", self.C, (n_modes, None, n))
        p = C.shape[1]
        if m < 1 or p < 1:
            raise DcgameError("B, C: need at least one input and one output")
        W = square_matrix("W", self.W, n)
        V = square_matrix("V", self.V, p)
        likelihood_cov = per_mode_matrices("likelihood_cov", self.likelihood_cov, n_modes, p)
        Q = per_mode_matrices("Q", 1.0 if self.Q is None else self.Q, n_modes, n)
        x0 = check_matrix("x0", np.zeros(n) if self.x0 is None else self.x0, (n,))
        for array in (W, V, likelihood_cov, Q):
            array.setflags(write=False)
        check_covariance("W", W, definite=False)
        check_covariance("V", V, definite=True)
        for i in range(n_modes):
            check_covariance(f"likelihood_cov[{i}]", likelihood_cov[i], definite=True)
            check_covariance(f"Q[{i}]", Q[i], definite=False)
        if isinstance(self.mode_names, str):
            raise DcgameError(f"mode_names: expected a sequence of {n_modes} names, got a string")
        names = tuple(self.mode_names) or tuple(f"mode{i}" for i in range(n_modes))
        if len(names) != n_modes:
            raise DcgameError(f"mode_names: expected {n_modes} names, got {len(names)}")
        for i, name in enumerate(names):
            if not isinstance(name, str) or not name:
                raise DcgameError(f"mode_names[{i}]: expected a non-empty string, got {type_text(name)}")
        if len(set(names)) != n_modes:  # as in a study file
            raise DcgameError("mode_names: mode names must be unique")
        for attr, value in (
            ("A", A), ("B", B), ("C", C), ("W", W), ("V", V),
            ("likelihood_cov", likelihood_cov), ("Q", Q), ("x0", x0), ("mode_names", names),
        ):  # fmt: skip
            object.__setattr__(self, attr, value)

    @property
    def n_modes(self) -> int:
        """M, the number of modes."""
        return self.A.shape[0]

    @property
    def n_states(self) -> int:
        """n, the state dimension."""
        return self.A.shape[1]

    @property
    def n_inputs(self) -> int:
        """m, the input dimension."""
        return self.B.shape[2]

    @property
    def n_outputs(self) -> int:
        """p, the output dimension."""
        return self.C.shape[1]

    def to_dict(self) -> dict[str, Any]:
        """Plain nested lists, for manifests and round trips."""
        return {
            "A": self.A.tolist(),
            "B": self.B.tolist(),
            "C": self.C.tolist(),
            "W": self.W.tolist(),
            "V": self.V.tolist(),
            "likelihood_cov": self.likelihood_cov.tolist(),
            "Q": self.Q.tolist(),
            "x0": self.x0.tolist(),
            "mode_names": list(self.mode_names),
        }

    @classmethod
    def from_state_space(
        cls,
        systems: Sequence[Any],
        *,
        W: Any,
        V: Any,
        likelihood_cov: Any,
        Q: Any = None,
        x0: Any = None,
        mode_names: Sequence[str] = (),
    ) -> SwitchedLinearModel:
        """Build a model from one discrete-time system per mode.

        Any object with ``.A .B .C .D .dt`` works (python-control ``StateSpace`` among them);
        python-control is not imported. ``D`` must be zero and ``dt`` must be nonzero (discrete).
        ``W``, ``V``, ``likelihood_cov`` and ``Q`` take what the constructor takes (a number c·I,
        a diagonal, a matrix; ``likelihood_cov`` and ``Q`` also one matrix per mode); ``Q``
        defaults to I and ``x0`` to the origin. A continuous-time plant is sampled by
        :meth:`dcgame.Study.from_state_space` (``dt``).
        """
        mats = {"A": [], "B": [], "C": []}
        for i, system in enumerate(systems):
            for attr in ("A", "B", "C", "D", "dt"):
                if not hasattr(system, attr):
                    raise DcgameError(f"systems[{i}]: has no attribute {attr!r}")
            dt = system.dt
            if dt is None or dt is False or dt == 0:
                raise DcgameError(f"systems[{i}].dt: expected a discrete-time system, got {dt!r}")
            if np.any(np.asarray(system.D, dtype=float) != 0):
                raise DcgameError(f"systems[{i}].D: feedthrough is not supported, expected zero")
            for attr in mats:
                mats[attr].append(np.asarray(getattr(system, attr), dtype=float))
        if not systems:
            raise DcgameError("systems: expected at least one mode")
        sample_times = {float(system.dt) for system in systems if system.dt is not True}
        if len(sample_times) > 1:
            raise DcgameError(f"systems: modes have different sample times dt {sorted(sample_times)}")
        try:
            stacked = {k: np.stack(v) for k, v in mats.items()}
        except ValueError:
            raise DcgameError("systems: modes have different state, input or output sizes") from None
        return cls(
            A=stacked["A"],
            B=stacked["B"],
            C=stacked["C"],
            W=W,
            V=V,
            likelihood_cov=likelihood_cov,
            Q=Q,
            x0=x0,
            mode_names=tuple(mode_names),
        )


def paper_model() -> SwitchedLinearModel:
    """The two-mode plant of the paper's Section IV (nominal mode 0, compromised mode 1).

    Σ_w = 0.01 I, Σ_v = 0.03 I, Σ_0 = Σ_1 = 0.12 I, Q_i = 2 I, x_0 = (2.0, -1.0, 0.8).
    """
    A0 = [[1.04, 0.10, 0.0], [0.0, 0.96, 0.08], [0.0, 0.0, 0.90]]
    A1 = [[1.24, 0.12, 0.0], [0.0, 1.14, 0.11], [0.0, 0.0, 0.96]]
    B0 = [[1.00], [0.35], [0.15]]
    B1 = [[0.6500], [0.2275], [0.0975]]
    C0 = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    C1 = [[0.86, 0.0, 0.0], [0.0, 0.0, 0.9]]
    return SwitchedLinearModel(
        A=np.array([A0, A1]),
        B=np.array([B0, B1]),
        C=np.array([C0, C1]),
        W=0.01 * np.eye(3),
        V=0.03 * np.eye(2),
        likelihood_cov=np.array([0.12 * np.eye(2), 0.12 * np.eye(2)]),
        Q=np.array([2.0 * np.eye(3), 2.0 * np.eye(3)]),
        x0=np.array([2.0, -1.0, 0.8]),
        mode_names=("nominal", "compromised"),
    )
