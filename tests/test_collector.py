"""The garbage collector's pause around compilation (``dcgame.engine.collector``)."""

from __future__ import annotations

import gc
import threading

import pytest

from dcgame.engine import collector
from dcgame.engine.collector import collector_paused


@pytest.fixture(autouse=True)
def _restore_collector():
    enabled = gc.isenabled()
    yield
    (gc.enable if enabled else gc.disable)()
    assert collector._PAUSES == 0


def test_the_collector_is_off_inside_and_back_on_after():
    gc.enable()
    with collector_paused():
        assert not gc.isenabled()
        with collector_paused():  # nested
            assert not gc.isenabled()
        assert not gc.isenabled()  # still inside the outer block
    assert gc.isenabled()


def test_a_collector_that_was_off_stays_off():
    gc.disable()
    with collector_paused():
        assert not gc.isenabled()
    assert not gc.isenabled()


def test_an_exception_resumes_the_collector():
    gc.enable()
    with pytest.raises(ValueError), collector_paused():
        raise ValueError("compile failed")
    assert gc.isenabled()


def test_overlapping_pauses_from_two_threads_resume_after_the_last():
    """Thread A pauses, thread B pauses, A leaves (still off: B compiles), B leaves (on)."""
    gc.enable()
    a_in, b_in, a_out = threading.Event(), threading.Event(), threading.Event()
    seen: dict[str, bool] = {}

    def first() -> None:
        with collector_paused():
            a_in.set()
            b_in.wait(5)
        seen["after A left"] = gc.isenabled()
        a_out.set()

    def second() -> None:
        a_in.wait(5)
        with collector_paused():
            b_in.set()
            a_out.wait(5)
            seen["B inside"] = gc.isenabled()

    threads = [threading.Thread(target=first), threading.Thread(target=second)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert seen == {"after A left": False, "B inside": False}
    assert gc.isenabled()


def test_a_cycle_made_while_paused_is_collected_afterwards():
    """Pausing only defers: an unreachable cycle created inside is freed by a later collection."""
    import weakref

    class Node:
        pass

    gc.enable()
    with collector_paused():
        a, b = Node(), Node()
        a.other, b.other = b, a
        alive = weakref.ref(a)
        del a, b
        gc.collect()  # an explicit collection still runs while paused ...
    assert alive() is None  # ... and frees the cycle


def test_the_first_kernel_call_compiles_with_the_collector_paused_and_runs_with_it_on():
    """``compiled._loaded``: the first call of an uncompiled entry point compiles it for the call's
    argument types with the collector off, then runs it with the collector as it was; later
    calls go straight to the dispatcher."""
    from dcgame.engine import compiled

    events: list[tuple[str, object, bool]] = []

    class Dispatcher:
        signatures: list = []

        def typeof_pyval(self, value):
            return type(value).__name__

        def compile(self, signature):
            events.append(("compile", signature, gc.isenabled()))
            Dispatcher.signatures = [signature]

        def __call__(self, *args):
            events.append(("run", args, gc.isenabled()))
            return "ran"

    gc.enable()
    dispatcher = Dispatcher()
    call = compiled._loaded(dispatcher, 16)
    assert call(1, 2.0) == "ran" and call(3, 4.0) == "ran"
    assert events == [("compile", ("int", "float"), False), ("run", (1, 2.0), True), ("run", (3, 4.0), True)]
    assert gc.isenabled()
    assert compiled._loaded(dispatcher, 16) is dispatcher  # compiled: no wrapper


def test_a_kernel_source_is_generated_with_the_collector_paused(monkeypatch, tmp_path):
    """Generating a kernel module's source (the ast pasting) runs with the collector off, and a
    module found through the index is not generated again."""
    from dcgame.engine import compilation, compose, resolve_components
    from dcgame.studies.paper import part1_sweep

    seen: list[bool] = []
    real = compose._kernel_source

    def recording(variants, lanes):
        seen.append(gc.isenabled())
        return real(variants, lanes)

    monkeypatch.setattr(compose, "_kernel_source", recording)
    monkeypatch.setattr(compilation, "kernel_directory", lambda: tmp_path)
    compose._module_path_of.cache_clear()
    try:
        gc.enable()
        variants = compose._variants(resolve_components(part1_sweep().model))
        path, name, source = compose._module_path_of(variants, 16)
        assert seen == [False]  # generated once, with the collector off
        assert gc.isenabled()  # and back on afterwards
        assert name.startswith("dcgame_kernel_l16_")
        path.write_text(source)  # what importing the module writes
        compose._module_path_of.cache_clear()
        assert compose._module_path_of(variants, 16)[1] == name and seen == [False]  # from the index
    finally:
        compose._module_path_of.cache_clear()
