"""The explorer's local web server: the standard library's ThreadingHTTPServer, no network at run time.

Routes (all answers JSON unless noted; errors are one line of ``text/plain``):

- ``GET /`` the page, ``GET /static/NAME`` its script, style and the vendored uPlot;
- ``GET /api/info`` the base: schedules offered, defaults, limits;
- ``GET /api/summary?beta=…&H=…&seeds=…&seed_start=…`` computes a view at once and returns
  the summary rows the page draws (the columns of ``part2_summary.csv``);
- ``POST /api/jobs?session=S&…`` starts a view job for browser session S (one per tab) and
  cancels S's previous job; ``GET /api/jobs/ID?session=S`` polls it (state, progress, result);
- ``POST /api/cancel?session=S`` cancels S's job (the page sends it when the tab closes);
- ``GET /api/trajectory?…&seed=…&traj_r_s=…`` one seed's traces;
- ``GET /api/health``.

State-changing routes (the two ``POST``) accept only the explorer's own page: a JSON content type
(which a foreign page cannot send without a CORS pre-flight this server never grants) and, when
the browser sends one, an ``Origin`` (else ``Referer``) naming this server. Every request's
``Host`` must be on the allow-list (:meth:`_Handler._check_host`; no DNS rebinding, whatever the
bind address). An ``/api/summary`` whose client disconnects is abandoned at its next chunk; at most
:data:`MAX_CONNECTIONS` connections are served at once (more get 503), an idle one is closed after
:data:`IDLE_TIMEOUT_S`; a closed connection or a malformed header is answered (400) or closed
without a traceback.

A job whose session stopped polling for :data:`ORPHAN_SECONDS` is abandoned as if cancelled,
so a tab closed without a goodbye never keeps a core busy. Bad parameters get HTTP 400 naming
the parameter; absurd sizes are refused before anything is queued.
"""

from __future__ import annotations

import errno
import ipaddress
import itertools
import json
import math
import select
import socket
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field, replace
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any
from urllib.parse import parse_qs, urlsplit

from ..errors import DcgameError
from .compute import (
    DEFAULT_RUN_CACHE_BYTES,
    LIMITS,
    Cancelled,
    ExplorerBase,
    RunCache,
    ViewCache,
    ViewParams,
    ViewResult,
    compute_view,
    parse_params,
    reads_beta,
    trajectory,
    view_sweep,
    warm_up,
)

__all__ = [
    "ExplorerServer",
    "JobManager",
    "Job",
    "ORPHAN_SECONDS",
    "MAX_SESSIONS",
    "MAX_RUNNING",
    "is_loopback",
    "MAX_CONNECTIONS",
    "IDLE_TIMEOUT_S",
]

ORPHAN_SECONDS = 5.0  # a job nobody polled for this long is abandoned
MAX_SESSIONS = 32  # live sessions (tabs) with a job; more are refused with 503
MAX_RUNNING = 2  # jobs computing at once (the engine threads over trajectories inside each)
LONG_POLL_S = 1.0  # a poll with ``since`` waits this long at most for the job to change
MAX_CONNECTIONS = 64  # connections served at once (one thread each); more are answered 503
IDLE_TIMEOUT_S = 15.0  # an idle keep-alive (or half-open) connection is closed after this long
MAX_BODY = 1 << 16  # bytes of a POST body read (the parameters travel in the query)
STATIC_FILES = {
    "index.html": "text/html; charset=utf-8",
    "app.js": "text/javascript; charset=utf-8",
    "app.css": "text/css; charset=utf-8",
    "vendor/uPlot.iife.min.js": "text/javascript; charset=utf-8",
    "vendor/uPlot.min.css": "text/css; charset=utf-8",
    "vendor/uPlot.LICENSE": "text/plain; charset=utf-8",
}


