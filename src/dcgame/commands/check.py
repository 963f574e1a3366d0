"""``dcgame check MODULE:CLASS [MODULE:CLASS ...]``: a component's numpy and compiled paths agree.

Each ``MODULE:CLASS`` names a component class (``MODULE`` a module name importable from the current
folder or installed, or the path of a ``.py`` file, loaded as a plug-in; :mod:`dcgame.components.plugins`);
the classes run together, with their default parameters, one per kind, beside the default components
of the other kinds. On a few random plants (different numbers of modes, states, inputs and outputs,
each with a fixed and a switching schedule and two control weights), the step runs through the numpy
reference (whose read-only inputs are write-protected, so a write into one is named) and through every
compiled layout (``scalar``, ``lanes``); the largest difference of any result or trace, relative to its
scale, is printed per plant and path. Exit status 0 if it is within ``--tolerance`` (default 1e-10),
1 if not; 2 for a bad specification (a missing module or class, a class that is no component, two of
one kind, a contract violation).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import DcgameError

__all__ = ["add_parser", "run", "check_components", "random_plant", "random_batch", "largest_difference"]

# The random plants: (modes M, states n, inputs m, outputs p).
PLANT_SHAPES = ((2, 2, 1, 1), (2, 3, 1, 2), (3, 3, 2, 2))
DEFAULT_TOLERANCE = 1e-10
# simulate()'s keyword for a component of each kind.
_KEYWORDS = {"observer": "observer", "detector": "detector", "control": "control", "excitation": "excitation",
             "metric": "metrics"}  # fmt: skip


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``dcgame check``."""
    parser = subparsers.add_parser(
        "check",
        help="check a component: its numpy and compiled paths agree on random plants",
        description=(
            "Run components (MODULE:CLASS, MODULE a module name or a .py path; default parameters) on "
            "random plants through the numpy reference and every compiled layout, and print the largest "
            "difference. Exit 0 within --tolerance, 1 beyond it, 2 for a bad specification."
        ),
    )
    parser.add_argument(
        "components", nargs="+", metavar="MODULE:CLASS", help="the component classes to check"
    )
    most = len(PLANT_SHAPES)
    parser.add_argument("--plants", type=int, default=most, metavar="N",
                        help=f"random plants (1..{most}, default {most})")  # fmt: skip
    parser.add_argument("--horizon", type=int, default=120, metavar="T", help="steps per trajectory (120)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random plants and noise (0)")
    parser.add_argument("--tolerance", type=float, default=DEFAULT_TOLERANCE,
                        help=f"largest relative difference allowed ({DEFAULT_TOLERANCE:g})")  # fmt: skip
    return parser


def _component_class(spec: str) -> type:
    """The class ``MODULE:CLASS`` names (the module loaded as a plug-in)."""
    from ..components.kinds import StepComponent
    from ..components.plugins import load_plugin

    module_ref, sep, name = spec.rpartition(":")
    if not sep or not module_ref or not name.isidentifier():
        raise DcgameError(f"check {spec!r}: expected MODULE:CLASS (a module name or a .py path, and a class)")
    module = load_plugin(module_ref)
    cls = getattr(module, name, None)
    if cls is None:
        raise DcgameError(f"check {spec!r}: module {module.__name__!r} has no {name!r}")
    if not (isinstance(cls, type) and issubclass(cls, StepComponent) and cls.kind):
        raise DcgameError(
            f"check {spec!r}: {name} is not a step component (a subclass of a kind's base class)"
        )
    return cls


def random_plant(rng: np.random.Generator, shape: Sequence[int]) -> Any:
    """A random M-mode plant of ``shape`` (M, n, m, p): A_i of spectral radius in [0.7, 1.05]."""
    from ..model import SwitchedLinearModel

    M, n, m, p = shape
    A = []
    for _ in range(M):
        X = rng.normal(size=(n, n))
        A.append(X / max(abs(np.linalg.eigvals(X))) * rng.uniform(0.7, 1.05))
    return SwitchedLinearModel(
        A=np.array(A), B=rng.normal(size=(M, n, m)), C=rng.normal(size=(M, p, n)), W=0.01 * np.eye(n),
        V=0.01 * np.eye(p), likelihood_cov=np.broadcast_to(0.05 * np.eye(p), (M, p, p)).copy(),
        Q=np.broadcast_to(np.eye(n), (M, n, n)).copy(), x0=rng.normal(size=n),
    )  # fmt: skip


