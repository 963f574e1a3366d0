"""Source-level inlining for the generated kernel modules (what numba's ``inline="always"`` does,
done on the Python source before numba sees it).

numba inlines a function marked ``inline="always"`` at the level of its IR, call site by call
site. Its pass (``inline_inlinables``) re-derives the callee's IR and rewrites the caller's for
each site, and was measured at about 2 of the 7 front-end CPU seconds of the 8-lane exact kernel's
entry point (docs/engine.md). The composer writes the kernel's source anyway, so it pastes the
bodies itself: :func:`inline_calls` replaces each statement ``f(args)`` or ``target = f(args)``
whose callee ``f`` is one of the given functions by the callee's body, its local names renamed
apart, its parameters bound to the arguments (a plain name is substituted when the callee never
assigns the parameter; any other argument is evaluated once, first, into a temporary, as numba's
inliner does) and its final ``return value`` assigned to the target. Python evaluates a call's
arguments before the callee's body, and the body then runs statement by statement, so the
inlined code performs the same operations in the same order on the same values: numba compiles
the same computation.

A callee is pasted only if it is simple enough for that to hold plainly: positional parameters
only, no ``return`` except as its last statement, no nested function, lambda, comprehension,
``global``, ``nonlocal``, ``yield``, ``try`` or ``with``; and none of its global names may be a
local name of the caller. Other calls, and calls inside an expression, are left as calls (numba
still inlines them at its IR level).

:func:`fold_constants` specialises a function on compile-time constants of its component (a
component's ``compiled_constants``): each named constant is replaced by its value and an ``if``
whose test is then constant keeps only the branch taken, so a configuration's kernel holds only
the code that configuration can run.

:func:`hoist_block_invariants` moves the statements of the driver's time loop that only name
what the block holds fixed (a component's constants and workspace tuples unpacked, rows of its
state arrays taken as views, array shapes) in front of the loop, so they run once per block
instead of at every step.
"""

from __future__ import annotations

import ast
import copy
import itertools
import threading
from collections.abc import Collection, Mapping

__all__ = ["inline_calls", "pasteable", "fold_constants", "hoist_block_invariants"]

_FORBIDDEN = (
    ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef, ast.Lambda, ast.ListComp, ast.SetComp,
    ast.DictComp, ast.GeneratorExp, ast.Global, ast.Nonlocal, ast.Yield, ast.YieldFrom, ast.Await,
    ast.Try, ast.With, ast.AsyncWith,
)  # fmt: skip


def pasteable(fn: ast.FunctionDef) -> bool:
    """Whether ``fn`` can be pasted at a call site (see the module docstring)."""
    a = fn.args
    if a.vararg or a.kwarg or a.kwonlyargs or a.defaults or a.posonlyargs or fn.decorator_list:
        return False
    body = _body(fn)
    for i, stmt in enumerate(body):
        for node in ast.walk(stmt):
            if isinstance(node, _FORBIDDEN):
                return False
            if isinstance(node, ast.Return) and not (node is stmt and i == len(body) - 1):
                return False
    return True


def _body(fn: ast.FunctionDef) -> list[ast.stmt]:
    """The statements of ``fn`` without its docstring."""
    body = fn.body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
        if isinstance(body[0].value.value, str):
            body = body[1:]
    return body


def _locals(fn: ast.FunctionDef) -> set[str]:
    """The parameters and the assigned names of ``fn``."""
    return {a.arg for a in fn.args.args} | _stored(fn)


def _stored(fn: ast.FunctionDef) -> set[str]:
    """Names ``fn`` assigns (its locals besides the parameters)."""
    return {
        node.id
        for stmt in _body(fn)
        for node in ast.walk(stmt)
        if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store | ast.Del)
    }


class _Rename(ast.NodeTransformer):
    def __init__(self, names: Mapping[str, ast.Name]):
        self.names = names

    def visit_Name(self, node: ast.Name) -> ast.expr:  # noqa: N802 - ast.NodeTransformer's protocol
        new = self.names.get(node.id)
        if new is None:
            return node
        if isinstance(new, ast.Name):
            return ast.copy_location(ast.Name(id=new.id, ctx=node.ctx), node)
        return node


