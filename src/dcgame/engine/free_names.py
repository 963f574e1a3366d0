"""Free names of the components' compiled functions: resolved before anything compiles.

A component's compiled functions are pasted into a generated kernel module
(:mod:`dcgame.engine.compose`), so a name they read must exist there: one the module binds (its
imports, the lane helpers, the pasted functions and hooks), a builtin, or a number, string, tuple of
them or numeric array of the function's own module, which is written into the kernel as a constant
(numba would freeze it anyway). Anything else used to fail at the first run with a numba
``NameError`` inside the generated file; :func:`freeze_free_names` refuses it before, in one line
naming the component, the name and the ``file:line`` where it is read.
"""

from __future__ import annotations

import ast
import builtins
import inspect
import math
import textwrap
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from ..errors import DcgameError

__all__ = ["freeze_free_names", "global_literals"]


# The types of a module global that numba freezes as a constant of the compiled code.
_FREEZABLE = (bool, int, float, complex, str, np.bool_, np.integer, np.floating, np.complexfloating)


def _literal(value: Any) -> str | None:
    """Python source evaluating to ``value`` exactly (a number, a string, a tuple of them, a
    numeric array), or None if numba cannot freeze it as a constant."""
    if isinstance(value, np.generic) and isinstance(value, _FREEZABLE):
        value = value.item()
    if isinstance(value, bool | int | str):
        return repr(value)
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else f"float({str(value)!r})"
    if isinstance(value, complex):
        return f"complex({_literal(value.real)}, {_literal(value.imag)})"
    if isinstance(value, tuple):
        items = [_literal(v) for v in value]
        return None if None in items else "(" + "".join(f"{item}, " for item in items) + ")"
    if isinstance(value, np.ndarray) and value.dtype.kind in "biufc" and value.size <= 100_000:
        flat = [_literal(v) for v in value.ravel().tolist()]
        return f"np.array([{', '.join(flat)}], dtype={value.dtype.name!r}).reshape({value.shape!r})"
    return None


def _bound_names(tree: ast.AST) -> set[str]:
    """The names a module's top-level statements (or a function's body) bind."""
    bound: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store | ast.Del):
            bound.add(node.id)
        elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            bound.add(node.name)
        elif isinstance(node, ast.Import | ast.ImportFrom):
            bound.update((a.asname or a.name).split(".")[0] for a in node.names)
        elif isinstance(node, ast.arg):
            bound.add(node.arg)
    return bound


def _free_names(source: str) -> list[str]:
    """The names one function definition reads without binding them, in order of first use."""
    tree = ast.parse(source)
    bound = _bound_names(tree.body[0])
    seen: dict[str, None] = {}
    for node in ast.walk(tree.body[0]):
        if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Load) and node.id not in bound:
            seen.setdefault(node.id)
    return list(seen)


def _first_use(fn: Callable, name: str) -> str:
    """``file:line`` where ``fn`` first reads ``name`` (its definition's line if not found)."""
    path = inspect.getsourcefile(fn) or fn.__code__.co_filename
    line = fn.__code__.co_firstlineno
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(fn)))
        uses = [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Name) and n.id == name]
        line += min(uses) - 1 if uses else 0
    except (OSError, TypeError, SyntaxError):
        pass
    return f"{path}:{line}"


def freeze_free_names(
    owners: Mapping[str, str],
    functions: Sequence[Callable],
    sources: Mapping[str, str],
    header: Sequence[str],
    defined: Sequence[str],
) -> list[str]:
    """Check that every free name of the components' compiled functions resolves in the kernel
    module, before anything is compiled: to a name the module binds (``header``: its imports and
    lane helpers; ``defined``: its functions and hooks), a builtin, or a global of the function's
    own module that numba can freeze (a number, string, tuple of them or numeric array), which
    is then written into the module (the returned ``NAME = literal`` lines).

    Raises
    ------
    DcgameError
        One line naming the component, the function, the name and ``file:line`` of its first use,
        for a name that is not defined, or is a function, module or object the kernel cannot hold.
    """
    known = set(dir(builtins)) | set(defined)
    for text in header:
        known |= _bound_names(ast.parse(text))
    frozen: dict[str, tuple[str, str]] = {}
    for fn in functions:
        for name in _free_names(sources[fn.__name__]):
            if name in known:
                continue
            owner = owners.get(fn.__name__, "component")
            where = f"{owner}: {fn.__name__} reads {name!r} at {_first_use(fn, name)}"
            if name not in fn.__globals__:
                raise DcgameError(f"{where}, which is not defined in its module {fn.__module__!r}")
            value = fn.__globals__[name]
            literal = _literal(value)
            if literal is None:
                if inspect.isfunction(value) or hasattr(value, "py_func"):
                    hint = "a function: list it in the component's compiled_functions"
                elif inspect.ismodule(value):
                    hint = f"a module: add its import line to compiled_imports ('import {value.__name__}')"
                else:
                    hint = (f"a {type(value).__name__}, which the compiled kernel cannot hold (a number, "
                            "string, tuple of them or numeric array can be)")  # fmt: skip
                raise DcgameError(f"{where}, which is {hint}")
            previous = frozen.setdefault(name, (literal, where))
            if previous[0] != literal:
                raise DcgameError(f"{where}, whose value differs from the {name!r} that {previous[1]}")
    return [f"{name} = {literal}" for name, (literal, _) in sorted(frozen.items())]


def _code_names(code: Any) -> set[str]:
    names = set(code.co_names)
    for const in code.co_consts:
        if inspect.iscode(const):
            names |= _code_names(const)
    return names


def global_literals(fn: Callable) -> list[tuple[str, str]]:
    """(name, literal) of the module globals ``fn``'s code may read that numba could freeze (a
    superset of what :func:`_freeze_free_names` writes into the kernel; cheap: no source read)."""
    code = getattr(inspect.unwrap(fn), "__code__", None)
    if code is None:
        return []
    out = []
    for name in sorted(_code_names(code)):
        value = fn.__globals__.get(name, _code_names)
        if isinstance(value, (*_FREEZABLE, tuple, np.ndarray)):
            literal = _literal(value)
            if literal is not None:
                out.append((name, literal))
    return out
