"""Prototype for issue 30, item 1: one kernel that dispatches the built-in detectors by an integer
code, against today's kernel specialised to one detector, in one paired run.

``DispatchDetector`` is an ordinary detector component, so the composer builds its kernel as any
other: its compiled step branches on ``const[0]`` (the slot of the detector it runs) and calls that
detector's compiled step with its own constants and workspace; the constants of every slot are
passed (the other detectors' set up on the same plant, so that every slot has the types its code
was compiled for, and the kernel's signature is the same whichever detector runs). One compile
then serves the seven compiled detectors (``tempered_bayes``, ``weak_evidence``, ``entropy``,
``cusum``, ``shiryaev_roberts``, ``window_glr``, ``oracle``).

Measured, in one process: the CPU time of the first compile of each kernel (the C callables
compiled first and timed apart, so that each kernel's figure is its own), whether the dispatching
kernel's results equal the specialised kernel's bit for bit, and the median wall time of a paper
Part II run through each (alternating, ``--repeats`` pairs), exact and gain-table paths, and their
ratio (specialised / dispatching: ≥ 1 means the dispatching kernel is as fast).

Run (a fresh cache measures cold compiles): ``DCGAME_CACHE_DIR=$(mktemp -d) python
benchmarks/bench_dispatch.py [--kernel scalar|lanes] [--seeds 4] [--repeats 5]``; the result is
appended to ``benchmarks/results/bench_dispatch.md`` with ``--write``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from dcgame.changedetection import compiled as cd_compiled
from dcgame.changedetection.components import (
    CusumDetector,
    OracleDetector,
    ShiryaevRobertsDetector,
    WindowGLRDetector,
)
from dcgame.components import detectors as det_compiled
from dcgame.components.detectors import EntropyBayes, TemperedBayes, WeakEvidenceBayes
from dcgame.components.kinds import DetectorRule, RunInfo, Setup

ROOT = Path(__file__).resolve().parents[1]
SLOTS = (TemperedBayes, WeakEvidenceBayes, EntropyBayes, CusumDetector, ShiryaevRobertsDetector,
         WindowGLRDetector, OracleDetector)  # fmt: skip

# The names the dispatching step calls, bound in the generated module (the composer pastes them).
tempered_bayes_step = det_compiled.tempered_bayes_step
weak_evidence_step = det_compiled.weak_evidence_step
entropy_step = det_compiled.entropy_step
cusum_step_lanes = cd_compiled.cusum_step_lanes
shiryaev_step_lanes = cd_compiled.shiryaev_step_lanes
window_glr_step_lanes = cd_compiled.window_glr_step_lanes
oracle_step_lanes = cd_compiled.oracle_step_lanes
tempered_bayes_workspace = det_compiled.tempered_bayes_workspace
weak_evidence_workspace = det_compiled.weak_evidence_workspace
changedetection_workspace = cd_compiled.changedetection_workspace


def dispatch_detector_workspace(const):
    """The workspace of every slot (each from its own constants)."""
    return (
        tempered_bayes_workspace(const[1]),
        weak_evidence_workspace(const[2]),
        weak_evidence_workspace(const[3]),
        changedetection_workspace(const[4]),
    )


def dispatch_detector_step(k, r, mode, belief, loglik, const, fs, is_, ws):
    """The step of the detector in slot ``const[0]``."""
    code = const[0]
    if code == 0:
        tempered_bayes_step(k, r, mode, belief, loglik, const[1], fs, is_, ws[0])
    elif code == 1:
        weak_evidence_step(k, r, mode, belief, loglik, const[2], fs, is_, ws[1])
    elif code == 2:
        entropy_step(k, r, mode, belief, loglik, const[3], fs, is_, ws[2])
    elif code == 3:
        cusum_step_lanes(k, r, mode, belief, loglik, const[4], fs, is_, ws[3])
    elif code == 4:
        shiryaev_step_lanes(k, r, mode, belief, loglik, const[5], fs, is_, ws[3])
    elif code == 5:
        window_glr_step_lanes(k, r, mode, belief, loglik, const[6], fs, is_, ws[3])
    else:
        oracle_step_lanes(k, r, mode, belief, loglik, const[7], fs, is_, ws[3])


def _slot_functions() -> tuple:
    functions, seen = [], set()
    for cls in SLOTS:
        inherited = [f for klass in reversed(cls.__mro__) for f in vars(klass).get("compiled_functions", ())]
        for fn in (*inherited, cls.compiled_workspace, cls.compiled_step):
            if fn.__name__ not in seen:
                seen.add(fn.__name__)
                functions.append(fn)
    return tuple(functions)


@dataclasses.dataclass(frozen=True, eq=False)
class DispatchDetector(DetectorRule):
    """Runs ``selected`` (an instance of one of :data:`SLOTS`) through the dispatching kernel."""

    compiled_step = dispatch_detector_step
    compiled_workspace = dispatch_detector_workspace
    compiled_functions: ClassVar[tuple] = _slot_functions()
    compiled_imports: ClassVar[tuple] = tuple(dict.fromkeys(i for c in SLOTS for i in c.compiled_imports))

    selected: Any = None

    def _slots(self) -> list:
        return [self.selected if isinstance(self.selected, cls) and type(self.selected) is cls else cls()
                for cls in SLOTS]  # fmt: skip

    def validate(self, model: Any, field: str = "detector") -> None:
        for slot in self._slots():
            slot.validate(model)

    def pair_observer(self, observer: Any, model: Any) -> Any:
        return self.selected.pair_observer(observer, model)

    def initial_belief(self, initial_modes: np.ndarray, n_modes: int) -> np.ndarray:
        return self.selected.initial_belief(initial_modes, n_modes)

    def setup(self, model: Any, run: RunInfo) -> Setup:
        slots = self._slots()
        code = next(i for i, s in enumerate(slots) if s is self.selected)
        setups = [s.setup(model, run) for s in slots]
        for s in setups:
            s.normalise(run.n_trajectories)
        inner = setups[code]
        return Setup(const=(code, *(s.const for s in setups)), fstate=inner.fstate, istate=inner.istate,
                     data={"inner": inner})  # fmt: skip

    def finish(self, setup: Setup, fstate: np.ndarray, istate: np.ndarray) -> dict[str, Any]:
        return self.selected.finish(setup.data["inner"], fstate, istate)


def _digest(result: Any) -> dict[str, np.ndarray]:
    return {k: np.asarray(v) for k, v in vars(result).items() if isinstance(v, np.ndarray)}


def _same(a: Any, b: Any) -> bool:
    da, db = _digest(a), _digest(b)
    return da.keys() == db.keys() and all(
        da[k].shape == db[k].shape and np.array_equal(da[k], db[k], equal_nan=True) for k in da
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kernel", choices=("scalar", "lanes"), default="lanes")
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--others", action="store_true",
                        help="also check the six other detectors bit for bit (compiles their own kernels)")
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args(argv)

    from dcgame.engine import compilation, resolve_components, simulate
    from dcgame.engine.kernels import fallback, lane_library
    from dcgame.engine.kernels.lanes import LANE_WIDTHS
    from dcgame.gaintable import build_gain_table
    from dcgame.studies.paper import part2_sweep

    lines = [f"## {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, kernel={args.kernel}, "
             f"seeds={args.seeds}, repeats={args.repeats}, load {os.getloadavg()[0]:.1f} on "
             f"{compilation.usable_cores()} cores", ""]  # fmt: skip

    def say(line: str) -> None:
        print(line, flush=True)
        lines.append(line)

    sweep = part2_sweep(args.seeds)
    model = sweep.model
    batch = sweep.streaming_batch()[0]
    default = resolve_components(model)[1]
    assert type(default) is TemperedBayes, type(default)
    table = build_gain_table(model, batch.R)
    lanes = LANE_WIDTHS[args.kernel]
    begin = time.process_time()
    fallback.register()
    lane_library.register(lanes)
    say(f"- C callables (once per installation and width): {time.process_time() - begin:.1f} CPU-s")

    trajectory_steps = batch.size * batch.horizon
    rows = []
    for path, extra in (("exact", {}), ("gain table", {"gain_table": table})):
        old_kw = {"kernel": args.kernel, **extra}
        new_kw = {"kernel": args.kernel, "detector": DispatchDetector(selected=default), **extra}
        compile_s = {}
        results = {}
        for label, kw in (("specialised", old_kw), ("dispatching", new_kw)):
            begin = time.process_time()
            results[label] = simulate(model, batch, **kw)
            compile_s[label] = time.process_time() - begin
        same = _same(results["specialised"], results["dispatching"])
        say(f"- {path}: first call (compile + one run), CPU-s: specialised {compile_s['specialised']:.1f}, "
            f"dispatching {compile_s['dispatching']:.1f}; bit-identical: {same}")  # fmt: skip
        # The other detectors through the same dispatching kernel: no compile.
        begin = time.perf_counter()
        others_same = []
        for cls in SLOTS[1:] if args.others else ():
            other = cls()
            a = simulate(model, batch, kernel=args.kernel, detector=DispatchDetector(selected=other), **extra)
            b = simulate(model, batch, kernel=args.kernel, detector=other, **extra)
            others_same.append(_same(a, b))
        if args.others:
            say(f"  - the six other detectors, dispatching vs their own kernels (those compiled here, "
                f"{time.perf_counter() - begin:.0f} s in all): bit-identical {all(others_same)}")  # fmt: skip
        times = {"specialised": [], "dispatching": []}
        for _ in range(args.repeats):
            for label, kw in (("specialised", old_kw), ("dispatching", new_kw)):
                begin = time.perf_counter()
                simulate(model, batch, **kw)
                times[label].append(time.perf_counter() - begin)
        ratios = [a / b for a, b in zip(times["specialised"], times["dispatching"])]
        med = {k: statistics.median(v) for k, v in times.items()}
        rows.append((path, med, statistics.median(ratios)))
        say(f"  - run medians: specialised {med['specialised']:.3f} s "
            f"({trajectory_steps / med['specialised'] / 1e6:.2f} M traj-steps/s), dispatching "
            f"{med['dispatching']:.3f} s ({trajectory_steps / med['dispatching'] / 1e6:.2f} M); "
            f"median paired ratio specialised/dispatching {statistics.median(ratios):.3f}")  # fmt: skip
    if args.write:
        out = ROOT / "benchmarks" / "results" / "bench_dispatch.md"
        head = "" if out.exists() else (
            "# bench_dispatch: one kernel dispatching the built-in detectors vs specialised kernels\n\n"
            "Made by `benchmarks/bench_dispatch.py` (its docstring says what is measured).\n\n")  # fmt: skip
        with out.open("a", encoding="utf-8") as handle:
            handle.write(head + "\n".join(lines) + "\n\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
