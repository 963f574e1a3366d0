"""Compile handling in one place: where compiled code lives, what a compile is announced to cost,
what this installation measured, and compiling ahead of use (``dcgame compile``).

Where: one cache folder per user, :func:`cache_root` — ``$DCGAME_CACHE_DIR`` if set, else
``platformdirs.user_cache_dir("dcgame")`` (``~/.cache/dcgame`` on Linux), else a folder in the
temporary directory — never the installed package. It holds

    kernels/                the generated kernel and lane-library modules (:mod:`.compose`),
                            and numba's cache of them in kernels/__pycache__
    kernels/index/          the kernel index: inputs digest → generated module name
    kernels/compile_scale   this installation's compile speed against the reference times
    numba/<installation>/   numba's cache of the package's own jitted functions (the dense
                            algebra, the doubling fallback's C callables), one folder per
                            installation (numba keys them by the source files' time stamps)

numba caches a function beside its source file when that folder is writable (else in its own
user-wide folder). :func:`install_cache_locator` (run on import, before any of the package's
jitted functions is decorated) adds a numba cache locator that sends the package's functions and
the generated modules to the folders above, so nothing is written into site-packages and one
environment variable moves everything (a test run, CI, a read-only home).

What a compile costs: :data:`COMPILE_SECONDS` (one kernel) and :data:`CALLABLES_SECONDS` (the C
callables every exact kernel calls by symbol, once per installation and lane width), scaled by
what the last timed compile on this installation measured (:func:`compile_scale`,
:func:`record_compile`). The runner's notices (:func:`compile_notice_seconds`,
:func:`compile_notice`) and ``dcgame run --check`` (``Study.compile_estimate``) read them.

Compiling ahead of use: :func:`compile_installation` compiles the callables and the kernels of
given component combinations in both layouts, by stage, each stage announced with its estimate and
timed (``dcgame compile``).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ..errors import DcgameError

__all__ = [
    "CACHE_ENV",
    "cache_root",
    "kernel_directory",
    "numba_cache_directory",
    "install_cache_locator",
    "COMPILE_SECONDS",
    "CALLABLES_SECONDS",
    "compile_seconds",
    "load_factor",
    "measured_load_factor",
    "cpu_share",
    "compile_scale",
    "record_compile",
    "callables_ready",
    "compile_estimate",
    "compile_notice_seconds",
    "compile_notice",
    "kernel_weight",
    "compile_installation",
]

# The environment variable that moves the whole cache (kernels, index, numba's caches).
CACHE_ENV = "DCGAME_CACHE_DIR"

_PACKAGE = Path(__file__).resolve().parent.parent  # .../dcgame
# Generated modules (compose, lane_library) are named so; their numba cache stays beside them.
_GENERATED_PREFIXES = ("dcgame_kernel_", "dcgame_lanes_")


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(folder, os.W_OK)


def cache_root() -> Path:
    """The user's dcgame cache folder: ``$DCGAME_CACHE_DIR``, else
    ``platformdirs.user_cache_dir("dcgame")``, else ``<tmp>/dcgame-<user id>`` (the first that is
    writable). Read at every call, so a changed environment variable takes effect at once."""
    candidates: list[Path] = []
    if os.environ.get(CACHE_ENV):
        candidates.append(Path(os.environ[CACHE_ENV]).expanduser())
    try:
        import platformdirs

        candidates.append(Path(platformdirs.user_cache_dir("dcgame", appauthor=False)))
    except ImportError:  # pragma: no cover - a dependency; the XDG default stands in
        candidates.append(Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "dcgame")
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    candidates.append(Path(tempfile.gettempdir()) / f"dcgame-{uid}")
    for candidate in candidates:
        if _writable(candidate):
            return candidate
    raise DcgameError(f"kernel cache: no writable folder (set {CACHE_ENV} to one)")


def kernel_directory() -> Path:
    """Where generated kernel modules, the kernel index and numba's cache of them live:
    ``cache_root() / "kernels"``."""
    folder = cache_root() / "kernels"
    if not _writable(folder):
        raise DcgameError(f"kernel cache: {folder} is not writable (set {CACHE_ENV} to another folder)")
    return folder


def numba_cache_directory() -> Path:
    """Where numba caches this installation's own jitted functions: ``cache_root() / "numba" /
    <digest of the package's path>``. numba keys such a cache by its source file's time stamp, so
    two installations (two checkouts, two environments) sharing one folder would each find the
    other's stamp and compile again; a folder per installation keeps both warm."""
    digest = hashlib.sha256(str(_PACKAGE).encode()).hexdigest()[:12]
    return cache_root() / "numba" / digest


