"""Explorer latency: slider change to redrawn plot, and ``/api/summary``; 200 seeds × 7 r_s × 2 schedules.

After a warm-up that compiles (or loads) the engine's kernels:

- ``direct``: ``run_sweep`` of the whole view plus ``summarise_part2`` — what the CLI does for the
  same numbers, the baseline every other figure is divided by;
- ``/api/summary`` cold (a new first seed each repeat: both schedules computed) and warm (the
  same query again), against an :class:`~dcgame.explore.server.ExplorerServer` in this process;
- in headless chromium (Selenium, if chromium and chromedriver are installed), against a
  ``dcgame explore`` server in a child process: the time from a key press on the β slider to
  the cost plot's new data (it includes the page's debounce and its polls), pressed at once
  after the last redraw (the switching schedule is recomputed while the idle prefetch runs) and
  after a pause (the prefetch has finished), and from a new first seed typed in (both schedules
  recomputed).

With ``--baseline REV`` the browser figures are taken twice in the same run, first for the
explorer of git revision REV (its ``src`` exported to a temporary folder, the kernel cache of
this tree copied beside it, so nothing compiles if the engine is the same), then for this
tree, one server at a time; the last lines print them side by side.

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
                if h["prefetch_rounds"] > before["prefetch_rounds"] and not h["running"]:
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


def browser_figures(driver, server: ChildServer, n: int, repeats: int, label: str) -> dict[str, list[float]]:
    """Slider-to-redraw times (s) on ``server``'s page for one label of the output."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    def el(name: str):
        return driver.find_element(By.CSS_SELECTOR, f'[data-testid="{name}"]')

    marks: list[dict] = []  # the server's health before each action (for ``idle``)

    def redraw_after(action) -> float:
        marks.append(server.health())
        version = el("cost-plot").get_attribute("data-version")
        t = time.perf_counter()
        action()
        while el("cost-plot").get_attribute("data-version") == version:
            if el("status").get_attribute("data-state") == "error":
                raise SystemExit(f"page error: {el('status').text}")
            time.sleep(0.005)
        return time.perf_counter() - t

    before = server.health()
    driver.get(server.url + f"?seeds={n}&beta=2")
    deadline = time.perf_counter() + 900  # a cold kernel cache compiles first
    while el("status").get_attribute("data-state") != "done" and time.perf_counter() < deadline:
        time.sleep(0.05)
    server.idle(before)
    out: dict[str, list[float]] = {}
    out["at once"] = [redraw_after(lambda: el("beta").send_keys(Keys.ARROW_RIGHT)) for _ in range(repeats)]
    print(f"{label}: beta key at once after a redraw:        {_median(out['at once'])}")

    def after_pause(action) -> float:
        server.idle(marks[-1])  # the user looks at the plot while the idle prefetch fills the cache
        return redraw_after(action)

    out["after a pause"] = [
        after_pause(lambda: el("beta").send_keys(Keys.ARROW_RIGHT)) for _ in range(repeats)
    ]
    print(f"{label}: beta key after a pause (prefetched):    {_median(out['after a pause'])}")

    def new_seed(i: int) -> None:
        # set the value and fire one change event (clearing the box first would fire one too)
        driver.execute_script(
            "arguments[0].value = arguments[1]; arguments[0].dispatchEvent(new Event('change'));",
            el("seed_start"), str(300_000 + i * n),
        )  # fmt: skip

    def seed_step(i: int) -> float:
        return after_pause(lambda: new_seed(i))

    out["new first seed"] = [seed_step(i) for i in range(repeats)]
    print(f"{label}: new first seed (both schedules):        {_median(out['new first seed'])}")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seeds", type=int, default=200)
    parser.add_argument("--baseline", metavar="REV", help="also time the explorer of this git revision")
    args = parser.parse_args()

    import numba

    from dcgame.explore import compute
    from dcgame.explore.server import ExplorerServer
    from dcgame.studies.paper import summarise_part2
    from dcgame.studies.sweep import run_sweep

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
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium")
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
              "--window-size=1400,1100"):  # fmt: skip
        options.add_argument(a)
    driver = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)
    figures: dict[str, dict[str, list[float]]] = {}
    try:
        with tempfile.TemporaryDirectory(prefix="bench_explore_") as tmp:
            trees = []
            if args.baseline:
                trees.append((f"before ({args.baseline})", export_tree(args.baseline, Path(tmp))))
            trees.append(("this tree", ROOT / "src"))
            for label, src in trees:
                server = ChildServer(src)
                try:
                    figures[label] = browser_figures(driver, server, n, args.repeats, label)
                finally:
                    server.stop()
    finally:
        driver.quit()
    if len(figures) == 2:
        (before_label, before), (after_label, after) = figures.items()
        print(
            f"slider change -> redrawn cost plot, median of {args.repeats} ({before_label} -> {after_label}):"
        )
        for what in before:
            b, a = statistics.median(before[what]), statistics.median(after[what])
            print(f"  {what:16s} {b:.3f} s -> {a:.3f} s  ({a / b:.2f} x)")
    print(f"load average at the end: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
