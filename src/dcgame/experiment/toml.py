"""Study files: TOML in, a validated :class:`~dcgame.experiment.spec.StudyConfig` out (and back).

A study file describes a plant (M ≥ 2 modes), the observer, the detector, the controller, the
mode schedules, the scenarios (schedule × β), the noise seeds, the horizon and the outputs; see
``docs/study-files.md`` for every key. Parsing never trusts its input: each problem raises one
:class:`~dcgame.errors.DcgameError` whose message starts with the path of the offending field,
e.g. ``plant.modes[1].A: expected 3x3, got 3x2`` or ``horizn: unknown key; did you mean
'horizon'?``. Indices in paths count from 0, like TOML arrays read by Python.

Besides the per-field checks, the whole plant is checked once: every (A_i, C_i) must be
observable, and the belief-averaged pair (Ā(π), B̄(π)) of the controller (paper eq. def_LQR_av)
must be stabilisable at every belief π of a grid on the simplex; the first failing belief is
named.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import itertools
import math
import re
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .. import preflight
from ..checks import check_integer, check_number, check_positive, is_number, numeric_array, type_text
from ..detector import DetectorConfig
from ..errors import DcgameError
from ..model import SwitchedLinearModel, check_covariance, square_matrix
from ..observers import fixed_gains, steady_state_kalman_gains
from ..schedules import (
    FixedSchedule,
    MarkovSchedule,
    PeriodicSchedule,
    Schedule,
    SwitchTimesSchedule,
    check_transition_matrix,
)
from .spec import (
    BETA_RULES,
    NOISE_FORMS,
    SCENARIO_COMPONENTS,
    TEMPERED_FAMILY,
    ContinuousNoisePlant,
    ContinuousTimePlant,
    ControlFallback,
    DetectorEntry,
    ObserverConfig,
    OutputConfig,
    PartConfig,
    ScenarioConfig,
    StudyConfig,
    field_error,
    to_plain,
    validate_component,
)

__all__ = [
    "StudyConfig",
    "ScenarioConfig",
    "PartConfig",
    "ObserverConfig",
    "OutputConfig",
    "load_study_file",
    "parse_study",
    "check_model",
    "belief_grid",
    "dumps_toml",
    "dumps_study",
    "study_data",
    "TABLE_KINDS",
    "FIGURE_KINDS",
    "DEFAULT_R_S",
]

DEFAULT_R_S = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0)
TABLE_KINDS = ("costs", "delays", "runs", "summary")
FIGURE_KINDS = ("costs", "summary", "none")

MAX_HORIZON = 10**9  # steps; beyond this a run would take days on any machine
MAX_SEED = 2**63 - 1  # seeds are stored as int64 in the tables

TOP_KEYS = ("title", "description", "horizon", "divergence_bound", "plant", "observer", "detector",
            "controller", "schedules", "scenarios", "parts", "seeds", "outputs", "detectors",
            "plugins")  # fmt: skip
PLANT_KEYS = ("modes", "W", "V", "x0", "Q", "likelihood_cov", "dt", "noise")
MODE_KEYS = ("name", "A", "B", "C", "Q", "likelihood_cov")
OBSERVER_KEYS = ("kind", "L", "P0")
OBSERVER_KINDS = ("kalman", "steady_kalman", "fixed")
DETECTOR_KEYS = ("beta", "floor", "threshold", "initial_weight", "transition")
SCENARIO_DETECTOR_KEYS = ("floor", "threshold", "initial_weight", "transition")
CONTROLLER_KEYS = ("r_s", "baseline_r_s", "R", "gain_table", "unstabilisable", "mjls_transition")
SCHEDULE_KINDS = {
    "fixed": ("mode",),
    "periodic": ("H", "cycle"),
    "switch_times": ("times", "modes", "initial"),
    "markov": ("transition", "seed", "initial", "redraw"),
}
_ALL_SCHEDULE_KEYS = tuple(dict.fromkeys(k for keys in SCHEDULE_KINDS.values() for k in keys))
SCENARIO_KEYS = ("name", "schedule", "beta", "detector", "rule", "control", "excitation", "metrics")
PART_KEYS = ("name", "scenarios", "seeds", "tables", "figure")
SEEDS_KEYS = ("list", "start", "count")
OUTPUT_KEYS = ("figures", "columns", "format", "manifest")
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")  # whole names: re.fullmatch (no "\n" at the end)
MAX_DEPTH = 64  # nesting of tables and arrays in a study file


# --------------------------------------------------------------------------------------------
# Reading


def load_study_file(path: str | Path) -> dict[str, Any]:
    """Read a TOML study file into a dict; unreadable files and TOML syntax errors raise DcgameError."""
    path = Path(path)
    try:
        raw = path.read_bytes()
        # A UTF-8 byte-order mark (Windows editors write one) is not TOML; CRLF line ends are.
        text = raw.removeprefix(b"\xef\xbb\xbf").decode("utf-8")
        data = tomllib.loads(text)
    except RecursionError:
        raise DcgameError(f"{path}: nested too deeply to read (at most {MAX_DEPTH} levels)") from None
    except FileNotFoundError:
        raise DcgameError(f"{path}: no such study file") from None
    except IsADirectoryError:
        raise DcgameError(f"{path}: is a directory, expected a TOML study file") from None
    except OSError as exc:
        raise DcgameError(f"{path}: cannot read ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise DcgameError(f"{path}: invalid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise DcgameError(f"{path}: not UTF-8 text") from None
    _check_depth(path, data)
    return data


def _check_depth(path: Path, data: Any) -> None:
    """Refuse tables and arrays nested more than :data:`MAX_DEPTH` deep (naming the first
    field that is), before any recursive validation meets Python's recursion limit."""
    stack: list[tuple[Any, str, int]] = [(data, "", 0)]
    while stack:
        value, where, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise DcgameError(f"{path}: {where[:80] or 'the file'}: nested more than {MAX_DEPTH} levels deep")
        if isinstance(value, dict):
            stack.extend((v, _join(where, str(k)) if where else str(k), depth + 1) for k, v in value.items())
        elif isinstance(value, list):
            stack.extend((v, f"{where}[{i}]", depth + 1) for i, v in enumerate(value))


# --------------------------------------------------------------------------------------------
# Small typed readers; every one takes the field path for its messages


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def check_keys(table: Mapping[str, Any], allowed: Sequence[str], path: str) -> None:
    """Raise for the first key of ``table`` not in ``allowed``, suggesting the closest allowed key."""
    for key in table:
        if key not in allowed:
            close = difflib.get_close_matches(key, list(allowed), n=1, cutoff=0.6)
            hint = f"did you mean {close[0]!r}?" if close else f"expected one of {', '.join(allowed)}"
            raise DcgameError(f"{_join(path, key)}: unknown key; {hint}")


def _table(path: str, value: Any) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise DcgameError(f"{path}: expected a table, got {_type_name(value)}")
    return value


def _array_of_tables(path: str, value: Any) -> list[Mapping[str, Any]]:
    if isinstance(value, Mapping) or not isinstance(value, list):
        raise DcgameError(f"{path}: expected an array of tables ([[{path}]]), got {_type_name(value)}")
    for i, item in enumerate(value):
        _table(f"{path}[{i}]", item)
    return value