class _Inliner:
    def __init__(self, callees: Mapping[str, ast.FunctionDef], aliases: Mapping[str, str]):
        self.callees = {name: fn for name, fn in callees.items() if pasteable(fn)}
        self.aliases = dict(aliases)
        self.sites = itertools.count()
        self.expanded: dict[str, ast.FunctionDef] = {}

    def callee(self, call: ast.expr) -> ast.FunctionDef | None:
        if not (isinstance(call, ast.Call) and isinstance(call.func, ast.Name)) or call.keywords:
            return None
        if any(isinstance(a, ast.Starred) for a in call.args):
            return None
        fn = self.callees.get(self.aliases.get(call.func.id, call.func.id))
        if fn is None or len(call.args) != len(fn.args.args):
            return None
        return self.expand(fn)

    def expand(self, fn: ast.FunctionDef) -> ast.FunctionDef:
        """``fn`` with its own pasteable calls pasted (memoised; a recursive call stays a call)."""
        done = self.expanded.get(fn.name)
        if done is not None:
            return done
        self.expanded[fn.name] = fn  # while expanding: a recursive call stays a call
        new = copy.deepcopy(fn)
        new.body = self.block(new.body, _locals(fn))
        self.expanded[fn.name] = new
        return new

    def block(self, body: list[ast.stmt], local: set[str]) -> list[ast.stmt]:
        """``body`` with its pasteable calls pasted; ``local``: the enclosing function's locals."""
        out: list[ast.stmt] = []
        for stmt in body:
            pasted = self.paste(stmt, local)
            if pasted is not None:
                out.extend(pasted)
                continue
            for field in ("body", "orelse"):
                inner = getattr(stmt, field, None)
                if isinstance(inner, list) and inner and isinstance(inner[0], ast.stmt):
                    setattr(stmt, field, self.block(inner, local))
            out.append(stmt)
        return out

    def paste(self, stmt: ast.stmt, local: set[str]) -> list[ast.stmt] | None:
        if isinstance(stmt, ast.Expr):
            call, target = stmt.value, None
        elif isinstance(stmt, ast.Assign) and len(stmt.targets) == 1:
            call, target = stmt.value, stmt.targets[0]
        else:
            return None
        fn = self.callee(call)
        if fn is None:
            return None
        body = _body(fn)
        returns = None
        if body and isinstance(body[-1], ast.Return):
            body, returns = body[:-1], body[-1].value
        if target is not None and returns is None:
            return None  # the call's value would be None: leave it to numba
        stored = _stored(fn)
        params = {a.arg for a in fn.args.args}
        free = {node.id for node in ast.walk(fn) if isinstance(node, ast.Name)} - stored - params
        if free & local:
            return None  # a global of the callee is a local of the caller: leave the call
        site = next(self.sites)
        names: dict[str, ast.Name] = {}
        out: list[ast.stmt] = []
        for param, arg in zip(fn.args.args, call.args, strict=True):
            if isinstance(arg, ast.Name) and param.arg not in stored:
                names[param.arg] = arg
            else:
                temp = ast.Name(id=f"_i{site}_{param.arg}", ctx=ast.Store())
                out.append(ast.Assign(targets=[temp], value=arg, lineno=0))
                names[param.arg] = ast.Name(id=temp.id, ctx=ast.Load())
        for name in stored:
            names[name] = ast.Name(id=f"_i{site}_{name}", ctx=ast.Load())
        rename = _Rename(names)
        for s in body:
            out.append(rename.visit(copy.deepcopy(s)))
        if returns is not None:
            value = rename.visit(copy.deepcopy(returns))
            out.append(ast.Assign(targets=[target], value=value, lineno=0) if target is not None
                       else ast.Expr(value=value))  # fmt: skip
        if not out:
            out.append(ast.Pass())
        return out


def inline_calls(source: str, callees: Mapping[str, str], aliases: Mapping[str, str] | None = None) -> str:
    """``source`` (one function definition) with its calls of ``callees`` pasted.

    Parameters
    ----------
    source : str
        The source of the function to transform.
    callees : mapping
        Name → source of each function that may be pasted (see the module docstring).
    aliases : mapping, optional
        Names bound to a callee under another name (the driver's hooks: ``observer_step`` →
        ``kalman_bank_step``).

    Returns
    -------
    str
        The function's source with the calls pasted (``ast.unparse``: comments are dropped), or
        ``source`` unchanged if no call was pasted.
    """
    with _AST_LOCK:
        return _inline_calls(source, callees, aliases)


