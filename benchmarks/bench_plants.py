"""Issue 13's speed picture in one run: three plants, three paths, and the whole command.

For each plant — the paper's Part II workload, ``examples/motor.toml`` (3 states, 3 modes) and a
random 4-state, 2-input, 3-mode plant (seeded, every mode stabilisable and detectable) — it prints
trajectory-steps per second (medians of ``--repeats``) of

- the plain per-step loop of ``tests/oracle.py`` (scipy's DARE every step), a few trajectories;
- the exact compiled engine (``kernel="auto"``: the lanes layout, 16 lanes), ``--trajectories`` of them;
- the gain table, on two-mode plants only (``n/a`` otherwise);

the mean Newton–Kleinman iterations per step of the warm-started DARE, the counted flops per
step (:func:`dcgame.engine.flops_per_step`) and the achieved GFlop/s, so plants of different size
compare by flop rate. The exact engine runs once per warm start of the belief LQR
(``BeliefLQR.warm_start``: ``previous``, the default, against ``reuse`` and ``predict``), the
three alternating within each repeat, with the iterations, the reused steps per step and the rate
ratio against ``previous``; a fourth workload, the paper plant under the IMM rule (a belief that
moves at every step), gets the same rows. Then it runs ``dcgame reproduce --mc MC --no-figures``
in this process (after one untimed run) and as a fresh process, alternating, and reports their
wall times, trajectory-step rates and, in this process, the fraction of the CPU time spent inside
the compiled kernel (thread time of the kernel calls, which release the GIL, over the process CPU
time). A fresh process's fixed costs are then timed from inside child processes: interpreter start
and exit, imports split by package (``-X importtime``), and the first call's loading of the cached
kernels. Last, one line per target of issue 13 with what limits it, from these measurements and the
machine's dgemm rate. Kernels are compiled before anything is timed.

Run: ``python benchmarks/bench_plants.py [--trajectories 4000] [--repeats 3] [--mc 1000]``
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_engine import load_oracle, timed  # noqa: E402
from bench_kernel import dgemm_rate  # noqa: E402
from dcgame.changedetection import IMMDetector  # noqa: E402
from dcgame.components.control import BeliefLQR  # noqa: E402
from dcgame.engine import flops_per_step, simulate  # noqa: E402
from dcgame.engine.kernels.dense import FLOPS_PER_NEWTON_ITERATION  # noqa: E402
from dcgame.experiment import toml as study_toml  # noqa: E402
from dcgame.experiment.presets import paper_study  # noqa: E402
from dcgame.gaintable import build_gain_table  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def random_plant_study(seed: int = 4, n: int = 4, m: int = 2, p: int = 2, modes: int = 3) -> str:
    """TOML text of a study on a random plant: A_i with spectral radius 1.05 (open-loop unstable,
    as the paper's), B_i, C_i Gaussian; a periodic schedule cycling through the modes."""
    rng = np.random.default_rng(seed)

    def matrix(a: np.ndarray) -> str:
        return "[" + ", ".join("[" + ", ".join(f"{v:.6f}" for v in row) + "]" for row in a) + "]"

    lines = ['title = "random 4-state, 2-input, 3-mode plant (bench_plants.py)"', "horizon = 600", "",
             "[plant]", f"W = {[0.01] * n}", f"V = {[0.01] * p}", f"likelihood_cov = {[0.04] * p}",
             f"Q = {[1.0] * n}", f"x0 = {[1.0] * n}"]  # fmt: skip
    for i in range(modes):
        a = rng.standard_normal((n, n))
        a *= 1.05 / max(abs(np.linalg.eigvals(a)))
        b, c = rng.standard_normal((n, m)), rng.standard_normal((p, n))
        lines += ["", "[[plant.modes]]", f'name = "mode{i}"', f"A = {matrix(a)}", f"B = {matrix(b)}",
                  f"C = {matrix(c)}"]  # fmt: skip
    lines += ["", "[controller]", "r_s = [0.25, 1.0, 4.0, 16.0]", "baseline_r_s = 0.25", "",
              "[[schedules]]", 'name = "cycle"', 'kind = "periodic"', "H = 200",
              f"cycle = {[f'mode{i}' for i in range(modes)]}", "", "[[scenarios]]", 'name = "cycle_beta1"',
              'schedule = "cycle"', "beta = 1", "", "[seeds]", "start = 1018", "count = 1000"]  # fmt: skip
    return "\n".join(lines) + "\n"


def plant_sweeps(trajectories: int):
    """(label, sweep) with about ``trajectories`` trajectories each."""
    paper = paper_study()
    part = paper.parts[-1]
    sweep = paper.sweep(part)
    yield "paper (Part II)", sweep.with_seeds(tuple(range(1018, 1018 + max(1, trajectories // 35))))
    motor = study_toml.parse_study(study_toml.load_study_file(ROOT / "examples" / "motor.toml"))
    sweep = motor.sweep(motor.parts[-1])
    per_seed = len(sweep.scenarios) * len(sweep.r_s)
    yield "examples/motor.toml", sweep.with_seeds(tuple(range(1018, 1018 + max(1, trajectories // per_seed))))
    with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as handle:
        handle.write(random_plant_study())
    try:
        study = study_toml.parse_study(study_toml.load_study_file(handle.name))
    finally:
        os.unlink(handle.name)
    sweep = study.sweep(study.parts[-1])
    per_seed = len(sweep.scenarios) * len(sweep.r_s)
    yield "random n=4 m=2 M=3", sweep.with_seeds(tuple(range(1018, 1018 + max(1, trajectories // per_seed))))


@contextlib.contextmanager
def kernel_clock():
    """Sum of thread CPU time spent inside compiled kernel calls while the block runs."""
    from dcgame.engine import compiled

    spent = [0.0]
    lock = threading.Lock()
    original = compiled._loaded

    def timed_loaded(dispatcher, lanes):
        kernel = original(dispatcher, lanes)

        def call(*args):
            start = time.thread_time()
            try:
                return kernel(*args)
            finally:
                with lock:
                    spent[0] += time.thread_time() - start

        return call

    compiled._loaded = timed_loaded
    try:
        yield spent
    finally:
        compiled._loaded = original


WARM_STARTS = ("previous", "reuse", "predict", "table")  # "table": two-mode plants only
# The 16-lane kernel by name: kernel="auto" runs a batch under 1e7 trajectory-steps in the 1-lane
# layout while the 16-lane kernel is not compiled yet (dcgame.engine.auto_layout).
LANES = "lanes"


def exact_runs(model, batch, repeats: int, detector=None) -> dict[str, tuple[float, np.ndarray, float]]:
    """{warm start: (median wall seconds, dare_stats summed over trajectories, median process CPU
    seconds)}; the warm starts alternate within each repeat, so a change of load hits them alike,
    and the CPU time (all threads) is less sensitive to the other jobs of a shared machine."""
    starts = [ws for ws in WARM_STARTS if ws != "table" or model.n_modes == 2]
    controls = {ws: BeliefLQR(warm_start=ws) for ws in starts}
    stats = {ws: simulate(model, batch, detector=detector, control=c, kernel=LANES).dare_stats.sum(axis=0)
             for ws, c in controls.items()}  # fmt: skip
    wall: dict[str, list[float]] = {ws: [] for ws in starts}
    cpu: dict[str, list[float]] = {ws: [] for ws in starts}
    for _ in range(repeats):
        for ws, control in controls.items():
            start, cpu0 = time.perf_counter(), time.process_time()
            simulate(model, batch, detector=detector, control=control, kernel=LANES)
            wall[ws].append(time.perf_counter() - start)
            cpu[ws].append(time.process_time() - cpu0)
    return {ws: (statistics.median(wall[ws]), stats[ws], statistics.median(cpu[ws])) for ws in starts}


def print_row(label, path, rate, loop_rate, iters, fl, extra="") -> None:
    rate_s = f"{rate:>13,.0f}" if rate else f"{'n/a':>13}"
    ratio = f"{rate / loop_rate:>8.0f}" if rate and loop_rate else f"{'':>8}"
    it = f"{iters:>11.3f}" if iters is not None else f"{'':>11}"
    fl_s = f"{fl:>10,.0f}" if fl else f"{'':>10}"
    gf = f"{rate * fl / 1e9:>8.2f}" if fl and rate else f"{'':>8}"
    print(f"{label:<22} {path:<28} {rate_s} {ratio} {it} {fl_s} {gf}{extra}")


def print_exact(label, runs, steps, loop_rate, flops) -> dict[str, float]:
    """The exact-engine rows of one workload; returns {warm start: rate}."""
    base_t, base_stats, base_cpu = runs["previous"]
    rates = {}
    for ws, (t, stats, cpu) in runs.items():
        newton, reused = stats[0] / steps, stats[2] / steps
        rates[ws] = steps / t
        extra = f"   reused/step {reused:.3f}, doublings/step {stats[1] / steps:.4f}"
        extra += f", {steps / cpu:,.0f} per CPU-s"
        if ws != "previous":
            extra += (f"; vs previous: x{base_t / t:.2f} wall rate, x{base_cpu / cpu:.2f} per CPU-s, "
                      f"x{stats[0] / base_stats[0]:.2f} iterations")  # fmt: skip
        fl = flops(newton) if flops else None
        print_row(label, f"exact engine, {ws}", steps / t, loop_rate, newton, fl, extra)
    return rates


def measure_plant(label: str, sweep, oracle, repeats: int, loop_trajectories: int) -> dict:
    """Print the rows of one plant: per-step loop, exact engine (each warm start), gain table
    (two modes); returns the figures the targets' lines need."""
    batch, _ = sweep.streaming_batch()
    model = sweep.model
    steps = batch.size * sweep.horizon
    simulate(model, sweep.with_seeds(sweep.seeds[:1]).streaming_batch()[0], kernel=LANES)  # compile
    n, m, p, M = model.n_states, model.n_inputs, model.n_outputs, model.n_modes
    scenario = sweep.scenarios[0]
    modes = scenario.schedule.modes(sweep.horizon)
    cases = [
        (sweep.r_s[j % len(sweep.r_s)], sweep.seeds[j % len(sweep.seeds)]) for j in range(loop_trajectories)
    ]

    def loop() -> None:
        # One BLAS thread: on 3x3 matrices a threaded BLAS only waits for its threads (measured
        # 25x slower on the loaded machine).
        with threadpool_limits(limits=1):
            for r, s in cases:
                oracle.simulate_one(model, modes, r, scenario.beta, s)

    loop_rate = len(cases) * sweep.horizon / min(timed(loop, 1))
    print_row(label, "per-step loop (scipy)", loop_rate, loop_rate, None, None)
    runs = exact_runs(model, batch, repeats)
    rates = print_exact(label, runs, steps, loop_rate, lambda it: flops_per_step(n, m, p, M, it))
    out = {"rates": rates, "runs": runs, "steps": steps, "trajectories": batch.size, "dims": (n, m, p, M),
           "table_rate": None}  # fmt: skip
    if M == 2:
        table = build_gain_table(model, batch.R)
        simulate(model, batch, gain_table=table, kernel=LANES)
        tabled = lambda: simulate(model, batch, gain_table=table, kernel=LANES)  # noqa: E731
        t_table = statistics.median(timed(tabled, repeats))
        print_row(label, "gain table", steps / t_table, loop_rate, None, flops_per_step(n, m, p, M, 0.0))
        out["table_rate"] = steps / t_table
    else:
        print_row(label, "gain table (two modes only)", None, None, None, None)
    print(f"{'':<22} ({batch.size} trajectories x T={sweep.horizon}; n={n} m={m} p={p} M={M})")
    return out


def measure_imm(trajectories: int, repeats: int) -> dict:
    """The exact engine on the paper's Part II batch under the IMM rule, each warm start."""
    sweep = paper_study().sweep(paper_study().parts[-1])
    sweep = sweep.with_seeds(tuple(range(1018, 1018 + max(1, trajectories // 35))))
    batch, _ = sweep.streaming_batch()
    detector = IMMDetector()
    one_seed = sweep.with_seeds(sweep.seeds[:1]).streaming_batch()[0]
    simulate(sweep.model, one_seed, detector=detector, kernel=LANES)  # compile
    steps = batch.size * sweep.horizon
    runs = exact_runs(sweep.model, batch, repeats, detector=detector)
    # The counted flops model the Kalman bank, not the IMM's mixed filters: no flop columns here.
    rates = print_exact("paper, imm rule", runs, steps, None, None)
    print(f"{'':<22} ({batch.size} trajectories x T={sweep.horizon}; the IMM's observer and detector)")
    return {"rates": rates, "runs": runs, "steps": steps}


def print_targets(plants: dict, imm: dict, whole: dict | None, peak: float) -> None:
    """One line per issue-13 target: reached or not, and what limits it, from the measurements."""

    def verdict(ok: bool) -> str:
        return "reached" if ok else "NOT reached"

    paper = plants["paper (Part II)"]
    n, m, p, M = paper["dims"]
    best = max(paper["rates"], key=paper["rates"].get)
    rate = paper["rates"][best]
    newton = paper["runs"][best][1][0] / paper["steps"]
    fl = flops_per_step(n, m, p, M, newton)
    dare = newton * FLOPS_PER_NEWTON_ITERATION(n, m) / fl
    table = paper["table_rate"]
    print(f"\nissue 13's targets (machine dgemm rate, BLAS on all cores: {peak / 1e9:.1f} GFlop/s):")
    # What one Newton iteration costs in time: the CPU time the predictor saved per iteration it
    # saved (group effects included: a lane's saved iteration counts only if its mates' are too).
    (_, it_prev, cpu_prev), (_, it_pred, cpu_pred) = paper["runs"]["previous"], paper["runs"]["predict"]
    saved = it_prev[0] - it_pred[0]
    per_iteration = (cpu_prev - cpu_pred) / saved if saved > 0 else float("nan")
    print(
        f"- exact engine >= 1e7 traj-steps/s on the paper workload: {verdict(rate >= 1e7)}, {rate:,.0f} "
        f"({best}; the default 'previous': {paper['rates']['previous']:,.0f}). Limits: the DARE is "
        f"{dare:.0%} of the step's counted flops at {newton:.2f} "
        f"iterations/step; the step without any DARE (the gain table) runs at {table:,.0f} "
        f"({table / 1e7:.2f} of the target); {rate * fl / 1e9:.2f} GFlop/s = {rate * fl / peak:.1%} of "
        "dgemm: the small-matrix, per-lane code, not the flop count, bounds the rate"
    )
    per_step = it_prev[0] / paper["steps"]
    flop_share = per_step * FLOPS_PER_NEWTON_ITERATION(n, m) / flops_per_step(n, m, p, M, per_step)
    if per_iteration > 0:
        print(
            f"  each Newton iteration the predictor saved saved {per_iteration * 1e9:.0f} CPU-ns, so the "
            f"{per_step:.2f} iterations/step of 'previous' are about "
            f"{it_prev[0] * per_iteration / cpu_prev:.0%} of its CPU time (their share of the counted "
            f"flops: {flop_share:.0%})"
        )
    else:  # the predictor saved iterations but no CPU time: no cost per iteration can be read off
        print(
            f"  the predictor saved {saved / paper['steps']:.2f} Newton iterations/step but no CPU time in "
            f"this run (its CPU time was {cpu_pred / cpu_prev:.2f}x that of 'previous'), so no cost per "
            f"iteration is estimated (their share of the counted flops: {flop_share:.0%})"
        )
    for label, plant in plants.items():
        if plant is paper:
            continue
        ws = max(plant["rates"], key=plant["rates"].get)
        it = plant["runs"][ws][1][0] / plant["steps"]
        ratio = plant["rates"][ws] * flops_per_step(*plant["dims"], it) / (rate * fl)
        print(f"- {label}: flop rate >= 0.5 x the paper plant's: {verdict(ratio >= 0.5)} ({ratio:.2f}, "
              "each with its fastest warm start)")  # fmt: skip
    it_prev = imm["runs"]["previous"][1][0] / imm["steps"]
    it_pred = imm["runs"]["predict"][1][0] / imm["steps"]
    it_table = imm["runs"]["table"][1][0] / imm["steps"]
    speed = imm["rates"]["table"] / imm["rates"]["previous"]
    print(
        f"- warm start near one iteration when the belief moves (IMM rule): {verdict(it_table <= 1.5)}, "
        f"{it_table:.2f} iterations/step from the P table ('table', two-mode plants; x{speed:.2f} the "
        f"default's wall rate), {it_pred:.2f} with the predictor, {it_prev:.2f} from P_(k-1): the belief "
        "moves by about 1e-2 per step, where a linear extrapolation of P(pi) still leaves a few iterations; "
        "on plants with three or more modes only the predictor applies"
    )
    if whole is not None:
        base_t, _, base_cpu = paper["runs"]["previous"]  # reproduce runs the default warm start
        rate_of = paper["steps"] / base_t  # the engine's wall rate with the default warm start
        ratio = whole["steps"] / whole["wall"] / rate_of
        cpu_ratio = whole["steps"] / whole["cpu"] / (paper["steps"] / base_cpu)
        fresh = whole["steps"] / whole["fresh_wall"] / rate_of
        fixed = whole["fresh_wall"] - whole["wall"]
        # The seeds at which a fresh process's fixed costs are 15 % of its time (at this rate).
        break_even = fixed / (0.15 / 0.85) * rate_of / (35 * 600)
        print(
            f"- whole command within 15 % of the engine: {verdict(ratio >= 0.85)} in this process "
            f"({ratio:.2f} of the engine's wall rate with the default warm start, {cpu_ratio:.2f} of its "
            f"rate per CPU-s); as a fresh process {fresh:.2f}: its {fixed:.2f} s of imports and kernel "
            f"loading do not grow with the work, and are 15 % of the engine's time from about "
            f"{break_even:,.0f} seeds on"
        )
        costs = whole["fixed"]
        allowed = whole["steps"] / (0.85 * rate_of) - whole["wall"]
        others = costs["start_up"] + sum(v for g, v in costs["split"].items() if g != "dcgame")
        engine_time = whole["steps"] / rate_of
        ceiling = engine_time / (engine_time + others)  # dcgame's time outside the kernel at zero
        print(
            f"  what limits a fresh process at {whole['steps'] // (35 * 600):,} seeds: 0.85 allows "
            f"{max(allowed, 0.0):.2f} s of fixed costs beyond this process's run; the interpreter and the "
            f"imports of numba, pandas/pyarrow, scipy and numpy alone take {others:.2f} s, dcgame's own "
            f"modules {costs['split']['dcgame']:.2f} s, loading the cached kernels {costs['loading']:.2f} s "
            f"(mostly numba setting itself up on its first cached function). With all of dcgame's own "
            f"time outside the kernel at zero, the fresh ratio would be {ceiling:.2f}"
        )
        if ratio > 1.0:  # the command cannot outrun its own kernel: the baseline was slow
            print(
                f"  (above 1: this run's engine baseline, {paper['trajectories']} trajectories split "
                "over the threads, ran slower than the command's chunks; benchmarks/"
                "bench_whole_command.py compares against a larger batch, alternating in one process)"
            )
        print(
            f"- reproduce --mc 10000 under 30 s: not run here; at this whole-command rate it takes about "
            f"{10000 * 35 * 600 / (whole['steps'] / whole['wall']) + fixed:.0f} s as a fresh process "
            "(limit: the engine's rate on this machine)"
        )


# A fresh process's fixed costs, timed from inside it: the imports of ``dcgame reproduce`` (every
# module it loads before its first chunk), then the command at ``--mc 1`` twice: the first call
# also loads the kernels from numba's on-disk cache and makes the imports the command defers.
FIXED_COST_CHILD = """
import contextlib, gc, json, os, sys, time
start = time.perf_counter()
import dcgame.cli, dcgame.commands.reproduce
imported = time.perf_counter()
calls = []
with open(os.devnull, "w") as sink, contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
    for name in ("first", "second"):
        begin = time.perf_counter()
        words = ["reproduce", "--mc", "1", "--no-figures", "--out", os.path.join(sys.argv[1], name)]
        code = dcgame.cli.main(words)
        calls.append(time.perf_counter() - begin)
        if code:
            raise SystemExit(code)
gc.freeze()  # as dcgame.cli.console_main does before the interpreter's exit
print(json.dumps({"imports": imported - start, "first": calls[0], "second": calls[1],
                  "inside": time.perf_counter() - start}))
"""

# Top-level packages reported by name in the import split; the rest is "other".
IMPORT_GROUPS = {"numba": ("numba", "llvmlite"), "pandas": ("pandas", "pyarrow"), "scipy": ("scipy",),
                 "numpy": ("numpy",), "dcgame": ("dcgame",)}  # fmt: skip


def import_split(stderr: str) -> dict[str, float]:
    """Seconds of import self-time per group of :data:`IMPORT_GROUPS` (and ``other``), from the
    ``-X importtime`` lines of a child's stderr."""
    split = dict.fromkeys([*IMPORT_GROUPS, "other"], 0.0)
    for line in stderr.splitlines():
        if not line.startswith("import time:") or "self [us]" in line:
            continue
        own, _, name = line[len("import time:") :].split("|")
        top = name.strip().split(".")[0]
        group = next((g for g, tops in IMPORT_GROUPS.items() if top in tops), "other")
        split[group] += int(own) / 1e6
    return split


def measure_fixed_costs(repeats: int) -> dict:
    """What a fresh ``python -m dcgame reproduce`` pays before and around its work, whatever the
    seeds: interpreter start, imports (split by package with ``-X importtime``, scaled to the imports'
    wall time without it) and the first call's extra (kernels loaded from numba's on-disk cache,
    deferred imports). Medians of ``repeats`` child processes."""
    runs = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as out:
            start = time.perf_counter()
            done = subprocess.run([sys.executable, "-c", FIXED_COST_CHILD, out], check=True,
                                  capture_output=True, text=True)  # fmt: skip
            wall = time.perf_counter() - start
        timeline = json.loads(done.stdout.strip().splitlines()[-1])
        runs.append((wall - timeline["inside"], timeline["imports"], timeline["first"] - timeline["second"]))
    start_up, imports, loading = (statistics.median(r[i] for r in runs) for i in range(3))
    with tempfile.TemporaryDirectory() as out:
        traced = subprocess.run([sys.executable, "-X", "importtime", "-c", FIXED_COST_CHILD, out], check=True,
                                capture_output=True, text=True)  # fmt: skip
    split = import_split(traced.stderr)
    scale = imports / sum(split.values())
    return {"start_up": start_up, "imports": imports, "loading": loading,
            "split": {group: seconds * scale for group, seconds in split.items()}}  # fmt: skip


def measure_whole_command(mc: int, repeats: int) -> dict:
    """``dcgame reproduce --mc MC --no-figures``: in this process (kernels loaded, after one
    untimed run) and as a fresh ``python -m dcgame`` process (imports and the kernels' loading
    from the on-disk cache included); medians of ``repeats`` each, alternating."""
    from dcgame.cli import main as cli_main

    def in_process() -> tuple[float, float, float]:
        with tempfile.TemporaryDirectory() as out, kernel_clock() as spent, open(os.devnull, "w") as sink:
            cpu0 = resource.getrusage(resource.RUSAGE_SELF)
            start = time.perf_counter()
            with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
                code = cli_main(["reproduce", "--mc", str(mc), "--no-figures", "--out", out])
            wall = time.perf_counter() - start
            cpu1 = resource.getrusage(resource.RUSAGE_SELF)
        if code != 0:
            raise SystemExit(f"dcgame reproduce exited {code}")
        return wall, (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime), spent[0]

    def fresh() -> tuple[float, float]:
        with tempfile.TemporaryDirectory() as out:
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            start = time.perf_counter()
            command = [sys.executable, "-m", "dcgame", "reproduce", "--mc", str(mc), "--no-figures"]
            command += ["--out", out]
            subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            wall = time.perf_counter() - start
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
        return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)

    in_process()  # loads the command's kernels and imports its modules: not timed
    inside, outside = [], []
    for _ in range(repeats):
        inside.append(in_process())
        outside.append(fresh())
    steps = mc * 35 * 600
    wall, cpu, kernel = (statistics.median(v[i] for v in inside) for i in range(3))
    fresh_wall, fresh_cpu = (statistics.median(v[i] for v in outside) for i in range(2))
    print(
        f"\ndcgame reproduce --mc {mc} --no-figures, medians of {repeats}: in this process {wall:.2f} s "
        f"wall, {cpu:.2f} CPU-s, {steps / wall:,.0f} Part II trajectory-steps/s, {kernel / cpu:.0%} of "
        f"the CPU time inside the kernel; as a fresh process {fresh_wall:.2f} s wall, {fresh_cpu:.2f} "
        f"CPU-s, {steps / fresh_wall:,.0f} steps/s (+{fresh_wall - wall:.2f} s: imports and the "
        "kernels' loading from the on-disk cache)"
    )
    fixed = measure_fixed_costs(repeats)
    parts = ", ".join(f"{group} {seconds:.2f}" for group, seconds in fixed["split"].items())
    print(
        f"a fresh process's fixed costs, timed inside it (medians of {repeats}): interpreter start and exit "
        f"{fixed['start_up']:.2f} s, imports {fixed['imports']:.2f} s ({parts}; split by -X importtime), "
        f"the first call's kernel loading from numba's cache and deferred imports {fixed['loading']:.2f} s"
    )
    return {"wall": wall, "cpu": cpu, "fresh_wall": fresh_wall, "steps": steps, "fixed": fixed}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trajectories", type=int, default=4000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--loop-trajectories", type=int, default=2)
    parser.add_argument("--mc", type=int, default=1000, help="seeds of the whole-command run (0: skip)")
    parser.add_argument("--command-repeats", type=int, default=3, help="runs of the command, each way")
    args = parser.parse_args()
    oracle = load_oracle()
    print(f"{'plant':<22} {'path':<28} {'traj-steps/s':>13} {'x loop':>8} {'Newton/step':>11} "
          f"{'flops/step':>10} {'GFlop/s':>8}")  # fmt: skip
    plants = {}
    for label, sweep in plant_sweeps(args.trajectories):
        plants[label] = measure_plant(label, sweep, oracle, args.repeats, args.loop_trajectories)
    imm = measure_imm(args.trajectories, args.repeats)
    whole = None
    if args.mc:
        whole = measure_whole_command(args.mc, args.command_repeats)
    print_targets(plants, imm, whole, dgemm_rate())


if __name__ == "__main__":
    main()
