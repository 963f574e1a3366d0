"""Compatibility alias of 0.1 (see :mod:`dcgame.experiment.api`)."""

from .experiment.api import *  # noqa: F403
from .experiment.api import __all__  # noqa: F401