class HttpError(Exception):
    """An HTTP error with a one-line message."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


@dataclass
class Job:
    """One view computation for one browser session."""

    id: str
    session: str
    params: ViewParams
    state: str = "queued"  # queued, running, done, error, cancelled
    progress: float = 0.0
    result: dict[str, Any] | None = None
    error: str | None = None
    note: str | None = None  # e.g. that the engine compiles kernels for this view's components
    started: float = field(default_factory=time.monotonic)
    last_seen: float = field(default_factory=time.monotonic)
    elapsed_s: float | None = None
    cancel: threading.Event = field(default_factory=threading.Event)
    previous: ViewParams | None = None  # the session's view before this one (the prefetch's direction)
    version: int = 0  # grows with every change of state or progress
    changed: threading.Condition = field(default_factory=threading.Condition, repr=False)

    def update(self, **changes: Any) -> None:
        """Set fields (``state``, ``progress``, ``result`` …) and wake the polls waiting for a change."""
        with self.changed:
            for name, value in changes.items():
                setattr(self, name, value)
            self.version += 1
            self.changed.notify_all()

    def wait_change(self, since: int, timeout: float) -> None:
        """Return once :attr:`version` differs from ``since``, the job has ended, or after ``timeout``."""
        with self.changed:
            self.changed.wait_for(
                lambda: self.version != since or self.state not in ("queued", "running"), timeout
            )

    def should_stop(self) -> bool:
        """True once cancelled, superseded, or orphaned (no poll for ORPHAN_SECONDS)."""
        if not self.cancel.is_set() and time.monotonic() - self.last_seen > ORPHAN_SECONDS:
            self.cancel.set()
        return self.cancel.is_set()

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"job": self.id, "state": self.state, "progress": self.progress,
                               "version": self.version}  # fmt: skip
        if self.result is not None:
            out["result"] = self.result
        if self.error is not None:
            out["error"] = self.error
        if self.note is not None:
            out["note"] = self.note
        if self.elapsed_s is not None:
            out["elapsed_s"] = self.elapsed_s
        return out


class JobManager:
    """One job per session; a new job supersedes (cancels) the session's previous one.

    Parameters
    ----------
    base : ExplorerBase
    cache : RunCache
    max_running : int
        Jobs that compute at once; the others wait (and may be cancelled while waiting).
    prefetch : bool
        After a job, while no job is waiting or running, compute the views one slider step away
        (β ± 0.25, H ± 10; the step in the direction the session last moved first), their runs
        and their summaries, into the caches, so that the next step is a look-up. The prefetch
        stops before its next chunk as soon as a job arrives; a job that needs the chunk the
        prefetch is computing waits for it instead of computing it a second time.
    """

    def __init__(
        self,
        base: ExplorerBase,
        cache: RunCache,
        max_running: int = MAX_RUNNING,
        *,
        prefetch: bool = True,
        views: ViewCache | None = None,
    ) -> None:
        self.base = base
        self.cache = cache
        self.views = ViewCache() if views is None else views
        self.abandoned = 0  # /api/summary computations stopped because their client went away
        self.prefetch = prefetch
        self.prefetched = 0  # neighbouring views computed ahead
        self.prefetching = 0  # prefetches in progress
        self.prefetch_rounds = 0  # prefetches finished (or stopped)
        self._jobs: dict[str, Job] = {}  # by id, finished ones kept until superseded
        self._by_session: dict[str, Job] = {}
        self._lock = threading.Lock()
        self._slots = threading.Semaphore(max_running)
        self._ids = itertools.count(1)
        self._trajectories: dict[tuple, dict[str, Any]] = {}  # a few recent trajectories
        self.completed = 0
        self.cancelled = 0

    def submit(self, session: str, params: ViewParams) -> Job:
        """Start a job for ``session``; cancel its previous one."""
        with self._lock:
            old = self._by_session.get(session)
            if old is None and len(self._by_session) >= MAX_SESSIONS:
                self._forget_idle()
                if len(self._by_session) >= MAX_SESSIONS:
                    raise HttpError(503, f"session: too many open sessions ({MAX_SESSIONS}); close a tab")
            if old is not None:
                old.cancel.set()
                self._jobs.pop(old.id, None)
            job = Job(id=f"{next(self._ids)}", session=session, params=params,
                      previous=old.params if old is not None else None)  # fmt: skip
            self._jobs[job.id] = job
            self._by_session[session] = job
        threading.Thread(target=self._run, args=(job,), name=f"explore-job-{job.id}", daemon=True).start()
        return job

    def _forget_idle(self) -> None:
        """Drop sessions whose job ended and that stopped polling (lock held)."""
        now = time.monotonic()
        for session, job in list(self._by_session.items()):
            if job.state not in ("queued", "running") and now - job.last_seen > ORPHAN_SECONDS:
                del self._by_session[session]
                self._jobs.pop(job.id, None)

    def get(self, job_id: str, session: str) -> Job:
        """The job ``job_id`` of ``session`` (a poll: marks the job as still wanted)."""
        with self._lock:
            job = self._jobs.get(job_id)
        if job is None or job.session != session:
            raise HttpError(404, f"job: no job {job_id[:20]!r} for this session (superseded or unknown)")
        job.last_seen = time.monotonic()
        return job

    def cancel(self, session: str) -> bool:
        """Cancel the session's job; True if one was running or queued."""
        with self._lock:
            job = self._by_session.pop(session, None)
            if job is not None:
                self._jobs.pop(job.id, None)
        if job is None:
            return False
        live = job.state in ("queued", "running")
        job.cancel.set()  # also stops the job's prefetch
        job.update()  # wake its polls
        return live

    def running(self) -> int:
        with self._lock:
            return sum(j.state == "running" for j in self._jobs.values())

    def compute_now(self, params: ViewParams, should_stop: Any = None) -> ViewResult:
        """Compute a view in the calling thread (``/api/summary``), within the same job slots.

        ``should_stop`` (e.g. "the client disconnected") is checked while waiting for a slot and
        before every chunk; once true the computation stops (:class:`Cancelled`, counted in
        :attr:`abandoned`) and its chunks are given up for the next one."""
        found = self.views.get(params)
        if found is not None:
            return found
        stop = should_stop or (lambda: False)
        while not self._slots.acquire(timeout=0.05):
            if stop():
                self.abandoned += 1
                raise Cancelled
        try:
            return compute_view(self.base, params, cache=self.cache, views=self.views, should_stop=stop)
        except Cancelled:
            self.abandoned += 1
            raise
        finally:
            self._slots.release()

    def trajectory(self, params: ViewParams, seed: int, r_s: float) -> dict[str, Any]:
        """One seed's traces (:func:`~dcgame.explore.compute.trajectory`), the last 16 kept."""
        key = (params, seed, r_s)
        with self._lock:
            found = self._trajectories.get(key)
        if found is not None:
            return found
        data = trajectory(self.base, params, seed, r_s)
        with self._lock:
            self._trajectories[key] = data
            while len(self._trajectories) > 16:
                del self._trajectories[next(iter(self._trajectories))]
        return data

    def _busy(self) -> bool:
        with self._lock:
            return any(j.state in ("queued", "running") for j in self._jobs.values())

    def _neighbours(self, params: ViewParams, previous: ViewParams | None = None) -> list[ViewParams]:
        """The views one slider step away (the page's steps: β by 0.25, H by 10), the step in the
        direction of the last move (``previous`` → ``params``) first, then the step back, then
        the other slider's steps."""
        lo, hi = LIMITS["beta"]
        if not reads_beta(params.detector):
            lo, hi = math.inf, -math.inf  # a rule that reads no β (cusum …): no β steps
        up_beta = previous is None or params.beta >= previous.beta
        step = 0.25 if up_beta else -0.25
        betas = (params.beta + step, params.beta - step)
        by_beta = [replace(params, beta=b) for b in betas if lo <= b <= hi]
        by_H: list[ViewParams] = []
        if params.H is not None:
            up_H = previous is None or previous.H is None or params.H >= previous.H
            h_step = 10 if up_H else -10
            Hs = (params.H + h_step, params.H - h_step)
            by_H = [replace(params, H=h) for h in Hs if 1 <= h <= self.base.horizon]
        moved_H = previous is not None and previous.H != params.H and previous.beta == params.beta
        return by_H + by_beta if moved_H else by_beta + by_H

    def _prefetch(self, job: Job) -> None:
        def stop() -> bool:
            return job.cancel.is_set() or self._busy()

        with self._lock:
            self.prefetching += 1
        try:
            for params in self._neighbours(job.params, job.previous):
                if stop():
                    break
                if params not in self.views:
                    compute_view(self.base, params, cache=self.cache, views=self.views, should_stop=stop)
                    self.prefetched += 1
        except Cancelled:
            pass
        except Exception:  # noqa: BLE001 - a guess ahead that fails is simply not cached
            pass
        finally:
            with self._lock:
                self.prefetching -= 1
                self.prefetch_rounds += 1

    def _run(self, job: Job) -> None:
        finished = False
        with self._slots:
            if job.should_stop():
                job.update(state="cancelled")
                self.cancelled += 1
                return
            note = compile_note(self.base, job.params)
            job.update(state="running", note=note)
            started = time.perf_counter()

            def progress(fraction: float) -> None:
                job.update(progress=fraction)

            try:
                view = compute_view(self.base, job.params, cache=self.cache, views=self.views,
                                    should_stop=job.should_stop, progress=progress)  # fmt: skip
                elapsed = time.perf_counter() - started
                job.update(elapsed_s=elapsed, result=view.to_json(elapsed_s=elapsed), state="done")
                self.completed += 1
                finished = True
            except Cancelled:
                job.update(state="cancelled")
                self.cancelled += 1
            except DcgameError as exc:
                job.update(error=str(exc), state="error")
            except Exception as exc:  # noqa: BLE001 - a job's crash must not take the server down
                message = f"internal error: {type(exc).__name__}: {exc}".splitlines()[0]
                job.update(error=message, state="error")
                traceback.print_exc(file=sys.stderr)
        if finished and self.prefetch:
            self._prefetch(job)


