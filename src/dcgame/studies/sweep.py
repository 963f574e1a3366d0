"""Compatibility alias of 0.1 (see :mod:`dcgame.experiment.spec` and :mod:`dcgame.experiment.runner`)."""

from ..experiment.runner import run_sweep
from ..experiment.spec import Scenario, Sweep
from ..experiment.tables import SweepResult, tabulate

__all__ = ["Scenario", "Sweep", "SweepResult", "run_sweep", "tabulate"]
