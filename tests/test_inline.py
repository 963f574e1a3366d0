"""Source-level inlining of the composer (dcgame.engine.inline): the pasted function computes what
the original computes, with the same effects in the same order; what cannot be pasted stays a call.

The oracle is plain Python: the original and the transformed source are executed side by side on
the same inputs, with a log of every argument evaluation and every call of a callee.
"""

from __future__ import annotations

import ast
import inspect
import textwrap

import numpy as np
import pytest

from dcgame.engine.inline import fold_constants, inline_calls, pasteable


def run(source: str, callees: dict[str, str], name: str, *args, extra: dict | None = None):
    """Execute ``name`` from ``source`` with ``callees`` defined beside it; returns (result, log)."""
    log: list = []
    namespace = {"np": np, "log": log, **(extra or {})}
    for text in callees.values():
        exec(textwrap.dedent(text), namespace)
    exec(textwrap.dedent(source), namespace)
    return namespace[name](*args), log


def both(caller: str, callees: dict[str, str], name: str, *args, aliases=None, extra=None):
    caller, callees = textwrap.dedent(caller), {k: textwrap.dedent(v) for k, v in callees.items()}
    new = inline_calls(caller, callees, aliases)
    before = run(caller, callees, name, *[np.copy(a) if isinstance(a, np.ndarray) else a for a in args],
                 extra=extra)  # fmt: skip
    after = run(new, callees, name, *[np.copy(a) if isinstance(a, np.ndarray) else a for a in args],
                extra=extra)  # fmt: skip
    return new, before, after


def calls_of(source: str) -> list[str]:
    return [
        n.func.id
        for n in ast.walk(ast.parse(source))
        if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)
    ]


AXPY = '''
def axpy(a, x, y):
    """y += a x, logging."""
    for i in range(x.shape[0]):
        y[i] += a * x[i]
    log.append(("axpy", a))
'''


def test_statement_call_is_pasted_and_computes_the_same():
    caller = """
    def f(x, y):
        i = 3
        axpy(2.0, x, y)
        axpy(i, y, x)
        return x, y
    """
    new, (r0, log0), (r1, log1) = both(caller, {"axpy": AXPY}, "f", np.arange(4.0), np.ones(4))
    assert "axpy" not in calls_of(new)
    np.testing.assert_array_equal(r1[0], r0[0])
    np.testing.assert_array_equal(r1[1], r0[1])
    assert log1 == log0 == [("axpy", 2.0), ("axpy", 3)]
    # The callee's loop variable i is renamed apart: the caller's i is still 3 afterwards.
    assert "i = 3" in new and "for _i" in new


def test_argument_expressions_are_evaluated_once_before_the_body():
    callee = """
    def twice(v, out):
        log.append("body")
        out[0] = v + v
    """
    caller = """
    def f(out):
        twice(arg(), out)
        return out
    """
    extra = {}

    def arg():
        extra["log"].append("arg")
        return 5.0

    extra["arg"] = arg
    caller, callee = textwrap.dedent(caller), textwrap.dedent(callee)
    new = inline_calls(caller, {"twice": callee})
    assert "twice" not in calls_of(new)
    for source in (caller, new):
        log: list = []
        extra["log"] = log
        namespace = {"np": np, "log": log, "arg": arg}
        exec(callee, namespace)
        exec(source, namespace)
        out = namespace["f"](np.zeros(1))
        assert out[0] == 10.0
        assert log == ["arg", "body"]  # evaluated once, and before the body


def test_reassigned_parameter_gets_its_own_variable():
    callee = """
    def bump(n, out):
        n = n + 1
        out[0] = n
    """
    caller = """
    def f(out):
        n = 1
        bump(n, out)
        return n, out[0]
    """
    new, (r0, _), (r1, _) = both(caller, {"bump": callee}, "f", np.zeros(1))
    assert r0 == r1 == (1, 2.0)
    assert "_bump" not in new and "_n = n" in new


def test_return_value_goes_to_the_target_including_tuples():
    callee = """
    def stats(x):
        s = 0.0
        for v in x:
            s += v
        return s, s / x.shape[0]
    """
    caller = """
    def f(x):
        total, mean = stats(x)
        return total * 10.0 + mean
    """
    new, (r0, _), (r1, _) = both(caller, {"stats": callee}, "f", np.arange(5.0))
    assert "stats" not in calls_of(new)
    assert r0 == r1 == 102.0