# ---- numba's cache locations -------------------------------------------------------------------

_LOCATOR_INSTALLED = False


def install_cache_locator() -> None:
    """Put the package's numba caches in :func:`cache_root` (idempotent): a cache locator, tried
    before numba's own, for functions defined in the package's files (cached under
    ``numba/<path in the package>``) and in the generated modules (cached in ``__pycache__``
    beside them, wherever ``NUMBA_CACHE_DIR`` points). Other functions are left to numba."""
    global _LOCATOR_INSTALLED
    if _LOCATOR_INSTALLED:
        return
    from numba.core import caching

    classes = caching.CacheImpl._locator_classes
    if _locator_class() not in classes:
        classes.insert(0, _locator_class())
    _LOCATOR_INSTALLED = True


_LOCATOR: type | None = None


def _locator_class() -> type:
    global _LOCATOR
    if _LOCATOR is not None:
        return _LOCATOR
    from numba.core import caching

    class DcgameCacheLocator(caching._SourceFileBackedLocatorMixin, caching._CacheLocator):
        """numba cache locator of dcgame's functions (:func:`install_cache_locator`)."""

        def __init__(self, py_func: Any, py_file: str, cache_path: str) -> None:
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            self._cache_path = cache_path

        def get_cache_path(self) -> str:
            return self._cache_path

        @classmethod
        def from_function(cls, py_func: Any, py_file: str) -> Any:
            if not os.path.exists(py_file):
                return None
            path = Path(py_file).resolve()
            if path.name.startswith(_GENERATED_PREFIXES):
                cache_path = path.parent / "__pycache__"
            else:
                try:
                    relative = path.parent.relative_to(_PACKAGE)
                except ValueError:
                    return None  # not dcgame's: numba's own locators decide
                try:
                    cache_path = numba_cache_directory() / relative
                except DcgameError:
                    return None
            self = cls(py_func, str(path), str(cache_path))
            try:
                self.ensure_cache_path()
            except OSError:
                return None
            return self

    _LOCATOR = DcgameCacheLocator
    return _LOCATOR


# ---- what a compile costs ----------------------------------------------------------------------

# Rough first-compilation times (s) on the 2-core reference machine, for announcements. A kernel
# (its entry point and callees): the paper's 16-lane exact kernel took about 16 CPU-s on idle cores
# on 2026-12-23, more on slower machines. Once per installation and lane width, the C callables
# every exact kernel calls by symbol (the doubling fallback and the lane library): about 13 CPU-s.
# One cold kernel on a new installation compiled in one process took 31-35 s of wall time in all,
# 20-23 s with a compile helper; up to twice that under load. The 1-lane kernel compiles in about
# 0.8 of the 16-lane one's time (6.7 against 8.5 CPU-s on 2026-12-24).
COMPILE_SECONDS = {1: 16.0, 16: 20.0}
CALLABLES_SECONDS = 15.0

# The reference times scaled by what this installation measured (compile_scale): the first compile
# teaches the notices of later ones this machine's speed. Clamped, so that one compile on a loaded
# machine cannot make the notices absurd.
COMPILE_SCALE_RANGE = (0.25, 4.0)
# A compile shorter than this was not measured as one (a kernel loaded from the cache, a test).
MIN_MEASURED_COMPILE_S = 1.0


