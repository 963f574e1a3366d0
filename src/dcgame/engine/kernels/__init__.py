"""Compiled building blocks: the driver loop, lane helpers, lane algebra and scalar dense algebra.

``driver``, ``lane_algebra`` and the helpers of ``lanes`` are source templates pasted into each
generated kernel module by :mod:`dcgame.engine.compose`; ``dense`` is an ordinary jitted module,
and ``fallback`` compiles its doubling fallback into C callables that the kernels call by symbol.
"""
