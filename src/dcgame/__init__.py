"""dcgame: detection–control games under hidden modes.

A switched linear-Gaussian plant with a hidden mode, a bank of mode-conditioned observers, a
tempered Bayesian detector (π_k ∝ π_{k-1}·𝓛_k^β) and a belief-dependent LQR, simulated exactly
and in batch. See the README for the paper this implements.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from .errors import DcgameError
from .model import SwitchedLinearModel, paper_model

try:
    __version__ = version("dcgame")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

__all__ = ["DcgameError", "SwitchedLinearModel", "paper_model", "Study", "trajectory", "__version__"]


def __getattr__(name: str):  # lazily: pandas and the experiment layer only when asked for
    if name == "trajectory":
        from .experiment.trajectory import trajectory

        return trajectory
    if name == "Study":
        from .experiment.api import Study

        return Study
    raise AttributeError(f"module 'dcgame' has no attribute {name!r}")