def compile_note(base: ExplorerBase, params: ViewParams) -> str | None:
    """What to tell the page when the engine must first compile kernels for the view's step
    components (a detector rule or remedy not run before on this installation), else ``None``."""
    from ..experiment.runner import compile_estimate, kernels_cold

    try:
        if not kernels_cold("lanes", view_sweep(base, params)):
            return None
    except Exception:  # noqa: BLE001 - only a message; the job reports real errors itself
        return None
    seconds = compile_estimate("lanes")
    return (f"compiling the engine's kernels for {params.detector} / {params.remedy} "
            f"(once per installation, ~{seconds:.0f} s)")  # fmt: skip


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and loopback addresses (127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _json_bytes(data: Any) -> bytes:
    return json.dumps(data, allow_nan=False, separators=(",", ":")).encode("utf-8")


class _Handler(BaseHTTPRequestHandler):
    server: _Server
    protocol_version = "HTTP/1.1"
    timeout = IDLE_TIMEOUT_S  # seconds an idle keep-alive connection may hold its thread

    def _client_gone(self) -> bool:
        """True once the client closed its end (the socket reads as end-of-file)."""
        try:
            readable, _, _ = select.select([self.connection], [], [], 0)
            return bool(readable) and self.connection.recv(1, socket.MSG_PEEK) == b""
        except (OSError, ValueError):
            return True

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - the stdlib's signature
        if self.server.verbose:
            super().log_message(format, *args)

    # ---- answers --------------------------------------------------------------------------

    def _send(self, status: int, body: bytes, content_type: str) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, data: Any, status: int = 200) -> None:
        self._send(status, _json_bytes(data), "application/json")

    def _error(self, status: int, message: str) -> None:
        line = message.splitlines()[0] if message else HTTPStatus(status).phrase
        self._send(status, (line + "\n").encode("utf-8"), "text/plain; charset=utf-8")

    # ---- dispatch -------------------------------------------------------------------------

    def do_GET(self) -> None:  # noqa: N802 - the stdlib's name
        self._dispatch("GET")

    def do_HEAD(self) -> None:  # noqa: N802
        self._dispatch("GET")

    def do_POST(self) -> None:  # noqa: N802
        text = (self.headers.get("Content-Length") or "0").strip()
        if not text.isdigit():
            self.close_connection = True  # the body's end is unknown: answer, then close
            return self._error(400, f"content-length: expected a number of bytes, got {text[:40]!r}")
        length = int(text)
        if length > MAX_BODY:
            self.close_connection = True
            return self._error(413, f"content-length: at most {MAX_BODY} bytes, got {length}")
        if length:
            self.rfile.read(length)  # parameters travel in the query; a body is ignored
        self._dispatch("POST")

    def _dispatch(self, method: str) -> None:
        url = urlsplit(self.path)
        query = parse_qs(url.query, keep_blank_values=True)
        try:
            if len(url.query) > 4096:
                raise HttpError(414, "query: too long")
            self._check_host()
            if method == "POST":
                self._check_same_origin()
            route = (method, url.path)
            if route in (("GET", "/"), ("GET", "/index.html")):
                return self._static("index.html")
            if method == "GET" and url.path.startswith("/static/"):
                return self._static(url.path[len("/static/") :])
            if route == ("GET", "/favicon.ico"):
                return self._send(204, b"", "image/x-icon")
            if route == ("GET", "/api/health"):
                return self._json(self.server.app.health())
            if route == ("GET", "/api/info"):
                return self._json(self.server.app.base.describe())
            if route == ("GET", "/api/summary"):
                return self._summary(query)
            if route == ("GET", "/api/trajectory"):
                return self._trajectory(query)
            if route == ("POST", "/api/jobs"):
                session = self._session(query)
                params = self._params({k: v for k, v in query.items() if k != "session"})
                job = self.server.app.jobs.submit(session, params)
                return self._json(job.to_json(), 202)
            if method == "GET" and url.path.startswith("/api/jobs/"):
                job = self.server.app.jobs.get(url.path[len("/api/jobs/") :], self._session(query))
                since = self._since(query)
                if since is not None:  # a long poll: answer when the job changes (or after 1 s)
                    job.wait_change(since, LONG_POLL_S)
                    job.last_seen = time.monotonic()
                return self._json(job.to_json())
            if route == ("POST", "/api/cancel"):
                return self._json({"cancelled": self.server.app.jobs.cancel(self._session(query))})
            if url.path.startswith("/api/"):
                raise HttpError(404, f"{url.path[:60]}: no such endpoint")
            raise HttpError(404, f"{url.path[:60]}: not found")
        except HttpError as exc:
            self._error(exc.status, str(exc))
        except DcgameError as exc:
            self._error(400, str(exc))
        except Cancelled:  # an /api/summary whose client went away: nobody to answer
            self.close_connection = True
        except (ConnectionError, TimeoutError):
            self.close_connection = True  # the browser went away; nothing to answer
        except Exception as exc:  # noqa: BLE001 - one bad request must not stop the server
            traceback.print_exc(file=sys.stderr)
            self._error(500, f"internal error: {type(exc).__name__}")

    def _host_name(self) -> str:
        host = (self.headers.get("Host") or "").strip().lower()
        return host.rsplit(":", 1)[0] if not host.startswith("[") else host.split("]")[0] + "]"

    def _check_host(self) -> None:
        """Answer only requests addressed to a name on the allow-list (no DNS rebinding): on
        loopback, the loopback names; on any other address, also IP literals, this machine's name
        and the ``allow_hosts`` given. A rebinding page's requests carry its own domain name."""
        name = self._host_name()
        if name in self.server.allowed_hosts:
            return
        if not self.server.loopback:
            try:
                ipaddress.ip_address(name[1:-1] if name.startswith("[") else name)
                return
            except ValueError:
                pass
        host = (self.headers.get("Host") or "").strip()
        where = "this loopback server" if self.server.loopback else "a name of this server (--allow-host)"
        raise HttpError(403, f"host: {host[:60]!r} is not {where}")

    def _check_same_origin(self) -> None:
        """A state-changing request comes from this server's own page: JSON content type, and the
        ``Origin`` (else ``Referer``) the browser sends, if any, is this server's."""
        kind = (self.headers.get("Content-Type") or "").split(";", 1)[0].strip().lower()
        if kind != "application/json":
            raise HttpError(415, f"content-type: expected application/json, got {kind[:60]!r} "
                                 "(state-changing requests come from the explorer's own page)")  # fmt: skip
        host = (self.headers.get("Host") or "").strip().lower()
        for header in ("Origin", "Referer"):
            value = self.headers.get(header)
            if value is None:
                continue
            parts = urlsplit(value.strip().lower())
            if parts.scheme != "http" or parts.netloc != host:
                raise HttpError(403, f"{header.lower()}: {value[:60]!r} is not this explorer's page")
            return

    # ---- routes ---------------------------------------------------------------------------

    def _static(self, name: str) -> None:
        if name not in STATIC_FILES:
            raise HttpError(404, f"/static/{name[:60]}: not found")
        body = resources.files("dcgame.explore").joinpath("static", *name.split("/")).read_bytes()
        self._send(200, body, STATIC_FILES[name])

    def _params(self, query: dict[str, list[str]], extra: tuple[str, ...] = ()) -> ViewParams:
        return parse_params(query, self.server.app.base, allowed_extra=extra)

    @staticmethod
    def _session(query: dict[str, list[str]]) -> str:
        values = query.get("session") or [""]
        session = values[0]
        if not session or len(session) > 64 or not all(c.isalnum() or c in "-_" for c in session):
            raise HttpError(400, "session: expected 1 to 64 letters, digits, '-' or '_'")
        return session

    @staticmethod
    def _since(query: dict[str, list[str]]) -> int | None:
        values = query.get("since")
        if not values:
            return None
        try:
            return int(values[0])
        except ValueError:
            raise HttpError(400, f"since: expected an integer, got {values[0][:40]!r}") from None

    def _summary(self, query: dict[str, list[str]]) -> None:
        params = self._params(query)
        view = self.server.app.jobs.compute_now(params, self._client_gone)
        self._json({"columns": view.summary.columns.tolist(), **view.to_json()["summary"],
                    "scenarios": {"reference": view.scenarios[0], "switching": view.scenarios[1]},
                    "command": view.command, "precheck": view.extra.get("precheck", [])})  # fmt: skip

    def _trajectory(self, query: dict[str, list[str]]) -> None:
        params = self._params(query, ("seed", "traj_r_s"))
        seed_text = (query.get("seed") or [str(params.seed_start)])[0]
        r_text = (query.get("traj_r_s") or [repr(params.r_s[-1])])[0]
        try:
            seed = int(seed_text)
        except ValueError:
            raise HttpError(400, f"seed: expected an integer, got {seed_text[:40]!r}") from None
        if not 0 <= seed <= 2**63 - 1:
            raise HttpError(400, f"seed: expected an integer from 0 to 2^63 - 1, got {seed_text[:40]}")
        try:
            r_s = float(r_text)
        except ValueError:
            raise HttpError(400, f"traj_r_s: expected a number, got {r_text[:40]!r}") from None
        if not math.isfinite(r_s):
            raise HttpError(400, f"traj_r_s: expected a number, got {r_text[:40]}")
        self._json(self.server.app.jobs.trajectory(params, seed, r_s))


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True
    app: ExplorerServer
    verbose: bool = False
    loopback: bool = True
    allowed_hosts: frozenset[str] = frozenset({"127.0.0.1", "localhost", "[::1]"})
    connections: threading.BoundedSemaphore

    def process_request(self, request: Any, client_address: Any) -> None:
        """One thread per connection, at most :data:`MAX_CONNECTIONS`; beyond, a 503 at once."""
        if not self.connections.acquire(blocking=False):
            body = b"connections: too many open connections; try again\n"
            with _quiet():
                request.settimeout(1.0)
                head = (b"HTTP/1.1 503 Service Unavailable\r\nContent-Type: text/plain; charset=utf-8\r\n"
                        b"Connection: close\r\nContent-Length: %d\r\n\r\n" % len(body))  # fmt: skip
                request.sendall(head + body)
            self.shutdown_request(request)
            return
        try:
            super().process_request(request, client_address)
        except BaseException:
            self.connections.release()
            raise

    def process_request_thread(self, request: Any, client_address: Any) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self.connections.release()

    def handle_error(self, request: Any, client_address: Any) -> None:
        """A client that went away is no error; anything else is one line (no traceback)."""
        exc = sys.exc_info()[1]
        if isinstance(exc, ConnectionError | TimeoutError):
            return
        print(f"dcgame explore: request from {client_address[0]} failed: {type(exc).__name__}: "
              f"{str(exc).splitlines()[0] if str(exc) else ''}", file=sys.stderr)  # fmt: skip


