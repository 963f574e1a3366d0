"""Compatibility alias of 0.1 (see :mod:`dcgame.experiment.toml` and :mod:`dcgame.experiment.spec`)."""

from .experiment.spec import ObserverConfig, OutputConfig, PartConfig, ScenarioConfig, StudyConfig  # noqa: F401
from .experiment.toml import *  # noqa: F403
from .experiment.toml import __all__  # noqa: F401
