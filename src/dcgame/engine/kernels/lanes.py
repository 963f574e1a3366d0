"""Lane-vector helpers of width L, generated as source for the composed kernel.

A group of L trajectories is advanced together; every per-trajectory quantity carries a trailing
lane axis (x[n, L], P[n, n, L], …). The helpers below load a lane vector as a tuple of L scalars
before anything is stored, so LLVM's SLP vectoriser can pack each elementwise operation into one
SIMD instruction without proving that arrays do not alias. They are elementwise IEEE operations
only (no reassociation, no fused multiply-add), so each lane computes exactly what a lone
trajectory computes, whatever L is. L = 16 is the "lanes" layout: four AVX2 registers or two
AVX-512 registers per lane vector, which keeps more independent operations in flight than L = 8
(measured on the 2-core AVX2 machine, docs/engine.md: 1.05-1.33x the rate of L = 8, bit-identical,
about 12 % longer to compile); L = 1 is the scalar layout. Both layouts are generated from the same
code.

:func:`helpers_source` writes the definitions for one L; :mod:`dcgame.engine.compose` pastes
them, with the lane algebra, the components' compiled functions and the driver, into one module.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator

__all__ = ["HELPERS", "helper_source", "helpers_source", "LANE_WIDTHS", "SLP_LOCK", "slp_vectorizer"]

# The lane widths the engine generates: "scalar" and "lanes" kernels. 32 lanes do not compile:
# numba 0.68 rejects the tuple literals of the helpers (list_to_tuple op-code).
LANE_WIDTHS = {"scalar": 1, "lanes": 16}

# name: (arguments, element expression with {i} for the lane, docstring). Each returns a tuple.
HELPERS: dict[str, tuple[str, str, str]] = {
    "_ld": ("a, i, j", "a[i, j, {i}]", "Lanes a[i, j, :] as a tuple."),
    "_ld1": ("a, i", "a[i, {i}]", "Lanes a[i, :] of a 2-d lane array as a tuple."),
    "_vabs": ("x", "abs(x[{i}])", "|x| per lane."),
    "_vmul": ("x, y", "x[{i}] * y[{i}]", "x·y per lane."),
    "_vdiv": ("x, y", "x[{i}] / y[{i}]", "x/y per lane."),
    "_vrecip": ("x", "1.0 / x[{i}]", "1/x per lane."),
    "_vadd": ("x, y", "x[{i}] + y[{i}]", "x + y per lane."),
    "_vsub": ("x, y", "x[{i}] - y[{i}]", "x − y per lane."),
    "_vsubmul": ("s, x, y", "s[{i}] - x[{i}] * y[{i}]", "s − x·y per lane (multiply, then subtract)."),
    "_vaddmul": ("s, x, y", "s[{i}] + x[{i}] * y[{i}]", "s + x·y per lane (multiply, then add)."),
    "_vaddcm": ("s, c, x", "s[{i}] + c * x[{i}]", "s + c·x per lane, c a scalar."),
    "_vaddc": ("x, c", "x[{i}] + c", "x + c per lane, c a scalar."),
    "_vcsubhalf": ("c, x", "c - 0.5 * x[{i}]", "c − 0.5·x per lane, c a scalar."),
    "_vnegprod": ("x, y", "-(x[{i}] * y[{i}])", "−(x·y) per lane."),
    "_vnegprod2": (
        "x1, y1, x2, y2",
        "-(x1[{i}] * y1[{i}] + x2[{i}] * y2[{i}])",
        "−(x1·y1 + x2·y2) per lane.",
    ),
    "_vaddwsq": ("s, w, d", "s[{i}] + w * d[{i}] * d[{i}]", "s + (w·d)·d per lane."),
    # o − (f·p where f ≠ 0, else +0) equals o exactly where f = 0 (x − (+0) = x for every x, −0
    # included), so it is the scalar elimination's skip of zero multipliers. Written as a select
    # of o instead, LLVM stores it as a masked store (vmaskmovpd), which is slow on the AMD cores
    # this project runs on (docs/engine.md, "The Stein LU").
    "_velim": (
        "o, f, p",
        "o[{i}] - (f[{i}] * p[{i}] if f[{i}] != 0.0 else 0.0)",
        "o − f·p where f ≠ 0, else o, per lane (elimination skips zero multipliers).",
    ),
    "_vgt": ("x, y", "x[{i}] > y[{i}]", "x > y per lane."),
    "_vand": ("x, y", "x[{i}] and y[{i}]", "x and y per lane (booleans)."),
    "_vsqrt": ("x", "math.sqrt(x[{i}])", "√x per lane (correctly rounded, as the scalar sqrt)."),
    "_vsel": ("m, x, y", "x[{i}] if m[{i}] else y[{i}]", "x where m, else y, per lane."),
    "_vseli": ("m, r, y", "r if m[{i}] else y[{i}]", "r where m, else y, per lane (integers)."),
    "_vfill": ("r", "r", "The scalar r in every lane."),
    "_vfilli": ("r", "r", "The integer r in every lane."),
    "_gather_row": ("w, z, kb, a", "w[z[{i}], kb, a]", "(w[z[l], kb, a])_l: each lane's own noise row."),
    "_vaddgm": (
        "s, C, mode, a, j, x",
        "s[{i}] + C[mode[{i}], a, j] * x[{i}]",
        "s + C[mode[l], a, j]·x[l] per lane: each lane's own mode matrix.",
    ),
}


def helper_source(name: str, lanes: int) -> str:
    """Python source of the helper ``name`` of :data:`HELPERS` at width ``lanes`` (undecorated)."""
    args, element, doc = HELPERS[name]
    items = ", ".join(element.format(i=i) for i in range(lanes))
    return f'def {name}({args}):\n    """{doc}"""\n    return ({items},)\n'


def helpers_source(lanes: int) -> str:
    """Python source defining ``LANES``, every helper of :data:`HELPERS` and the three stores for
    width ``lanes`` (undecorated; the composer jit-compiles them)."""
    if lanes < 1:
        raise ValueError(f"lanes: expected a positive integer, got {lanes}")
    out = [f"LANES = {lanes}\n"]
    out.extend(helper_source(name, lanes) for name in HELPERS)
    stores = "\n".join(f"    a[i, j, {i}] = v[{i}]" for i in range(lanes))
    out.append(f'def _st(a, i, j, v):\n    """Store the lane tuple v into a[i, j, :]."""\n{stores}\n')
    stores1 = "\n".join(f"    a[i, {i}] = v[{i}]" for i in range(lanes))
    out.append(f'def _st1(a, i, v):\n    """Store the lane tuple v into a[i, :]."""\n{stores1}\n')
    stores0 = "\n".join(f"    a[{i}] = v[{i}]" for i in range(lanes))
    out.append(f'def _st0(a, v):\n    """Store the lane tuple v into the lane array a[:]."""\n{stores0}\n')
    return "\n\n".join(out)


# Held while numba's SLP flag is set for a lane compile (the flag is process-wide).
SLP_LOCK = threading.RLock()


@contextlib.contextmanager
def slp_vectorizer(lanes: int) -> Iterator[None]:
    """numba's SLP flag on while lane code of width ``lanes`` > 1 is compiled or loaded, under
    :data:`SLP_LOCK` (numba leaves the flag off by default; it packs the lane tuples into SIMD
    instructions and, without reassociation or contraction, cannot change a result). The flag is
    read when the code is optimised and numba's cache key does not include it, so every process
    must compile lane code with it on."""
    import numba

    with SLP_LOCK:
        previous = numba.config.SLP_VECTORIZE
        numba.config.SLP_VECTORIZE = 1 if lanes > 1 else previous
        try:
            yield
        finally:
            numba.config.SLP_VECTORIZE = previous
