"""Checks made before any work: numerical preconditions, a memory and time estimate, warning capture.

Everything here is a pure function of a model, arrays or sizes, raising
:class:`~dcgame.errors.DcgameError` whose one-line message starts with the field at fault, or a
small context manager used at the CLI's edge. The thresholds are module constants, documented
in ``docs/hardening.md``:

- :data:`MAX_ENTRY` / :data:`MIN_ENTRY`: a nonzero entry of a plant matrix, covariance, weight,
  initial state or gain whose square overflows or underflows double precision is refused; every
  product the filters and the Riccati equation form would lose it.
- :data:`MAX_CONDITION`: a positive definite covariance (Σ_v, Σ_i) or base control weight R₀
  that the observers and the detector solve with must have a 2-norm condition number at most
  this.
- :data:`R_RATIO_RANGE`: the control weight R = r_s·R₀ is compared with the scale of the
  control term of the Riccati equation, s = max_i ‖B_iᵀQ_iB_i‖₂ (so the check is invariant
  to the units of x and u): every eigenvalue of R divided by s must lie in this range; outside
  it the doubling iteration of the DARE loses all accuracy (R ≪ BᵀPB) or overflows (R ≫ BᵀPB).
  At the extremes of the r_s grid the DARE of every mode is then solved and its relative
  residual must be at most :data:`MAX_DARE_RESIDUAL`, and R + B_iᵀPB_i must have a condition
  number at most :data:`MAX_CONDITION` (paper eq. lqr_gain_compact solves with it).
- :data:`INDISTINGUISHABLE_RTOL`: two modes whose stacked (A_i, B_i, C_i) differ by less than
  this, relative to their size, are indistinguishable to any detector that watches the outputs;
  that is a warning (:class:`DcgameWarning`), not a refusal.
"""

from __future__ import annotations

import contextlib
import contextvars
import datetime
import errno
import hashlib
import json
import math
import os
import sys
import tempfile
import traceback
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import DcgameError

__all__ = [
    "DcgameWarning",
    "MAX_ENTRY",
    "MIN_ENTRY",
    "MAX_CONDITION",
    "R_RATIO_RANGE",
    "MAX_DARE_RESIDUAL",
    "INDISTINGUISHABLE_RTOL",
    "check_entries",
    "check_conditioning",
    "check_plant_numerics",
    "check_control_weights",
    "indistinguishable_modes",
    "warn_indistinguishable",
    "check_seed_count",
    "run_fingerprint",
    "check_output_folder",
    "finish_output_folder",
    "environment_error_line",
    "schedule_switches",
    "check_study_run",
    "check_reproduce_run",
    "check_study_numerics",
    "RunEstimate",
    "estimate_run",
    "check_run_fits",
    "available_memory",
    "capture_warnings",
    "recorded_warnings",
    "write_error_log",
    "internal_error_line",
    "format_bytes",
    "remove_if_empty",
]

MAX_ENTRY = 1e150  # sqrt(max double) = 1.34e154: beyond, the square of an entry overflows
MIN_ENTRY = 1e-150  # sqrt(smallest normal double) = 1.5e-154: below, the square underflows
MAX_CONDITION = 1e12
R_RATIO_RANGE = (1e-10, 1e14)
MAX_DARE_RESIDUAL = 1e-9
INDISTINGUISHABLE_RTOL = 1e-9
LONG_RUN_S = 3600.0  # a run estimated to take longer says so on stderr before it starts
DEFAULT_CHUNK_SEEDS = 50  # dcgame.studies.campaign.DEFAULT_CHUNK_SIZE


class DcgameWarning(UserWarning):
    """A warning of the package (not a refusal); the CLI prints it as one line on stderr."""


# --------------------------------------------------------------------------------------------
# Numerical preconditions


def _index_text(index: tuple[int, ...]) -> str:
    return "".join(f"[{i}]" for i in index)


def check_entries(path: str, value: Any) -> None:
    """Raise :class:`DcgameError` naming the first entry of ``value`` whose square over- or underflows.

    Parameters
    ----------
    path : str
        The field, e.g. ``plant.modes[0].A``; the entry's index is appended.
    value : array_like
        Any shape; finite (non-finite entries are refused by the parsers before this).
    """
    array = np.asarray(value, dtype=float)
    magnitude = np.abs(array)
    big = np.argwhere(magnitude > MAX_ENTRY)
    if big.size:
        index = tuple(int(i) for i in big[0])
        raise DcgameError(
            f"{path}{_index_text(index)}: the entry {array[index]:.3g} is too large: its square overflows "
            f"double precision (entries must stay within ±{MAX_ENTRY:.0e})"
        )
    small = np.argwhere((magnitude > 0) & (magnitude < MIN_ENTRY))
    if small.size:
        index = tuple(int(i) for i in small[0])
        raise DcgameError(
            f"{path}{_index_text(index)}: the entry {array[index]:.3g} is too small: its square underflows "
            f"double precision (use 0 or a magnitude of at least {MIN_ENTRY:.0e})"
        )


def check_conditioning(path: str, matrix: np.ndarray, what: str) -> None:
    """Raise :class:`DcgameError` if the symmetric positive definite ``matrix`` (n, n) is ill-conditioned.

    ``what`` says what the package solves with the matrix (for the message).
    """
    eigenvalues = np.linalg.eigvalsh(np.asarray(matrix, dtype=float))
    lo, hi = float(eigenvalues[0]), float(eigenvalues[-1])
    if lo <= 0.0 or hi / lo > MAX_CONDITION:
        ratio = math.inf if lo <= 0 else hi / lo
        raise DcgameError(
            f"{path}: condition number {ratio:.3g} exceeds {MAX_CONDITION:.0e} (eigenvalues from {lo:.3g} "
            f"to {hi:.3g}); {what} would lose all accuracy"
        )


