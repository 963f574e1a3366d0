"""The composer's index of generated kernel sources (engine/compose.py, ``_module_path_of``).

Generating a kernel's source (the ast pasting) takes about half a second per component combination;
the index, keyed by everything the source is made from, lets a later process read the module it
names instead. These tests check that an indexed lookup returns exactly what generation returns,
that it never generates when the index holds a valid entry, that any doubt (a corrupt index entry,
an edited or missing module file) falls back to generating, and that different inputs get
different keys.
"""

from __future__ import annotations

import pytest

from dcgame.components.control import BeliefLQR
from dcgame.engine import compilation, compose
from dcgame.engine.api import resolve_components
from dcgame.studies.paper import part2_sweep

LANES = 4  # a width no other test composes, so nothing here depends on what ran before


@pytest.fixture()
def kernel_dir(tmp_path, monkeypatch):
    """A fresh kernel directory, and a composer that forgets what it generated in this process."""
    monkeypatch.setattr(compilation, "kernel_directory", lambda: tmp_path)
    compose._module_path_of.cache_clear()
    yield tmp_path
    compose._module_path_of.cache_clear()


@pytest.fixture(scope="module")
def components():
    sweep = part2_sweep(1)
    return resolve_components(sweep.model)


def counted_generation(monkeypatch) -> list[int]:
    """Counts source generations from here on, by the lane helpers each one writes (the index key
    names the transforms by their code, so patching the generator itself would change the key)."""
    calls: list[int] = []
    original = compose.helpers_source

    def counting(lanes):
        calls.append(lanes)
        return original(lanes)

    monkeypatch.setattr(compose, "helpers_source", counting)
    return calls


def written(components, lanes: int = LANES) -> tuple:
    """(path, name, source) as a new process would get them, with the module file written."""
    compose._module_path_of.cache_clear()
    path, name, source = compose._module_path(components, lanes)
    if not path.exists():
        path.write_text(source, encoding="utf-8")
    return path, name, source


def test_indexed_lookup_returns_the_generated_source_without_generating(kernel_dir, components, monkeypatch):
    path, name, source = written(components)
    assert source == compose.kernel_source(components, LANES)  # generation itself, uncached
    assert path == kernel_dir / f"{name}.py"
    calls = counted_generation(monkeypatch)
    assert written(components) == (path, name, source)
    assert calls == []  # read from the module the index names


@pytest.mark.parametrize("damage", ["garbage entry", "other name", "edited module", "missing module"])
def test_any_doubt_about_an_index_entry_generates_it_again(kernel_dir, components, monkeypatch, damage):
    path, name, source = written(components)
    (entry,) = (kernel_dir / "index").iterdir()
    if damage == "garbage entry":
        entry.write_bytes(b"\xff\xfe not a name")
    elif damage == "other name":
        entry.write_text(f"dcgame_kernel_l{LANES}_{'0' * 20}", encoding="utf-8")
    elif damage == "edited module":
        path.write_text(source + "# edited\n", encoding="utf-8")
    else:
        path.unlink()
    calls = counted_generation(monkeypatch)
    compose._module_path_of.cache_clear()
    assert compose._module_path(components, LANES) == (path, name, source)
    assert calls == [LANES]


def test_different_inputs_get_different_index_keys(components, monkeypatch):
    variants = compose._variants(components)
    key = compose._inputs_digest(variants, LANES)
    assert compose._inputs_digest(variants, LANES) == key  # deterministic
    assert compose._inputs_digest(variants, 8) != key
    # A compile-time constant (the warm start's history code) selects other code.
    history = [*components]
    history[2] = BeliefLQR(warm_start="predict")
    assert compose._inputs_digest(compose._variants(history), LANES) != key
    # An edited function source, as after editing a component.
    original = compose._source_key

    def edited(fn):
        return original(fn) + (b"# edited\n" if fn.__name__ == "run_block" else b"")

    monkeypatch.setattr(compose, "_source_key", edited)
    assert compose._inputs_digest(variants, LANES) != key
    # A patched transform (a benchmark composing "as before") is keyed apart too.
    monkeypatch.setattr(compose, "_source_key", original)
    monkeypatch.setattr(compose, "inline_calls", lambda source, callees, aliases=None: source)
    assert compose._inputs_digest(variants, LANES) != key
    monkeypatch.undo()
    assert compose._inputs_digest(variants, LANES) == key


def test_a_function_s_source_key_follows_its_file_or_else_its_source(tmp_path, monkeypatch):
    """The index keys a pasted function by the file defining it: an edit anywhere in that file
    (same size or not) changes the key; a function without a readable file (a notebook cell) is
    keyed by its own source, as ``inspect`` finds it."""
    import importlib.util
    import linecache
    import os

    path = tmp_path / "user_component.py"
    path.write_text("def step(x):\n    return x + 1\n", encoding="utf-8")
    spec = importlib.util.spec_from_file_location("user_component", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    key = compose._source_key(module.step)
    assert key == compose._source_key(module.step)
    path.write_text("def step(x):\n    return x + 2\n", encoding="utf-8")  # same size
    os.utime(path, ns=(path.stat().st_atime_ns, path.stat().st_mtime_ns + 1_000_000))
    assert compose._source_key(module.step) != key
    # A cell's function: its file name exists only in linecache.
    cell = "<cell-1>"
    text = "def cell_step(x):\n    return 2 * x\n"
    linecache.cache[cell] = (len(text), None, text.splitlines(keepends=True), cell)
    namespace: dict = {}
    exec(compile(text, cell, "exec"), namespace)
    assert compose._source_key(namespace["cell_step"]) == text.encode()
    del linecache.cache[cell]


@pytest.mark.parametrize(
    "module, name, value",
    [("lane_algebra", "INLINED", ("_dare_lanes", "_gain_lanes")), ("driver", "BLOCK_TUPLES", ("obs_c",)),
     ("driver", "BLOCK_STATES", ()), ("driver", "TIME_LOOP", "g"), ("lane_library", "INLINED", ()),
     ("lane_library", "kernel_lines", lambda lanes: ("# other symbols",))],
)  # fmt: skip
def test_the_generation_s_module_level_choices_are_keyed(components, monkeypatch, module, name, value):
    """Which lane algebra functions are pasted, the lane library's symbols and what the time loop
    hoists change the generated source without changing any function's source: an index keyed
    without them would name a stale module."""
    from dcgame.engine.kernels import driver, lane_algebra, lane_library

    variants = compose._variants(components)
    key = compose._inputs_digest(variants, LANES)
    owner = {"lane_algebra": lane_algebra, "lane_library": lane_library, "driver": driver}[module]
    monkeypatch.setattr(owner, name, value)
    assert compose._inputs_digest(variants, LANES) != key


def test_an_unwritable_index_only_means_generating_again(kernel_dir, components, monkeypatch):
    (kernel_dir / "index").write_text("a file where the index folder should be", encoding="utf-8")
    path, name, source = written(components)
    assert source == compose.kernel_source(components, LANES)
    calls = counted_generation(monkeypatch)
    assert written(components) == (path, name, source)
    assert calls == [LANES]
