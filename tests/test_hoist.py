"""The composer's hoisting of block-invariant statements out of the driver's time loop
(``dcgame.engine.inline.hoist_block_invariants``).

What moves must give, before the loop, the value it gave at every step, and the function must
compute the same: the oracle is plain Python, original and transformed source run side by side on
the same numpy inputs (the loop writes through the views the hoisted statements take, and reads
them back). What may read an array element that the loop writes, allocates, calls, or depends on
the step stays in the loop.
"""

from __future__ import annotations

import ast
import textwrap

import numpy as np

from dcgame.engine import compose
from dcgame.engine.inline import hoist_block_invariants
from dcgame.engine.kernels import driver

TUPLES = ("cst", "wsp")
STATES = ("st",)

PROGRAM = """
def block(k0, k1, cst, wsp, st, arr, out):
    total = 0.0
    for k in range(k0, k1):
        a, (b, c) = cst
        w0 = wsp[0]
        n = a.shape[0]
        m = n * 2 + 1 - n // 2
        row = st[0]
        pair = st[1:3].reshape((2, n))
        s0, s1 = c
        e = arr[0]
        w1 = wsp[1]
        v = w1[0]
        kk = k + n
        t = n + e
        f = a.sum()
        if k > 0:
            g = a.shape[0]
            total += g
        w0[k % n] += 1.0
        row[k % n] += w0[0] + s0 + s1 * m
        pair[1, k % n] = row[0] + v
        arr[0] += 0.5
        w1[0] += 1.0
        total += t + f + kk + e
        out[k] = total + pair.sum() + b
    return total
"""

MOVED = ["a, (b, c) = cst", "w0 = wsp[0]", "n = a.shape[0]", "m = n * 2 + 1 - n // 2", "row = st[0]",
         "pair = st[1:3].reshape((2, n))", "s0, s1 = c", "w1 = wsp[1]"]  # fmt: skip
KEPT = ["e = arr[0]", "v = w1[0]", "kk = k + n", "t = n + e", "f = a.sum()", "g = a.shape[0]"]


def _inputs():
    rng = np.random.default_rng(3)
    a = rng.standard_normal(4)
    cst = (a, (2.5, np.array([0.25, -1.0])))
    wsp = (np.zeros(4), np.array([0.5, 1.5]))
    return cst, wsp, rng.standard_normal((3, 4)), np.array([1.0, 2.0]), np.zeros(7)


def _run(source: str, k0: int = 0, k1: int = 7):
    namespace: dict = {"np": np}
    exec(source, namespace)
    cst, wsp, st, arr, out = _inputs()
    total = namespace["block"](k0, k1, cst, wsp, st, arr, out)
    return total, st, arr, out, wsp


def _loop_of(source: str) -> ast.For:
    return next(n for n in ast.walk(ast.parse(source)) if isinstance(n, ast.For))


def test_the_invariant_statements_move_in_order_and_the_rest_stays():
    new = hoist_block_invariants(textwrap.dedent(PROGRAM), "block", "k", TUPLES, STATES)
    fn = ast.parse(new).body[0]
    before_loop = [ast.unparse(s) for s in fn.body[1:-2]]
    assert before_loop == MOVED
    in_loop = {ast.unparse(s) for s in ast.walk(_loop_of(new)) if isinstance(s, ast.Assign)}
    assert set(KEPT) <= in_loop and not set(MOVED) & in_loop


def test_the_hoisted_function_computes_what_the_original_computes():
    source = textwrap.dedent(PROGRAM)
    new = hoist_block_invariants(source, "block", "k", TUPLES, STATES)
    for k0, k1 in [(0, 7), (2, 5), (0, 1)]:
        before, after = _run(source, k0, k1), _run(new, k0, k1)
        assert before[0] == after[0]
        for x, y in zip(before[1:-1], after[1:-1], strict=True):
            np.testing.assert_array_equal(x, y)  # the writes through the views stay written
        for x, y in zip(before[-1], after[-1], strict=True):
            np.testing.assert_array_equal(x, y)


def test_names_assigned_twice_read_first_or_bound_by_the_loop_stay():
    source = textwrap.dedent('''
    def block(k0, k1, cst, wsp, st, out):
        for k in range(k0, k1):
            out[k] = len(out)
            a, b = cst
            a = a * 1.0
            n = b.shape[0]
            out[k] += n
            x = y
            y = cst[0]
            q = k
            z = q.shape[0]
    ''')  # fmt: skip
    new = hoist_block_invariants(source, "block", "k", TUPLES, STATES)
    loop = _loop_of(new)
    kept = [ast.unparse(s) for s in loop.body]
    assert "a, b = cst" in kept  # a is assigned again in the loop
    assert "y = cst[0]" in kept  # y is read before it (the previous step's y)
    assert "z = q.shape[0]" in kept  # q is bound in the loop
    assert "n = b.shape[0]" in kept  # b is bound by a statement that stays
    assert new is source  # nothing moved


