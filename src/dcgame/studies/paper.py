"""Compatibility alias of 0.1 (see :mod:`dcgame.experiment.presets` and :mod:`dcgame.experiment.tables`)."""

from ..experiment.presets import *  # noqa: F403
from ..experiment.presets import __all__ as _presets
from ..experiment.tables import *  # noqa: F403
from ..experiment.tables import __all__ as _tables

__all__ = [*_presets, *_tables]