# CPython 3.11 keeps the AST constructor's recursion depth in state shared by all threads, so
# ast.parse in two threads at once can fail with "SystemError: AST constructor recursion depth
# mismatch" (python/cpython#106905); a Dask worker with several threads composes kernels in
# parallel. One parse at a time.
_AST_LOCK = threading.Lock()


def _inline_calls(source: str, callees: Mapping[str, str], aliases: Mapping[str, str] | None) -> str:
    tree = ast.parse(source)
    (fn,) = tree.body
    defs = {}
    for name, text in callees.items():
        (node,) = ast.parse(text).body
        defs[name] = node
    inliner = _Inliner(defs, aliases or {})
    before = next(inliner.sites)
    new = copy.deepcopy(fn)
    new.body = inliner.block(new.body, _locals(fn))
    if next(inliner.sites) == before + 1:
        return source
    return ast.unparse(ast.fix_missing_locations(new)) + "\n"


class _Fold(ast.NodeTransformer):
    """Names → constants, then ``if`` statements on a constant test reduced to the branch taken."""

    def __init__(self, constants: Mapping[str, bool | int | float]):
        self.constants = constants
        self.folded = 0

    def visit_Name(self, node: ast.Name) -> ast.expr:  # noqa: N802 - ast.NodeTransformer's protocol
        if node.id in self.constants:
            if not isinstance(node.ctx, ast.Load):
                raise ValueError(f"compile-time constant {node.id!r} is assigned in the function")
            self.folded += 1
            return ast.copy_location(ast.Constant(value=self.constants[node.id]), node)
        return node

    def visit_If(self, node: ast.If) -> ast.stmt | list[ast.stmt]:  # noqa: N802
        self.generic_visit(node)
        node.test = _simplify(node.test)
        if not isinstance(node.test, ast.Constant):
            return node
        return node.body if node.test.value else node.orelse  # [] removes it (see _no_empty_body)


def _simplify(test: ast.expr) -> ast.expr:
    """``test`` with ``not c`` and the leading constant operands of ``and`` / ``or`` evaluated.

    Only leading operands are dropped (``c and x`` is ``x`` when c is true, ``c`` when false), so
    every operand that still runs is evaluated in the same order, with the same short-circuits.
    The value of a reduced ``and``/``or`` may differ from Python's (``True and x`` is ``x``), which
    is why the result is used only as an ``if`` test, where only its truth counts.
    """
    if isinstance(test, ast.UnaryOp) and isinstance(test.op, ast.Not):
        operand = _simplify(test.operand)
        if isinstance(operand, ast.Constant):
            return ast.copy_location(ast.Constant(value=not operand.value), test)
        test.operand = operand
        return test
    if isinstance(test, ast.BoolOp):
        stop_on = not isinstance(test.op, ast.And)  # and stops at a false operand, or at a true one
        values = [_simplify(v) for v in test.values]
        while values and isinstance(values[0], ast.Constant):
            if bool(values[0].value) == stop_on or len(values) == 1:
                return ast.copy_location(ast.Constant(value=bool(values[0].value)), test)
            values.pop(0)
        if len(values) == 1:
            return values[0]
        test.values = values
        return test
    return test


def _no_empty_body(tree: ast.AST) -> None:
    """A ``pass`` in every block that folding emptied (an empty ``else`` simply goes)."""
    for node in ast.walk(tree):
        if isinstance(getattr(node, "body", None), list) and not node.body:
            node.body = [ast.Pass()]


def fold_constants(source: str, constants: Mapping[str, bool | int | float]) -> str:
    """``source`` (one function definition) specialised on compile-time ``constants``.

    Parameters
    ----------
    source : str
        The source of the function.
    constants : mapping
        Name → value (bool, int or float) of globals the function reads as constants.

    Returns
    -------
    str
        The function with each of those names replaced by its value and every ``if`` whose test
        becomes constant (the constant itself, ``not``, or leading operands of ``and``/``or``)
        replaced by the branch it takes (``ast.unparse``: comments are dropped); ``source``
        unchanged if it reads none of the names.

    Raises
    ------
    ValueError
        If the function assigns one of the names.
    """
    with _AST_LOCK:
        tree = ast.parse(source)
    (fn,) = tree.body
    fold = _Fold(constants)
    new = fold.visit(copy.deepcopy(fn))
    if not fold.folded:
        return source
    _no_empty_body(new)
    return ast.unparse(ast.fix_missing_locations(new)) + "\n"


