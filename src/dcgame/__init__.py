"""dcgame: detection–control games under hidden modes.

A switched linear-Gaussian plant with a hidden mode, a bank of mode-conditioned observers, a
tempered Bayesian detector (π_k ∝ π_{k-1}·𝓛_k^β) and a belief-dependent LQR, simulated exactly
and in batch. See the README for the paper this implements.

The public API is :data:`__all__` (what ``dir(dcgame)`` lists): the plant
(:class:`SwitchedLinearModel`, :func:`paper_model`), studies (:class:`Study`, :class:`StudyResult`,
:func:`paper_study`), one trajectory (:func:`trajectory`), the schedules, the specification of a
sweep (:class:`Scenario`, :class:`Sweep`, :class:`DetectorConfig`), the runners
(:func:`run_sweep`, :func:`run_campaign`), the engine (:func:`simulate`) and :class:`DcgameError`.
Everything beyond the plant is imported on first use, so ``import dcgame`` (and the command line's
start-up) stays cheap; the documented subpackages (``dcgame.experiment``, ``dcgame.engine``, …)
are reachable as attributes the same way.
"""

from __future__ import annotations

from .errors import DcgameError
from .model import SwitchedLinearModel, paper_model


def _package_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("dcgame")
    except PackageNotFoundError:  # running from a source tree without installation
        return "0.0.0+unknown"


__version__ = _package_version()

# Public name -> the module that defines it (imported when the name is first asked for).
_LAZY = {
    "Study": "dcgame.experiment.api",
    "StudyResult": "dcgame.experiment.api",
    "trajectory": "dcgame.experiment.trajectory",
    "Trajectory": "dcgame.experiment.trajectory",
    "paper_study": "dcgame.experiment.presets",
    "Scenario": "dcgame.experiment.spec",
    "Sweep": "dcgame.experiment.spec",
    "run_sweep": "dcgame.experiment.runner",
    "run_campaign": "dcgame.experiment.runner",
    "simulate": "dcgame.engine",
    "DetectorConfig": "dcgame.detector",
    "FixedSchedule": "dcgame.schedules",
    "PeriodicSchedule": "dcgame.schedules",
    "SwitchTimesSchedule": "dcgame.schedules",
    "MarkovSchedule": "dcgame.schedules",
}

# The documented subpackages and modules, reachable as ``dcgame.<name>`` without an import.
_SUBMODULES = ("changedetection", "engine", "experiment", "plotting", "policies", "remedies", "schedules",
               "theory")  # fmt: skip

__all__ = ["DcgameError", "SwitchedLinearModel", "paper_model", *_LAZY, "__version__"]


def __getattr__(name: str):  # lazily: pandas, numba and the experiment layer only when asked for
    import importlib

    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value  # asked once
        return value
    if name in _SUBMODULES:
        return importlib.import_module(f"dcgame.{name}")
    raise AttributeError(f"module 'dcgame' has no attribute {name!r}")


def __dir__() -> list[str]:
    """The public API and the documented subpackages (what tab completion offers)."""
    return sorted({*__all__, *_SUBMODULES})
