"""The explorer page in a real headless browser: Debian's chromium driven by Selenium.

Skipped only where no chromium (or its driver) is installed AND ``CI=true`` is not set; under CI
the tests run (``.ci/run`` installs chromium and chromium-driver), and a missing browser fails.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from dcgame.explore import compute, server
from dcgame.io import read_csv

IN_CI = os.environ.get("CI") == "true"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(
        not (CHROMIUM and CHROMEDRIVER) and not IN_CI,
        reason="no chromium/chromedriver here (apt-get install chromium chromium-driver); CI runs these",
    ),
]

if not IN_CI:
    pytest.importorskip("selenium")

SMALL = "seeds=20&r_s=0.25,1,4,16"


@pytest.fixture(scope="module")
def app():
    s = server.ExplorerServer(compute.paper_base(), port=0).start()
    s.warm_up()
    yield s
    s.stop()


@pytest.fixture(scope="module")
def driver():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    assert CHROMIUM and CHROMEDRIVER, "CI=true but chromium or chromedriver is missing"
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--window-size=1400,1100", "--no-first-run", "--disable-background-networking"):  # fmt: skip
        options.add_argument(arg)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    d = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    d.set_page_load_timeout(60)
    yield d
    d.quit()


def by_testid(driver, name):
    from selenium.webdriver.common.by import By

    return driver.find_element(By.CSS_SELECTOR, f'[data-testid="{name}"]')


def wait_for(predicate, timeout=120.0, what="condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def wait_done(driver, timeout=120.0):
    def state():
        s = by_testid(driver, "status").get_attribute("data-state")
        return s if s in ("done", "error") else None

    state = wait_for(state, timeout, "the status to say done")
    assert state == "done", by_testid(driver, "status").text
    return by_testid(driver, "status").text


def plot_values(driver, name):
    return json.loads(by_testid(driver, name).get_attribute("data-values"))


def expected_summary(app, query: str):
    pairs = dict(p.split("=", 1) for p in query.split("&"))
    p = compute.parse_params(pairs, app.base)
    return compute.compute_view(app.base, p).summary


def medians(summary, scenario):
    return summary.loc[summary["scenario"] == scenario, "cost_median"].tolist()


def test_page_loads_with_no_console_errors(app, driver):
    driver.get(app.url + "?" + SMALL)
    wait_done(driver)
    wait_for(lambda: by_testid(driver, "trajectory-plot").get_attribute("data-values"), what="the trajectory")
    errors = [e for e in driver.get_log("browser") if e["level"] in ("SEVERE", "ERROR")]
    assert errors == []
    for name in ("cost-plot", "delay-plot", "reversal-plot", "trajectory-plot"):
        assert plot_values(driver, name)[0], name
    for name in ("beta", "H", "seeds", "status", "command"):
        assert by_testid(driver, name).is_displayed()


def test_moving_beta_changes_the_cost_plot(app, driver):
    from selenium.webdriver.common.keys import Keys

    driver.get(app.url + "?beta=4&" + SMALL)
    wait_done(driver)
    before = plot_values(driver, "cost-plot")
    version = by_testid(driver, "cost-plot").get_attribute("data-version")
    slider = by_testid(driver, "beta")
    slider.send_keys(Keys.ARROW_RIGHT)  # β 4 → 4.25, as a user's keyboard does
    wait_for(lambda: by_testid(driver, "cost-plot").get_attribute("data-version") != version, what="a redraw")
    wait_done(driver)
    after = plot_values(driver, "cost-plot")
    assert after[0] == before[0]  # the same r_s grid
    assert after[1] == before[1]  # the fixed-mode reference (β_fixed = 1) is unchanged
    assert after[6] != before[6]  # the switching medians moved
    want = expected_summary(app, "beta=4.25&" + SMALL)
    assert after[6] == medians(want, "H200_beta4.25")
    assert "beta=4.25" in driver.current_url


def test_the_command_text_reproduces_the_page_on_the_cli(app, driver, tmp_path):
    driver.get(app.url + "?beta=6&H=150&seed_start=2024&threshold=0.98&" + SMALL)
    wait_done(driver)
    command = by_testid(driver, "command").text
    assert command.strip().endswith("dcgame run explorer_view.toml --out explorer_view --no-figures")
    env = dict(os.environ)
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    out = subprocess.run(["bash", "-e", "-c", command], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=600)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    cli = read_csv(tmp_path / "explorer_view" / "part2_summary.csv")
    shown = plot_values(driver, "cost-plot")
    assert shown[0] == cli.loc[cli["scenario"] == "fixed_beta1", "r_s"].tolist()
    assert shown[1] == medians(cli, "fixed_beta1")
    assert shown[6] == medians(cli, "H150_beta6")
    sw = cli[cli["scenario"] == "H150_beta6"]
    assert shown[7] == sw["cost_q25"].tolist() and shown[10] == sw["cost_median_ci_high"].tolist()
    delays = plot_values(driver, "delay-plot")
    assert delays[1] == sw["delay_median"].tolist()
    share = plot_values(driver, "reversal-plot")[1]
    assert share[1:] == pytest.approx((100 * sw["reversal_share"]).tolist()[1:], rel=1e-15)


def test_a_bad_query_gets_400_and_the_page_names_the_parameter(app, driver):
    try:
        urllib.request.urlopen(app.url + "api/summary?seeds=1000000000", timeout=30)
        raise AssertionError("expected HTTP 400")
    except urllib.error.HTTPError as exc:
        assert exc.code == 400
        assert exc.read().decode() == "seeds: expected an integer from 1 to 2000, got 1000000000\n"
    driver.get(app.url + "?r_s=1,2,4")
    status = wait_for(
        lambda: (
            by_testid(driver, "status").get_attribute("data-state") == "error" and by_testid(driver, "status")
        ),
        what="an error status",
    )
    assert status.text == "r_s: must contain the baseline r_s = 0.25"


def test_two_tabs_at_once_each_get_their_own_results(app, driver):
    first = driver.current_window_handle
    queries = {first: "beta=2&seed_start=3000&" + SMALL}
    driver.get(app.url + "?" + queries[first])
    driver.switch_to.new_window("tab")
    second = driver.current_window_handle
    queries[second] = "beta=7&H=100&seed_start=4000&" + SMALL
    driver.get(app.url + "?" + queries[second])  # while the first tab may still compute
    try:
        names = {first: "H200_beta2", second: "H100_beta7"}
        for handle in (second, first):
            driver.switch_to.window(handle)
            wait_done(driver)
            want = expected_summary(app, queries[handle])
            values = plot_values(driver, "cost-plot")
            assert values[6] == medians(want, names[handle])
            assert values[1] == medians(want, "fixed_beta1")
    finally:
        driver.switch_to.window(second)
        driver.close()
        driver.switch_to.window(first)


def test_closing_a_tab_mid_computation_leaves_the_server_healthy(app, driver):
    from selenium.webdriver.common.keys import Keys

    first = driver.current_window_handle
    cancelled = app.jobs.cancelled
    driver.switch_to.new_window("tab")
    driver.get(app.url + "?seeds=2000&seed_start=70000&beta=3.25")
    wait_for(
        lambda: by_testid(driver, "status").get_attribute("data-state") == "running", what="a running job"
    )
    session = driver.execute_script("return window.dcgameExplore.session")
    job = wait_for(lambda: app.jobs._by_session.get(session), what="the tab's job")
    wait_for(lambda: job.state == "running", what="the job to start")
    driver.close()
    driver.switch_to.window(first)
    wait_for(lambda: job.state == "cancelled", timeout=60, what="the closed tab's job to be cancelled")
    assert job.result is None and app.jobs.cancelled > cancelled
    wait_for(lambda: app.jobs.running() == 0, timeout=60, what="no job running")
    with urllib.request.urlopen(app.url + "api/health", timeout=30) as r:
        assert json.loads(r.read())["ok"] is True
    # the other tab still works
    driver.get(app.url + "?" + SMALL)
    wait_done(driver)
    version = by_testid(driver, "cost-plot").get_attribute("data-version")
    by_testid(driver, "beta").send_keys(Keys.ARROW_LEFT)
    wait_for(lambda: by_testid(driver, "cost-plot").get_attribute("data-version") != version, what="a redraw")
    wait_done(driver)


def test_picking_a_trajectory_seed_and_r_s_redraws_that_seed(app, driver):
    from selenium.webdriver.common.keys import Keys
    from selenium.webdriver.support.ui import Select

    driver.get(app.url + "?beta=6&" + SMALL)
    wait_done(driver)
    wait_for(lambda: by_testid(driver, "trajectory-plot").get_attribute("data-values"), what="the trajectory")
    caption = driver.find_element("id", "traj-caption")
    box = by_testid(driver, "traj-seed")
    box.clear()  # (clearing may itself redraw the first seed: wait for the caption, not a redraw)
    box.send_keys("1030", Keys.TAB)
    wait_for(lambda: "Seed 1030, r_s = 16:" in caption.text, what="seed 1030 drawn")
    Select(by_testid(driver, "traj-rs")).select_by_value("4")
    wait_for(lambda: "Seed 1030, r_s = 4:" in caption.text, what="seed 1030 at r_s = 4 drawn")
    shown = plot_values(driver, "trajectory-plot")
    p = compute.parse_params(dict(q.split("=", 1) for q in ("beta=6&" + SMALL).split("&")), app.base)
    want = compute.trajectory(app.base, p, 1030, 4.0)
    ref, sw = want["scenarios"]
    assert shown[0] == want["k"]
    assert shown[1] == sw["belief_true"] and shown[3] == sw["norm_x"] and shown[4] == ref["norm_x"]


def _redrawn(driver, action):
    version = by_testid(driver, "cost-plot").get_attribute("data-version")
    action()
    wait_for(lambda: by_testid(driver, "cost-plot").get_attribute("data-version") != version, what="a redraw")
    wait_done(driver)
    return plot_values(driver, "cost-plot")


def _compile(app, **query):
    """Compile (or load) the kernels of a component combination before the page waits for a view
    (a cold compile takes longer than the page's waits allow)."""
    compute.compute_view(app.base, compute.parse_params({"seeds": "1", "r_s": "0.25", **query}, app.base))


def _set(driver, name, value):
    """Type a value into a control as a user does: the value, then one change event."""
    driver.execute_script(
        "arguments[0].value = arguments[1]; arguments[0].dispatchEvent(new Event('change'));",
        by_testid(driver, name), str(value),
    )  # fmt: skip


def test_choosing_a_detector_changes_the_data_and_its_command_reproduces_it(app, driver, tmp_path):
    from selenium.webdriver.support.ui import Select

    _compile(app, detector="cusum")
    driver.get(app.url + "?seed_start=700&" + SMALL)
    wait_done(driver)
    before = plot_values(driver, "cost-plot")
    assert not by_testid(driver, "h").is_displayed() and by_testid(driver, "beta").is_displayed()
    after = _redrawn(driver, lambda: Select(by_testid(driver, "detector")).select_by_value("cusum"))
    assert by_testid(driver, "h").is_displayed() and not by_testid(driver, "beta").is_displayed()
    assert "detector=cusum" in driver.current_url and "beta=" not in driver.current_url
    want = expected_summary(app, "detector=cusum&seed_start=700&" + SMALL)
    assert after[1] == medians(want, "fixed_cusum") and after[6] == medians(want, "H200_cusum")
    assert after[6] != before[6]  # the rule changed the switching scenario's costs
    after_h = _redrawn(driver, lambda: _set(driver, "h", 2.5))
    assert after_h[6] == medians(
        expected_summary(app, "detector=cusum&h=2.5&seed_start=700&" + SMALL), "H200_cusum"
    )
    assert after_h[6] != after[6]

    command = by_testid(driver, "command").text
    assert 'name = "cusum"' in command and "h = 2.5" in command
    env = dict(os.environ)
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    out = subprocess.run(["bash", "-e", "-c", command], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=900)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    cli = read_csv(tmp_path / "explorer_view" / "part2_summary.csv")
    assert after_h[1] == medians(cli, "fixed_cusum") and after_h[6] == medians(cli, "H200_cusum")
    delays = plot_values(driver, "delay-plot")
    assert delays[1] == cli.loc[cli["scenario"] == "H200_cusum", "delay_median"].tolist()


def test_choosing_a_remedy_shows_its_parameter_and_changes_the_data(app, driver):
    from selenium.webdriver.support.ui import Select

    _compile(app, remedy="dither")
    driver.get(app.url + "?seed_start=40&" + SMALL)
    wait_done(driver)
    before = plot_values(driver, "cost-plot")
    assert not by_testid(driver, "sigma").is_displayed()
    after = _redrawn(driver, lambda: Select(by_testid(driver, "remedy")).select_by_value("dither"))
    assert by_testid(driver, "sigma").is_displayed() and by_testid(driver, "beta").is_displayed()
    want = expected_summary(app, "remedy=dither&seed_start=40&" + SMALL)
    assert after[6] == medians(want, "H200_beta4_dither") and after[6] != before[6]


def test_a_bad_detector_parameter_gets_400_and_the_page_names_it(app, driver):
    try:
        urllib.request.urlopen(app.url + "api/summary?detector=window_glr&window=0", timeout=30)
        raise AssertionError("expected HTTP 400")
    except urllib.error.HTTPError as exc:
        assert exc.code == 400
        assert exc.read().decode() == "window: expected an integer from 1 to 200, got 0\n"
    driver.get(app.url + "?detector=cusum&h=0&" + SMALL)
    status = wait_for(
        lambda: (
            by_testid(driver, "status").get_attribute("data-state") == "error" and by_testid(driver, "status")
        ),
        what="an error status",
    )
    assert status.text == "h: expected a number in [0.001, 1000], got 0"


def test_choosing_imm_shows_its_dwell_and_beta_and_redraws(app, driver):
    from selenium.webdriver.common.keys import Keys
    from selenium.webdriver.support.ui import Select

    _compile(app, detector="imm")
    _compile(app, detector="cusum")
    driver.get(app.url + "?detector=cusum&seed_start=800&" + SMALL)
    wait_done(driver)
    assert not by_testid(driver, "beta").is_displayed() and not by_testid(driver, "dwell").is_displayed()
    before = plot_values(driver, "cost-plot")
    after = _redrawn(driver, lambda: Select(by_testid(driver, "detector")).select_by_value("imm"))
    # imm reads β: the β slider and β_fixed come back with its own knob, cusum's h goes
    for name in ("dwell", "beta", "beta_fixed"):
        assert by_testid(driver, name).is_displayed(), name
    assert not by_testid(driver, "h").is_displayed()
    assert "detector=imm" in driver.current_url and "beta=4" in driver.current_url
    want = expected_summary(app, "detector=imm&seed_start=800&" + SMALL)
    assert after[1] == medians(want, "fixed_imm_beta1") and after[6] == medians(want, "H200_imm_beta4")
    assert after[6] != before[6]
    after_beta = _redrawn(driver, lambda: by_testid(driver, "beta").send_keys(Keys.ARROW_RIGHT))
    want = expected_summary(app, "detector=imm&beta=4.25&seed_start=800&" + SMALL)
    assert after_beta[6] == medians(want, "H200_imm_beta4.25") and after_beta[6] != after[6]
    assert after_beta[1] == after[1]  # β_fixed unchanged: the reference is unchanged
    after_dwell = _redrawn(driver, lambda: _set(driver, "dwell", 50))
    want = expected_summary(app, "detector=imm&dwell=50&beta=4.25&seed_start=800&" + SMALL)
    assert after_dwell[6] == medians(want, "H200_imm_beta4.25") and after_dwell[6] != after_beta[6]
    assert "dwell=50" in driver.current_url
    command = by_testid(driver, "command").text
    assert 'name = "imm"' in command and "transition = [[0.98, 0.02], [0.02, 0.98]]" in command