def _mode_field(source: Mapping[str, Any] | None, i: int, key: str, path: str) -> str:
    """``plant.modes[i].key`` if the study file gives ``key`` for that mode, else ``plant.key``."""
    modes = (source or {}).get("modes")
    if isinstance(modes, list) and i < len(modes) and isinstance(modes[i], Mapping) and key in modes[i]:
        return f"{path}.modes[{i}].{key}"
    if source is not None and key in source:
        return f"{path}.{key}"
    return f"{path}.modes[{i}].{key}"


def check_plant_numerics(model: Any, path: str = "plant", source: Mapping[str, Any] | None = None) -> None:
    """Magnitudes and conditioning of every plant array (paper eqs. true-dynamics, true-output).

    Entries of A_i, B_i, C_i, Σ_w, Σ_v, Σ_i, Q_i and x_0 must not over- or underflow when squared
    (:func:`check_entries`); Σ_v (the Kalman gain solves with C P Cᵀ + Σ_v) and every Σ_i (the
    likelihood 𝓛_k(i) whitens with it) must have a condition number at most
    :data:`MAX_CONDITION`.

    Parameters
    ----------
    model : SwitchedLinearModel
    path : str
        The section the plant came from (messages name ``plant.modes[i].A``, ``plant.V``, …).
    source : mapping, optional
        The study file's ``[plant]`` table, to say whether a per-mode or a shared key is at fault.
    """
    for i in range(model.n_modes):
        for key in ("A", "B", "C"):
            check_entries(f"{path}.modes[{i}].{key}", getattr(model, key)[i])
        check_entries(_mode_field(source, i, "Q", path), model.Q[i])
        check_entries(_mode_field(source, i, "likelihood_cov", path), model.likelihood_cov[i])
    check_entries(f"{path}.W", model.W)
    check_entries(f"{path}.V", model.V)
    check_entries(f"{path}.x0", model.x0)
    check_conditioning(f"{path}.V", model.V, "the Kalman gain's solve with C P Cᵀ + Σ_v")
    for i in range(model.n_modes):
        check_conditioning(
            _mode_field(source, i, "likelihood_cov", path),
            model.likelihood_cov[i],
            "the likelihood's whitening",
        )


def control_scale(model: Any) -> float:
    """s = max_i ‖B_iᵀ Q_i B_i‖₂, the scale of the control term of the DARE (0 if every Q_i B_i = 0)."""
    BtQB = np.swapaxes(model.B, -1, -2) @ model.Q @ model.B
    return float(np.max(np.linalg.norm(BtQB, ord=2, axis=(-2, -1))))


def check_control_weights(model: Any, r_s: Sequence[float], R0: np.ndarray, path: str = "controller") -> None:
    """The control weights R = r_s·R₀ against the plant (paper eqs. riccati_eq, lqr_gain_compact).

    1. Entries of r_s·R₀ must not over- or underflow when squared; R₀ must have a condition
       number at most :data:`MAX_CONDITION`.
    2. Every eigenvalue of R divided by s = max_i ‖B_iᵀQ_iB_i‖₂ must lie in
       :data:`R_RATIO_RANGE` (skipped when s = 0).
    3. At the smallest and the largest r_s, the DARE of every mode (the vertices of the belief
       simplex) is solved: it must have a stabilising solution with relative residual at most
       :data:`MAX_DARE_RESIDUAL`, and R + B_iᵀPB_i a condition number at most
       :data:`MAX_CONDITION`.

    The message names ``controller.r_s[j]`` (or ``controller.R``) and the mode.
    """
    from .linalg import dare_residual, solve_dare

    r_s = [float(r) for r in r_s]
    R0 = np.asarray(R0, dtype=float)
    check_entries(f"{path}.R", R0)
    check_conditioning(f"{path}.R", R0, "the LQR gain's solve with R + BᵀPB")
    r0_eig = np.linalg.eigvalsh(R0)
    for j, r in enumerate(r_s):
        lo, hi = r * float(r0_eig[0]), r * float(r0_eig[-1])
        if hi > MAX_ENTRY or lo < MIN_ENTRY:
            raise DcgameError(
                f"{path}.r_s[{j}]: {r:g} makes R = r_s·R0 span {lo:.3g}..{hi:.3g}, beyond what double "
                f"precision can square ({MIN_ENTRY:.0e} to {MAX_ENTRY:.0e})"
            )
    scale = control_scale(model)
    if scale > 0:
        low, high = R_RATIO_RANGE
        for j, r in enumerate(r_s):
            lo, hi = r * float(r0_eig[0]) / scale, r * float(r0_eig[-1]) / scale
            if lo < low or hi > high:
                side = "small" if lo < low else "large"
                ratio = lo if lo < low else hi
                raise DcgameError(
                    f"{path}.r_s[{j}]: {r:g} is too {side} for this plant: R/‖BᵀQB‖ = {ratio:.3g} lies "
                    f"outside [{low:.0e}, {high:.0e}] (‖BᵀQB‖ = {scale:.3g}), so the Riccati equation "
                    "cannot be solved accurately; rescale Q or r_s"
                )
    extremes = sorted({int(np.argmin(r_s)), int(np.argmax(r_s))})
    for j in extremes:
        R = r_s[j] * R0
        for i in range(model.n_modes):
            A, B, Q = model.A[i], model.B[i], model.Q[i]
            name = model.mode_names[i] if getattr(model, "mode_names", ()) else f"mode{i}"
            with np.errstate(all="ignore"):
                try:
                    P = solve_dare(A, B, Q, R)
                    residual = float(dare_residual(A, B, Q, R, P))
                    gram = R + B.T @ P @ B
                except (DcgameError, np.linalg.LinAlgError):
                    P, residual, gram = None, math.inf, None
            if P is None or not np.all(np.isfinite(P)) or not residual <= MAX_DARE_RESIDUAL:
                raise DcgameError(
                    f"{path}.r_s[{j}]: at r_s = {r_s[j]:g} the Riccati equation of mode {i} ({name!r}) "
                    f"has no accurate stabilising solution (relative residual {residual:.3g}); "
                    "is (A, B) stabilisable and (A, Q) detectable, and is the weight in scale?"
                )
            check_conditioning(
                f"{path}.r_s[{j}]", gram, f"at r_s = {r_s[j]:g}, mode {i} ({name!r}): the LQR gain's solve"
            )


