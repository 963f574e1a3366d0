"""Explorer latency: slider change to redrawn plot, and ``/api/summary``; 200 seeds × 7 r_s × 2 schedules.

Everything runs in this process against an :class:`~dcgame.explore.server.ExplorerServer` on a
free loopback port, after a warm-up that compiles (or loads) the engine's kernels:

- ``direct``: ``run_sweep`` of the whole view plus ``summarise_part2`` — what the CLI does for the
  same numbers, the baseline every other figure is divided by;
- ``/api/summary`` cold (a new first seed each repeat: both schedules computed) and warm (the
  same query again: every chunk cached, only the summary and its bootstrap recomputed);
- in headless chromium (Selenium, if chromium and chromedriver are installed): the time from a
  key press on the β slider to the cost plot's new data (β changes: the switching schedule is
  recomputed, the fixed-mode reference comes from the cache; it includes the page's 120 ms
  debounce and its polling), and from a new first seed typed in (both schedules recomputed).

Usage::

    python benchmarks/bench_explore.py [--repeats 5] [--seeds 200]

Medians of the repeats are printed, never asserted.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import time
import urllib.request


def _median(values: list[float]) -> str:
    return (
        f"{statistics.median(values):.3f} s (min {min(values):.3f}, max {max(values):.3f}, n={len(values)})"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seeds", type=int, default=200)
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
          f"{numba.get_num_threads()}")  # fmt: skip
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
        with urllib.request.urlopen(app.url + "api/summary?" + query, timeout=600) as r:
            json.loads(r.read())
        return time.perf_counter() - t

    cold = [fetch(f"seeds={n}&seed_start={200_000 + i * n}") for i in range(args.repeats)]
    warm = [fetch(f"seeds={n}&seed_start=200000") for _ in range(args.repeats)]
    ratio = statistics.median(cold) / statistics.median(direct)
    print(f"/api/summary cold (nothing cached):  {_median(cold)}  = {ratio:.2f} x direct")
    print(f"/api/summary warm (chunks cached):   {_median(warm)}")

    if not (shutil.which("chromium") and shutil.which("chromedriver")):
        print("browser: skipped (no chromium/chromedriver)")
        app.stop()
        return
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium")
    for a in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--window-size=1400,1100",
    ):
        options.add_argument(a)
    driver = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)

    def el(name: str):
        return driver.find_element(By.CSS_SELECTOR, f'[data-testid="{name}"]')

    def redraw_after(action) -> float:
        version = el("cost-plot").get_attribute("data-version")
        t = time.perf_counter()
        action()
        while el("cost-plot").get_attribute("data-version") == version:
            if el("status").get_attribute("data-state") == "error":
                raise SystemExit(f"page error: {el('status').text}")
            time.sleep(0.005)
        return time.perf_counter() - t

    try:
        driver.get(app.url + f"?seeds={n}&beta=2")
        while el("status").get_attribute("data-state") != "done":
            time.sleep(0.05)
        slider = [redraw_after(lambda: el("beta").send_keys(Keys.ARROW_RIGHT)) for _ in range(args.repeats)]
        ratio = statistics.median(slider) / statistics.median(direct)
        print(f"browser: beta slider key at once after a redraw: {_median(slider)} = {ratio:.2f} x direct")

        def after_pause():
            # the user looks at the plot while the idle prefetch fills the cache (up to 60 s)
            time.sleep(0.3)
            deadline = time.perf_counter() + 60
            while app.jobs.prefetching and time.perf_counter() < deadline:
                time.sleep(0.05)
            return redraw_after(lambda: el("beta").send_keys(Keys.ARROW_RIGHT))

        paused = [after_pause() for _ in range(args.repeats)]
        ratio = statistics.median(paused) / statistics.median(direct)
        print(f"browser: beta slider key after a pause (neighbours prefetched): {_median(paused)}  "
              f"= {ratio:.2f} x direct")  # fmt: skip

        def new_seed(i: int):
            box = el("seed_start")
            box.clear()
            box.send_keys(str(300_000 + i * n), Keys.TAB)

        seeds = [redraw_after(lambda i=i: new_seed(i)) for i in range(args.repeats)]
        ratio = statistics.median(seeds) / statistics.median(direct)
        print(f"browser: new first seed -> redrawn cost plot (both schedules): {_median(seeds)}  "
              f"= {ratio:.2f} x direct")  # fmt: skip
    finally:
        driver.quit()
        app.stop()


if __name__ == "__main__":
    main()