def usable_cores() -> int:
    """The CPUs this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


# How long measured_load_factor spins to measure this process's share of a core.
SHARE_SAMPLE_S = 0.1


def cpu_share(sample_s: float = SHARE_SAMPLE_S) -> float:
    """The share of one core this process gets now: CPU time over wall time of a busy loop of
    ``sample_s`` seconds (1.0 on an idle core; on a machine with more runnable processes than
    cores, about cores / runnable)."""
    wall0, cpu0 = time.perf_counter(), time.thread_time()
    x = 0
    while time.perf_counter() - wall0 < sample_s:
        for _ in range(1000):
            x += 1
    wall = time.perf_counter() - wall0
    return min(1.0, max(1e-3, (time.thread_time() - cpu0) / wall)) if wall > 0 else 1.0


def measured_load_factor(processes: int = 1, share: float | None = None) -> float:
    """How much longer than on idle cores ``processes`` compiling processes take on this machine
    now. numba compiles on one thread. This process's share s of a core (:func:`cpu_share`,
    measured now: the 1-minute load average lags a shared machine's load by a minute) says how many
    runnable processes the cores carry: about cores / s, so ``others`` = cores / s − 1 besides this
    one (0 when s = 1), and each of ``processes`` compiling processes gets cores / (others +
    processes) of a core, at most one: the factor is max(1, (others + processes) / cores)."""
    cores = usable_cores()
    share = cpu_share() if share is None else share
    others = max(0.0, cores / share - 1.0) if share < 0.95 else 0.0
    return max(1.0, (others + max(1, processes)) / cores)


def load_factor(processes: int = 1) -> float:
    """The factor the notices apply for the machine's current load (:func:`measured_load_factor`;
    the test suite replaces this with 1.0 where it compares announced times)."""
    return measured_load_factor(processes)


def compile_seconds(lanes: int, *, callables: bool = True) -> float:
    """The announced first-compilation time of one ``lanes``-wide kernel (the largest estimate for
    a width without one of its own), with the C callables it calls by symbol if ``callables``:
    :data:`COMPILE_SECONDS` and :data:`CALLABLES_SECONDS` times :func:`compile_scale`."""
    kernel = COMPILE_SECONDS.get(lanes, max(COMPILE_SECONDS.values()))
    return (kernel + (CALLABLES_SECONDS if callables else 0.0)) * compile_scale()


def _scale_file() -> Path:
    return kernel_directory() / "compile_scale"


def compile_scale() -> float:
    """This installation's compile time relative to the reference times: measured over announced
    at the last compile it timed (:func:`record_compile`), 1.0 before any (or if the record is
    unreadable), within :data:`COMPILE_SCALE_RANGE`."""
    try:
        scale = float(_scale_file().read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError, DcgameError):
        return 1.0
    low, high = COMPILE_SCALE_RANGE
    return min(max(scale, low), high) if scale == scale else 1.0  # NaN: no record


def record_compile(announced_s: float, measured_s: float) -> float | None:
    """Teach the notices this machine's speed after a cold compile that was announced as taking
    ``announced_s`` (scaled by :func:`compile_scale` already) and took ``measured_s`` of wall time:
    the new scale is the old one times measured / announced. A compile shorter than
    :data:`MIN_MEASURED_COMPILE_S` is not recorded. Returns the scale written, or None."""
    if not (announced_s > 0 and measured_s >= MIN_MEASURED_COMPILE_S):
        return None
    from .compose import _write_atomic

    low, high = COMPILE_SCALE_RANGE
    scale = min(max(compile_scale() * measured_s / announced_s, low), high)
    try:
        _write_atomic(_scale_file(), f"{scale:.4f}\n")  # unwritable: the notices stay as they were
    except DcgameError:
        pass
    return scale


def callables_ready(lanes: int) -> bool:
    """Whether the C callables exact kernels of width ``lanes`` call by symbol (the doubling
    fallback, the lane library) need no compiling: bound in this process or cached on disk."""
    from .kernels import fallback, lane_library

    return fallback.registered_or_cached() and lane_library.registered_or_cached(lanes)


# ---- announcements -----------------------------------------------------------------------------


def compile_estimate(kernel: str) -> float:
    """Rough cold compile time in seconds of one kernel of the ``kernel`` layout ("scalar" or
    "lanes") in one process (:func:`compile_seconds`), with the C callables exact kernels call by
    symbol while they are not compiled yet."""
    from .kernels.lanes import LANE_WIDTHS

    lanes = LANE_WIDTHS.get(kernel, LANE_WIDTHS["lanes"])
    return compile_seconds(lanes, callables=not callables_ready(lanes)) * load_factor()


# A kernel with the gain table (GainTableLQR: no DARE in the step) compiles in about this share of
# an exact one's time: 16.1 against 27.5 CPU-s (16 lanes), 59-65 against 127-137 s of wall time at
# a load of 6-11 (1 lane), 2026-12-25 (benchmarks/results/bench_dispatch.md, bench_compile_estimate.md).
GAIN_TABLE_KERNEL_SHARE = 0.55


def kernel_weight(components: Sequence[Any]) -> float:
    """The compile time of the kernel of ``components`` in units of an exact kernel's
    (:data:`COMPILE_SECONDS`): :data:`GAIN_TABLE_KERNEL_SHARE` for the gain-table control law, 1
    otherwise."""
    from ..components.control import GainTableLQR

    return GAIN_TABLE_KERNEL_SHARE if isinstance(components[2], GainTableLQR) else 1.0


def compile_notice_seconds(kernel: str, kernels: int, weight: float | None = None) -> float:
    """The wall time :func:`compile_notice` announces for ``kernels`` cold kernels of layout ``kernel``.

    It follows how the runner's warm-up shares the work (docs/engine.md): K seconds per kernel
    and, while they are not compiled, S seconds for the C callables exact kernels call by symbol
    (:func:`compile_seconds`, scaled by what this installation measured). In one process that is
    S + k·K; with helpers, P processes share it, but never less than one kernel:
    max(K, (S + k·K) / P), where P counts this process and the helpers that have work. One kernel
    with the callables compiled is compiled here, alone: K. ``weight``: the kernels in units of an
    exact kernel (:func:`kernel_weight` summed; a gain-table kernel compiles in about half the
    time), used for k·K (and K the mean kernel) in place of their count. Times the machine's current
    :func:`load_factor` for P processes (a busy machine compiles slower; the record of
    :func:`record_compile` is then of this machine's speed, not of its load).
    """
    from .background import helpers_allowed
    from .kernels.lanes import LANE_WIDTHS

    lanes = LANE_WIDTHS.get(kernel, LANE_WIDTHS["lanes"])
    count = max(1, kernels)
    # The kernels in units of an exact kernel (kernel_weight, summed): default one each.
    units = count if weight is None or weight <= 0 else weight
    per_kernel = compile_seconds(lanes, callables=False)
    shared = 0.0 if callables_ready(lanes) else compile_seconds(lanes) - per_kernel
    work = shared + units * per_kernel
    processes = min(1 + helpers_allowed(), count + (1 if shared else 0))
    seconds = work if processes <= 1 else max(per_kernel * units / count, work / processes)
    return seconds * load_factor(max(1, processes))


def compile_notice(kernel: str, kernels: int, weight: float | None = None) -> str:
    """The one-line notice before compiling ``kernels`` cold kernels of layout ``kernel``, with the
    time of :func:`compile_notice_seconds`."""
    from .background import helpers_allowed

    seconds = compile_notice_seconds(kernel, kernels, weight)
    if kernels <= 1:
        return f"compiling kernels, once per installation: ~{seconds:.0f} s"
    on = min(kernels, 1 + helpers_allowed())
    return (f"compiling kernels, once per installation: ~{seconds:.0f} s "
            f"({kernels} kernels on {on} process{'es' if on > 1 else ''})")  # fmt: skip


# ---- compiling ahead of use (dcgame compile) ---------------------------------------------------


def compile_installation(
    combinations: Sequence[tuple[str, Any]],
    layouts: Sequence[str] = ("scalar", "lanes"),
    *,
    say: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """Compile, by stage, what ``combinations`` need in each of ``layouts``: first the C callables
    of each lane width (the doubling fallback, the lane library), then each combination's kernel.

    ``combinations``: (label, sweep) pairs, each sweep's component combinations compiled by the
    runner's warm-up (:func:`dcgame.experiment.runner.warm_up`, with its compile helpers). Each
    stage is announced through ``say`` with its estimate before it starts and its measured time
    after. Returns one record per stage: ``stage``, ``layout``, ``estimate_s``, ``seconds``,
    ``cold`` (whether it compiled anything).
    """
    import dataclasses

    from ..experiment import runner
    from .kernels import fallback, lane_library
    from .kernels.lanes import LANE_WIDTHS

    say = say or (lambda line: None)
    records: list[dict[str, Any]] = []
    for layout in layouts:
        lanes = LANE_WIDTHS[layout]
        cold = not callables_ready(lanes)
        estimate = CALLABLES_SECONDS * compile_scale() * load_factor() if cold else 0.0
        if cold:
            say(f"[{layout}] compiling the C callables (lane algebra, doubling fallback): ~{estimate:.0f} s")
        begin = time.perf_counter()
        fallback.register()
        lane_library.register(lanes)
        seconds = time.perf_counter() - begin
        records.append({"stage": "callables", "layout": layout, "estimate_s": estimate, "seconds": seconds,
                        "cold": cold})  # fmt: skip
        if cold:
            say(f"[{layout}] C callables compiled in {seconds:.1f} s")
        for label, sweep in combinations:
            sweep = dataclasses.replace(sweep, kernel=layout)
            estimate, kernels, _ = runner.study_compile_estimate(sweep)
            if kernels:
                say(f"[{layout}] compiling {label} ({kernels} kernel{'s' if kernels > 1 else ''}): "
                    f"~{estimate:.0f} s")  # fmt: skip
            begin = time.perf_counter()
            was_cold = runner.warm_up(sweep)
            seconds = time.perf_counter() - begin
            records.append({"stage": label, "layout": layout, "estimate_s": estimate, "seconds": seconds,
                            "cold": bool(kernels) or was_cold})  # fmt: skip
            if kernels:
                say(f"[{layout}] {label} compiled in {seconds:.1f} s")
    return records
