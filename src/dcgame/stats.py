"""Compatibility alias of 0.1 (see :mod:`dcgame.experiment.stats`)."""

from .experiment.stats import *  # noqa: F403
from .experiment.stats import __all__  # noqa: F401