# The plain readers are dcgame.checks' (the Python constructors use them too: the same words).
_type_name = type_text
_is_number = is_number
_number = check_number
_positive = check_positive
_integer = check_integer
_numeric_array = numeric_array


def _string(path: str, value: Any, choices: Sequence[str] | None = None) -> str:
    if not isinstance(value, str):
        raise DcgameError(f"{path}: expected a string, got {_type_name(value)}")
    if choices is not None and value not in choices:
        close = difflib.get_close_matches(value, list(choices), n=1, cutoff=0.6)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise DcgameError(f"{path}: expected one of {', '.join(map(repr, choices))}, got {value!r}{hint}")
    return value


def _name(path: str, value: Any) -> str:
    name = _string(path, value)
    if not NAME_PATTERN.fullmatch(name):
        raise DcgameError(f"{path}: {name!r} is not a valid name (letters, digits, '_', '-', '.')")
    return name


def _boolean(path: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise DcgameError(f"{path}: expected true or false, got {_type_name(value)}")
    return value


def _shape_text(shape: Sequence[int | None]) -> str:
    return "x".join("?" if s is None else str(s) for s in shape) or "scalar"


def _matrix(path: str, value: Any, shape: tuple[int | None, ...]) -> np.ndarray:
    array = _numeric_array(path, value)
    if array.ndim != len(shape) or any(w is not None and g != w for g, w in zip(array.shape, shape)):
        raise DcgameError(f"{path}: expected {_shape_text(shape)}, got {_shape_text(array.shape)}")
    return array


def _square_spec(path: str, value: Any, dim: int) -> np.ndarray:
    """A dim×dim matrix given as a number c (c·I), a list of numbers (a diagonal) or a matrix
    (:func:`dcgame.model.square_matrix`, which the Python constructors use too)."""
    return square_matrix(path, value, dim)


def _covariance(path: str, value: Any, dim: int, *, definite: bool) -> np.ndarray:
    matrix = _square_spec(path, value, dim)
    check_covariance(path, matrix, definite=definite)
    return matrix


def _scalar_or_list(path: str, value: Any) -> list[float]:
    if _is_number(value):
        return [_positive(path, value)]
    if not isinstance(value, list) or not value:
        raise DcgameError(
            f"{path}: expected a number or a non-empty array of numbers, got {_type_name(value)}"
        )
    out = [_positive(f"{path}[{i}]", v) for i, v in enumerate(value)]
    if len(set(out)) != len(out):
        raise DcgameError(f"{path}: contains duplicate values")
    return out


def python_value(value: Any) -> Any:
    """numpy scalars and arrays, and tuples, as the plain Python a TOML reader gives (nested lists,
    ``int``, ``float``), so that the readers above check a Python argument with the messages they
    give for the same mistake in a study file."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, list | tuple):
        return [python_value(v) for v in value]
    return value


def positive_argument(name: str, value: Any) -> float:
    """A Python argument that a study file would give as a number > 0 (``r_s``, ``beta``, …)."""
    return _positive(name, python_value(value))


def integer_argument(name: str, value: Any, *, minimum: int, maximum: int | None = None, what: str) -> int:
    """A Python argument that a study file would give as an integer (``horizon``, a seed, …)."""
    return _integer(name, python_value(value), minimum=minimum, maximum=maximum, what=what)


def seed_argument(name: str, value: Any) -> int:
    """One noise seed, checked as ``seeds`` of a study file."""
    return integer_argument(name, value, minimum=0, maximum=MAX_SEED, what="a non-negative integer")


def horizon_argument(name: str, value: Any) -> int:
    """T, checked as ``horizon`` of a study file."""
    return integer_argument(name, value, minimum=1, maximum=MAX_HORIZON, what="a positive integer")


def mode_argument(name: str, value: Any, names: Sequence[str]) -> int:
    """A mode given by name or index, checked as the ``mode`` of a fixed schedule in a study file."""
    return _mode_index(name, python_value(value), names)


# --------------------------------------------------------------------------------------------
# Sections


def _parse_plant(data: Mapping[str, Any]) -> tuple[SwitchedLinearModel, ContinuousTimePlant | None]:
    """The plant, and with ``dt`` its continuous-time matrices (the model holds the ZOH samples)."""
    plant = _table("plant", data)
    check_keys(plant, PLANT_KEYS, "plant")
    for key in ("modes", "W", "V"):
        if key not in plant:
            raise DcgameError(f"plant.{key}: missing (required)")
    modes = _array_of_tables("plant.modes", plant["modes"])
    if len(modes) < 2:
        raise DcgameError(f"plant.modes: expected at least 2 modes, got {len(modes)}")
    M = len(modes)
    for i, mode in enumerate(modes):
        check_keys(mode, MODE_KEYS, f"plant.modes[{i}]")
        for key in ("A", "B", "C"):
            if key not in mode:
                raise DcgameError(f"plant.modes[{i}].{key}: missing (required)")
    A0 = _numeric_array("plant.modes[0].A", modes[0]["A"])
    if A0.ndim != 2 or A0.shape[0] != A0.shape[1] or A0.shape[0] < 1:
        raise DcgameError(f"plant.modes[0].A: expected a square matrix, got {_shape_text(A0.shape)}")
    n = A0.shape[0]
    B0 = _matrix("plant.modes[0].B", modes[0]["B"], (n, None))
    C0 = _matrix("plant.modes[0].C", modes[0]["C"], (None, n))
    m, p = B0.shape[1], C0.shape[0]
    if m < 1:
        raise DcgameError("plant.modes[0].B: expected at least one input column")
    if p < 1:
        raise DcgameError("plant.modes[0].C: expected at least one output row")
    A, B, C, Q, S, names = [], [], [], [], [], []
    shared_Q = _covariance("plant.Q", plant["Q"], n, definite=False) if "Q" in plant else np.eye(n)
    shared_S = (
        _covariance("plant.likelihood_cov", plant["likelihood_cov"], p, definite=True)
        if "likelihood_cov" in plant
        else None
    )
    for i, mode in enumerate(modes):
        where = f"plant.modes[{i}]"
        A.append(_matrix(f"{where}.A", mode["A"], (n, n)))
        B.append(_matrix(f"{where}.B", mode["B"], (n, m)))
        C.append(_matrix(f"{where}.C", mode["C"], (p, n)))
        Q.append(_covariance(f"{where}.Q", mode["Q"], n, definite=False) if "Q" in mode else shared_Q)
        if "likelihood_cov" in mode:
            S.append(_covariance(f"{where}.likelihood_cov", mode["likelihood_cov"], p, definite=True))
        elif shared_S is not None:
            S.append(shared_S)
        else:
            raise DcgameError(
                f"{where}.likelihood_cov: missing (give it per mode or as plant.likelihood_cov)"
            )
        names.append(_name(f"{where}.name", mode["name"]) if "name" in mode else f"mode{i}")
    if len(set(names)) != M:
        raise DcgameError("plant.modes: mode names must be unique")
    W = _covariance("plant.W", plant["W"], n, definite=False)
    V = _covariance("plant.V", plant["V"], p, definite=True)
    x0 = _matrix("plant.x0", plant["x0"], (n,)) if "x0" in plant else np.zeros(n)
    continuous = None
    A_stack, B_stack = np.stack(A), np.stack(B)
    noise = plant.get("noise", "sampled")
    if not isinstance(noise, str) or noise not in NOISE_FORMS:
        raise DcgameError(f"plant.noise: expected 'sampled' or 'continuous', got {noise!r}")
    if "noise" in plant and "dt" not in plant:
        raise DcgameError(
            "plant.noise: needs plant.dt (the covariances of a discrete-time plant are per sample)"
        )
    if "dt" in plant:
        dt = _positive("plant.dt", plant["dt"])
        if noise == "continuous":
            continuous = ContinuousNoisePlant(A=A_stack, B=B_stack, dt=dt, W=W, V=V)
            W, V = continuous.discretise_noise()
        else:
            continuous = ContinuousTimePlant(A=A_stack, B=B_stack, dt=dt)
        A_stack, B_stack = continuous.discretise()
    model = SwitchedLinearModel(
        A=A_stack, B=B_stack, C=np.stack(C), W=W, V=V,
        likelihood_cov=np.stack(S), Q=np.stack(Q), x0=x0, mode_names=tuple(names),
    )  # fmt: skip
    return model, continuous


def belief_grid(n_modes: int, resolution: int | None = None) -> np.ndarray:
    """Beliefs π on the simplex with entries in {0, 1/r, …, 1}, shape (G, M).

    ``resolution`` r defaults to 10, reduced for many modes so that G stays below about 5000.
    """
    if resolution is None:
        resolution = 10
        while resolution > 2 and math.comb(resolution + n_modes - 1, n_modes - 1) > 5000:
            resolution -= 1
    points = [c for c in itertools.product(range(resolution + 1), repeat=n_modes - 1) if sum(c) <= resolution]
    grid = np.array([(*c, resolution - sum(c)) for c in points], dtype=float) / resolution
    return grid


def _uncontrollable_modes(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """PBH test, batched over (G, n, n), (G, n, m): per grid point the largest |λ| ≥ 1 that
    [A − λI, B] fails to reach (rank deficient), else NaN."""
    G, n, _ = A.shape
    eigenvalues = np.linalg.eigvals(A)  # (G, n)
    eye = np.eye(n)
    scale = 1.0 + np.linalg.norm(A, axis=(-2, -1)) + np.linalg.norm(B, axis=(-2, -1))
    pencil = np.concatenate(
        [A[:, None] - eigenvalues[..., None, None] * eye, np.broadcast_to(B[:, None], (G, n, *B.shape[1:]))],
        axis=-1,
    )  # (G, n, n, n + m)
    smallest = np.linalg.svd(pencil, compute_uv=False)[..., -1]  # (G, n)
    bad = (np.abs(eigenvalues) >= 1.0 - 1e-9) & (smallest <= 1e-9 * scale[:, None])
    worst = np.where(bad, np.abs(eigenvalues), -np.inf).max(axis=1)
    return np.where(np.isfinite(worst), worst, np.nan), eigenvalues, bad


def _format_belief(pi: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:.3g}" for v in pi) + ")"


def _format_eigenvalue(lam: complex) -> str:
    if abs(lam.imag) < 1e-12:
        return f"{lam.real:.4g}"
    return f"{lam.real:.4g}{lam.imag:+.4g}j"


def unstabilisable_beliefs(model: SwitchedLinearModel, resolution: int | None = None) -> np.ndarray:
    """The beliefs π of :func:`belief_grid` at which (Ā(π), B̄(π)) is not stabilisable, (G, M)."""
    grid = belief_grid(model.n_modes, resolution)
    A_bar = np.einsum("gm,mij->gij", grid, model.A)
    B_bar = np.einsum("gm,mij->gij", grid, model.B)
    worst, _, _ = _uncontrollable_modes(A_bar, B_bar)
    return grid[~np.isnan(worst)]


def _parse_fallback(controller: Any, model: SwitchedLinearModel) -> ControlFallback | None:
    """``controller.unstabilisable``: ``"refuse"`` (the default) or ``"mjls"`` (:class:`ControlFallback`)."""
    if not isinstance(controller, Mapping):
        return None
    choice = controller.get("unstabilisable", "refuse")
    if not isinstance(choice, str) or choice not in ("refuse", "mjls"):
        raise DcgameError(f"controller.unstabilisable: expected 'refuse' or 'mjls', got {choice!r}")
    if choice == "refuse":
        if "mjls_transition" in controller:
            raise DcgameError("controller.mjls_transition: only with controller.unstabilisable = 'mjls'")
        return None
    M = model.n_modes
    if "mjls_transition" in controller:
        transition = _transition("controller.mjls_transition", controller["mjls_transition"], M)
    else:  # a mean dwell of 200 steps in every mode
        transition = np.full((M, M), (1.0 / 200.0) / (M - 1))
        np.fill_diagonal(transition, 1.0 - 1.0 / 200.0)
    if "gain_table" in controller:
        raise DcgameError(
            "controller.gain_table: the belief LQR's gains; unstabilisable = 'mjls' replaces that law"
        )
    return ControlFallback(transition=transition, region=unstabilisable_beliefs(model))


def check_model(model: SwitchedLinearModel, path: str = "plant", *, resolution: int | None = None,
                averaged: bool = True) -> None:  # fmt: skip
    """Raise :class:`DcgameError` unless the plant satisfies the controller's and observers' assumptions.

    1. Every pair (A_i, C_i) is observable (PBH test: rank [A_i − λI; C_i] = n for every
       eigenvalue λ of A_i), so every mode-conditioned observer can track its mode.
    2. The belief-averaged pair (Ā(π), B̄(π)) = (Σ π_i A_i, Σ π_i B_i) of paper eq. def_LQR_av is
       stabilisable at every belief π of :func:`belief_grid`, so the DARE for P(π) has a
       stabilising solution wherever the detector may take the belief. The message names the
       first failing belief. Not checked with ``averaged=False`` (``controller.unstabilisable =
       "mjls"``: that law needs no averaged gain).
    """
    n = model.n_states
    eye = np.eye(n)
    for i in range(model.n_modes):
        A, C = model.A[i], model.C[i]
        scale = 1.0 + np.linalg.norm(A) + np.linalg.norm(C)
        for lam in np.linalg.eigvals(A):
            pencil = np.vstack([A - lam * eye, C.astype(complex)])
            if np.linalg.svd(pencil, compute_uv=False)[-1] <= 1e-9 * scale:
                raise DcgameError(
                    f"{path}.modes[{i}]: (A, C) is not observable "
                    f"(the eigenvalue {_format_eigenvalue(lam)} of A is invisible through C)"
                )
    if not averaged:
        return
    grid = belief_grid(model.n_modes, resolution)
    A_bar = np.einsum("gm,mij->gij", grid, model.A)
    B_bar = np.einsum("gm,mij->gij", grid, model.B)
    worst, eigenvalues, bad = _uncontrollable_modes(A_bar, B_bar)
    failing = np.flatnonzero(~np.isnan(worst))
    if failing.size:
        g = failing[0]
        lam = eigenvalues[g][np.flatnonzero(bad[g])[0]]
        raise DcgameError(
            f"{path}: the belief-averaged model (A_bar, B_bar) is not stabilisable at belief "
            f"{_format_belief(grid[g])} (eigenvalue {_format_eigenvalue(lam)} cannot be moved by B_bar)"
        )


def _mode_index(path: str, value: Any, names: Sequence[str]) -> int:
    if isinstance(value, str):
        if value not in names:
            close = difflib.get_close_matches(value, list(names), n=1, cutoff=0.6)
            hint = f"; did you mean {close[0]!r}?" if close else f" (modes: {', '.join(names)})"
            raise DcgameError(f"{path}: no mode named {value!r}{hint}")
        return list(names).index(value)
    index = _integer(path, value, minimum=0, what="a mode name or an index >= 0")
    if index >= len(names):
        raise DcgameError(f"{path}: mode index {index} is out of range 0..{len(names) - 1}")
    return index


def _transition(path: str, value: Any, M: int) -> np.ndarray:
    matrix = _numeric_array(path, value)
    if matrix.shape != (M, M):
        raise DcgameError(f"{path}: expected {M}x{M}, got {_shape_text(matrix.shape)}")
    return check_transition_matrix(path, matrix)


def _parse_schedule(
    path: str, table: Mapping[str, Any], names: Sequence[str], horizon: int
) -> tuple[Schedule, bool]:
    if "kind" not in table:
        raise DcgameError(f"{path}.kind: missing (one of {', '.join(map(repr, SCHEDULE_KINDS))})")
    kind = _string(f"{path}.kind", table["kind"], tuple(SCHEDULE_KINDS))
    check_keys(table, ("name", "kind", *SCHEDULE_KINDS[kind]), path)
    M = len(names)
    if kind == "fixed":
        return FixedSchedule(_mode_index(f"{path}.mode", table.get("mode", 0), names)), False
    if kind == "periodic":
        if "H" not in table:
            raise DcgameError(f"{path}.H: missing (the period, a positive integer)")
        H = _integer(f"{path}.H", table["H"], minimum=1, what="a positive integer")
        cycle_value = table.get("cycle", [0, 1])
        if not isinstance(cycle_value, list) or not cycle_value:
            raise DcgameError(f"{path}.cycle: expected a non-empty array of modes")
        cycle = tuple(_mode_index(f"{path}.cycle[{j}]", c, names) for j, c in enumerate(cycle_value))
        return PeriodicSchedule(H, cycle), False
    if kind == "switch_times":
        for key in ("times", "modes"):
            if key not in table or not isinstance(table[key], list):
                raise DcgameError(f"{path}.{key}: missing or not an array")
        times = [
            _integer(f"{path}.times[{j}]", t, minimum=1, what="a time >= 1")
            for j, t in enumerate(table["times"])
        ]
        for j in range(1, len(times)):
            if times[j] <= times[j - 1]:
                raise DcgameError(f"{path}.times: expected strictly increasing times, got {times}")
        for j, t in enumerate(times):
            if t >= horizon:
                raise DcgameError(f"{path}.times[{j}]: switch time {t} is not below the horizon {horizon}")
        modes_after = [_mode_index(f"{path}.modes[{j}]", v, names) for j, v in enumerate(table["modes"])]
        if len(modes_after) != len(times):
            raise DcgameError(
                f"{path}.modes: expected one mode per switch time ({len(times)}), got {len(modes_after)}"
            )
        initial = _mode_index(f"{path}.initial", table.get("initial", 0), names)
        return SwitchTimesSchedule(tuple(times), tuple(modes_after), initial), False
    # markov
    for key in ("transition", "seed"):
        if key not in table:
            raise DcgameError(f"{path}.{key}: missing (required for a markov schedule)")
    transition = _transition(f"{path}.transition", table["transition"], M)
    seed = _integer(f"{path}.seed", table["seed"], minimum=0, what="a non-negative integer")
    initial = _mode_index(f"{path}.initial", table.get("initial", 0), names)
    redraw = _string(f"{path}.redraw", table.get("redraw", "once"), ("once", "per_seed"))
    return MarkovSchedule(transition, seed, initial), redraw == "per_seed"


def _parse_seeds(path: str, value: Any) -> tuple[int, ...]:
    if isinstance(value, list):
        seeds = [
            _integer(f"{path}[{i}]", s, minimum=0, what="a non-negative integer") for i, s in enumerate(value)
        ]
    elif isinstance(value, Mapping):
        check_keys(value, SEEDS_KEYS, path)
        if "list" in value:
            if "start" in value or "count" in value:
                raise DcgameError(f"{path}: give either list or start and count, not both")
            return _parse_seeds(f"{path}.list", value["list"])
        if "start" not in value or "count" not in value:
            raise DcgameError(f"{path}: expected list = [...] or start and count")
        start = _integer(f"{path}.start", value["start"], minimum=0, what="a non-negative integer")
        count = _integer(f"{path}.count", value["count"], minimum=1, what="a positive integer")
        preflight.check_seed_count(f"{path}.count", count)  # before a list of them is built
        seeds = list(range(start, start + count))
    elif _is_number(value) and not isinstance(value, bool):
        seeds = [_integer(path, value, minimum=0, what="a non-negative integer")]
    else:
        raise DcgameError(f"{path}: expected an array of seeds or a table with start and count")
    if not seeds:
        raise DcgameError(f"{path}: expected at least one seed")
    if max(seeds) > MAX_SEED:
        raise DcgameError(f"{path}: seeds must be at most {MAX_SEED} (2^63 - 1), got {max(seeds)}")
    if len(set(seeds)) != len(seeds):
        raise DcgameError(f"{path}: contains duplicate seeds")
    return tuple(seeds)


def _parse_detector(path: str, table: Mapping[str, Any], M: int, base: DetectorConfig,
                    markov: MarkovSchedule | None = None) -> DetectorConfig:  # fmt: skip
    floor = _number(f"{path}.floor", table["floor"]) if "floor" in table else base.floor
    if not 0.0 <= floor < 1.0 / M:
        raise DcgameError(f"{path}.floor: expected a value in [0, 1/M) = [0, {1.0 / M:.4g}), got {floor:g}")
    threshold = _number(f"{path}.threshold", table["threshold"]) if "threshold" in table else base.threshold
    if not 0.0 < threshold < 1.0:
        raise DcgameError(f"{path}.threshold: expected a value in (0, 1), got {threshold:g}")
    weight = base.initial_weight
    if "initial_weight" in table:
        weight = _positive(f"{path}.initial_weight", table["initial_weight"])
    transition = base.transition
    if "transition" in table:
        value = table["transition"]
        if value == "schedule":
            if markov is None:
                raise DcgameError(f"{path}.transition: 'schedule' needs a markov schedule")
            transition = markov.transition
        elif value == "none":
            transition = None
        else:
            transition = _transition(f"{path}.transition", value, M)
    return DetectorConfig(floor=floor, threshold=threshold, initial_weight=weight, transition=transition)


def register_components() -> None:
    """Import the packages whose components study files may name (registration is on import)."""
    from .. import changedetection, remedies  # noqa: F401


def parse_component(path: str, value: Any, kind: str, model: SwitchedLinearModel) -> Any:
    """A registered component of ``kind`` from a study-file value, checked against ``model``.

    ``value`` is the registered name (default parameters), or a table with ``name`` and the
    parameters, either flat (``{name = "cusum", h = 8}``) or under ``params`` (what
    :func:`dumps_study` writes). Unknown names and parameters, and parameters out of range, raise
    one :class:`DcgameError` naming ``path`` (``scenarios[0].rule.h: …``).
    """
    from ..components.base import build_component, component_class

    register_components()
    if isinstance(value, str):
        name, params = value, {}
    else:
        table = _table(path, value)
        if "name" not in table:
            raise DcgameError(f"{path}.name: missing (the registered {kind} name)")
        name = _string(f"{path}.name", table["name"])
        params = {k: v for k, v in table.items() if k != "name"}
        if "params" in params and "params" not in _init_fields(kind, name, path):
            nested = _table(f"{path}.params", params.pop("params"))
            for key in nested:
                if key in params:
                    raise DcgameError(f"{path}.{key}: given both flat and under params")
            params.update(nested)
    cls = component_class(kind, name, field=path)
    params = _typed_params(cls, params, path)
    try:
        component = build_component(kind, name, params, field=path)
    except DcgameError as exc:
        if str(exc).startswith(path):
            raise
        raise field_error(exc, path, (kind, cls.name)) from None
    except (TypeError, ValueError) as exc:
        raise DcgameError(f"{path}: {exc}") from None
    validate_component(component, model, path)
    return component


def _typed_params(cls: type, params: Mapping[str, Any], path: str) -> dict[str, Any]:
    """TOML values as the component's fields expect them: an integer where the default is a
    float becomes a float (``h = 5`` and ``h = 5.0`` are one specification), and a nested list of
    numbers for an array-typed field (annotation naming ``ndarray``) a float array."""
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    out = dict(params)
    for key, value in params.items():
        f = fields.get(key)
        if f is None:
            continue  # build_component names the unknown parameter
        if isinstance(f.default, float) and _is_number(value):
            out[key] = float(value)
        elif "ndarray" in str(f.type) and isinstance(value, list):
            out[key] = _numeric_array(f"{path}.{key}", value)
    return out


def _init_fields(kind: str, name: str, path: str) -> list[str]:
    from ..components.base import component_class

    return [f.name for f in dataclasses.fields(component_class(kind, name, field=path)) if f.init]


GRID_KEYS = ("start", "stop", "num")


def _threshold_grid(path: str, value: Any) -> list[float] | None:
    """The thresholds of a ``[[detectors]]`` entry's ``h``: ``None`` for one number, else the
    values of a list (increasing, positive) or of ``{start, stop, num}`` (``num`` evenly spaced
    values from ``start`` to ``stop`` inclusive, numpy's ``linspace``)."""
    if isinstance(value, list):
        if len(value) < 2:
            raise DcgameError(f"{path}: a threshold grid needs at least 2 values, got {len(value)}")
        grid = [_positive(f"{path}[{j}]", v) for j, v in enumerate(value)]
    elif isinstance(value, Mapping):
        check_keys(value, GRID_KEYS, path)
        for key in GRID_KEYS:
            if key not in value:
                raise DcgameError(f"{path}.{key}: missing (a grid is {{start, stop, num}})")
        start, stop = _positive(f"{path}.start", value["start"]), _positive(f"{path}.stop", value["stop"])
        num = value["num"]
        if isinstance(num, bool) or not isinstance(num, int) or not 2 <= num <= 1000:
            raise DcgameError(f"{path}.num: expected an integer in [2, 1000], got {num!r}")
        if not stop > start:
            raise DcgameError(f"{path}.stop: expected a value above start = {start:g}, got {stop:g}")
        grid = [float(v) for v in np.linspace(start, stop, num)]
    else:
        return None
    for j in range(1, len(grid)):
        if not grid[j] > grid[j - 1]:
            raise DcgameError(
                f"{path}[{j}]: a threshold grid must increase, got {grid[j]:g} after {grid[j - 1]:g}"
            )
    return grid


def _grid_label(h: float) -> str:
    """A threshold in an entry's name: ``%g`` without ``+`` (``cusum_h2.5``, ``cusum_h1e06``)."""
    return f"{h:.6g}".replace("+", "")


def _parse_detectors(data: Any, model: Any, settings: DetectorConfig) -> tuple[DetectorEntry, ...]:
    """``[[detectors]]``: each entry ``name``, ``rule`` and the rule's parameters (flat or under
    ``params``), ``beta`` for the tempered-Bayes family; checked against ``model`` (anything with
    ``n_modes``) with the default detector ``settings``."""
    from ..components.base import component_class

    register_components()
    entries: list[DetectorEntry] = []
    for i, table in enumerate(_array_of_tables("detectors", data)):
        path = f"detectors[{i}]"
        if "rule" not in table:
            raise DcgameError(f"{path}.rule: missing (a registered detector rule, e.g. 'cusum')")
        rule = _string(f"{path}.rule", table["rule"])
        cls = component_class("detector", rule, field=f"{path}.rule")
        name = _name(f"{path}.name", table["name"]) if "name" in table else rule
        if any(e.name == name for e in entries):
            raise DcgameError(f"{path}.name: duplicate detector name {name!r}")
        params = {k: v for k, v in table.items() if k not in ("name", "rule", "beta", "params", "curve")}
        if "params" in table:
            nested = _table(f"{path}.params", table["params"])
            for key in nested:
                if key in params:
                    raise DcgameError(f"{path}.{key}: given both flat and under params")
            params.update(nested)
        beta = None
        if "beta" in table:
            if rule not in BETA_RULES:
                raise DcgameError(
                    f"{path}.beta: only the tempered-Bayes rules ({', '.join(TEMPERED_FAMILY)}) and imm "
                    f"read beta, not {rule!r}"
                )
            beta = _positive(f"{path}.beta", table["beta"])
        curve = _name(f"{path}.curve", table["curve"]) if "curve" in table else ""
        grid = _threshold_grid(f"{path}.h", params["h"]) if "h" in params else None
        if grid is not None and "curve" in table:
            raise DcgameError(f"{path}.curve: set by a threshold grid; give one h with curve")
        points = [(name, params)] if grid is None else [
            (f"{name}_h{_grid_label(h)}", {**params, "h": h}) for h in grid
        ]
        for point_name, point_params in points:
            if any(e.name == point_name for e in entries):
                raise DcgameError(f"{path}.name: duplicate detector name {point_name!r}")
            point_params = _typed_params(cls, point_params, path)
            entry = DetectorEntry(name=point_name, rule=rule, params=point_params, beta=beta,
                                  curve=name if grid is not None else curve)  # fmt: skip
            try:
                component = entry.component(settings)
            except DcgameError as exc:
                if str(exc).startswith(path):
                    raise
                raise field_error(exc, path, ("detector", "detectors", cls.name)) from None
            except (TypeError, ValueError) as exc:
                raise DcgameError(f"{path}: {exc}") from None
            if component is not None:
                validate_component(component, model, path)
            entries.append(entry)
    if not entries:
        raise DcgameError("detectors: expected at least one [[detectors]] entry")
    return tuple(entries)


def _beta_name(beta: float) -> str:
    return f"beta{beta:g}"


def _parse_scenarios(data: Mapping[str, Any], model: SwitchedLinearModel, horizon: int,
                     detector: DetectorConfig,
                     betas: Sequence[float]) -> tuple[ScenarioConfig, ...]:  # fmt: skip
    names = model.mode_names
    M = len(names)
    schedules: dict[str, tuple[Schedule, bool]] = {}
    if "schedules" in data:
        for i, table in enumerate(_array_of_tables("schedules", data["schedules"])):
            path = f"schedules[{i}]"
            kind = table.get("kind")
            extra = SCHEDULE_KINDS[kind] if isinstance(kind, str) and kind in SCHEDULE_KINDS else ()
            check_keys(
                table, ("name", "kind", *extra) if extra else ("name", "kind", *_ALL_SCHEDULE_KEYS), path
            )
            if "name" not in table:
                raise DcgameError(f"{path}.name: missing (scenarios refer to schedules by name)")
            name = _name(f"{path}.name", table["name"])
            if name in schedules:
                raise DcgameError(f"{path}.name: duplicate schedule name {name!r}")
            schedules[name] = _parse_schedule(path, table, names, horizon)
    scenario_tables = (
        _array_of_tables("scenarios", data["scenarios"])
        if "scenarios" in data
        else [{"schedule": s} for s in schedules]
    )
    if not scenario_tables:
        raise DcgameError(
            "schedules: expected at least one schedule (or [[scenarios]] with inline schedules)"
        )
    scenarios: list[ScenarioConfig] = []
    implicit = "scenarios" not in data
    for i, table in enumerate(scenario_tables):
        path = "schedules" if implicit else f"scenarios[{i}]"
        check_keys(table, SCENARIO_KEYS, path)
        if "schedule" not in table:
            raise DcgameError(f"{path}.schedule: missing (a schedule name or an inline table)")
        ref = table["schedule"]
        if isinstance(ref, str):
            if ref not in schedules:
                close = difflib.get_close_matches(ref, list(schedules), n=1, cutoff=0.6)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise DcgameError(f"{path}.schedule: no schedule named {ref!r}{hint}")
            schedule, per_seed = schedules[ref]
            schedule_name = ref
        else:
            inline = _table(f"{path}.schedule", ref)
            schedule, per_seed = _parse_schedule(f"{path}.schedule", inline, names, horizon)
            schedule_name = (
                _name(f"{path}.schedule.name", inline["name"]) if "name" in inline else schedule.kind
            )
        scenario_betas = _scalar_or_list(f"{path}.beta", table["beta"]) if "beta" in table else list(betas)
        markov = schedule if isinstance(schedule, MarkovSchedule) else None
        scenario_detector = detector
        if "detector" in table:
            sub = _table(f"{path}.detector", table["detector"])
            check_keys(sub, SCENARIO_DETECTOR_KEYS, f"{path}.detector")
            scenario_detector = _parse_detector(f"{path}.detector", sub, M, detector, markov)
        components = {
            name: parse_component(f"{path}.{name}", table[name], kind, model)
            for name, kind in SCENARIO_COMPONENTS.items()
            if name in table
        }
        base_name = _name(f"{path}.name", table["name"]) if "name" in table else None
        for beta in scenario_betas:
            if base_name is None:
                name = f"{schedule_name}_{_beta_name(beta)}"
            elif len(scenario_betas) > 1:
                name = f"{base_name}_{_beta_name(beta)}"
            else:
                name = base_name
            if any(s.name == name for s in scenarios):
                raise DcgameError(f"{path}.name: duplicate scenario name {name!r}")
            redraw = per_seed and markov is not None
            scenarios.append(
                ScenarioConfig(name, schedule, beta, scenario_detector, schedule_name, redraw, **components)
            )
    return tuple(scenarios)


def _parse_parts(data: Mapping[str, Any], scenarios: Sequence[ScenarioConfig],
                 default_seeds: tuple[int, ...]) -> tuple[PartConfig, ...]:  # fmt: skip
    names = [s.name for s in scenarios]
    tables = [{}] if "parts" not in data else _array_of_tables("parts", data["parts"])
    if not tables:
        raise DcgameError("parts: expected at least one part")
    parts = []
    for i, table in enumerate(tables):
        path = f"parts[{i}]"
        check_keys(table, PART_KEYS, path)
        name = (
            _name(f"{path}.name", table["name"])
            if "name" in table
            else ("study" if len(tables) == 1 else f"part{i + 1}")
        )
        if any(p.name == name for p in parts):
            raise DcgameError(f"{path}.name: duplicate part name {name!r}")
        chosen = names
        if "scenarios" in table:
            value = table["scenarios"]
            if not isinstance(value, list) or not value:
                raise DcgameError(f"{path}.scenarios: expected a non-empty array of scenario names")
            chosen = []
            for j, ref in enumerate(value):
                where = f"{path}.scenarios[{j}]"
                ref = _string(where, ref)
                if ref not in names:
                    close = difflib.get_close_matches(ref, names, n=1, cutoff=0.6)
                    hint = f"; did you mean {close[0]!r}?" if close else ""
                    raise DcgameError(f"{where}: no scenario named {ref!r}{hint}")
                if ref in chosen:
                    raise DcgameError(f"{where}: scenario {ref!r} listed twice")
                chosen.append(ref)
        seeds = _parse_seeds(f"{path}.seeds", table["seeds"]) if "seeds" in table else default_seeds
        if "tables" in table:
            value = table["tables"]
            if not isinstance(value, list):
                raise DcgameError(f"{path}.tables: expected an array of table names")
            kinds = tuple(_string(f"{path}.tables[{j}]", t, TABLE_KINDS) for j, t in enumerate(value))
        else:
            kinds = ("costs", "delays") if len(seeds) == 1 else ("runs", "summary", "delays")
        default_figure = "costs" if len(seeds) == 1 else "summary"
        figure = (
            _string(f"{path}.figure", table["figure"], FIGURE_KINDS) if "figure" in table else default_figure
        )
        if figure == "costs" and len(seeds) != 1:
            raise DcgameError(
                f"{path}.figure: 'costs' plots a single seed, this part has {len(seeds)}; use 'summary'"
            )
        parts.append(PartConfig(name, tuple(chosen), seeds, kinds, figure))
    return tuple(parts)


def _parse_outputs(data: Any) -> OutputConfig:
    table = _table("outputs", data)
    check_keys(table, OUTPUT_KEYS, "outputs")
    defaults = OutputConfig()
    return OutputConfig(
        figures=_boolean("outputs.figures", table["figures"]) if "figures" in table else defaults.figures,
        columns=_string("outputs.columns", table["columns"], ("extended", "paper"))
        if "columns" in table
        else defaults.columns,
        format=_string("outputs.format", table["format"], ("csv", "parquet"))
        if "format" in table
        else defaults.format,
        manifest=_boolean("outputs.manifest", table["manifest"])
        if "manifest" in table
        else defaults.manifest,
    )


def _parse_observer(data: Any, model: SwitchedLinearModel) -> ObserverConfig:
    table = _table("observer", data)
    check_keys(table, OBSERVER_KEYS, "observer")
    kind = _string("observer.kind", table.get("kind", "kalman"), OBSERVER_KINDS)
    M, n, p = model.n_modes, model.n_states, model.n_outputs
    if kind == "fixed":
        if "L" not in table:
            raise DcgameError("observer.L: missing (required for kind = 'fixed'): one n x p gain per mode")
        if "P0" in table:
            raise DcgameError("observer.P0: only used by kind = 'kalman'")
        L = _matrix("observer.L", table["L"], (M, n, p))
        preflight.check_entries("observer.L", L)
        fixed_gains(model, L)  # raises naming observer.L[i] if (I − L_iC_i)A_i is not Schur stable
        return ObserverConfig(kind, L=L)
    if "L" in table:
        raise DcgameError(f"observer.L: only used by kind = 'fixed', not {kind!r}")
    if kind == "steady_kalman":
        if "P0" in table:
            raise DcgameError("observer.P0: only used by kind = 'kalman'")
        steady_state_kalman_gains(model)
        return ObserverConfig(kind)
    P0 = _covariance("observer.P0", table["P0"], n, definite=False) if "P0" in table else None
    if P0 is not None:
        preflight.check_entries("observer.P0", P0)
    return ObserverConfig(kind, P0=P0)


def _parse_gain_table(path: str, value: Any) -> tuple[int, int]:
    if not isinstance(value, list) or len(value) != 2:
        raise DcgameError(f"{path}: expected [intervals, degree], got {_type_name(value)}")
    intervals = _integer(f"{path}[0]", value[0], minimum=1, what="a positive number of intervals")
    degree = _integer(f"{path}[1]", value[1], minimum=0, what="a degree >= 0")
    return intervals, degree


def _parse_controller(data: Any, m: int) -> tuple[tuple[float, ...], float, np.ndarray]:
    table = _table("controller", data)
    check_keys(table, CONTROLLER_KEYS, "controller")
    R0 = np.eye(m)
    if "R" in table:
        R0 = _square_spec("controller.R", table["R"], m)
        check_covariance("controller.R", R0, definite=True)
    if "r_s" in table:
        r_s = tuple(_scalar_or_list("controller.r_s", table["r_s"]))
    else:
        r_s = (1.0,) if "R" in table else DEFAULT_R_S
    baseline = (
        _positive("controller.baseline_r_s", table["baseline_r_s"]) if "baseline_r_s" in table else r_s[0]
    )
    if baseline not in r_s:
        raise DcgameError(f"controller.baseline_r_s: {baseline:g} is not in r_s {list(r_s)}")
    return r_s, baseline, R0


def parse_study(
    data: Mapping[str, Any], *, model: SwitchedLinearModel | None = None, base: str | Path | None = None
) -> StudyConfig:
    """Validate a study dict (as read from TOML) and build its :class:`StudyConfig`.

    Parameters
    ----------
    data : mapping
        The study file's contents.
    model : SwitchedLinearModel, optional
        A plant built in Python (for instance with :meth:`SwitchedLinearModel.from_state_space`);
        then ``data`` must not contain ``[plant]``. The same plant checks apply.
    base : path, optional
        The study file's folder: ``plugins`` are looked up there first, then in the current
        directory (:func:`dcgame.components.plugins.load_plugin`).
    """
    data = _table("study", data)
    if "remedies" in data:  # read by `dcgame remedies`, which takes it out before parsing the rest
        raise DcgameError("remedies: a [[remedies]] table is run by `dcgame remedies --study FILE`, not here")
    check_keys(data, TOP_KEYS, "")
    plugins = _parse_plugins(data["plugins"], base) if "plugins" in data else ()
    title = _string("title", data["title"]) if "title" in data else ""
    if "description" in data:
        _string("description", data["description"])
    horizon = _integer(
        "horizon", data.get("horizon", 600), minimum=1, maximum=MAX_HORIZON, what="a positive integer"
    )
    bound = _positive("divergence_bound", data["divergence_bound"]) if "divergence_bound" in data else 1e8
    continuous = None
    if model is None and "detectors" in data:  # a detector on a one-mode plant, named as such
        plant = data.get("plant")
        modes = plant.get("modes") if isinstance(plant, Mapping) else None
        if isinstance(modes, list) and len(modes) == 1:
            from types import SimpleNamespace

            _parse_detectors(data["detectors"], SimpleNamespace(n_modes=1), DetectorConfig())
    if model is None:
        if "plant" not in data:
            raise DcgameError("plant: missing (required)")
        model, continuous = _parse_plant(data["plant"])
    elif "plant" in data:
        raise DcgameError("plant: given both in the study and as a model object")
    elif model.n_modes < 2:
        raise DcgameError(f"plant.modes: expected at least 2 modes, got {model.n_modes}")
    controller = data.get("controller", {})
    r_s, baseline, R0 = _parse_controller(controller, model.n_inputs)
    # Magnitudes and conditioning first, then check_model, then the weights against the plant.
    plant_source = data.get("plant") if isinstance(data.get("plant"), Mapping) else None
    fallback = _parse_fallback(controller, model)
    structural = check_model if fallback is None else functools.partial(check_model, averaged=False)
    preflight.check_study_numerics(model, r_s, R0, source=plant_source, structural_check=structural)
    M = model.n_modes
    observer = _parse_observer(data.get("observer", {}), model)
    detector_table = _table("detector", data.get("detector", {}))
    check_keys(detector_table, DETECTOR_KEYS, "detector")
    betas = _scalar_or_list("detector.beta", detector_table["beta"]) if "beta" in detector_table else [1.0]
    detector = _parse_detector("detector", detector_table, M, DetectorConfig())
    gain_table = None
    if isinstance(controller, Mapping) and "gain_table" in controller:
        gain_table = _parse_gain_table("controller.gain_table", controller["gain_table"])
        if M != 2:
            raise DcgameError(f"controller.gain_table: needs a two-mode plant, this one has {M} modes")
    scenarios = _parse_scenarios(data, model, horizon, detector, betas)
    if fallback is not None:  # the scenarios on the default belief LQR run the MJLS law instead
        from ..remedies.mjls import MarkovJumpLQR

        law = MarkovJumpLQR(transition=fallback.transition, use="belief")
        scenarios = tuple(s if s.control is not None else dataclasses.replace(s, control=law)
                          for s in scenarios)  # fmt: skip
    detectors = _parse_detectors(data["detectors"], model, detector) if "detectors" in data else ()
    seeds = _parse_seeds("seeds", data["seeds"]) if "seeds" in data else (1,)
    parts = _parse_parts(data, scenarios, seeds)
    outputs = _parse_outputs(data.get("outputs", {}))
    return StudyConfig(
        model=model, observer=observer, detector=detector, r_s=r_s, baseline_r_s=baseline, R0=R0,
        horizon=horizon, divergence_bound=bound, scenarios=scenarios, parts=parts, outputs=outputs,
        title=title, gain_table=gain_table, continuous_time=continuous, detectors=detectors, plugins=plugins,
        control_fallback=fallback,
        source=dict(data),
    )  # fmt: skip


def _parse_plugins(value: Any, base: str | Path | None) -> tuple[str, ...]:
    """``plugins = [...]``: load each (module names or ``.py`` paths, from ``base`` or the
    current directory) before the components are read, so that a study can name theirs."""
    from ..components.plugins import load_plugin

    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise DcgameError(f"plugins: expected a list of module names or .py paths, got {_type_name(value)}")
    for i, ref in enumerate(value):
        try:
            load_plugin(ref, base=base)
        except DcgameError as exc:
            raise DcgameError(f"plugins[{i}]: {exc}") from None
    return tuple(value)


# --------------------------------------------------------------------------------------------
# Writing TOML (the standard library only reads it)


def _toml_key(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else _toml_string(key)


def _toml_string(text: str) -> str:
    escaped = text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n").replace("\t", "\\t")
    # Any other control character (\r, \x00 …) is not allowed raw in a TOML string: \uXXXX.
    escaped = re.sub(r"[\x00-\x08\x0b-\x1f\x7f]", lambda m: f"\\u{ord(m.group()):04x}", escaped)
    return f'"{escaped}"'


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, np.generic):
        return _toml_value(value.item())
    if isinstance(value, np.ndarray):
        return _toml_value(value.tolist())
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
    raise DcgameError(f"cannot write {type(value).__name__} to TOML")


def _is_table_array(value: Any) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(v, Mapping) for v in value)


def dumps_toml(data: Mapping[str, Any]) -> str:
    """Write a nested dict as TOML that :mod:`tomllib` reads back to an equal dict.

    Tables become ``[a.b]`` sections and arrays of tables ``[[a.b]]``; nested arrays of numbers
    are written inline. NaN and infinities are written as TOML's ``nan``/``inf``.
    """
    lines: list[str] = []

    def emit(table: Mapping[str, Any], prefix: Iterable[str]) -> None:
        prefix = list(prefix)
        simple = [(k, v) for k, v in table.items() if not isinstance(v, Mapping) and not _is_table_array(v)]
        for key, value in simple:
            lines.append(f"{_toml_key(key)} = {_toml_value(value)}")
        for key, value in table.items():
            path = ".".join(_toml_key(p) for p in (*prefix, key))
            if isinstance(value, Mapping):
                lines.extend(["", f"[{path}]"])
                emit(value, (*prefix, key))
            elif _is_table_array(value):
                for item in value:
                    lines.extend(["", f"[[{path}]]"])
                    emit(item, (*prefix, key))

    emit(data, ())
    return "\n".join(lines).lstrip("\n") + "\n"


# --------------------------------------------------------------------------------------------
# The specification back to a study file


def _toml_key_of(f: dataclasses.Field) -> str:
    return f.metadata.get("toml", f.name)


def _fields_data(value: Any) -> dict[str, Any]:
    """``{study-file key: plain value}`` over a dataclass's fields, ``None`` values left out (absent)."""
    out = {}
    for f in dataclasses.fields(value):
        if not f.metadata.get("plain", True):
            continue
        item = to_plain(getattr(value, f.name))
        if item is not None:
            out[_toml_key_of(f)] = item
    return out


def _plant_data(model: SwitchedLinearModel) -> dict[str, Any]:
    """``[plant]``: the per-mode arrays (leading mode axis) go to ``[[plant.modes]]``, the rest stay."""
    plant: dict[str, Any] = {}
    modes: list[dict[str, Any]] = [{"name": name} for name in model.mode_names]
    for f in dataclasses.fields(model):
        value = getattr(model, f.name)
        if f.name == "mode_names":
            continue
        if isinstance(value, np.ndarray) and value.ndim == 3:  # (M, ., .): one entry per mode
            for i, mode in enumerate(modes):
                mode[_toml_key_of(f)] = to_plain(value[i])
        else:
            plant[_toml_key_of(f)] = to_plain(value)
    plant["modes"] = modes
    return plant


def _schedule_data(scenario: ScenarioConfig) -> dict[str, Any]:
    schedule = scenario.schedule
    data = {"name": scenario.schedule_name or schedule.kind, "kind": schedule.kind}
    data.update(_fields_data(schedule))
    if isinstance(schedule, MarkovSchedule):
        data["redraw"] = "per_seed" if scenario.redraw_per_seed else "once"
    return data


def _scenario_data(scenario: ScenarioConfig, default: DetectorConfig) -> dict[str, Any]:
    data: dict[str, Any] = {
        "name": scenario.name,
        "schedule": _schedule_data(scenario),
        "beta": scenario.beta,
    }
    detector = scenario.detector or default
    table = _fields_data(detector)
    if detector.transition is None and default.transition is not None:
        table["transition"] = "none"
    data["detector"] = table
    for name, component in scenario.components().items():
        data[name] = component_data(component, f"scenario {scenario.name!r}.{name}")
    written = ("name", "schedule", "beta", "detector", "schedule_name", "redraw_per_seed",
               *SCENARIO_COMPONENTS)  # fmt: skip
    for f in dataclasses.fields(scenario):  # every other field must have a place in the file
        if f.name not in written:
            raise DcgameError(f"scenario.{f.name}: has no study-file form yet")
    return data


def component_data(component: Any, where: str) -> dict[str, Any]:
    """A component as a study-file table ``{name, params}`` (parameters at ``None`` left out:
    absent means the default, which must then be ``None``)."""
    from ..components.base import component_params

    cls = type(component)
    if not cls.name:
        raise DcgameError(f"{where}: {cls.__qualname__} is not a registered component (no name)")
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    params = {}
    for key, value in component_params(component).items():
        if value is None:
            if defaults.get(key, None) is not None:
                raise DcgameError(f"{where}.{key}: None has no study-file form (its default is not None)")
            continue
        params[key] = value
    return {"name": cls.name, "params": params}


def study_data(config: StudyConfig) -> dict[str, Any]:
    """The study file (as a dict) of a specification; :func:`parse_study` reads it back to an equal one.

    Walks the fields of :class:`~dcgame.experiment.spec.StudyConfig`: each goes to the key its
    metadata names (``"toml"``, default the field name, ``section.key`` inside a section);
    dataclass values become tables of their fields, the plant is split into shared entries and
    ``[[plant.modes]]``, each scenario is written with an inline schedule and detector.
    """
    data: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        if not f.metadata.get("plain", True):
            continue
        value = getattr(config, f.name)
        if value is None or (isinstance(value, tuple) and not value):
            continue  # absent: the default (no gain table, no [[detectors]], …)
        if isinstance(value, SwitchedLinearModel):
            item: Any = _plant_data(value)
        elif isinstance(value, ContinuousTimePlant):  # the file holds the continuous-time A, B and dt
            for i, mode in enumerate(data["plant"]["modes"]):
                mode.update(A=to_plain(value.A[i]), B=to_plain(value.B[i]))
            data["plant"]["dt"] = value.dt
            if value.noise == "continuous":  # the continuous-time intensities, not their samples
                data["plant"].update(W=to_plain(value.W), V=to_plain(value.V), noise="continuous")
            continue
        elif isinstance(value, ControlFallback):  # the choice and Π; the region is derived
            data.setdefault("controller", {}).update(unstabilisable=value.kind,
                                                     mjls_transition=to_plain(value.transition))  # fmt: skip
            continue
        elif f.name == "scenarios":
            item = [_scenario_data(s, config.detector) for s in value]
        elif f.name == "detectors":  # flat, as people write them: name, rule, parameters, beta
            item = [{k: v for k, v in _fields_data(d).items() if k != "params" and (k != "curve" or v)}
                    | to_plain(d.params) for d in value]  # fmt: skip
        elif dataclasses.is_dataclass(value):
            item = _fields_data(value)
        elif isinstance(value, tuple) and value and dataclasses.is_dataclass(value[0]):
            item = [_fields_data(v) for v in value]
        else:
            item = to_plain(value)
        *sections, key = _toml_key_of(f).split(".")
        target = data
        for section in sections:
            target = target.setdefault(section, {})
        target[key] = item
    return data


def dumps_study(config: StudyConfig) -> str:
    """The specification as TOML study-file text (see :func:`study_data`)."""
    return dumps_toml(study_data(config))
