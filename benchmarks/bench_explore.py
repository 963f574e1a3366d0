"""Explorer latency: slider change to redrawn plot, and ``/api/summary``; 200 seeds × 7 r_s × 2 schedules.

After a warm-up that compiles (or loads) the engine's kernels:

- ``direct``: ``run_sweep`` of the whole view plus ``summarise_part2`` — what the CLI does for the
  same numbers, the baseline every other figure is divided by;
- ``/api/summary`` cold (a new first seed each repeat: both schedules computed) and warm (the
  same query again), against an :class:`~dcgame.explore.server.ExplorerServer` in this process;
- in headless chromium (Selenium, if chromium and chromedriver are installed), against a
  ``dcgame explore`` server in a child process, in rounds: after a pause (the idle prefetch has
  finished) a key press on the β slider, then at once another one (while the prefetch that the
  first started runs), then after a pause a new first seed typed in (both schedules
  recomputed); each figure is the time from the key press to the cost plot's new data, with the
  page's debounce and its polls.

With ``--baseline REV`` the same rounds run on the explorer of git revision REV too (its ``src``
exported to a temporary folder, the kernel cache of this tree copied beside it, so nothing
compiles if the engine is the same), one page and one server per tree, the rounds interleaved
(REV's, this tree's, REV's …; each server's prefetch ends before the other's round), so that
a changing machine load weighs on both alike; the last lines print them side by side.

Usage::

    python benchmarks/bench_explore.py [--repeats 5] [--seeds 200] [--baseline REV]

Medians of the repeats are printed, never asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _median(values: list[float]) -> str:
    return (
        f"{statistics.median(values):.3f} s (min {min(values):.3f}, max {max(values):.3f}, n={len(values)})"
    )


def _get_json(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=600) as r:
        return json.loads(r.read())


class ChildServer:
    """``dcgame explore --port 0`` from the ``src`` folder ``src``, in a child process."""

    def __init__(self, src: Path) -> None:
        env = dict(os.environ, PYTHONPATH=str(src), PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "dcgame", "explore", "--port", "0"],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env, cwd=src.parent,
        )  # fmt: skip
        line = self.proc.stdout.readline()
        if "serving " not in line:
            self.stop()
            raise SystemExit(f"the explorer of {src} did not start: {line!r}")
        self.url = line.split("serving ", 1)[1].split()[0]

    def health(self) -> dict:
        return _get_json(self.url + "api/health")

    def idle(self, before: dict, timeout: float = 120.0) -> None:
        """Wait until the prefetch that followed the job started after ``before`` (a health
        snapshot) has finished, or ``timeout``: this tree's servers count finished prefetch
        rounds; older ones count prefetched views (four neighbours per round)."""
        deadline = time.perf_counter() + timeout
        while time.perf_counter() < deadline:
            h = self.health()
            if "prefetch_rounds" in h:
                # rounds still running at ``before`` were stopped by the job and end first
                done = h["prefetch_rounds"] > before["prefetch_rounds"] + before["prefetching"]
                if done and not h["running"] and not h["prefetching"]:
                    return
            elif h["prefetched"] >= before["prefetched"] + 4 and not h["running"]:
                return
            time.sleep(0.05)

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def export_tree(rev: str, into: Path) -> Path:
    """``src`` of git revision ``rev`` under ``into``, with this tree's compiled kernel cache."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "src"], check=True, capture_output=True)
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True)
    kernels = ROOT / "src" / "dcgame" / "engine" / "__pycache__" / "kernels"
    if kernels.is_dir():
        shutil.copytree(kernels, into / "src" / "dcgame" / "engine" / "__pycache__" / "kernels",
                        copy_function=shutil.copy2, dirs_exist_ok=True)  # fmt: skip
    return into / "src"


