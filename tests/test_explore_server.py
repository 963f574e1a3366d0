"""dcgame.explore.server over real HTTP on loopback: endpoints, 400s, jobs per session, cancellation."""

from __future__ import annotations

import json
import time
import urllib.error
import urllib.request
from dataclasses import replace

import pytest

from dcgame.explore import compute, server
from dcgame.studies.paper import PART2_SUMMARY_COLUMNS


@pytest.fixture(scope="module")
def app():
    s = server.ExplorerServer(compute.paper_base(), port=0).start()
    yield s
    s.stop()


def request(app, path, method="GET"):
    """(status, content type, body) of one request; HTTP errors are answers too."""
    req = urllib.request.Request(
        app.url.rstrip("/") + path, method=method, data=b"" if method == "POST" else None
    )
    try:
        with urllib.request.urlopen(req, timeout=120) as r:
            return r.status, r.headers["Content-Type"], r.read().decode("utf-8")
    except urllib.error.HTTPError as exc:
        return exc.code, exc.headers["Content-Type"], exc.read().decode("utf-8")


def get_json(app, path, method="GET"):
    status, kind, body = request(app, path, method)
    assert status in (200, 202), body
    assert kind == "application/json"
    return json.loads(body)


def wait_job(app, job, session, timeout=120.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        data = get_json(app, f"/api/jobs/{job}?session={session}")
        if data["state"] in ("done", "error", "cancelled"):
            return data
        time.sleep(0.05)
    raise AssertionError(f"job {job} did not finish")


def expected_rows(app, **query):
    p = compute.parse_params({k: str(v) for k, v in query.items()}, app.base)
    return compute.summary_json(compute.compute_view(app.base, p).summary)["rows"]


def test_summary_endpoint_returns_the_part2_summary_rows(app):
    data = get_json(app, "/api/summary?beta=6&H=250&seeds=5&seed_start=1018&r_s=0.25,1,4")
    assert data["columns"] == PART2_SUMMARY_COLUMNS
    assert data["rows"] == expected_rows(app, beta=6, H=250, seeds=5, seed_start=1018, r_s="0.25,1,4")
    assert [r[0] for r in data["rows"]] == ["fixed_beta1"] * 3 + ["H250_beta6"] * 3
    assert data["command"].startswith("cat > explorer_view.toml")


@pytest.mark.parametrize(
    ("query", "message"),
    [
        ("seeds=1000000000", "seeds: expected an integer from 1 to 2000, got 1000000000"),
        ("beta=abc", "beta: expected a number, got 'abc'"),
        ("H=-5", "H: expected an integer from 1 to 600, got -5"),
        ("r_s=" + ",".join(str(i + 1) for i in range(30)),
         "r_s: expected 1 to 20 comma-separated values, got 30"),
        ("sedes=20", "sedes: unknown parameter; expected one of beta, beta_fixed, H, schedule, seeds, "
                     "seed_start, r_s, threshold, floor, detector, h, window, dwell, remedy, sigma, "
                     "sigma_max, delta_max, use, method"),
        ("detector=cusum&h=-1", "h: expected a number in [0.001, 1000], got -1"),
        ("remedy=dither&sigma=x", "sigma: expected a number, got 'x'"),
        ("detector=imm&dwell=0", "dwell: expected a number in [1, 100000], got 0"),
        ("detector=imm&floor=0", "detector.floor: expected a value in (0, 1/M) = (0, 0.5), got 0.0"),
        ("detector=imm&beta=1000", "beta: expected a number in [0.01, 100], got 1000"),
        ("detector=imm&window=5", "window: a parameter of detector window_glr, not of 'imm'"),
        ("detector=window_glr&dwell=50", "dwell: a parameter of detector imm, not of 'window_glr'"),
        ("remedy=robust&method=best", "method: expected one of minimax, averaged, got 'best'"),
    ],
)  # fmt: skip
def test_bad_queries_get_400_with_one_line_naming_the_parameter(app, query, message):
    status, kind, body = request(app, f"/api/summary?{query}")
    assert (status, kind, body) == (400, "text/plain; charset=utf-8", message + "\n")
    # refused, not queued: a job request with the same query is refused alike
    status, _, body = request(app, f"/api/jobs?session=s1&{query}", "POST")
    assert (status, body) == (400, message + "\n")
    assert get_json(app, "/api/health")["running"] == 0


def test_session_and_routes_are_checked(app):
    assert request(app, "/api/jobs?seeds=2", "POST")[:3:2] == (400, "session: expected 1 to 64 letters, "
                                                                     "digits, '-' or '_'\n")  # fmt: skip
    assert request(app, "/api/jobs/999?session=nobody")[0] == 404
    assert request(app, "/api/nothing")[0] == 404
    assert request(app, "/static/../server.py")[0] == 404


def test_page_and_vendored_files_are_served_offline(app):
    status, kind, page = request(app, "/")
    assert status == 200 and kind.startswith("text/html")
    for testid in ("beta", "H", "seeds", "cost-plot", "delay-plot", "reversal-plot", "trajectory-plot",
                   "status", "command"):  # fmt: skip
        assert f'data-testid="{testid}"' in page
    assert "http://" not in page and "https://" not in page  # nothing from the network
    status, _, licence = request(app, "/static/vendor/uPlot.LICENSE")
    assert status == 200 and "MIT License" in licence
    status, kind, script = request(app, "/static/vendor/uPlot.iife.min.js")
    assert status == 200 and kind.startswith("text/javascript") and "uPlot" in script


def test_two_sessions_get_their_own_results(app):
    a = get_json(app, "/api/jobs?session=tabA&beta=2&seeds=4&r_s=0.25,2", "POST")
    b = get_json(app, "/api/jobs?session=tabB&beta=7&seeds=4&r_s=0.25,2", "POST")
    ra, rb = wait_job(app, a["job"], "tabA"), wait_job(app, b["job"], "tabB")
    assert ra["state"] == rb["state"] == "done"
    assert ra["result"]["summary"]["rows"] == expected_rows(app, beta=2, seeds=4, r_s="0.25,2")
    assert rb["result"]["summary"]["rows"] == expected_rows(app, beta=7, seeds=4, r_s="0.25,2")
    assert ra["result"]["scenarios"]["switching"] == "H200_beta2"
    # a session cannot read another's job
    assert request(app, f"/api/jobs/{a['job']}?session=tabB")[0] == 404


def test_a_new_job_supersedes_the_sessions_previous_one(app):
    first = get_json(app, "/api/jobs?session=tabC&beta=3&seeds=2000&seed_start=5000", "POST")
    second = get_json(app, "/api/jobs?session=tabC&beta=5&seeds=3&r_s=0.25,1", "POST")
    assert request(app, f"/api/jobs/{first['job']}?session=tabC")[0] == 404
    done = wait_job(app, second["job"], "tabC")
    assert done["state"] == "done"
    assert done["result"]["summary"]["rows"] == expected_rows(app, beta=5, seeds=3, r_s="0.25,1")
    deadline = time.monotonic() + 60
    while app.jobs.running() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert app.jobs.running() == 0  # the superseded 2000-seed job stopped, it did not run on


def test_a_job_nobody_polls_is_abandoned_and_the_server_stays_healthy(app, monkeypatch):
    monkeypatch.setattr(server, "ORPHAN_SECONDS", 0.5)
    data = get_json(app, "/api/jobs?session=closedtab&seeds=2000&seed_start=9000&beta=2.5", "POST")
    job = app.jobs._jobs[data["job"]]
    deadline = time.monotonic() + 60
    while job.state != "cancelled" and time.monotonic() < deadline:
        time.sleep(0.1)
    assert job.state == "cancelled" and job.result is None
    health = get_json(app, "/api/health")
    assert health["ok"] and health["running"] == 0
    assert get_json(app, "/api/summary?seeds=2&r_s=0.25,1")["columns"] == PART2_SUMMARY_COLUMNS


def test_cancel_endpoint_stops_the_sessions_job(app):
    data = get_json(app, "/api/jobs?session=tabD&seeds=2000&seed_start=20000&beta=3.5", "POST")
    job = app.jobs._jobs[data["job"]]
    assert get_json(app, "/api/cancel?session=tabD", "POST") == {"cancelled": True}
    deadline = time.monotonic() + 60
    while job.state != "cancelled" and time.monotonic() < deadline:
        time.sleep(0.1)
    assert job.state == "cancelled" and job.result is None
    assert get_json(app, "/api/cancel?session=tabD", "POST") == {"cancelled": False}


def test_trajectory_endpoint(app):
    data = get_json(app, "/api/trajectory?beta=4&seeds=2&r_s=0.25,4&seed=1019&traj_r_s=4")
    assert [s["name"] for s in data["scenarios"]] == ["fixed_beta1", "H200_beta4"]
    assert len(data["k"]) == len(data["scenarios"][1]["belief_true"]) == 600
    status, _, body = request(app, "/api/trajectory?seeds=2&r_s=0.25,4&seed=x")
    assert (status, body) == (400, "seed: expected an integer, got 'x'\n")


def test_idle_prefetch_caches_the_views_one_slider_step_away(app):
    before = app.jobs.prefetched
    job = get_json(app, "/api/jobs?session=tabE&beta=2.5&H=230&seeds=3&r_s=0.25,2", "POST")
    assert wait_job(app, job["job"], "tabE")["state"] == "done"
    deadline = time.monotonic() + 120
    while (app.jobs.prefetched < before + 4 or app.jobs.prefetching) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert app.jobs.prefetched >= before + 4  # beta 2.75 and 2.25, H 240 and 220 (and earlier tests')
    misses = app.cache.misses
    for query in ("beta=2.75&H=230", "beta=2.25&H=230", "beta=2.5&H=240", "beta=2.5&H=220"):
        p = compute.parse_params(
            dict(q.split("=") for q in f"{query}&seeds=3&r_s=0.25,2".split("&")), app.base
        )
        compute.compute_runs(app.base, p, cache=app.cache)
    assert app.cache.misses == misses  # every chunk of the four neighbours was already there


def test_a_long_poll_answers_when_the_job_changes(app):
    job = get_json(app, "/api/jobs?session=tabF&beta=3.75&seeds=3&r_s=0.25,2", "POST")
    version, seen = job["version"], []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        asked = time.monotonic()
        data = get_json(app, f"/api/jobs/{job['job']}?session=tabF&since={version}")
        changed = data["version"] != version or data["state"] not in ("queued", "running")
        # answered at the change, or after waiting LONG_POLL_S for one (a chunk may take longer)
        assert changed or time.monotonic() - asked >= 0.9 * server.LONG_POLL_S
        seen.append(data["state"])
        version = data["version"]
        if data["state"] == "done":
            break
    assert seen[-1] == "done" and data["result"]["summary"]["rows"] == expected_rows(
        app, beta=3.75, seeds=3, r_s="0.25,2"
    )
    t = time.monotonic()  # a finished job's poll answers at once, whatever `since` says
    assert get_json(app, f"/api/jobs/{job['job']}?session=tabF&since={version}")["state"] == "done"
    assert time.monotonic() - t < server.LONG_POLL_S
    status, _, body = request(app, f"/api/jobs/{job['job']}?session=tabF&since=x")
    assert (status, body) == (400, "since: expected an integer, got 'x'\n")


def test_the_prefetch_goes_the_way_the_slider_last_moved_first(app):
    p = compute.parse_params({"beta": "3", "H": "200"}, app.base)
    order = [(q.beta, q.H) for q in app.jobs._neighbours(p, replace(p, beta=3.25))]
    assert order == [(2.75, 200), (3.25, 200), (3.0, 210), (3.0, 190)]
    order = [(q.beta, q.H) for q in app.jobs._neighbours(p, replace(p, H=210))]
    assert order == [(3.0, 190), (3.0, 210), (3.25, 200), (2.75, 200)]
    order = [(q.beta, q.H) for q in app.jobs._neighbours(p, None)]
    assert order == [(3.25, 200), (2.75, 200), (3.0, 210), (3.0, 190)]
    cusum = compute.parse_params({"detector": "cusum", "H": "200"}, app.base)
    assert [q.H for q in app.jobs._neighbours(cusum, None)] == [210, 190]  # no β steps: cusum reads no β
    imm = compute.parse_params({"detector": "imm", "beta": "3", "H": "200"}, app.base)
    order = [(q.beta, q.H) for q in app.jobs._neighbours(imm, None)]
    assert order == [(3.25, 200), (2.75, 200), (3.0, 210), (3.0, 190)]  # imm reads β: β steps too


def test_a_prefetched_neighbour_is_a_finished_view(app):
    job = get_json(app, "/api/jobs?session=tabG&beta=6.5&H=170&seeds=3&r_s=0.25,2", "POST")
    assert wait_job(app, job["job"], "tabG")["state"] == "done"
    deadline = time.monotonic() + 120
    while app.jobs.prefetching and time.monotonic() < deadline:
        time.sleep(0.05)
    nxt = compute.parse_params({"beta": "6.75", "H": "170", "seeds": "3", "r_s": "0.25,2"}, app.base)
    assert nxt in app.jobs.views  # runs and summary, so the next step is a look-up
    job = get_json(app, "/api/jobs?session=tabG&beta=6.75&H=170&seeds=3&r_s=0.25,2", "POST")
    done = wait_job(app, job["job"], "tabG")
    assert done["result"]["summary"]["rows"] == expected_rows(app, beta=6.75, H=170, seeds=3, r_s="0.25,2")


def test_info_lists_imm_with_its_knob_and_among_the_rules_that_read_beta(app):
    info = get_json(app, "/api/info")
    assert info["beta_rules"] == ["tempered_bayes", "imm"]
    imm = next(d for d in info["detectors"] if d["name"] == "imm")
    assert [k["name"] for k in imm["knobs"]] == ["dwell"] and imm["knobs"][0]["default"] == 200.0
    data = get_json(app, "/api/summary?detector=imm&dwell=120&beta=2&seeds=2&r_s=0.25,4")
    assert data["rows"] == expected_rows(app, detector="imm", dwell=120, beta=2, seeds=2, r_s="0.25,4")
    assert [r[0] for r in data["rows"]] == ["fixed_imm_beta1"] * 2 + ["H200_imm_beta2"] * 2
