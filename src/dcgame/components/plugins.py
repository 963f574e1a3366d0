"""Plug-ins: modules outside dcgame that define components, loaded by name, path or entry point.

A plug-in is an ordinary Python module whose component classes (subclasses of a kind's base with
a ``name``) register themselves when it is imported (:mod:`dcgame.components.base`). It is loaded

- from a study file's top-level ``plugins = ["my_module", "rules/page_hinkley.py"]`` or the CLI's
  ``--plugin`` (repeatable): a module name importable from the study file's folder or the current
  directory (or installed), or the path of a ``.py`` file (relative to the same folders);
- from the entry-point group ``dcgame.components`` of an installed package (``[project.entry-points
  ."dcgame.components"] my_rules = "my_package.rules"`` in its ``pyproject.toml``): loaded when a
  study names a component dcgame does not know, or when a study is read.

A plug-in's folder is appended to ``sys.path``, so worker processes (spawned with the parent's path)
import it by the same name. A plug-in that cannot be found or imported, or that registers no
component, is refused with one line naming it. :func:`plugin_sources` digests the source files of
the modules that define the components a run uses outside dcgame: campaign fingerprints and
manifests hold it, so an edited plug-in does not resume a campaign computed with its old code.
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
import os
import sys
import threading
import traceback
from collections.abc import Iterable, Sequence
from importlib import metadata
from pathlib import Path
from types import ModuleType
from typing import Any

from ..errors import DcgameError
from .base import _REGISTRY

__all__ = ["ENTRY_POINT_GROUP", "load_plugin", "load_plugins", "load_entry_points", "plugin_sources"]

ENTRY_POINT_GROUP = "dcgame.components"

_LOCK = threading.RLock()
_ENTRY_POINTS_LOADED = False


def _registered_by(module: str) -> list[str]:
    """``kind 'name'`` of each registered component defined in ``module`` or its submodules."""
    return [f"{kind} {name!r}" for kind, classes in _REGISTRY.items() for name, cls in sorted(classes.items())
            if cls.__module__ == module or cls.__module__.startswith(module + ".")]  # fmt: skip


def _import_error(ref: str, exc: BaseException) -> DcgameError:
    """One line: the plug-in, what went wrong and where (the innermost frame)."""
    if isinstance(exc, DcgameError):
        return DcgameError(f"plugin {ref!r}: {exc}")
    if isinstance(exc, SyntaxError):
        where = f"{exc.filename}:{exc.lineno}"
        return DcgameError(f"plugin {ref!r}: cannot import it (SyntaxError: {exc.msg} at {where})")
    frames = traceback.extract_tb(exc.__traceback__)
    where = f" at {frames[-1].filename}:{frames[-1].lineno}" if frames else ""
    message = str(exc).splitlines()[0] if str(exc) else ""
    return DcgameError(f"plugin {ref!r}: cannot import it ({type(exc).__name__}: {message}{where})")


def _folders(base: str | os.PathLike[str] | None) -> list[Path]:
    folders = [Path(base).resolve()] if base is not None else []
    cwd = Path.cwd().resolve()
    return folders + ([cwd] if cwd not in folders else [])


def _locate(ref: str, base: str | os.PathLike[str] | None) -> tuple[str, Path | None]:
    """(module name, folder to import it from, or None for an installed module) of ``ref``."""
    folders = _folders(base)
    if ref.endswith(".py") or "/" in ref or os.sep in ref:
        path = Path(ref).expanduser()
        candidates = [path] if path.is_absolute() else [folder / path for folder in folders]
        found = next((c for c in candidates if c.is_file()), None)
        if found is None:
            looked = ", ".join(str(c) for c in candidates)
            raise DcgameError(f"plugin {ref!r}: no such file (looked for {looked})")
        if found.suffix != ".py" or not found.stem.isidentifier():
            raise DcgameError(f"plugin {ref!r}: expected a .py file whose name is a Python identifier")
        return found.stem, found.resolve().parent
    if not all(part.isidentifier() for part in ref.split(".")):
        raise DcgameError(f"plugin {ref!r}: expected a module name (my_rules, pkg.rules) or a .py path")
    top = ref.split(".")[0]
    for folder in folders:
        if (folder / f"{top}.py").is_file() or (folder / top / "__init__.py").is_file():
            return ref, folder
    return ref, None


def load_plugin(ref: str, *, base: str | os.PathLike[str] | None = None) -> ModuleType:
    """Import the plug-in ``ref`` (a module name or a ``.py`` path; see the module docstring),
    looking in ``base`` (a study file's folder) and then the current directory.

    Raises
    ------
    DcgameError
        One line naming ``ref``: not found, not importable (the exception and where it was
        raised), its module name taken by another module, or no component registered.
    """
    if not isinstance(ref, str) or not ref.strip():
        raise DcgameError(f"plugin {ref!r}: expected a module name or a path to a .py file")
    name, folder = _locate(ref.strip(), base)
    with _LOCK:
        if folder is not None and str(folder) not in sys.path:
            sys.path.append(str(folder))  # appended: a plug-in never shadows an installed module
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name is not None and (name == exc.name or name.startswith(exc.name + ".")):
                looked = ", ".join(str(f) for f in _folders(base))
                raise DcgameError(
                    f"plugin {ref!r}: no module {name!r} (looked in {looked} and the installed packages)"
                ) from None
            raise _import_error(ref, exc) from None
        except Exception as exc:  # any error of the plug-in's own code, reported in one line
            raise _import_error(ref, exc) from None
    if folder is not None:
        source = getattr(module, "__file__", None)
        if source is None or folder not in Path(source).resolve().parents:
            raise DcgameError(
                f"plugin {ref!r}: the module name {name!r} is taken by {source or 'a built-in module'}; "
                "rename the plug-in's file"
            )
    if not _registered_by(module.__name__):
        raise DcgameError(
            f"plugin {ref!r}: registers no component (define a subclass of a component kind, e.g. "
            "dcgame.components.kinds.DetectorRule, with a name)"
        )
    return module


def load_plugins(refs: Iterable[str], *, base: str | os.PathLike[str] | None = None) -> list[ModuleType]:
    """:func:`load_plugin` of each of ``refs``, in order."""
    return [load_plugin(ref, base=base) for ref in refs]


def load_entry_points() -> list[str]:
    """Import every module of the ``dcgame.components`` entry-point group (once per process);
    returns the entry points' names. A broken one is refused with one line naming it."""
    global _ENTRY_POINTS_LOADED
    with _LOCK:
        if _ENTRY_POINTS_LOADED:
            return []
        _ENTRY_POINTS_LOADED = True
        points = list(metadata.entry_points(group=ENTRY_POINT_GROUP))
        for point in points:
            try:
                point.load()
            except Exception as exc:
                _ENTRY_POINTS_LOADED = False  # a fixed installation is tried again
                raise _import_error(f"{point.name} = {point.value} (entry point)", exc) from None
        return [point.name for point in points]


def _is_dcgame(module: str) -> bool:
    return module == "dcgame" or module.startswith("dcgame.")


def _defining_modules(component: Any) -> list[str]:
    """The modules outside dcgame that define ``component``'s class, its bases and its compiled
    functions (what its behaviour is made of)."""
    cls = component if isinstance(component, type) else type(component)
    modules: list[str] = []
    for klass in cls.__mro__:
        functions = [vars(klass).get(a) for a in ("compiled_step", "compiled_workspace")]
        functions += list(vars(klass).get("compiled_functions", ()))
        for owner in [klass, *(f for f in functions if f is not None)]:
            module = getattr(owner, "__module__", None)
            if module and not _is_dcgame(module) and module not in ("builtins", "abc", *modules):
                modules.append(module)
    return modules


def _module_digest(module: str) -> dict[str, str]:
    loaded = sys.modules.get(module)
    path = None
    if loaded is not None:
        try:
            path = inspect.getsourcefile(loaded)
        except TypeError:
            path = None
    if path is None or not os.path.exists(path):
        return {"file": "", "sha256": ""}  # no source file (an interactive session): the name only
    return {"file": str(Path(path).resolve()), "sha256": hashlib.sha256(Path(path).read_bytes()).hexdigest()}


def plugin_sources(components: Sequence[Any]) -> dict[str, dict[str, str]]:
    """``{module: {"file", "sha256"}}`` of the source of every module outside dcgame that defines
    one of ``components`` (instances or classes; ``None`` skipped), sorted by module name. Empty
    for built-in components only, so the fingerprints of such runs do not change."""
    modules = sorted({m for c in components if c is not None for m in _defining_modules(c)})
    return {module: _module_digest(module) for module in modules}