class Rig:
    """One headless chromium page on one explorer server, and the timed steps on it."""

    def __init__(self, label: str, server: ChildServer, n: int) -> None:
        self.label, self.server, self.n = label, server, n
        self.driver = _chromium()
        self.marks: list[dict] = []  # the server's health before each action (for ``idle``)
        self.times: dict[str, list[float]] = {"after a pause": [], "at once": [], "new first seed": []}
        self.before = server.health()
        self.driver.get(server.url + f"?seeds={n}&beta=2")
        deadline = time.perf_counter() + 900  # a cold kernel cache compiles first
        while self.el("status").get_attribute("data-state") != "done" and time.perf_counter() < deadline:
            time.sleep(0.05)
        self.marks.append(self.before)

    def el(self, name: str):
        from selenium.webdriver.common.by import By

        return self.driver.find_element(By.CSS_SELECTOR, f'[data-testid="{name}"]')

    def redraw_after(self, action) -> float:
        self.marks.append(self.server.health())
        version = self.el("cost-plot").get_attribute("data-version")
        t = time.perf_counter()
        action()
        while self.el("cost-plot").get_attribute("data-version") == version:
            if self.el("status").get_attribute("data-state") == "error":
                raise SystemExit(f"page error: {self.el('status').text}")
            time.sleep(0.005)
        return time.perf_counter() - t

    def beta_key(self) -> None:
        from selenium.webdriver.common.keys import Keys

        self.el("beta").send_keys(Keys.ARROW_RIGHT)

    def idle(self) -> None:
        """The user looks at the plot while the idle prefetch fills the cache."""
        self.server.idle(self.marks[-1])

    def repeat(self, i: int) -> None:
        """One round: after a pause a β key, at once another, after a pause a new first seed."""
        self.idle()
        self.times["after a pause"].append(self.redraw_after(self.beta_key))
        self.times["at once"].append(self.redraw_after(self.beta_key))
        self.idle()

        def new_seed() -> None:
            # set the value and fire one change event (clearing the box first would fire one too)
            self.driver.execute_script(
                "arguments[0].value = arguments[1]; arguments[0].dispatchEvent(new Event('change'));",
                self.el("seed_start"), str(300_000 + i * self.n),
            )  # fmt: skip

        self.times["new first seed"].append(self.redraw_after(new_seed))
        self.idle()

    def close(self) -> None:
        self.driver.quit()
        self.server.stop()


def _chromium():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium")
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
              "--window-size=1400,1100"):  # fmt: skip
        options.add_argument(a)
    return webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seeds", type=int, default=200)
    parser.add_argument("--baseline", metavar="REV", help="also time the explorer of this git revision")
    args = parser.parse_args()

    import numba

    from dcgame.experiment.runner import run_sweep
    from dcgame.experiment.tables import summarise_part2
    from dcgame.explore import compute
    from dcgame.explore.server import ExplorerServer

    base = compute.paper_base()
    app = ExplorerServer(base, port=0).start()
    t0 = time.perf_counter()
    app.warm_up()
    print(f"warm-up (compile or load kernels): {time.perf_counter() - t0:.1f} s; numba threads "
          f"{numba.get_num_threads()}; load average {os.getloadavg()[0]:.1f}")  # fmt: skip
    n = args.seeds
    print(f"view: {n} seeds x 7 r_s x 2 schedules = {n * 14} trajectories of T = {base.horizon}")

    direct = []
    for i in range(args.repeats):
        p = compute.parse_params({"seeds": str(n), "seed_start": str(100_000 + i * n)}, base)
        t = time.perf_counter()
        summarise_part2(run_sweep(compute.view_sweep(base, p)).runs)
        direct.append(time.perf_counter() - t)
    print(f"direct run_sweep + summarise_part2 (baseline): {_median(direct)}")

    def fetch(query: str) -> float:
        t = time.perf_counter()
        _get_json(app.url + "api/summary?" + query)
        return time.perf_counter() - t

    cold = [fetch(f"seeds={n}&seed_start={200_000 + i * n}") for i in range(args.repeats)]
    warm = [fetch(f"seeds={n}&seed_start=200000") for _ in range(args.repeats)]
    ratio = statistics.median(cold) / statistics.median(direct)
    print(f"/api/summary cold (nothing cached):  {_median(cold)}  = {ratio:.2f} x direct")
    print(f"/api/summary warm (view cached):     {_median(warm)}")
    app.stop()

    if not (shutil.which("chromium") and shutil.which("chromedriver")):
        print("browser: skipped (no chromium/chromedriver)")
        return
    rigs: list[Rig] = []
    with tempfile.TemporaryDirectory(prefix="bench_explore_") as tmp:
        try:
            trees = (
                [(f"before ({args.baseline})", export_tree(args.baseline, Path(tmp)))]
                if args.baseline
                else []
            )
            trees.append(("this tree", ROOT / "src"))
            for label, src in trees:
                rigs.append(Rig(label, ChildServer(src), n))
                rigs[-1].idle()
            # interleaved: one round on each server in turn (each waits for its own prefetch to
            # end before the other's round), so that the machine's load weighs on both alike
            for i in range(args.repeats):
                for rig in rigs:
                    rig.repeat(i)
        finally:
            for rig in rigs:
                rig.close()
    for rig in rigs:
        for what, values in rig.times.items():
            print(f"{rig.label}: beta {what:15s} -> redrawn cost plot: {_median(values)}")
    if len(rigs) == 2:
        before, after = rigs
        print(f"slider change -> redrawn cost plot, median of {args.repeats} "
              f"({before.label} -> {after.label}):")  # fmt: skip
        for what in before.times:
            b, a = statistics.median(before.times[what]), statistics.median(after.times[what])
            print(f"  {what:16s} {b:.3f} s -> {a:.3f} s  ({a / b:.2f} x)")
    print(f"load average at the end: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