def random_batch(model: Any, horizon: int, seed: int) -> Any:
    """Four trajectories: a fixed and a switching schedule (θ_k = ⌊4k/T⌋ mod M) × R ∈ {0.5 I, 2 I},
    each schedule with its own noise (seeds ``seed``, ``seed + 1``)."""
    from ..engine import TrajectoryBatch
    from ..noise import noise_for_seeds

    T, M, m = int(horizon), model.n_modes, model.n_inputs
    switching = (np.arange(T) * 4 // T) % M
    seeds = (seed, seed + 1)
    w, v = noise_for_seeds(seeds, model.W, model.V, T)
    return TrajectoryBatch(
        schedules=np.stack([np.zeros(T, dtype=np.int64), switching.astype(np.int64)]),
        schedule_index=np.array([0, 0, 1, 1]), w=w, v=v, noise_index=np.array([0, 0, 1, 1]),
        R=np.array([r * np.eye(m) for r in (0.5, 2.0, 0.5, 2.0)]), beta=np.ones(4), seeds=seeds,
    )  # fmt: skip


def _fields(result: Any) -> dict[str, np.ndarray]:
    out = {name: getattr(result, name) for name in ("J_total", "E_pi", "E_K", "delays", "diverged_at")}
    out.update({f"traces.{k}": v for k, v in (result.traces or {}).items()})
    out.update({f"extra.{k}": v for k, v in (result.extra or {}).items() if isinstance(v, np.ndarray)})
    return out


def largest_difference(reference: Any, other: Any) -> tuple[float, str]:
    """(largest |a − b| / max(1, max |a|) over every result field and trace, the field holding it);
    NaN in one and not the other counts as infinite."""
    ours, theirs = _fields(reference), _fields(other)
    worst, where = 0.0, ""
    for name, a in ours.items():
        b = theirs.get(name)
        a = np.asarray(a, dtype=float)
        if b is None or np.shape(b) != a.shape:
            return float("inf"), f"{name} (missing or of another shape)"
        b = np.asarray(b, dtype=float)
        if not np.array_equal(np.isnan(a), np.isnan(b)):
            return float("inf"), f"{name} (NaN in one path only)"
        if a.size == 0:
            continue
        finite = ~np.isnan(a)
        scale = max(1.0, float(np.max(np.abs(a[finite]), initial=0.0)))
        diff = float(np.max(np.abs(a[finite] - b[finite]), initial=0.0)) / scale
        if diff > worst or not where:
            worst, where = diff, name
    return worst, where


def check_components(classes: Sequence[type], *, plants: int, horizon: int, seed: int,
                     report: Any = print) -> float:  # fmt: skip
    """Run ``classes`` (one per kind, default parameters) on ``plants`` random plants through the
    numpy path and every compiled layout; ``report`` receives one line per plant. Returns the
    largest relative difference (0.0 when there is no compiled form to compare)."""
    from ..engine import simulate

    components = {}
    for cls in classes:
        if cls.kind in components:
            raise DcgameError(
                f"check: two {cls.kind} components ({components[cls.kind].__name__}, {cls.__name__})"
            )
        components[cls.kind] = cls
    try:
        options = {_KEYWORDS[kind]: cls() for kind, cls in components.items()}
    except TypeError as exc:
        raise DcgameError(f"check: a component needs parameters without defaults ({exc})") from None
    compiled = all(cls.compiled_step is not None for cls in classes)
    rng = np.random.default_rng(seed)
    worst, ran = 0.0, 0
    for i, shape in enumerate(PLANT_SHAPES[:plants]):
        model = random_plant(rng, shape)
        batch = random_batch(model, horizon, seed + 2 * i)
        label = f"plant {i} (M={shape[0]}, n={shape[1]}, m={shape[2]}, p={shape[3]})"
        try:
            reference = simulate(model, batch, backend="numpy", traces=True, **options)
        except DcgameError as exc:
            if "read-only" in str(exc):
                raise
            report(f"{label}: skipped ({exc})")
            continue
        ran += 1
        if not compiled:
            report(f"{label}: numpy path ran; no compiled form to compare")
            continue
        parts = []
        for layout in ("scalar", "lanes"):
            result = simulate(model, batch, backend="numba", kernel=layout, traces=True, **options)
            diff, where = largest_difference(reference, result)
            worst = max(worst, diff)
            parts.append(f"{layout} {diff:.3g}" + (f" ({where})" if diff > 0 else ""))
        report(f"{label}: largest difference from numpy: " + ", ".join(parts))
    if not ran:
        raise DcgameError("check: no random plant fits these components (see the lines above)")
    return worst


def run(args: argparse.Namespace) -> int:
    """Entry point of ``dcgame check``: 0 within the tolerance, 1 beyond it (DcgameError: 2)."""
    if not 1 <= args.plants <= len(PLANT_SHAPES):
        raise DcgameError(f"--plants: expected 1..{len(PLANT_SHAPES)}, got {args.plants}")
    if args.horizon < 2:
        raise DcgameError(f"--horizon: expected at least 2 steps, got {args.horizon}")
    if not args.tolerance >= 0:
        raise DcgameError(f"--tolerance: expected a number >= 0, got {args.tolerance}")
    classes = [_component_class(spec) for spec in args.components]
    names = ", ".join(f"{c.kind} {c.name or c.__name__!r}" for c in classes)
    print(f"checking {names} on {args.plants} random plants, T = {args.horizon}")
    worst = check_components(classes, plants=args.plants, horizon=args.horizon, seed=args.seed)
    verdict = "within" if worst <= args.tolerance else "EXCEEDS"
    print(f"largest difference {worst:.3g}: {verdict} the tolerance {args.tolerance:g}")
    return 0 if worst <= args.tolerance else 1
