"""Compose a compiled kernel from step components: one generated module per combination.

numba caches a jitted function on disk only when its code is fixed by its source file: closures
over jitted functions and jitted functions passed as arguments are recompiled in every process
(their cache key includes a per-process identity; measured, see docs/engine.md). So the composer
writes, for each combination of component classes and lane width L, one plain module:

    lane helpers for L (:mod:`.kernels.lanes`) + the fallback shims (:mod:`.kernels.fallback`)
    + the lane library's shims (:mod:`.kernels.lane_library`) + the lane DARE driver and the
      gain-table evaluation (:mod:`.kernels.lane_algebra`)
    + each component's compiled functions (their source, by :func:`inspect.getsource`, folded
      on the component's compile-time constants, :meth:`StepComponent.compiled_constants`)
    + the driver (:mod:`.kernels.driver`) + hook bindings (``observer_step = kalman_bank_step`` …)

and jit-compiles its functions there, the entry point ``run_block`` with ``cache=True``. The
components' step code is pasted into the driver's source (:func:`.inline.inline_calls`; what
cannot be pasted numba inlines itself), and numba caches the result next to the generated file.
The doubling fallback of the lane DARE and the lane algebra it iterates (Newton iterate, gain, LU,
Cholesky test) are not linked in: they are compiled once per installation and called by symbol
(:mod:`.kernels.fallback`, :mod:`.kernels.lane_library`). The file name is a hash of the whole
source (and the numba version), so editing any component or the driver gives a new module instead
of a stale cache. Adding a component never edits the driver.

:func:`compile_status` tells whether a combination is already compiled on disk;
:func:`ensure_compiled` compiles (or loads) it before work, announcing the expected time.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import inspect
import os
import re
import sys
import tempfile
import textwrap
import threading
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

import numba

from ..components.kinds import StepComponent
from ..errors import DcgameError
from . import compilation
from . import free_names as free_names_module
from . import inline as inline_module
from .collector import collector_paused
from .compilation import (  # noqa: F401 - re-exported: compile handling lives in .compilation
    CALLABLES_SECONDS,
    COMPILE_SECONDS,
    callables_ready,
    compile_scale,
    compile_seconds,
    kernel_directory,
    record_compile,
)
from .free_names import freeze_free_names, global_literals
from .inline import fold_constants, hoist_block_invariants, inline_calls
from .kernels import driver, fallback, lane_algebra, lane_library
from .kernels import lanes as lanes_module
from .kernels.lanes import helpers_source

__all__ = [
    "HOOK_KINDS",
    "kernel_source",
    "kernel_module",
    "kernel_directory",
    "compile_status",
    "compile_seconds",
    "compile_scale",
    "record_compile",
    "callables_ready",
    "COMPILE_SECONDS",
    "CALLABLES_SECONDS",
]

# The driver's hook prefixes, in call order, and the component kind bound to each.
HOOK_KINDS = ("observer", "detector", "control", "excitation", "metric")

# What the lane algebra uses from the scalar dense algebra: constants, and the doubling fallback
# through the C callables of kernels.fallback (called by symbol, not linked into the kernel).
_DENSE_IMPORT = "from dcgame.engine.kernels.dense import DARE_FAILED, NEWTON_MAX_ITER, NEWTON_RTOL"

# The functions the entry point calls. numba compiles each of them into a library of its own
# before linking it into its callers, and by default gives each a CPython wrapper and a C
# wrapper, which are lowered, optimised and compiled to machine code only to be dropped at link
# time; no Python code calls them. Without the wrappers the first compilation of the paper's
# 8-lane exact kernel takes about 10 % less CPU time (docs/engine.md); the native code of the
# kernel, and so its speed and results, are unchanged.
_CALLEE_OPTIONS = 'error_model="numpy", no_cpython_wrapper=True, no_cfunc_wrapper=True'

_LOCK = threading.Lock()
_MODULES: dict[str, ModuleType] = {}


def _function_source(fn: Callable) -> str:
    try:
        return textwrap.dedent(inspect.getsource(fn))
    except (OSError, TypeError) as exc:
        raise DcgameError(
            f"compiled component function {fn.__qualname__}: source not available ({exc})"
        ) from None


def _source_key(fn: Callable) -> bytes:
    """What stands for ``fn``'s source in the index digest (:func:`_inputs_digest`): a digest of
    the file that defines it, or, for a function without a readable file (a notebook cell), its
    source. Any change to the file changes the key: at worst the source is generated again, and
    the module it generates keeps its name (and numba's cache) if its text is unchanged. Reading a
    few files costs far less than ``inspect.getsource``'s tokenising of every function, which took
    0.04 s of each run of the paper study."""
    try:
        path = inspect.getsourcefile(inspect.unwrap(fn))
    except TypeError:  # a built-in or an object inspect cannot place
        path = None
    if path is not None:
        try:
            status = os.stat(path)
        except OSError:
            pass
        else:
            return _file_digest(path, status.st_mtime_ns, status.st_size)
    return _function_source(fn).encode()


@functools.lru_cache(maxsize=256)
def _file_digest(path: str, mtime_ns: int, size: int) -> bytes:
    """SHA-256 of the file at ``path`` (cached while its modification time and size stay)."""
    return hashlib.sha256(Path(path).read_bytes()).digest()


def compiled_constants(component: StepComponent | type) -> dict[str, bool | int | float]:
    """The compile-time constants of ``component``; a class stands for its default parameters."""
    if isinstance(component, type):
        if component.compiled_constants is StepComponent.compiled_constants:
            return {}
        component = component()
    return dict(component.compiled_constants())


def _component_functions(
    components: Sequence[tuple[type, Mapping[str, bool | int | float]]],
) -> tuple[list[Callable], list[str], dict[str, str], dict[str, bool | int | float]]:
    """The functions to paste (deduplicated, in order), the import lines, the hook bindings and
    the compile-time constants, for (class, its compile-time constants) per kind."""
    functions: list[Callable] = []
    imports: list[str] = []
    hooks: dict[str, str] = {}
    constants: dict[str, bool | int | float] = {}
    by_name: dict[str, Callable] = {}
    for kind, (cls, own) in zip(HOOK_KINDS, components, strict=True):
        if cls.kind != kind:
            raise DcgameError(
                f"{kind}: expected a {kind} component, got a {cls.kind or 'plain'} {cls.__name__}"
            )
        for name, value in own.items():
            if name in constants:
                raise DcgameError(
                    f"{kind}: compiled constant {name!r} of {cls.__name__} is already used by another "
                    "component; prefix it with the component's name"
                )
            constants[name] = value
        step, workspace = cls.compiled_step, cls.compiled_workspace
        if step is None or workspace is None:
            raise DcgameError(f"{kind}: {cls.__name__} has no compiled form; use backend='numpy'")
        # The helpers of every class in the MRO: a subclass that lists its own keeps its base's.
        inherited = [f for klass in reversed(cls.__mro__) for f in vars(klass).get("compiled_functions", ())]
        for fn in (*inherited, workspace, step):
            seen = by_name.get(fn.__name__)
            if seen is None:
                by_name[fn.__name__] = fn
                functions.append(fn)
            elif seen is not fn:
                raise DcgameError(
                    f"{kind}: compiled function name {fn.__name__!r} of {cls.__name__} is already used by "
                    "another component; prefix it with the component's name"
                )
        imports.extend(line for line in cls.compiled_imports if line not in imports)
        hooks[f"{kind}_step"] = step.__name__
        hooks[f"{kind}_workspace"] = workspace.__name__
    return functions, imports, hooks, constants


def _owners(variants: Sequence[tuple[type, tuple]]) -> dict[str, str]:
    """``{function name: "kind 'name' (Class)"}`` of every component's compiled function."""
    owners: dict[str, str] = {}
    for kind, (cls, _) in zip(HOOK_KINDS, variants, strict=True):
        label = f"{kind} {cls.name!r} ({cls.__qualname__})" if cls.name else f"{kind} {cls.__qualname__}"
        for klass in reversed(cls.__mro__):
            for fn in vars(klass).get("compiled_functions", ()):
                owners.setdefault(fn.__name__, label)
        for fn in (cls.compiled_workspace, cls.compiled_step):
            owners.setdefault(fn.__name__, label)
    return owners


def kernel_source(components: Sequence[StepComponent | type], lanes: int) -> str:
    """The Python source of the kernel module for ``components`` (observer, detector, control,
    excitation, metric; instances or classes) at lane width ``lanes``."""
    return _kernel_source(_variants(components), lanes)


def _variants(components: Sequence[StepComponent | type]) -> tuple[tuple[type, tuple], ...]:
    """(class, sorted compile-time constants) of each component: what selects its compiled code."""
    return tuple(
        (c if isinstance(c, type) else type(c), tuple(sorted(compiled_constants(c).items())))
        for c in components
    )


def compile_key(components: Sequence[StepComponent | type]) -> tuple[tuple[type, tuple], ...]:
    """What selects the kernel of a component combination (each component's class and compile-time
    constants): two combinations with equal keys run the same generated module, at any width."""
    return _variants(components)


def _kernel_source(variants: Sequence[tuple[type, tuple]], lanes: int) -> str:
    functions, imports, hooks, constants = _component_functions([(c, dict(v)) for c, v in variants])
    library = [*_SHARED_FUNCTIONS(), *functions, *driver.FUNCTIONS]
    names = [fn.__name__ for fn in library]
    workspaces = {hooks[f"{kind}_workspace"] for kind in HOOK_KINDS}
    # Component step code is inlined into the driver before LLVM (pasted below, else by numba): the
    # arrays the driver hands to a hook are then not reference-counted at every call, and numba's
    # reference-count pruning sees one function (measured: 2.9x the 1-lane and 1.4x the 8-lane
    # gain-table rate, and a shorter 1-lane compile; docs/engine.md). The shared lane algebra
    # (DARE, LU, gain) stays a set of functions: inlining it too lengthens the compile 2-3x; only
    # its DARE driver, called once, is inlined (lane_algebra.INLINED).
    # The lane library's shims (a shape test and a call by symbol) are pasted into their callers too.
    pasted_too = [*lane_algebra.INLINED, *lane_library.INLINED]
    inlined = [fn.__name__ for fn in functions if fn.__name__ not in workspaces] + pasted_too
    plain = [name for name in [*_helper_names(), *names[:-1]] if name not in inlined]
    # numba's own inlining pass cost about 2 front-end CPU seconds on the 8-lane exact kernel:
    # the inlined functions' bodies are pasted into their callers' source instead (the same
    # operations in the same order; .inline). Calls it cannot paste stay numba-inlined calls.
    sources = {fn.__name__: _function_source(fn) for fn in library}
    # Parameters that choose code paths are folded in, so the kernel holds only the paths the
    # configuration runs (BeliefLQR's warm-start history: docs/engine.md).
    for fn in functions:
        sources[fn.__name__] = fold_constants(sources[fn.__name__], constants)
    # Every name a component's function reads must exist in the generated module: the kernel's
    # own names, a builtin, or a number (tuple, array) of the defining module, frozen in here.
    helpers = helpers_source(lanes)
    header = ["import math\n\nimport numpy as np\nfrom numba import njit\n", _DENSE_IMPORT, *fallback.IMPORTS,
              *lane_library.kernel_lines(lanes), *imports, helpers]  # fmt: skip
    frozen = freeze_free_names(_owners(variants), functions, sources, header, [*names, *hooks])
    callees = {name: sources[name] for name in inlined if name in sources}
    aliases = {hook: target for hook, target in hooks.items() if target in callees}
    pasted = [inline_calls(sources[name], callees, aliases) for name in names]
    # The pasted steps unpack their constants and workspaces at every step, each array element a
    # reference-count increment and decrement: about a fifth of the exact kernel's samples. What
    # the time loop only unpacks, views or measures moves in front of it (.inline; docs/engine.md).
    pasted[-1] = hoist_block_invariants(
        pasted[-1], names[-1], driver.TIME_LOOP, driver.BLOCK_TUPLES, driver.BLOCK_STATES
    )
    parts = [
        '"""Generated by dcgame.engine.compose; do not edit (any change of the sources gives a new file)."""',
        "# ruff: noqa",
        "import math\n\nimport numpy as np\nfrom numba import njit\n",
        _DENSE_IMPORT,
        *fallback.IMPORTS,
        *lane_library.kernel_lines(lanes),
        *imports,
        *frozen,
        helpers,
        *pasted,
        "# Compile: helpers and components are inlined into the cached entry point; only the entry\n"
        "# point is called from Python, so no other function gets a CPython or C wrapper.",
        f"for _name in {plain!r}:",
        f"    globals()[_name] = njit({_CALLEE_OPTIONS})(globals()[_name])",
        f"for _name in {inlined!r}:",
        '    globals()[_name] = njit(error_model="numpy", inline="always")(globals()[_name])',
        'run_block = njit(cache=True, nogil=True, error_model="numpy", no_cfunc_wrapper=True)(run_block)',
        "# Whether the kernel calls the doubling fallback and the lane library by symbol (kernels.fallback,",
        "# kernels.lane_library).",
        f"USES_FALLBACK = {_uses_fallback(functions)!r}",
        f"USES_LANE_LIBRARY = {_uses_lane_library(functions)!r}",
        "# Hooks of the driver.",
        *(f"{hook} = {target}" for hook, target in hooks.items()),
    ]
    return "\n\n".join(parts) + "\n"


def _SHARED_FUNCTIONS() -> list[Callable]:  # noqa: N802 - read at call time (benchmarks swap them)
    """The functions every kernel module holds before the components': the fallback's and the lane
    library's shims, and the lane algebra pasted into kernels."""
    return [*fallback.FUNCTIONS, *lane_library.FUNCTIONS, *lane_algebra.FUNCTIONS]


def _uses_fallback(functions: Sequence[Callable]) -> bool:
    """Whether a component calls the lane DARE (whose doubling fallback is called by symbol)."""
    pattern = re.compile(r"\b(_dare_lanes|_sda|_newton_step)\(")
    return any(pattern.search(_function_source(fn)) for fn in functions)


def _uses_lane_library(functions: Sequence[Callable]) -> bool:
    """Whether a component calls the lane DARE or a function of the lane library."""
    pattern = re.compile(r"\b(_dare_lanes|" + "|".join(lane_library.NAMES) + r")\(")
    return any(pattern.search(_function_source(fn)) for fn in functions)


def _helper_names() -> list[str]:
    from .kernels.lanes import HELPERS

    return [*HELPERS, "_st", "_st1", "_st0"]


def _digest(source: str) -> str:
    return hashlib.sha256(f"{numba.__version__}\n{source}".encode()).hexdigest()[:20]


def _module_path(components: Sequence[StepComponent | type], lanes: int) -> tuple[Path, str, str]:
    # The source depends only on the component classes, their compile-time constants and L:
    # generate it once per process and combination.
    return _module_path_of(_variants(components), lanes)


@functools.lru_cache(maxsize=64)
def _module_path_of(variants: tuple[tuple[type, tuple], ...], lanes: int) -> tuple[Path, str, str]:
    # Generating the source (the ast pasting) takes about 0.6 s per combination, in every process
    # (each CLI run, each worker): an index keyed by everything the source is made from names the
    # module generated before, so a later process reads that file instead.
    directory = compilation.kernel_directory()
    index = directory / "index" / _inputs_digest(variants, lanes)
    found = _indexed_module(index, directory, lanes)
    if found is not None:
        return found
    # The ast pasting allocates enough objects for about a quarter of its time to go to the
    # cyclic collector (0.25 instead of 0.34 CPU-s for the paper kernel), on the first run's
    # critical path: it runs before the compile helper starts.
    with collector_paused():
        source = _kernel_source(variants, lanes)
    name = f"dcgame_kernel_l{lanes}_{_digest(source)}"
    _write_atomic(index, name)
    return directory / f"{name}.py", name, source


# The composer's own code: a change to any of these files changes what the same inputs generate.
_COMPOSER_FILES = (
    Path(__file__),
    Path(inline_module.__file__),
    Path(lanes_module.__file__),
    Path(free_names_module.__file__),
)


def _inputs_digest(variants: Sequence[tuple[type, tuple]], lanes: int) -> str:
    """A digest of everything the generated source is made from: the Python and numba versions,
    L, the composer's own files and, for the combination, the source of every function pasted into
    the module (by the file defining it, :func:`_source_key`), the import lines, hook bindings and
    compile-time constants."""
    functions, imports, hooks, constants = _component_functions([(c, dict(v)) for c, v in variants])
    library = [*_SHARED_FUNCTIONS(), *functions, *driver.FUNCTIONS]
    digest = hashlib.sha256()
    # The transforms are named by their code too, so a composer patched at run time (a benchmark's
    # "before") never meets the index of the composer as it is.
    transforms = b"".join(
        fn.__code__.co_code for fn in (inline_calls, fold_constants, hoist_block_invariants, _kernel_source)
    )
    # The module-level choices the generation reads besides the function sources: which lane
    # algebra functions are pasted, and what the driver's time loop hoists.
    layout = repr((lane_algebra.INLINED, lane_library.INLINED, driver.TIME_LOOP, driver.BLOCK_TUPLES,
                   driver.BLOCK_STATES))  # fmt: skip
    parts = (sys.version, numba.__version__, str(lanes), _DENSE_IMPORT, repr(fallback.IMPORTS),
             repr(lane_library.kernel_lines(lanes)), repr(imports), repr(sorted(hooks.items())),
             repr(sorted(constants.items())), transforms.hex(), layout)  # fmt: skip
    for part in parts:
        digest.update(part.encode() + b"\0")
    for path in _COMPOSER_FILES:
        digest.update(path.read_bytes() + b"\0")
    for fn in library:
        digest.update(f"{fn.__module__}.{fn.__qualname__}\n".encode() + _source_key(fn) + b"\0")
    # The numbers of a component's module that its functions read are frozen into the source: their
    # values name the source too (one imported from another file changes without this file).
    frozen = sorted({item for fn in functions for item in global_literals(fn)})
    if frozen:
        digest.update(repr(frozen).encode() + b"\0")
    return digest.hexdigest()[:32]


def generated(components: Sequence[StepComponent | type], lanes: int) -> bool:
    """Whether the kernel module for ``components`` at width ``lanes`` has been generated (the
    index names it), told without generating its source. A kernel never generated is cold."""
    directory = compilation.kernel_directory()
    index = directory / "index" / _inputs_digest(_variants(components), lanes)
    return _indexed_module(index, directory, lanes) is not None


def nothing_generated() -> bool:
    """Whether no kernel module has been generated in the kernel directory yet (its index is
    empty: a new installation, or a new cache location). Then every kernel is cold, which this
    tells without generating any source (about 0.3 s each), so compile helpers can start at once."""
    index = compilation.kernel_directory() / "index"
    try:
        return not any(index.iterdir())
    except OSError:  # no index folder yet
        return True


def _indexed_module(index: Path, directory: Path, lanes: int) -> tuple[Path, str, str] | None:
    """(path, name, source) of the module ``index`` names, if its file is there and its source
    still has the digest its name carries; None otherwise (then the source is generated again)."""
    try:
        name = index.read_text(encoding="utf-8").strip()
        if not re.fullmatch(rf"dcgame_kernel_l{lanes}_[0-9a-f]{{20}}", name):
            return None
        path = directory / f"{name}.py"
        source = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return None
    if name != f"dcgame_kernel_l{lanes}_{_digest(source)}":
        return None
    return path, name, source


def _write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file (readers never see a partial file); an
    index that cannot be written only means the source is generated again next time."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as handle:
                handle.write(text)
            os.replace(tmp, path)
        except BaseException:
            os.unlink(tmp)
            raise
    except OSError:
        pass


def kernel_module(components: Sequence[StepComponent], lanes: int, *, runnable: bool = True) -> ModuleType:
    """The generated kernel module (written once, imported once per process).

    With ``runnable`` (the default) the C callables its ``run_block`` calls by symbol (the doubling
    fallback, :mod:`.kernels.fallback`, and the lane library, :mod:`.kernels.lane_library`) are
    compiled or loaded and bound first, so that the entry
    point can be compiled, loaded from its cache and run; :func:`compile_status` passes False.
    """
    path, name, source = _module_path(components, lanes)
    with _LOCK:
        module = _MODULES.get(name)
        if module is None:
            module = _import_generated(path, name, source)
            _MODULES[name] = module
    if runnable and getattr(module, "USES_FALLBACK", False):
        fallback.register()
    if runnable and getattr(module, "USES_LANE_LIBRARY", False):
        lane_library.register(lanes)
    return module


def _import_generated(path: Path, name: str, source: str) -> ModuleType:
    """Write the generated module's file if it is missing, and import it (under the caller's lock)."""
    if not path.exists():
        # Write beside, then link into place: concurrent processes never see a partial file,
        # and an existing file (whose mtime numba's cache index records) is never rewritten.
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as handle:
                handle.write(source)
            try:
                os.link(tmp, path)
            except FileExistsError:
                pass
        finally:
            os.unlink(tmp)
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def compile_status(components: Sequence[StepComponent], lanes: int) -> dict[str, Any]:
    """Whether the kernel for ``components`` at width ``lanes`` is ready.

    Returns
    -------
    dict
        ``loaded`` (compiled in this process), ``cached`` (numba's on-disk cache has an entry for
        the generated module), ``path`` of the generated module, ``estimate_s``, the rough
        first-compilation time in one process at the machine's current load if it is neither (the
        C callables it calls by symbol included when they are not compiled yet), and
        ``callables_ready``: whether those C callables (if it calls any) need no compiling.
    """
    path, _, _ = _module_path(components, lanes)
    module = kernel_module(components, lanes, runnable=False)  # writes and imports it; compiles nothing
    loaded = bool(module.run_block.signatures)
    cached = loaded or _has_cache_index(module.run_block)
    by_symbol = getattr(module, "USES_FALLBACK", False) or getattr(module, "USES_LANE_LIBRARY", False)
    callables = not by_symbol or compilation.callables_ready(lanes)
    # At the machine's current load (measured only for a kernel that needs compiling: ~0.1 s).
    estimate = 0.0 if cached else compilation.compile_seconds(lanes, callables=not callables) * (
        compilation.load_factor())
    return {"loaded": loaded, "cached": cached, "path": str(path), "lanes": lanes, "estimate_s": estimate,
            "callables_ready": callables}  # fmt: skip


def _has_cache_index(dispatcher: Any) -> bool:
    """True if numba's on-disk cache holds an index for ``dispatcher`` (wherever numba puts it:
    ``__pycache__`` beside the source, or ``NUMBA_CACHE_DIR``). The index is keyed by the source
    file's stamp, which the composer never rewrites."""
    cache = getattr(dispatcher, "_cache", None)
    index = getattr(getattr(cache, "_cache_file", None), "_index_path", None)  # numba ≥ 0.57
    if index is None:
        try:  # older numba kept the index name on the cache itself
            index = os.path.join(cache._cache_path, cache._index_name)
        except AttributeError:  # caching disabled or numba internals changed: unknown, say not cached
            return False
    return os.path.exists(index)
