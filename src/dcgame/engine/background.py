"""Compile kernels in a helper process while this one compiles something else.

numba compiles on one thread, so the first run after installing (or after adding a component)
leaves a second core idle for the whole compilation. :func:`start` hands a *job* (a picklable
callable that runs one tiny batch of the kernel wanted, e.g. ``functools.partial(run_sweep,
tiny_sweep)``) to a new Python process, ``python -m dcgame.engine.background FILE``, which runs it
in compile-only mode:

- the kernel's entry point is compiled for the call's argument types and saved to numba's
  on-disk cache, and is never run (:data:`dcgame.engine.compiled.COMPILE_ONLY`; the job stops
  with :class:`~dcgame.engine.compiled.KernelCompiled` at the kernel call);
- the symbols of the doubling fallback and of the lane library are bound to placeholders
  (:func:`~dcgame.engine.kernels.fallback.bind_placeholders`,
  :func:`~dcgame.engine.kernels.lane_library.bind_placeholders`) instead of compiling them: the
  cached code records only the symbols' names.

The caller meanwhile compiles the fallback and the lane library, or another kernel, itself; it
then loads the helper's kernel from the cache, resolving the symbols to its own callables. The
helper only fills the cache: if it fails or is stopped, the caller compiles what is missing
itself, the same kernel from the same source, so results never depend on whether a helper ran.
The runner's warm-up uses it (:func:`dcgame.experiment.runner.warm_up`).

``DCGAME_COMPILE_HELPERS`` sets how many helpers may run at once (default: the usable CPUs minus
one; ``0`` compiles everything in the calling process).
"""

from __future__ import annotations

import gc
import os
import pickle
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

__all__ = ["Helper", "helpers_allowed", "start", "main"]


def helpers_allowed() -> int:
    """How many compile helpers may run at once: ``DCGAME_COMPILE_HELPERS`` if set (an integer
    ≥ 0; anything else counts as 0), else the CPUs this process may use minus one."""
    text = os.environ.get("DCGAME_COMPILE_HELPERS")
    if text is not None:
        try:
            return max(0, int(text))
        except ValueError:
            return 0
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    return max(0, cpus - 1)


class Helper:
    """A running compile helper: :meth:`done` polls it, :meth:`wait` waits, :meth:`stop` ends it."""

    def __init__(self, process: subprocess.Popen, job_file: Path) -> None:
        self.process = process
        self.job_file = job_file

    def done(self) -> bool:
        """Whether the helper has exited (successfully or not)."""
        return self.process.poll() is not None

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for the helper (at most ``timeout`` s, then stop it); True if it succeeded."""
        try:
            code = self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            self.stop()
            return False
        finally:
            if self.process.poll() is not None:
                self.job_file.unlink(missing_ok=True)
        return code == 0

    def stop(self) -> None:
        """End the helper if it still runs (what it cached so far stays valid: numba writes each
        cache file whole)."""
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()
        self.job_file.unlink(missing_ok=True)


def start(job: Callable[[], object]) -> Helper | None:
    """Run ``job`` in a compile-only helper process; None if it cannot be handed over (the job
    does not pickle, e.g. a component class defined in ``__main__``, or no process can start):
    the caller then compiles it itself."""
    try:
        payload = pickle.dumps(job)
    except Exception:  # noqa: BLE001 - anything unpicklable: compile in this process instead
        return None
    fd, name = tempfile.mkstemp(prefix="dcgame-compile-", suffix=".pkl")
    path = Path(name)
    with os.fdopen(fd, "wb") as handle:
        handle.write(payload)
    # The helper imports what this process imported: the same sys.path (a component class
    # defined in a test file or a notebook's package), and the environment (caches, threads).
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    try:
        process = subprocess.Popen(
            [sys.executable, "-m", "dcgame.engine.background", str(path)],
            env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
    except OSError:
        path.unlink(missing_ok=True)
        return None
    return Helper(process, path)


def main(argv: list[str] | None = None) -> int:
    """The helper process: run the pickled job in ``argv[0]`` in compile-only mode."""
    from . import compiled
    from .kernels import fallback, lane_library

    # This process only compiles, then exits: the cyclic collector would walk numba's growing
    # heap of live compile objects again and again (dcgame.engine.collector).
    gc.disable()
    (job_file,) = sys.argv[1:] if argv is None else argv
    job = pickle.loads(Path(job_file).read_bytes())
    compiled.COMPILE_ONLY = True
    fallback.bind_placeholders()
    lane_library.bind_placeholders()
    try:
        job()
    except compiled.KernelCompiled:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