def test_an_element_of_a_tuple_used_elsewhere_in_the_loop_is_not_unpacked_before_it():
    """An element unpacked from a constants or workspace tuple may be an array: unpacking or
    indexing it reads its elements, so it moves only if the loop reads that name nowhere else."""
    source = textwrap.dedent("""
    def block(k0, k1, cst, wsp, st, out):
        for k in range(k0, k1):
            w = wsp[0]
            w[0] = float(k)
            first, second = w
            out[k] = first + second
    """)
    new = hoist_block_invariants(source, "block", "k", TUPLES, STATES)
    assert [ast.unparse(s) for s in _loop_of(new).body][1] == "first, second = w"
    namespace: dict = {}
    exec(new, namespace)
    out = np.zeros(3)
    namespace["block"](0, 3, (), (np.array([0.0, 10.0]),), None, out)
    np.testing.assert_array_equal(out, [10.0, 11.0, 12.0])


def test_nothing_to_move_leaves_the_source_as_it_is():
    source = "def block(k0, k1, out):\n    for k in range(k0, k1):\n        out[k] = k\n"
    assert hoist_block_invariants(source, "block", "k", TUPLES, STATES) is source
    assert hoist_block_invariants(source, "block", "j", TUPLES, STATES) is source


def test_the_kernel_unpacks_its_constants_once_per_block():
    """In the paper's kernel every component's constants and workspace are unpacked before the
    time loop, and no unpacking of a driver tuple is left inside it."""
    from dcgame.components.control import BeliefLQR
    from dcgame.components.detectors import TemperedBayes
    from dcgame.components.excitation import NoExcitation
    from dcgame.components.metrics import PaperMetrics
    from dcgame.components.observers import KalmanBank

    source = compose.kernel_source([KalmanBank, TemperedBayes, BeliefLQR, NoExcitation, PaperMetrics], 16)
    fn = next(n for n in ast.parse(source).body if isinstance(n, ast.FunctionDef) and n.name == "run_block")
    loops = [n for n in ast.walk(fn) if isinstance(n, ast.For)]
    loop = next(n for n in loops if ast.unparse(n.target) == driver.TIME_LOOP)
    unpacked_in_loop = {
        n.value.id
        for n in ast.walk(loop)
        if isinstance(n, ast.Assign) and isinstance(n.value, ast.Name) and n.value.id in driver.BLOCK_TUPLES
    }
    assert unpacked_in_loop == set()
    group = next(n for n in fn.body if isinstance(n, ast.For))
    before = [ast.unparse(s) for s in group.body[: group.body.index(loop)]]
    for tuple_name in ("obs_c", "det_c", "ctl_c", "met_c", "dw", "cw"):
        assert any(line.endswith(f"= {tuple_name}") for line in before), tuple_name


DISPATCH = """
def block(k0, k1, cst, wsp, st, out):
    code = cst[0]
    for k in range(k0, k1):
        if code == 0:
            c0 = cst[1]
            a0, s0 = c0
            n0 = a0.shape[0]
            row0 = st[0]
            row0[k % n0] += a0[k % n0] * s0
            out[k] = row0.sum()
        elif code == 1:
            c1 = cst[2]
            (b1,) = c1
            w1 = wsp[0]
            n1 = b1.shape[0]
            w1[k % n1] += b1[k % n1]
            out[k] = w1.sum() + n1
        else:
            out[k] = -1.0
"""


def _dispatch_inputs(code: int):
    cst = (code, (np.arange(4.0), 0.5), (np.arange(3.0) + 1.0,))
    return cst, (np.zeros(3),), np.ones((2, 4)), np.zeros(6)


def test_the_tuple_parts_of_a_branch_selected_by_an_invariant_code_move_in_front_of_the_loop():
    """A component dispatched by an integer code (its ``if`` decided the same at every step): what a
    branch unpacks from the constants and workspaces and the shapes it reads move in front of the
    loop, out of the branch; a view of a state row stays in its branch (in a branch not run the
    row may not exist). Every code computes what it computed before."""
    source = textwrap.dedent(DISPATCH)
    new = hoist_block_invariants(source, "block", "k", TUPLES, STATES)
    fn = ast.parse(new).body[0]
    before_loop = [ast.unparse(s) for s in fn.body[1:-1]]
    assert before_loop == ["c0 = cst[1]", "a0, s0 = c0", "n0 = a0.shape[0]", "c1 = cst[2]", "b1, = c1",
                           "w1 = wsp[0]", "n1 = b1.shape[0]"]  # fmt: skip
    in_loop = {ast.unparse(s) for s in ast.walk(_loop_of(new)) if isinstance(s, ast.Assign)}
    assert "row0 = st[0]" in in_loop and not set(before_loop) & in_loop
    for code in (0, 1, 2):
        results = []
        for text in (source, new):
            namespace: dict = {"np": np}
            exec(text, namespace)
            cst, wsp, st, out = _dispatch_inputs(code)
            namespace["block"](0, 6, cst, wsp, st, out)
            results.append((st, wsp[0], out))
        for x, y in zip(*results, strict=True):
            np.testing.assert_array_equal(x, y)


def test_a_branch_on_the_step_keeps_its_statements():
    source = textwrap.dedent("""
    def block(k0, k1, cst, wsp, st, out):
        for k in range(k0, k1):
            if k % 2 == 0:
                c = cst[0]
                out[k] = c.shape[0]
    """)
    assert hoist_block_invariants(source, "block", "k", TUPLES, STATES) is source