class _quiet:
    """``with _quiet():`` ignores the OSError of a socket the client closed."""

    def __enter__(self) -> None:
        return None

    def __exit__(self, kind: Any, exc: Any, tb: Any) -> bool:
        return kind is not None and issubclass(kind, OSError)


def _server_class(host: str, port: int) -> type[_Server]:
    """The server class for ``host``'s address family (IPv6 for ``::1``), or a DcgameError
    blaming ``--host`` when the name cannot be resolved."""
    try:
        family = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0][0]
    except (socket.gaierror, UnicodeError) as exc:
        why = getattr(exc, "strerror", None) or exc
        raise DcgameError(f"--host: cannot resolve {host!r} ({why})") from None
    if family == socket.AF_INET6:
        return type("_Server6", (_Server,), {"address_family": socket.AF_INET6})
    return _Server


class ExplorerServer:
    """The explorer app on ``host:port`` (port 0: any free port), served from a background thread.

    Parameters
    ----------
    base : ExplorerBase
        The plant and settings (:func:`~dcgame.explore.compute.paper_base` or ``study_base``).
    host : str
        Interface to bind; loopback by default.
    port : int
    verbose : bool
        Log every request to stderr.
    prefetch : bool
        Compute the views one slider step away while idle (see :class:`JobManager`).

    Examples
    --------
    >>> server = ExplorerServer(paper_base(), port=0).start()      # doctest: +SKIP
    >>> server.url                                                   # doctest: +SKIP
    'http://127.0.0.1:38121/'
    >>> server.stop()                                                # doctest: +SKIP
    """

    def __init__(
        self,
        base: ExplorerBase,
        host: str = "127.0.0.1",
        port: int = 8765,
        *,
        verbose: bool = False,
        prefetch: bool = True,
        cache_bytes: int = DEFAULT_RUN_CACHE_BYTES,
        allow_hosts: tuple[str, ...] = (),
        max_connections: int = MAX_CONNECTIONS,
    ) -> None:
        self.base = base
        self.cache = RunCache(max_bytes=cache_bytes)
        views = ViewCache(max_bytes=cache_bytes // 8)
        self.jobs = JobManager(base, self.cache, prefetch=prefetch, views=views)
        shown = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
        try:
            self.httpd = _server_class(host, port)((host, port), _Handler)
        except OSError as exc:
            option = "--port" if exc.errno in (errno.EADDRINUSE, errno.EACCES) else "--host"
            raise DcgameError(f"{option}: cannot listen on {shown} ({exc.strerror})") from None
        self.httpd.app = self
        self.httpd.verbose = verbose
        self.httpd.loopback = is_loopback(host)
        self.httpd.connections = threading.BoundedSemaphore(max_connections)
        names = {"127.0.0.1", "localhost", "[::1]", f"[{host.lower()}]" if ":" in host else host.lower()}
        if not self.httpd.loopback:
            names |= {socket.gethostname().lower(), socket.getfqdn().lower()}
        names |= {name.strip().lower() for name in allow_hosts if name.strip()}
        self.httpd.allowed_hosts = frozenset(names)
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host, port = self.httpd.server_address[:2]
        host = f"[{host}]" if ":" in str(host) else host
        return f"http://{host}:{port}/"

    def health(self) -> dict[str, Any]:
        """``/api/health``: job counts, the prefetch and the caches."""
        jobs = self.jobs
        return {"ok": True, "running": jobs.running(), "completed": jobs.completed,
                "cancelled": jobs.cancelled, "prefetched": jobs.prefetched, "prefetching": jobs.prefetching,
                "prefetch_rounds": jobs.prefetch_rounds, "cached_chunks": len(self.cache),
                "shared_chunks": self.cache.shared, "cached_views": len(jobs.views),
                "abandoned": jobs.abandoned, "cache_bytes": self.cache.bytes,
                "view_cache_bytes": jobs.views.bytes}  # fmt: skip

    def warm_up(self) -> None:
        """Compile the engine's kernels (once per installation) with a tiny view of the base."""
        warm_up(self.base)

    def start(self) -> ExplorerServer:
        """Serve from a daemon thread; returns self."""
        self._thread = threading.Thread(target=self.httpd.serve_forever, name="explore-http", daemon=True)
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        """Serve in this thread until interrupted."""
        self.httpd.serve_forever()

    def stop(self) -> None:
        """Stop serving and close the socket; cancel every job."""
        for session in list(self.jobs._by_session):
            self.jobs.cancel(session)
        self.httpd.shutdown()
        self.httpd.server_close()
        if self._thread is not None:
            self._thread.join(timeout=5)
