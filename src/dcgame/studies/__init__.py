"""Compatibility aliases of 0.1: the studies now live in :mod:`dcgame.experiment`.

Kept only until the branches written against 0.1 are merged; new code imports
:mod:`dcgame.experiment` (``spec``, ``runner``, ``tables``, ``presets``).
"""

from ..experiment.presets import part1_sweep, part2_sweep, reproduce_tables
from ..experiment.runner import run_sweep
from ..experiment.spec import Scenario, Sweep
from ..experiment.tables import SweepResult

__all__ = ["Scenario", "Sweep", "SweepResult", "run_sweep", "part1_sweep", "part2_sweep", "reproduce_tables"]
