"""Studies: a general paired sweep and the paper's presets built on it."""

from .paper import part1_sweep, part2_sweep, reproduce_tables
from .sweep import Scenario, Sweep, SweepResult, run_sweep

__all__ = ["Scenario", "Sweep", "SweepResult", "run_sweep", "part1_sweep", "part2_sweep", "reproduce_tables"]