def test_hook_aliases_are_pasted():
    callee = """
    def kalman_step(x, c):
        for i in range(x.shape[0]):
            x[i] *= c
    """
    caller = """
    def f(x):
        for k in range(2):
            observer_step(x, 2.0)
        return x
    """
    new = inline_calls(textwrap.dedent(caller), {"kalman_step": textwrap.dedent(callee)},
                       {"observer_step": "kalman_step"})  # fmt: skip
    assert calls_of(new) == ["range", "range"]
    namespace: dict = {}
    exec(new, namespace)
    np.testing.assert_array_equal(namespace["f"](np.ones(3)), np.full(3, 4.0))


def test_nested_callees_same_result_as_calls():
    inner = """
    def scale(x, c):
        for i in range(x.shape[0]):
            x[i] *= c
    """
    outer = """
    def step(x, c):
        scale(x, c)
        t = x.sum()
        scale(x, t)
        log.append(t)
    """
    caller = """
    def f(x):
        t = -1.0
        for k in range(2):
            step(x, 2.0)
        return x, t
    """
    new, (r0, log0), (r1, log1) = both(caller, {"step": outer, "scale": inner}, "f", np.ones(3))
    assert {"step", "scale"}.isdisjoint(calls_of(new))
    np.testing.assert_array_equal(r1[0], r0[0])
    assert r1[1] == r0[1] == -1.0
    assert log1 == log0


@pytest.mark.parametrize(
    "callee, why",
    [
        ("def g(x):\n    if x[0] > 0:\n        return\n    x[0] = 1.0\n", "early return"),
        ("def g(x, c=1.0):\n    x[0] = c\n", "default"),
        ("def g(*x):\n    x[0][0] = 1.0\n", "varargs"),
        ("def g(x):\n    h = lambda v: v\n    x[0] = h(1.0)\n", "lambda"),
        ("def g(x):\n    x[0] = sum([v for v in x])\n", "comprehension"),
        ("def g(x):\n    try:\n        x[0] = 1.0\n    except Exception:\n        pass\n", "try"),
    ],
)
def test_what_cannot_be_pasted_stays_a_call(callee, why):
    assert not pasteable(ast.parse(callee).body[0]), why
    caller = "def f(x):\n    g(x)\n    return x\n"
    assert inline_calls(caller, {"g": callee}) == caller


def test_a_callee_global_that_is_a_caller_local_stays_a_call():
    callee = "def g(x):\n    x[0] = scale\n"
    caller = "def f(x):\n    scale = 2.0\n    g(x)\n    return x\n"
    assert inline_calls(caller, {"g": callee}) == caller
    # Without the clash it is pasted, reading the global.
    other = "def f(x):\n    s = 2.0\n    g(x)\n    return x\n"
    assert "g" not in calls_of(inline_calls(other, {"g": callee}))


def test_calls_inside_expressions_and_value_of_a_none_function_stay_calls():
    callee = "def g(x):\n    x[0] = 1.0\n"
    caller = "def f(x):\n    y = g(x)\n    z = 1.0 + h(x)\n    return y\n"
    assert inline_calls(caller, {"g": callee, "h": "def h(x):\n    return x[0]\n"}) == caller


def test_recursion_stays_a_call():
    callee = "def g(x, n):\n    x[0] += 1.0\n    g(x, n)\n"
    caller = "def f(x):\n    g(x, 1)\n    return x\n"
    new = inline_calls(caller, {"g": callee})
    assert calls_of(new) == ["g"]  # pasted, but the recursive call remains a call


class _CyclicGarbage:
    """Half of a reference cycle with a finalizer: collecting it runs Python code, so the thread
    that triggers a collection inside ast.parse can hand the GIL to another thread mid-parse."""

    def __del__(self):
        sum(range(50))