def check_study_numerics(
    model: Any,
    r_s: Sequence[float],
    R0: np.ndarray,
    *,
    source: Mapping[str, Any] | None = None,
    structural_check: Any = None,
) -> None:
    """All numerical preconditions of a study, in the order that names the real problem first.

    1. :func:`check_plant_numerics` (magnitudes, conditioning of Σ_v and Σ_i);
    2. ``structural_check(model)`` if given (observability, stabilisability over the belief
       simplex: :func:`dcgame.studyfile.check_model`), run with numpy errors ignored because
       step 1 has ruled out overflow;
    3. :func:`check_control_weights` (r_s against the plant, the DARE at the grid's extremes);
    4. :func:`warn_indistinguishable` (a warning, not a refusal).
    """
    check_plant_numerics(model, source=source)
    if structural_check is not None:
        structural_check(model)
    check_control_weights(model, r_s, R0)
    warn_indistinguishable(model)


def indistinguishable_modes(model: Any) -> list[tuple[int, int, float]]:
    """Pairs (i, j, relative difference) of modes whose (A, B, C) differ by at most the tolerance.

    The tolerance is :data:`INDISTINGUISHABLE_RTOL`.

    The relative difference is ‖[A_i − A_j, B_i − B_j, C_i − C_j]‖_F / max(‖[A_i, B_i, C_i]‖_F,
    ‖[A_j, B_j, C_j]‖_F). Such modes produce the same output process from the same state, so
    their likelihoods agree at every step and no detector can separate them.
    """
    stacked = [
        np.concatenate([model.A[i].ravel(), model.B[i].ravel(), model.C[i].ravel()])
        for i in range(model.n_modes)
    ]
    pairs = []
    for i in range(model.n_modes):
        for j in range(i + 1, model.n_modes):
            size = max(np.linalg.norm(stacked[i]), np.linalg.norm(stacked[j]), np.finfo(float).tiny)
            difference = float(np.linalg.norm(stacked[i] - stacked[j]) / size)
            if difference <= INDISTINGUISHABLE_RTOL:
                pairs.append((i, j, difference))
    return pairs


def warn_indistinguishable(model: Any, path: str = "plant") -> None:
    """One :class:`DcgameWarning` per pair of indistinguishable modes (:func:`indistinguishable_modes`)."""
    for i, j, difference in indistinguishable_modes(model):
        names = model.mode_names
        warnings.warn(
            DcgameWarning(
                f"{path}.modes[{i}] and {path}.modes[{j}] ({names[i]!r}, {names[j]!r}): identical dynamics "
                f"and output maps (relative difference {difference:.2g} <= {INDISTINGUISHABLE_RTOL:.0e}); "
                "no detector can tell these modes apart"
            ),
            stacklevel=2,
        )


