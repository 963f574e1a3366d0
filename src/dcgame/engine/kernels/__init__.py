"""Compiled building blocks: the driver loop, lane helpers, lane algebra and scalar dense algebra.

``driver``, ``lane_algebra`` and the helpers of ``lanes`` are source templates pasted into each
generated kernel module by :mod:`dcgame.engine.compose`; ``dense`` is an ordinary jitted module.
Two sets of C callables are compiled once per installation and called by the kernels by symbol:
``fallback``'s doubling fallback, and ``lane_library``'s lane algebra (Newton iterate, gain, LU,
Cholesky test), one library per lane width.
"""

# numba caches the package's jitted functions (``dense``, ``fallback``) in the user's dcgame cache
# folder, not in the installed package (:mod:`dcgame.engine.compilation`): the locator is put in
# place before any module of this package decorates one.
from ..compilation import install_cache_locator

install_cache_locator()
