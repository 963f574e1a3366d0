"""Python's cyclic garbage collector paused while numba compiles.

numba's compilation allocates about a million Python objects (IR nodes, type records, LLVM
wrappers) and keeps most of them alive until it ends. Each time enough objects have been
allocated, the collector traverses every tracked object of the generation it collects; while a
kernel compiles, its full collections walk that whole growing heap again and again. Measured on
the paper's 16-lane exact kernel, cold (docs/engine.md): about 3 s of a 25–30 s compile, for
cycles that are nearly all still alive. Pausing it changes no number: the collector only frees
unreachable cycles, later instead of during the compile, at the cost of a higher peak memory
while compiling (about 130 MB for that kernel).
"""

from __future__ import annotations

import contextlib
import gc
import threading
from collections.abc import Iterator

__all__ = ["collector_paused"]

_LOCK = threading.Lock()
_PAUSES = 0
_WAS_ENABLED = False


@contextlib.contextmanager
def collector_paused() -> Iterator[None]:
    """Disable the cyclic collector inside the block (nested or from several threads at once: it
    resumes when the last block ends, and only if it was enabled when the first began)."""
    global _PAUSES, _WAS_ENABLED
    with _LOCK:
        if _PAUSES == 0:
            _WAS_ENABLED = gc.isenabled()
            gc.disable()
        _PAUSES += 1
    try:
        yield
    finally:
        with _LOCK:
            _PAUSES -= 1
            if _PAUSES == 0 and _WAS_ENABLED:
                gc.enable()