# --------------------------------------------------------------------------------------------
# Memory and time


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (Linux ``MemAvailable``), or ``None`` if unknown.

    The environment variable ``DCGAME_MEMORY_LIMIT`` (bytes) overrides it, for tests and for
    batch systems whose limit the kernel does not report.
    """
    override = os.environ.get("DCGAME_MEMORY_LIMIT")
    if override:
        try:
            return int(float(override))
        except ValueError:
            raise DcgameError(f"DCGAME_MEMORY_LIMIT: expected a number of bytes, got {override!r}") from None
    try:
        with open("/proc/meminfo", encoding="ascii") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def current_rss() -> int:
    """Resident set size of this process now, in bytes (``/proc/self/statm``; 0 if unknown)."""
    try:
        with open("/proc/self/statm", encoding="ascii") as handle:
            return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0


def format_bytes(n: float) -> str:
    """1234567 → '1.2 MB' (powers of 1000)."""
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if abs(n) < 1000 or unit == "PB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000.0
    return f"{n:.1f} PB"  # pragma: no cover


def format_seconds(s: float) -> str:
    """Seconds as '42 s', '12 min', '3.5 h' or '2.1 days'."""
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.0f} min"
    if s < 172800:
        return f"{s / 3600:.1f} h"
    return f"{s / 86400:.1f} days"


# Bytes kept per trajectory in the result tables once it has finished (its run row, the label
# frame and the copies made while concatenating, sorting and writing), and per switch row of the
# delay table (fitted to `dcgame reproduce --mc 1000`, `--mc 3000` and `--mc 10000 --no-figures`);
# the whole runtime of a dcgame process (interpreter, numpy, scipy, pandas, numba and its cached
# kernels: what it holds when it runs, whatever part of it was loaded at the time of the
# estimate), and matplotlib with the two figures. The last two were refitted to the peak RSS of
# `dcgame reproduce --mc 1000` with and without figures in the fifth session (the CLI now holds
# about 235 MB when it estimates, which the earlier "runtime still to load" counted twice) and
# checked on `--mc 10000 --no-figures` (docs/hardening.md); a first run that compiles the kernels
# peaks about 120 MB higher (LLVM), which the estimate leaves out.
TABLE_BYTES_PER_TRAJECTORY = 400
TABLE_BYTES_PER_SWITCH = 120
RUNTIME_BYTES = 335e6
FIGURE_BYTES = 30e6
# Wall time per trajectory-step of the compiled exact engine on one unloaded core (paper plant,
# n = 3); scaled by (n/3)^3 for other state sizes (the DARE per step is O(n^3)).
SECONDS_PER_TRAJECTORY_STEP = 1.5e-6


@dataclass(frozen=True)
class RunEstimate:
    """Memory and time estimate of a whole run, before it starts.

    Attributes
    ----------
    trajectories : int
        Trajectories of the whole run.
    batch_trajectories : int
        The largest number of trajectories simulated at once (a chunk, or a whole part).
    kept_bytes : float
        Result tables kept until the end: trajectories × bytes per trajectory.
    batch_bytes : float
        Working memory of the largest engine batch (state, noise blocks, generators).
    base_bytes : float
        The runtime of a dcgame process, or what this process holds now if more (and figures).
    seconds : float
        Estimated wall time on one core.
    """

    trajectories: int
    batch_trajectories: int
    kept_bytes: float
    batch_bytes: float
    base_bytes: float
    seconds: float
    details: dict[str, Any] = field(default_factory=dict)

    @property
    def peak_bytes(self) -> float:
        """Estimated peak resident memory of the process."""
        return self.base_bytes + self.kept_bytes + self.batch_bytes

    def describe(self, *, compiling: float = 0.0) -> str:
        """One line: trajectories, estimated peak memory and time; with ``compiling`` seconds of
        cold kernel compilation (what the compile notice would announce) added to the time and
        said: ``estimated time 52 s (includes ~38 s compiling)``."""
        time_text = format_seconds(self.seconds + compiling)
        if compiling > 0:
            time_text += f" (includes ~{compiling:.0f} s compiling)"
        return (
            f"{self.trajectories} trajectories, estimated peak memory {format_bytes(self.peak_bytes)} "
            f"(tables {format_bytes(self.kept_bytes)}, largest batch of {self.batch_trajectories}: "
            f"{format_bytes(self.batch_bytes)}), estimated time {time_text}"
        )


def engine_bytes_per_trajectory(n: int, m: int, p: int, M: int, switches: int) -> int:
    """Bytes the compiled engine holds per trajectory of a batch (state carried between blocks and
    the per-trajectory outputs; see :func:`dcgame.engine._simulate_compiled`), with the label row."""
    floats = (
        m * m + 1 + M * m * n  # R, beta, K_true
        + n + M * n + m + M + n * n  # x, x_hat, u, belief, P
        + n * n + 2 * M  # the warm start's P_{k-1} and beliefs of the last two solves (BeliefLQR)
        + 3 + switches  # J_total, E_pi, E_K, delays
    )  # fmt: skip
    ints = 2 + 17 + 3 * switches + 3 + 1  # indices, state_int, switch arrays, dare_stats, table index
    return 8 * (floats + ints) + 400  # + label frame row and per-row Python objects


def engine_bytes_per_seed(n: int, p: int, horizon: int, block_steps: int = 4096) -> int:
    """Bytes per noise seed of a streaming batch: two generators and the (w, v) block, twice (the
    per-seed draws and their stacked copy)."""
    block = min(horizon, block_steps)
    return 2 * 2000 + 2 * 8 * block * (n + p) * 2


def estimate_run(
    *,
    n_states: int,
    n_inputs: int,
    n_outputs: int,
    n_modes: int,
    horizon: int,
    parts: Sequence[tuple[int, int, int]],
    figures: bool = False,
    batch_trajectories: int | None = None,
    batch_seeds: int | None = None,
) -> RunEstimate:
    """Estimate the peak memory and the time of a run from its sizes.

    Parameters
    ----------
    n_states, n_inputs, n_outputs, n_modes : int
        n, m, p, M.
    horizon : int
        T.
    parts : sequence of (trajectories, seeds, switches per trajectory)
        One entry per part (or sweep) of the run.
    figures : bool
        Whether figures are drawn (matplotlib is loaded).
    batch_trajectories, batch_seeds : int, optional
        The largest engine batch (a chunk); default the largest part.

    Returns
    -------
    RunEstimate
    """
    n, m, p, M = n_states, n_inputs, n_outputs, n_modes
    total = sum(t for t, _, _ in parts)
    max_switches = max((s for _, _, s in parts), default=0)
    switch_rows = sum(t * s for t, _, s in parts)
    kept = total * TABLE_BYTES_PER_TRAJECTORY + switch_rows * TABLE_BYTES_PER_SWITCH
    if batch_trajectories is None:
        largest = max(parts, key=lambda part: part[0]) if parts else (0, 0, 0)
        batch_trajectories, batch_seeds = largest[0], largest[1]
    batch = batch_trajectories * engine_bytes_per_trajectory(n, m, p, M, max_switches) + (
        batch_seeds or 0
    ) * engine_bytes_per_seed(n, p, horizon)
    # The runtime is counted once: what this process holds already is part of it (a process
    # that holds more, such as a test session, is counted as it is).
    base = max(float(current_rss()), RUNTIME_BYTES) + (FIGURE_BYTES if figures else 0.0)
    seconds = total * horizon * SECONDS_PER_TRAJECTORY_STEP * max(1.0, (n / 3.0) ** 3)
    return RunEstimate(
        trajectories=total, batch_trajectories=int(batch_trajectories), kept_bytes=float(kept),
        batch_bytes=float(batch), base_bytes=float(base), seconds=float(seconds),
        details={"switch_rows": switch_rows, "available_bytes": available_memory()},
    )  # fmt: skip


def check_run_fits(estimate: RunEstimate, *, field_name: str, remedy: str) -> list[str]:
    """Refuse a run that cannot fit in memory; return notes for stderr (a run longer than an hour).

    Parameters
    ----------
    estimate : RunEstimate
    field_name : str
        The option or field the message names (``--mc``, ``parts[1].seeds``).
    remedy : str
        What would make it fit (``use --chunk-size …``, fewer seeds, …).
    """
    available = available_memory()
    if available is not None and estimate.peak_bytes > available:
        raise DcgameError(
            f"{field_name}: the run needs about {format_bytes(estimate.peak_bytes)} of memory "
            f"({estimate.describe()}), more than the {format_bytes(available)} available; {remedy}"
        )
    notes = []
    if estimate.seconds > LONG_RUN_S:
        notes.append(
            f"note: this run is estimated to take {format_seconds(estimate.seconds)} "
            f"({estimate.trajectories} trajectories x {estimate.details.get('horizon', '?')} steps)"
        )
    return notes


def schedule_switches(schedule: Any, horizon: int) -> int:
    """Number of switches of ``schedule`` over ``horizon`` steps, without building θ for long horizons.

    Periodic schedules are counted in closed form; a Markov chain over more than 10⁶ steps is
    bounded by (T − 1)·max_i(1 − Π_ii) (its expected number of switches at the fastest mode).
    """
    kind = getattr(schedule, "kind", "")
    if kind == "fixed":
        return 0
    if kind == "periodic":
        cycle = np.asarray(schedule.cycle)
        changes = cycle != np.roll(cycle, 1)  # entering slot j of the cycle changes the mode
        boundaries = (horizon - 1) // schedule.H  # j·H < T for j = 1..boundaries
        full, rest = divmod(boundaries, len(cycle))
        per_cycle = int(np.count_nonzero(changes))
        slots = (np.arange(1, rest + 1) + full * len(cycle)) % len(cycle)
        return full * per_cycle + int(np.count_nonzero(changes[slots]))
    if kind == "markov" and horizon > 10**6:
        stay = np.diag(np.asarray(schedule.transition, dtype=float))
        return int(math.ceil((horizon - 1) * float(np.max(1.0 - stay))))
    return int(schedule.count_switches(horizon))


def _dims(model: Any) -> dict[str, int]:
    return {"n_states": model.n_states, "n_inputs": model.n_inputs, "n_outputs": model.n_outputs,
            "n_modes": model.n_modes}  # fmt: skip


def check_study_run(config: Any, *, figures: bool) -> tuple[RunEstimate, list[str]]:
    """Estimate a study's run (:class:`~dcgame.studyfile.StudyConfig`) and refuse it if it cannot fit.

    Each part runs as one engine batch per detector setting; the estimate takes the whole part
    as the largest batch (an upper bound). The message names the part's seeds, says how many
    seeds would fit, and that Parquet output (``outputs.format``) does not lower the peak (the
    tables are held in memory either way). Returns the estimate and the stderr notes.
    """
    parts = []
    for part in config.parts:
        switches = max(
            (schedule_switches(config.scenario(name).schedule, config.horizon) for name in part.scenarios),
            default=0,
        )
        per_detector = max(1, len(getattr(config, "detectors", ())))  # [[detectors]] multiplies the runs
        runs = len(part.scenarios) * per_detector * len(config.r_s) * len(part.seeds)
        parts.append((runs, len(part.seeds), switches))
    estimate = estimate_run(**_dims(config.model), horizon=config.horizon, parts=parts, figures=figures)
    estimate.details["horizon"] = config.horizon
    largest = max(range(len(parts)), key=lambda k: parts[k][0])
    available = available_memory()
    part = config.parts[largest]
    per_seed = (parts[largest][0] / max(1, parts[largest][1])) * (
        TABLE_BYTES_PER_TRAJECTORY + parts[largest][2] * TABLE_BYTES_PER_SWITCH
        + engine_bytes_per_trajectory(config.model.n_states, config.model.n_inputs, config.model.n_outputs,
                                      config.model.n_modes, parts[largest][2])
    ) + engine_bytes_per_seed(config.model.n_states, config.model.n_outputs, config.horizon)  # fmt: skip
    fit = 0
    if available is not None:  # the largest part is also the largest batch: both scale with its seeds
        t, _, sw = parts[largest]
        others = estimate.kept_bytes - t * (TABLE_BYTES_PER_TRAJECTORY + sw * TABLE_BYTES_PER_SWITCH)
        fit = max(0, int(0.9 * (available - estimate.base_bytes - others) / per_seed))
    if fit > 0 or available is None:
        where = "seeds" if "parts" not in config.source else f"parts[{largest}].seeds"
        remedy = (
            f"use at most {fit} seeds in part {part.name!r} (split the seeds over several study files), "
            "or fewer scenarios or r_s values"
        )
    else:  # not even one seed fits: the horizon (its switches and noise blocks) is the cause
        where, remedy = "horizon", "shorten the horizon (or use fewer scenarios and r_s values)"
    notes = check_run_fits(estimate, field_name=where, remedy=remedy)
    return estimate, notes


def check_reproduce_run(
    *, n_seeds: int, chunk_size: int, workers: int = 1, figures: bool = True
) -> tuple[RunEstimate, list[str]]:
    """Estimate ``dcgame reproduce --mc n_seeds`` (Parts I and II) and refuse it if it cannot fit.

    Part II runs in chunks of ``chunk_size`` seeds (``workers`` processes each hold one chunk and
    their own runtime); the finished tables of every seed are kept until the end. The message
    gives the largest ``--mc`` that fits, or a smaller ``--chunk-size`` when the chunk is the
    problem.
    """
    from .model import paper_model
    from .studies.paper import PAPER_HORIZON, PAPER_R_S, part1_scenarios, part2_scenarios

    model = paper_model()
    s1, s2 = part1_scenarios(), part2_scenarios()
    sw1 = max(schedule_switches(s.schedule, PAPER_HORIZON) for s in s1)
    sw2 = max(schedule_switches(s.schedule, PAPER_HORIZON) for s in s2)
    per_seed2 = len(s2) * len(PAPER_R_S)
    chunk = min(chunk_size, n_seeds)
    parts = [(len(s1) * len(PAPER_R_S), 1, sw1), (n_seeds * per_seed2, n_seeds, sw2)]
    estimate = estimate_run(**_dims(model), horizon=PAPER_HORIZON, parts=parts, figures=figures,
                            batch_trajectories=chunk * per_seed2, batch_seeds=chunk)  # fmt: skip
    if workers > 1:  # every worker process holds its runtime and one chunk
        extra = (workers - 1) * (RUNTIME_BYTES + estimate.batch_bytes)
        estimate = RunEstimate(estimate.trajectories, estimate.batch_trajectories, estimate.kept_bytes,
                               estimate.batch_bytes, estimate.base_bytes + extra, estimate.seconds,
                               estimate.details)  # fmt: skip
    estimate.details["horizon"] = PAPER_HORIZON
    available = available_memory()
    remedy = "use fewer seeds (--mc)"
    if available is not None and estimate.peak_bytes > available:
        per_seed_kept = per_seed2 * (TABLE_BYTES_PER_TRAJECTORY + sw2 * TABLE_BYTES_PER_SWITCH)
        per_seed_batch = estimate.batch_bytes / max(1, chunk)
        small_chunk = min(chunk, DEFAULT_CHUNK_SEEDS)
        room_tables = available - estimate.base_bytes - small_chunk * per_seed_batch
        if estimate.base_bytes + estimate.kept_bytes + small_chunk * per_seed_batch > available:
            # the tables themselves do not fit: fewer seeds (10 % margin for what the estimate misses)
            fit = max(0, int(0.9 * room_tables / per_seed_kept))
            if fit == 0:  # the runtime (and one chunk) alone take what is available
                remedy = (f"not even one seed fits beside the runtime ({format_bytes(estimate.base_bytes)}); "
                          "free memory or use a larger machine")  # fmt: skip
            else:
                remedy = f"use --mc {fit} or fewer" + (
                    f" with --chunk-size {small_chunk}" if chunk > small_chunk else ""
                )
        else:  # the tables fit, the chunk held in memory does not
            room_batch = available - estimate.base_bytes - estimate.kept_bytes
            smaller = max(1, int(0.9 * room_batch / per_seed_batch))
            remedy = f"use --chunk-size {smaller} or less (each chunk of {chunk} seeds is held in memory)"
    notes = check_run_fits(estimate, field_name="--mc", remedy=remedy)
    return estimate, notes


def check_seed_count(path: str, count: int) -> None:
    """Refuse ``count`` seeds before a list of them is built, if their rows alone cannot fit in memory.

    Every seed gives at least one row of a run table (:data:`TABLE_BYTES_PER_TRAJECTORY` bytes)
    and one Python integer in the seed list (about 40 bytes).
    """
    available = available_memory()
    need = count * (TABLE_BYTES_PER_TRAJECTORY + 40)
    if available is not None and need > available:
        raise DcgameError(
            f"{path}: {count} seeds need at least {format_bytes(need)} of memory for their result rows, "
            f"more than the {format_bytes(available)} available; use fewer seeds (split the study into "
            "several files with different seed ranges)"
        )


# --------------------------------------------------------------------------------------------
# Warnings and the last-resort handler


class _Recorded:
    """Numerical warnings recorded by :func:`capture_warnings`; ``taken`` once a manifest has them."""

    def __init__(self) -> None:
        self.entries: list[dict[str, Any]] = []
        self.taken = False

    def add(self, entry: dict[str, Any]) -> None:
        for existing in self.entries:
            if all(existing[k] == v for k, v in entry.items()):
                existing["count"] += 1
                return
        self.entries.append({**entry, "count": 1})


_RECORDED: contextvars.ContextVar[_Recorded | None] = contextvars.ContextVar(
    "dcgame_recorded_warnings", default=None
)


@contextlib.contextmanager
def capture_warnings(prefix: str) -> Iterator[list[dict[str, Any]]]:
    """Route every warning raised inside the block; yield the list of recorded numerical warnings.

    A :class:`DcgameWarning` is printed at once as one stderr line ``PREFIX: warning: …``. Any
    other warning (numpy's ``RuntimeWarning: overflow encountered``, scipy's
    ``LinAlgWarning``, …) never reaches the terminal raw: it is recorded (category, message,
    file and line, count) for the command's manifest (:func:`recorded_warnings`); if the command
    did not take them, one stderr line at the end says how many there were. numpy floating-point
    errors (overflow, division by zero, invalid) are set to ``warn`` inside the block so that they
    are recorded rather than lost; underflow stays ignored (it is benign: exp of a very negative
    log-weight).
    """
    recorded = _Recorded()
    token = _RECORDED.set(recorded)

    def show(message: Any, category: type[Warning], filename: str, lineno: int, file: Any = None,
             line: str | None = None) -> None:  # fmt: skip
        if issubclass(category, DcgameWarning):
            print(f"{prefix}: warning: {message}", file=sys.stderr)
        else:
            recorded.add({"category": category.__name__, "message": str(message),
                          "where": f"{Path(filename).name}:{lineno}"})  # fmt: skip

    try:
        with (
            warnings.catch_warnings(),
            np.errstate(over="warn", divide="warn", invalid="warn", under="ignore"),
        ):
            warnings.simplefilter("always")
            warnings.showwarning = show
            yield recorded.entries
    finally:
        _RECORDED.reset(token)
        if recorded.entries and not recorded.taken:
            first = recorded.entries[0]
            total = sum(r["count"] for r in recorded.entries)
            print(
                f"{prefix}: note: {total} numerical warning(s) from numpy/scipy while running "
                f"(first: {first['category']}: {first['message']} at {first['where']})",
                file=sys.stderr,
            )


def recorded_warnings() -> list[dict[str, Any]]:
    """The numerical warnings recorded so far by the enclosing :func:`capture_warnings` (for a manifest).

    Outside a capture block: an empty list. Calling this marks the warnings as reported, so no
    stderr note is printed for them at the end of the command.
    """
    recorded = _RECORDED.get()
    if recorded is None:
        return []
    recorded.taken = True
    return [dict(r) for r in recorded.entries]


def remove_if_empty(folder: Any) -> None:
    """Remove ``folder`` if it is an empty directory (one a failed command created), else nothing."""
    with contextlib.suppress(OSError, TypeError):
        os.rmdir(os.fspath(folder))  # fails (and is ignored) unless it exists and is empty


def _log_folder(out: Any) -> Path:
    """``out`` if it is a writable folder, else the system's temporary folder; never raises
    (a path the file system refuses to look at, e.g. a component over 255 bytes, counts as none)."""
    try:
        if out:
            folder = Path(os.fspath(out))
            if folder.is_dir() and os.access(folder, os.W_OK):
                return folder
    except (OSError, TypeError, ValueError):
        pass
    return Path(tempfile.gettempdir())


def write_error_log(exc: BaseException, argv: Sequence[str], out: Any = None) -> Path | None:
    """Write the traceback of an unexpected exception to ``OUT/dcgame-error.log``.

    ``OUT`` is the command's output folder if it exists already; otherwise (no ``--out``, or the
    command failed before creating it) the log goes to the system's temporary folder as
    ``dcgame-error-<pid>.log``, so a failed command never creates an output folder. Returns the
    path, or ``None`` if no log could be written. It never raises (it is the last-resort handler's),
    and a log it could not write completely (a full disk) is removed rather than left empty.
    """
    try:
        from . import __version__

        folder = _log_folder(out)
        in_out = folder != Path(tempfile.gettempdir()) or (out is not None and Path(os.fspath(out)) == folder)
        path = folder / (ERROR_LOG if in_out else f"dcgame-error-{os.getpid()}.log")
        text = (
            f"dcgame {__version__} internal error at "
            f"{datetime.datetime.now(datetime.UTC).strftime('%Y-%m-%dT%H:%M:%SZ')}\n"
            f"command: dcgame {' '.join(map(str, argv))}\n"
            f"python {sys.version.split()[0]} on {sys.platform}\n\n"
            + "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
        )
    except Exception:  # noqa: BLE001 - the handler of last resort must not fail itself
        return None
    try:
        path.write_text(text, encoding="utf-8")
    except OSError:
        with contextlib.suppress(OSError):
            path.unlink()
        return None
    return path


# Environment failures: the file system or the system refused, not the input and not a bug.
ENVIRONMENT_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM,
                                errno.ENAMETOOLONG, errno.EMFILE, errno.ENFILE, errno.EIO, errno.ELOOP,
                                errno.ENOTDIR, errno.EXDEV})  # fmt: skip


def environment_error_line(exc: OSError, out: Any = None) -> str | None:
    """The one line for an :class:`OSError` the environment caused (disk full, read-only file
    system, permission, name too long …): the path, the cause and what to do; ``None`` when the
    error number is none of :data:`ENVIRONMENT_ERRNOS` (then it is treated as a bug)."""
    if exc.errno not in ENVIRONMENT_ERRNOS:
        return None
    path = exc.filename if exc.filename is not None else out
    where = f"{os.fsdecode(path)}: " if path is not None else ""
    cause = exc.strerror or os.strerror(exc.errno)
    name = errno.errorcode.get(exc.errno, str(exc.errno))
    again = "; the finished work is kept: fix this and run the same command again to resume"
    return f"{where}{cause} ({name}){again if out is not None else ''}"


# --------------------------------------------------------------------------- the output folder

MANIFEST = "manifest.json"
ERROR_LOG = "dcgame-error.log"
CAMPAIGN_SUFFIX = "_campaign"  # as dcgame.experiment.api.CAMPAIGN_SUFFIX
REMOVING_SUFFIX = ".removing"  # a part's campaign folder renamed for removal (clean-up in progress)


def run_fingerprint(resolved: Any, *, figures: bool) -> str:
    """SHA-256 (hex) of what a run writes: its resolved study (``Study.to_manifest()``) and
    whether it writes figures. Recorded in ``manifest.json`` as ``run_fingerprint``."""
    from .io import to_jsonable

    text = json.dumps(to_jsonable({"resolved": resolved, "figures": bool(figures)}), sort_keys=True,
                      separators=(",", ":"), ensure_ascii=True)  # fmt: skip
    return hashlib.sha256(text.encode()).hexdigest()


def _own_entry(name: str, parts: Sequence[str]) -> bool:
    """Whether ``name`` in an output folder is a file or folder a run of these parts writes."""
    if name.startswith("."):
        if name.startswith(".dcgame-probe-"):
            return True
        if name.endswith(REMOVING_SUFFIX):
            return _own_entry(name[1 : -len(REMOVING_SUFFIX)], parts)
        if name.endswith(".tmp") and name.count(".") >= 3:  # .NAME.RANDOM.tmp of io.atomic_open
            return _own_entry(name[1:-4].rsplit(".", 1)[0], parts)
        return False
    if name in (MANIFEST, ERROR_LOG, "precheck.csv", "precheck.parquet"):
        return True
    return any(name.startswith((f"{part}_", f"figure_{part}.")) for part in parts)


def _is_campaign(path: Path) -> bool:
    return path.name.endswith(CAMPAIGN_SUFFIX) and (path / "campaign.json").is_file()


def _remove_tree(path: Path) -> None:
    """Remove a folder so that an interruption leaves either the folder or nothing under its name:
    rename it to ``.NAME.removing`` first (atomic), then delete that."""
    import shutil

    trash = path if path.name.endswith(REMOVING_SUFFIX) else path.with_name(f".{path.name}{REMOVING_SUFFIX}")
    if trash != path:
        if os.path.lexists(trash):
            shutil.rmtree(trash)
        os.replace(path, trash)
    shutil.rmtree(trash)


def _sweep_leftovers(folder: Path, parts: Sequence[str], *, campaigns: bool) -> None:
    """Remove what an interrupted run of these parts may leave: temporary files, folders being
    removed, an empty error log, and (``campaigns``) the parts' campaign folders."""
    for entry in sorted(os.listdir(folder)):
        path = folder / entry
        if not _own_entry(entry, parts):
            continue
        if entry.endswith(REMOVING_SUFFIX) or (campaigns and entry.endswith(CAMPAIGN_SUFFIX)):
            if path.is_dir() and not path.is_symlink():
                _remove_tree(path)
        elif entry.startswith(".") and path.is_file():
            path.unlink()
        elif entry == ERROR_LOG and path.is_file() and path.stat().st_size == 0:
            path.unlink()


def check_output_folder(
    path: str | os.PathLike[str],
    *,
    parts: Sequence[str],
    run_id: str,
    overwrite: bool = False,
    option: str = "--out",
) -> str:
    """Decide what a run may do with its output folder, before any work; returns the state.

    - ``"new"``: the folder is missing or empty, or holds only files this run writes (an earlier,
      unfinished run of it); temporary leftovers of an interrupted run are removed;
    - ``"complete"``: it holds this very run, finished (``manifest.json`` with the same
      :func:`run_fingerprint`, and every file it lists); the caller says so and does nothing
      (leftovers of an interrupted clean-up are removed). When a listed file is missing, the
      manifest is removed and the run starts again (``"new"``);
    - refused (:class:`DcgameError`, one line naming the folder): it holds a different finished
      run, a dcgame campaign of other parts, or other files, unless ``overwrite``.

    With ``overwrite`` the previous run is discarded first: its ``manifest.json`` (first), the
    files that manifest lists, and the campaign folders of these parts; no other file is removed.
    """
    folder = Path(path)
    shown = repr(str(folder))
    try:
        entries = sorted(os.listdir(folder))
    except (FileNotFoundError, NotADirectoryError):
        return "new"  # prepare_output_dir creates it, or says what is in the way
    except OSError as exc:
        raise DcgameError(f"{option}: cannot read folder {shown} ({exc.strerror})") from None
    if MANIFEST in entries:
        try:
            stored = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            stored = None
        stored = stored if isinstance(stored, dict) else {}
        if stored.get("run_fingerprint") == run_id and not overwrite:
            listed = stored.get("files")
            listed = (
                [n for n in listed if isinstance(n, str) and n != MANIFEST]
                if isinstance(listed, list)
                else []
            )
            if all((folder / name).is_file() for name in listed):
                _sweep_leftovers(folder, parts, campaigns=True)
                return "complete"
            (folder / MANIFEST).unlink()  # this run, but a file it lists is gone: run it again
            replace_stored = False
        else:
            replace_stored = True
        if replace_stored and not overwrite:
            command = stored.get("command")
            what = " ".join(map(str, command)) if isinstance(command, list) else "not this run"
            raise DcgameError(f"{option}: {shown} holds a different finished run ({MANIFEST}: {what}); use "
                              f"another folder, or --overwrite to replace it")  # fmt: skip
        if replace_stored:
            (folder / MANIFEST).unlink()  # first: the folder no longer claims to hold a complete run
        listed = stored.get("files") if replace_stored else []
        for name in listed if isinstance(listed, list) else []:
            if isinstance(name, str) and name and os.sep not in name and not name.startswith("."):
                with contextlib.suppress(FileNotFoundError, IsADirectoryError):
                    (folder / name).unlink()
    foreign = [e for e in entries if e != MANIFEST and not _own_entry(e, parts)]
    if foreign and not overwrite:
        other = next((e for e in foreign if _is_campaign(folder / e)), None)
        if other is not None:
            raise DcgameError(f"{option}: {shown} holds an unfinished run of other parts ({other}/); use "
                              f"another folder, or --overwrite to write this run beside it")  # fmt: skip
        raise DcgameError(
            f"{option}: {shown} is not empty and holds no run of this study ({len(foreign)} other "
            f"entries, e.g. {foreign[0]!r}); use a new or empty folder, or --overwrite to write into it"
        )
    _sweep_leftovers(folder, parts, campaigns=overwrite)
    return "new"


def finish_output_folder(folder: Path, parts: Sequence[str]) -> None:
    """The clean-up after ``manifest.json`` is written: each part's campaign folder is renamed
    to ``.<part>_campaign.removing`` and deleted, then temporary leftovers and an empty error log
    go. Safe to interrupt anywhere: the folder holds a complete run from the manifest on, and a
    rerun of the same command says so and finishes this clean-up."""
    _sweep_leftovers(folder, parts, campaigns=True)


def internal_error_line(exc: BaseException, log: Path | None) -> str:
    """The one stderr line of an unexpected exception."""
    what = str(exc).splitlines()[0] if str(exc).strip() else ""
    summary = f"{type(exc).__name__}: {what}" if what else type(exc).__name__
    if len(summary) > 200:
        summary = summary[:197] + "..."
    where = f"details in {log}" if log is not None else "no log could be written"
    return f"internal error: {summary} — please report, {where}"
