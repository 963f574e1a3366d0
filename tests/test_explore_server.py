"""dcgame.explore.server over real HTTP on loopback: endpoints, 400s, jobs per session, cancellation."""

from __future__ import annotations

import json
import time
import urllib.error
import urllib.request
from dataclasses import replace

import pytest

from dcgame.errors import DcgameError
from dcgame.experiment.tables import SUMMARY_DETECTION_COLUMNS
from dcgame.explore import compute, server
from dcgame.studies.paper import PART2_SUMMARY_COLUMNS


@pytest.fixture(scope="module")
def app():
    s = server.ExplorerServer(compute.paper_base(), port=0).start()
    yield s
    s.stop()


def request(app, path, method="GET"):
    """(status, content type, body) of one request; HTTP errors are answers too."""
    # A POST as the page sends it: a JSON body (the server refuses other content types).
    req = urllib.request.Request(
        app.url.rstrip("/") + path,
        method=method,
        data=b"{}" if method == "POST" else None,
        headers={"Content-Type": "application/json"} if method == "POST" else {},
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
    assert data["columns"] == [*PART2_SUMMARY_COLUMNS, *SUMMARY_DETECTION_COLUMNS]
    assert "precheck" in data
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
    columns = get_json(app, "/api/summary?seeds=2&r_s=0.25,1")["columns"]
    assert columns == [*PART2_SUMMARY_COLUMNS, *SUMMARY_DETECTION_COLUMNS]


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


# --------------------------------------------------------------------------- hostile clients (issue 33)


def raw(app, data: bytes, *, timeout: float = 30.0, host: str = "127.0.0.1") -> bytes:
    """Send ``data`` on a fresh connection and read until the server closes it (or a full answer)."""
    import socket

    port = app.httpd.server_address[1]
    with socket.create_connection((host, port), timeout=timeout) as sock:
        sock.sendall(data)
        chunks = []
        while True:
            try:
                piece = sock.recv(65536)
            except TimeoutError:
                break
            if not piece:
                break
            chunks.append(piece)
            answer = b"".join(chunks)
            head, _, body = answer.partition(b"\r\n\r\n")
            length = [int(line.split(b":")[1]) for line in head.split(b"\r\n")
                      if line.lower().startswith(b"content-length:")]  # fmt: skip
            if length and len(body) >= length[0]:
                break
        return b"".join(chunks)


def post(app, path: str, headers: dict[str, str], body: bytes = b"{}") -> tuple[int, str]:
    host = app.httpd.server_address[1]
    lines = [f"POST {path} HTTP/1.1", f"Host: 127.0.0.1:{host}", f"Content-Length: {len(body)}",
             "Connection: close", *(f"{k}: {v}" for k, v in headers.items())]  # fmt: skip
    answer = raw(app, ("\r\n".join(lines) + "\r\n\r\n").encode() + body)
    status = int(answer.split(b" ", 2)[1])
    return status, answer.partition(b"\r\n\r\n")[2].decode()


def test_a_cross_origin_post_starts_and_cancels_nothing(app):
    before = app.jobs.completed + app.jobs.cancelled + len(app.jobs._jobs)
    form = {"Content-Type": "application/x-www-form-urlencoded", "Origin": "http://evil.example"}
    status, body = post(app, "/api/jobs?session=evil1&seeds=2&r_s=0.25,2", form, b"a=1")
    assert status == 415 and body.startswith("content-type: expected application/json")
    for route in ("/api/jobs?session=evil2&seeds=2&r_s=0.25,2", "/api/cancel?session=evil2"):
        status, body = post(app, route, {"Content-Type": "application/json", "Origin": "http://evil.example"})
        assert status == 403 and body.startswith("origin: 'http://evil.example' is not this explorer's page")
        status, body = post(app, route, {"Content-Type": "application/json",
                                         "Referer": "http://evil.example/page.html"})  # fmt: skip
        assert status == 403 and body.startswith("referer:")
    assert "evil1" not in app.jobs._by_session and "evil2" not in app.jobs._by_session
    assert app.jobs.completed + app.jobs.cancelled + len(app.jobs._jobs) == before
    port = app.httpd.server_address[1]
    own = {"Content-Type": "application/json; charset=utf-8", "Origin": f"http://127.0.0.1:{port}"}
    status, body = post(app, "/api/jobs?session=own1&seeds=2&r_s=0.25,2", own)
    assert status == 202 and json.loads(body)["job"]
    wait_job(app, json.loads(body)["job"], "own1")


def test_the_host_allow_list_holds_on_a_non_loopback_bind(app, monkeypatch):
    port = app.httpd.server_address[1]
    monkeypatch.setattr(app.httpd, "loopback", False)  # as when bound to 0.0.0.0 (not tested: loopback only)

    def get(host: str) -> int:
        answer = raw(app, f"GET /api/health HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n".encode())
        return int(answer.split(b" ", 2)[1])

    assert get("rebind.evil.example") == 403  # DNS rebinding: the page's own name
    assert get(f"127.0.0.1:{port}") == 200 and get(f"192.0.2.7:{port}") == 200 and get("[::1]") == 200
    monkeypatch.setattr(app.httpd, "allowed_hosts", app.httpd.allowed_hosts | {"lab.example"})
    assert get(f"lab.example:{port}") == 200


def test_malformed_headers_and_dropped_connections_give_answers_not_tracebacks(app, capfd):
    import socket

    capfd.readouterr()
    port = app.httpd.server_address[1]
    answer = raw(app, b"POST /api/cancel?session=x HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                      b"Content-Type: application/json\r\nContent-Length: abc\r\n\r\n")  # fmt: skip
    assert answer.startswith(b"HTTP/1.1 400 ") and b"content-length: expected a number of bytes" in answer
    for partial in (b"GET /api/health HTTP/1.1\r\nHo", b"GET /api/sum", b""):
        sock = socket.create_connection(("127.0.0.1", port), timeout=5)
        sock.sendall(partial)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
        sock.close()  # a reset, mid-request
    assert get_json(app, "/api/health")["ok"]
    time.sleep(0.3)
    err = capfd.readouterr().err
    assert "Traceback" not in err and err == "", err


def test_connections_beyond_the_cap_get_503_and_the_server_recovers():
    import socket

    s = server.ExplorerServer(compute.paper_base(), port=0, prefetch=False, max_connections=3).start()
    try:
        port = s.httpd.server_address[1]
        idle = [socket.create_connection(("127.0.0.1", port), timeout=5) for _ in range(3)]
        time.sleep(0.3)  # each holds a thread, waiting for a request line
        answer = raw(s, b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n", timeout=5)
        assert answer.startswith(b"HTTP/1.1 503 ") and b"too many open connections" in answer
        for sock in idle:
            sock.close()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            answer = raw(s, b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n")
            if answer.startswith(b"HTTP/1.1 200 "):
                break
            time.sleep(0.1)
        assert answer.startswith(b"HTTP/1.1 200 ")
    finally:
        s.stop()


def test_a_disconnected_clients_summary_is_abandoned():
    import socket

    s = server.ExplorerServer(compute.paper_base(), port=0, prefetch=False).start()
    try:
        port = s.httpd.server_address[1]
        query = "/api/summary?seeds=1000&seed_start=70000&beta=2.75&r_s=0.25,1,4"  # 20 chunks per scenario
        sock = socket.create_connection(("127.0.0.1", port), timeout=5)
        sock.sendall(f"GET {query} HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n".encode())
        time.sleep(0.2)
        sock.close()
        deadline = time.monotonic() + 120
        while s.jobs.abandoned == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert s.jobs.abandoned == 1
        assert len(s.cache) < 40 and s.cache.pending() == 0  # stopped before the view's 40 chunks
        assert len(s.jobs.views) == 0
    finally:
        s.stop()


def test_the_caches_stay_within_their_byte_bounds_under_a_flood_of_maximum_size_views():
    import pandas as pd

    from dcgame.experiment import SweepResult

    base = compute.paper_base()
    p = compute.parse_params({"seeds": "2", "r_s": "0.25,1"}, base)
    small = compute.compute_runs(base, p)
    rows = compute.CHUNK_SEEDS * compute.LIMITS["r_s_values"]  # one scenario's chunk of a maximal view
    runs = pd.concat([small.runs] * (rows // len(small.runs) + 1), ignore_index=True).iloc[:rows]
    delays = pd.concat([small.delays] * (rows // max(len(small.delays), 1) + 1), ignore_index=True).iloc[
        :rows
    ]
    entry = compute.frame_bytes(runs) + compute.frame_bytes(delays)
    cache = compute.RunCache(max_bytes=20 * entry)
    for i in range(2 * 40 * 5):  # five maximal views (2,000 seeds: 40 chunks × 2 scenarios)
        cache.put(("view", i), SweepResult(runs=runs.copy(), delays=delays.copy()))
        assert cache.bytes <= cache.max_bytes
    assert len(cache) == 20 and cache.bytes == 20 * entry
    views = compute.ViewCache(max_bytes=10_000)
    view = compute.compute_view(base, p)
    for beta in range(100):
        views.put(replace(p, beta=1 + beta / 100), view)
        assert views.bytes <= views.max_bytes
    assert 0 < len(views) < 100


def _ipv6_loopback() -> bool:
    import socket

    try:
        with socket.socket(socket.AF_INET6) as sock:
            sock.bind(("::1", 0))
        return True
    except OSError:
        return False


@pytest.mark.skipif(not _ipv6_loopback(), reason="no IPv6 loopback on this machine")
def test_the_ipv6_loopback_serves_and_a_busy_port_blames_port():
    s = server.ExplorerServer(compute.paper_base(), host="::1", port=0, prefetch=False).start()
    try:
        assert s.url.startswith("http://[::1]:")
        with urllib.request.urlopen(s.url + "api/health", timeout=30) as r:
            assert r.status == 200 and json.loads(r.read())["ok"]
        port = s.httpd.server_address[1]
        with pytest.raises(
            DcgameError, match=rf"^--port: cannot listen on \[::1\]:{port} \(Address already in use\)$"
        ):
            server.ExplorerServer(compute.paper_base(), host="::1", port=port, prefetch=False)
    finally:
        s.stop()


def test_an_unknown_host_blames_host():
    with pytest.raises(DcgameError, match=r"^--host: cannot resolve 'no-such-host\.invalid' "):
        server.ExplorerServer(compute.paper_base(), host="no-such-host.invalid", port=0)
