"""Compatibility alias of 0.1 (see :mod:`dcgame.experiment.runner`)."""

from ..experiment.runner import *  # noqa: F403
from ..experiment.runner import __all__  # noqa: F401