class _Invariance:
    """What :func:`hoist_block_invariants` knows of the names of the driver's time loop."""

    def __init__(self, invariant: set[str], tuples: set[str], states: set[str]) -> None:
        self.invariant = invariant  # not assigned in the loop, or assigned by a hoisted statement
        self.tuples = tuples  # tuples (constants, workspaces) and the elements unpacked from them
        self.states = states  # 2-D lane state arrays: an index or slice of one is a view
        self.ints = set()  # integers: array dimensions and arithmetic on them

    def is_int(self, node: ast.expr) -> bool:
        if isinstance(node, ast.Constant):
            return type(node.value) is int
        if isinstance(node, ast.Name):
            return node.id in self.ints
        if isinstance(node, ast.BinOp) and isinstance(node.op, (ast.Add, ast.Sub, ast.Mult, ast.FloorDiv)):
            return self.is_int(node.left) and self.is_int(node.right)
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
            return self.is_int(node.operand)
        if isinstance(node, ast.Subscript):  # X.shape[c]
            value = node.value
            return (
                isinstance(value, ast.Attribute) and value.attr == "shape" and self._name(value.value)
                and isinstance(node.slice, ast.Constant) and type(node.slice.value) is int
            )  # fmt: skip
        return False

    def _name(self, node: ast.expr) -> bool:
        return isinstance(node, ast.Name) and node.id in self.invariant

    def is_view(self, node: ast.expr) -> bool:
        """A row, or a slice of rows, of a 2-D state array, optionally reshaped: a view."""
        if isinstance(node, ast.Call):
            func = node.func
            return (
                isinstance(func, ast.Attribute) and func.attr == "reshape" and not node.keywords
                and len(node.args) == 1 and isinstance(node.args[0], ast.Tuple)
                and all(self.is_int(e) for e in node.args[0].elts) and self._state_row(func.value)
            )  # fmt: skip
        return self._state_row(node)

    def _state_row(self, node: ast.expr) -> bool:
        if not (isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name)):
            return False
        if node.value.id not in self.states or node.value.id not in self.invariant:
            return False
        index = node.slice
        if isinstance(index, ast.Slice):
            return index.step is None and all(b is None or self.is_int(b) for b in (index.lower, index.upper))
        return self.is_int(index)

    def tuple_part(self, node: ast.expr) -> bool:
        """A tuple, or an element of one by a constant index."""
        if isinstance(node, ast.Name):
            return node.id in self.tuples and node.id in self.invariant
        return (
            isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name)
            and node.value.id in self.tuples and node.value.id in self.invariant
            and isinstance(node.slice, ast.Constant) and type(node.slice.value) is int
        )  # fmt: skip


def _target_names(target: ast.expr) -> list[str] | None:
    """The names a plain or (nested) tuple target binds; None for any other target."""
    if isinstance(target, ast.Name):
        return [target.id]
    if isinstance(target, ast.Tuple):
        names = []
        for element in target.elts:
            inner = _target_names(element)
            if inner is None:
                return None
            names += inner
        return names
    return None


def _loaded_names(node: ast.AST) -> set[str]:
    return {n.id for n in ast.walk(node) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load)}


def hoist_block_invariants(
    source: str, function: str, loop: str, tuples: Collection[str], states: Collection[str]
) -> str:
    """Move the block-invariant statements of ``function``'s loop over ``loop`` in front of it.

    A statement is moved when it is an assignment at the top level of the loop's body whose
    targets are plain names (or nested tuples of them) assigned nowhere else in the loop and not
    read before it, and whose value is built only from names the loop never assigns (or that a
    statement moved before it binds), in one of these forms:

    - a tuple of ``tuples`` (a component's constants or workspace), an element of one by a
      constant index, or the unpacking of either (the elements of a tuple are fixed);
    - a row or a slice of rows of a 2-D array of ``states``, optionally ``.reshape``-d: a view,
      the same memory whichever step takes it (what the loop writes through it stays written);
    - an array's ``.shape[c]``, an integer constant, or ``+ - * //`` of those (integers).

    None of these allocates or reads an array element, so each gives, before the loop, the value
    it gave at every step; moved, numba takes the tuple elements and their reference counts once
    per block instead of at every step. Everything else stays where it is, in order.

    Parameters
    ----------
    source : str
        The source of the module or function holding ``function``.
    function, loop : str
        The function, and the variable of its loop to hoist out of (its first such loop).
    tuples, states : collection of str
        Names bound before the loop to tuples, and to 2-D state arrays.

    Returns
    -------
    str
        The source with the statements moved (``ast.unparse``: comments are dropped), or
        ``source`` unchanged if none moves.
    """
    with _AST_LOCK:
        tree = ast.parse(source)
    fn = next(n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name == function)
    for parent in ast.walk(fn):
        body = getattr(parent, "body", None)
        if not isinstance(body, list):
            continue
        for position, statement in enumerate(body):
            if isinstance(statement, ast.For) and isinstance(statement.target, ast.Name):
                if statement.target.id == loop:
                    moved = _hoist_from(statement, set(tuples), set(states))
                    if not moved:
                        return source
                    body[position:position] = moved
                    return ast.unparse(ast.fix_missing_locations(tree)) + "\n"
    return source