def test_concurrent_calls_from_threads_give_the_sequential_result(monkeypatch):
    """A Dask worker with several threads composes kernels at once: every thread must get the
    sequential answer. CPython 3.11 keeps the ast constructor's recursion depth in state shared by
    threads, so two parses at once fail with "SystemError: AST constructor recursion depth
    mismatch" (python/cpython#106905; without the lock in ``inline_calls`` this test fails)."""
    import gc
    import sys
    from concurrent.futures import ThreadPoolExecutor

    from dcgame.components.control import belief_lqr_step
    from dcgame.engine.kernels import driver

    caller = textwrap.dedent(inspect.getsource(driver.run_block))
    callees = {"belief_lqr_step": textwrap.dedent(inspect.getsource(belief_lqr_step))}
    aliases = {"control_step": "belief_lqr_step"}
    expected = inline_calls(caller, callees, aliases)
    assert expected != caller  # the control hook was pasted: the parser and unparser both ran

    def compose(_):
        a, b = _CyclicGarbage(), _CyclicGarbage()
        a.other, b.other = b, a
        del a, b
        return inline_calls(caller, callees, aliases)

    thresholds, interval = gc.get_threshold(), sys.getswitchinterval()
    gc.set_threshold(5, 1, 1)  # collect (and run finalizers) often, inside the parses
    sys.setswitchinterval(1e-6)
    try:
        with ThreadPoolExecutor(max_workers=8) as pool:
            results = list(pool.map(compose, range(120)))
    finally:
        gc.set_threshold(*thresholds)
        sys.setswitchinterval(interval)
    assert all(result == expected for result in results)


# --------------------------------------------------------------------------- fold_constants

BRANCHY = '''
def f(x):
    """Every kind of test fold_constants reduces, with logged operands."""
    for i in range(x.shape[0]):
        if FLAG:
            x[i] += 1.0
        if not FLAG:
            x[i] -= 1.0
        if FLAG and probe("and", x[i] > 0.0):
            x[i] *= 2.0
        if OTHER or probe("or", x[i] > 1.0):
            x[i] += 10.0
        elif FLAG:
            x[i] += 100.0
        else:
            x[i] += 1000.0
        if probe("late", True) and FLAG:  # a constant after a live operand is not dropped
            x[i] += SCALE
    return x
'''


def probe_namespace(log: list) -> dict:
    def probe(tag, value):
        log.append((tag, bool(value)))
        return value

    return {"probe": probe}


@pytest.mark.parametrize("flag", [False, True])
@pytest.mark.parametrize("other", [False, True])
def test_folded_source_computes_what_the_source_with_the_globals_computes(flag, other):
    constants = {"FLAG": flag, "OTHER": other, "SCALE": 0.5}
    new = fold_constants(textwrap.dedent(BRANCHY), constants)
    names = {n.id for n in ast.walk(ast.parse(new)) if isinstance(n, ast.Name)}
    assert not names & set(constants)  # every constant was folded in
    log0, log1 = [], []
    x = np.array([-1.0, 0.5, 2.0])
    before, _ = run(BRANCHY, {}, "f", x.copy(), extra={**constants, **probe_namespace(log0)})
    after, _ = run(new, {}, "f", x.copy(), extra=probe_namespace(log1))
    np.testing.assert_array_equal(after, before)
    assert log1 == log0  # the same operands evaluated, in the same order


def test_the_branch_not_taken_is_gone():
    new = fold_constants(textwrap.dedent(BRANCHY), {"FLAG": False, "OTHER": True, "SCALE": 0.5})
    assert "*= 2.0" not in new and "+= 1.0" not in new and "+= 100.0" not in new
    assert "-= 1.0" in new and "+= 10.0" in new and "probe('late', True) and False" in new


def test_an_emptied_block_becomes_pass_and_a_function_without_the_names_is_unchanged():
    source = "def f(x):\n    for i in range(3):\n        if FLAG:\n            x[i] = 1.0\n    return x\n"
    new = fold_constants(source, {"FLAG": False})
    assert run(new, {}, "f", np.zeros(3))[0].tolist() == [0.0, 0.0, 0.0]
    assert "pass" in new
    assert fold_constants(source, {"OTHER": True}) is source


def test_assigning_a_constant_is_refused():
    with pytest.raises(ValueError, match="compile-time constant 'FLAG' is assigned"):
        fold_constants("def f(x):\n    FLAG = 1\n    return x\n", {"FLAG": True})