def _hoist_from(loop: ast.For, tuples: set[str], states: set[str]) -> list[ast.stmt]:
    stores: dict[str, int] = {}
    loads: dict[str, int] = {}
    for node in ast.walk(loop):
        if isinstance(node, ast.Name):
            counts = loads if isinstance(node.ctx, ast.Load) else stores
            counts[node.id] = counts.get(node.id, 0) + 1
    roots = {name for name in tuples if name not in stores}
    invariant = {name for name in {*loads, *tuples, *states} if name not in stores}
    known = _Invariance(invariant, set(roots), states)
    moved: list[ast.stmt] = []
    loop.body = _hoist_statements(loop.body, known, stores, loads, roots, set(), moved, False)
    return moved


def _hoist_statements(
    statements: list[ast.stmt], known: _Invariance, stores: dict[str, int], loads: dict[str, int],
    roots: set[str], read_so_far: set[str], moved: list[ast.stmt], in_branch: bool,
) -> list[ast.stmt]:  # fmt: skip
    """The statements of ``statements`` that stay (``moved`` gets the others, in order).

    Inside a branch of an ``if`` whose test reads only invariant names (a component selected by a
    code, its ``if`` evaluated the same at every step), the tuple parts and integers are moved too:
    they are moved in front of the loop, out of the branch, which is safe because taking a
    constant-index element of a tuple, unpacking it or reading an array's shape neither fails nor
    reads an array element, whichever branch runs. Views are not taken out of a branch (a row a
    branch not run would take may not exist)."""
    kept: list[ast.stmt] = []
    for statement in statements:
        if isinstance(statement, ast.If) and _loaded_names(statement.test) <= known.invariant:
            context = (known, stores, loads, roots)
            before = set(read_so_far)
            body = _hoist_statements(statement.body, *context, set(before), moved, True)
            statement.body = body or [ast.Pass()]
            if statement.orelse:
                statement.orelse = _hoist_statements(statement.orelse, *context, set(before), moved, True)
            kept.append(statement)
            read_so_far |= _loaded_names(statement)
            continue
        targets = None
        if isinstance(statement, ast.Assign) and len(statement.targets) == 1:
            targets = _target_names(statement.targets[0])
        kind = None
        once = targets is not None and all(stores.get(t) == 1 for t in targets)
        if once and not set(targets) & read_so_far:
            value = statement.value
            single = isinstance(statement.targets[0], ast.Name)
            if known.tuple_part(value) and _only_use(value, roots, loads):
                kind = "tuple"
            elif single and not in_branch and known.is_view(value):
                kind = "view"
            elif single and known.is_int(value):
                kind = "int"
        if kind is None:
            kept.append(statement)
            read_so_far |= _loaded_names(statement)
            continue
        moved.append(statement)
        known.invariant |= set(targets)
        if kind == "tuple":
            known.tuples |= set(targets)
        elif kind == "int":
            known.ints |= set(targets)
    if in_branch:
        return kept
    return kept or [ast.Pass()]


def _only_use(value: ast.expr, roots: set[str], loads: dict[str, int]) -> bool:
    """Whether the tuple ``value`` names is a root (a tuple by the driver's contract) or is read
    nowhere else in the loop: an element unpacked from a tuple may itself be an array, and an
    array that the loop also reads or writes elsewhere must be read at every step."""
    name = value.id if isinstance(value, ast.Name) else value.value.id
    return name in roots or loads.get(name) == 1
