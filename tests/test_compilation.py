"""Compile handling in one place (dcgame.engine.compilation): the cache folder, numba's cache
locations, the stages of ``dcgame compile``."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

import dcgame
from dcgame.engine import compilation
from dcgame.engine.kernels import dense, fallback

PACKAGE = Path(dcgame.__file__).resolve().parent


def test_the_cache_folder_follows_the_environment_variable(tmp_path, monkeypatch):
    monkeypatch.setenv(compilation.CACHE_ENV, str(tmp_path / "mine"))
    assert compilation.cache_root() == tmp_path / "mine"
    assert compilation.kernel_directory() == tmp_path / "mine" / "kernels"
    assert compilation.kernel_directory().is_dir()
    assert compilation.numba_cache_directory().parent == tmp_path / "mine" / "numba"


def test_without_the_variable_the_cache_is_the_users_not_the_packages(monkeypatch):
    import platformdirs

    monkeypatch.delenv(compilation.CACHE_ENV, raising=False)
    root = compilation.cache_root()
    expected = Path(platformdirs.user_cache_dir("dcgame", appauthor=False))
    assert root == expected or root.name.startswith("dcgame-")  # an unwritable home: the temp folder
    assert PACKAGE not in compilation.kernel_directory().parents


def test_an_unwritable_folder_falls_back_to_the_next(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv(compilation.CACHE_ENV, str(blocker / "cache"))
    root = compilation.cache_root()
    assert root != blocker / "cache" and os.access(root, os.W_OK)


def test_numba_caches_the_packages_functions_in_the_cache_folder(tmp_path, monkeypatch):
    from numba.core.caching import FunctionCache

    monkeypatch.setenv(compilation.CACHE_ENV, str(tmp_path))
    for fn in (dense._sda.py_func, fallback._sda_native):
        cache_path = Path(FunctionCache(fn)._cache_path)
        assert cache_path == compilation.numba_cache_directory() / "engine" / "kernels"
        assert compilation.numba_cache_directory().parent == tmp_path / "numba"
        assert PACKAGE not in cache_path.parents


def test_a_generated_modules_cache_stays_beside_it_wherever_numba_cache_dir_points(tmp_path, monkeypatch):
    from numba.core.caching import FunctionCache

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "numba-elsewhere"))
    source = tmp_path / "kernels" / "dcgame_kernel_l1_0123456789abcdef0123.py"
    source.parent.mkdir()
    source.write_text("def run_block(x):\n    return x\n")
    namespace: dict = {}
    exec(compile(source.read_text(), str(source), "exec"), namespace)
    assert Path(FunctionCache(namespace["run_block"])._cache_path) == source.parent / "__pycache__"


def test_a_function_outside_dcgame_is_left_to_numba(tmp_path):
    from numba.core.caching import FunctionCache

    source = tmp_path / "user_module.py"
    source.write_text("def f(x):\n    return x\n")
    namespace: dict = {}
    exec(compile(source.read_text(), str(source), "exec"), namespace)
    assert compilation._locator_class().from_function(namespace["f"], str(source)) is None
    assert Path(FunctionCache(namespace["f"])._cache_path) != compilation.numba_cache_directory()


def test_the_locator_is_installed_once_and_first():
    from numba.core import caching

    compilation.install_cache_locator()
    compilation.install_cache_locator()
    classes = caching.CacheImpl._locator_classes
    assert classes[0] is compilation._locator_class()
    assert classes.count(compilation._locator_class()) == 1


def test_the_runner_and_the_composer_name_the_same_notices():
    from dcgame.engine import compose
    from dcgame.experiment import runner

    assert runner.compile_notice is compilation.compile_notice
    assert runner.compile_notice_seconds is compilation.compile_notice_seconds
    assert runner.compile_estimate is compilation.compile_estimate
    assert compose.compile_seconds is compilation.compile_seconds
    assert compose.kernel_directory is compilation.kernel_directory


def test_compile_installation_runs_the_stages_in_order_and_times_them(monkeypatch):
    from dcgame.engine.kernels import lane_library
    from dcgame.experiment import runner

    calls: list[str] = []
    monkeypatch.setattr(compilation, "callables_ready", lambda lanes: False)
    monkeypatch.setattr(compilation, "compile_scale", lambda: 1.0)
    monkeypatch.setattr(fallback, "register", lambda: calls.append("fallback"))
    monkeypatch.setattr(lane_library, "register", lambda lanes: calls.append(f"library {lanes}"))
    monkeypatch.setattr(runner, "study_compile_estimate", lambda sweep: (12.0, 1, sweep.kernel))
    monkeypatch.setattr(runner, "warm_up", lambda sweep: calls.append(f"warm {sweep.kernel}") or True)
    lines: list[str] = []
    from dcgame.commands.compile import default_combinations

    records = compilation.compile_installation(
        default_combinations()[:1], ("scalar", "lanes"), say=lines.append
    )
    assert calls == ["fallback", "library 1", "warm scalar", "fallback", "library 16", "warm lanes"]
    assert [(r["stage"], r["layout"], r["estimate_s"]) for r in records] == [
        ("callables", "scalar", compilation.CALLABLES_SECONDS), ("paper (exact)", "scalar", 12.0),
        ("callables", "lanes", compilation.CALLABLES_SECONDS), ("paper (exact)", "lanes", 12.0),
    ]  # fmt: skip
    assert all(r["cold"] and r["seconds"] >= 0 for r in records)
    assert lines[0].startswith("[scalar] compiling the C callables") and "~15 s" in lines[0]
    assert lines[-1].startswith("[lanes] paper (exact) compiled in ")


def test_the_compile_command_is_registered(capsys):
    from dcgame.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(["compile", "--help"])
    assert exit_.value.code == 0
    assert "DCGAME_CACHE_DIR" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("share", "processes", "cores", "expected"),
    [
        (1.0, 1, 2, 1.0),  # a whole core: idle enough
        (1.0, 2, 2, 1.0),  # and a helper on the other core
        (0.2, 1, 2, 5.0),  # a fifth of a core: ten runnable on two cores, nine besides this one
        (0.2, 2, 2, 5.5),  # and a helper
        (1.0, 3, 2, 1.5),  # more compiling processes than cores
    ],
)
def test_the_load_factor_is_the_share_of_a_core_each_compiling_process_gets(monkeypatch, share, processes,
                                                                             cores, expected):  # fmt: skip
    monkeypatch.setattr(compilation, "usable_cores", lambda: cores)
    assert compilation.measured_load_factor(processes, share=share) == pytest.approx(expected)


def test_the_cpu_share_is_measured_by_a_short_busy_loop():
    share = compilation.cpu_share(0.02)
    assert 0.0 < share <= 1.0


def test_the_notices_scale_with_the_load(monkeypatch):
    monkeypatch.setattr(compilation, "callables_ready", lambda lanes: True)
    monkeypatch.setattr(compilation, "compile_scale", lambda: 1.0)
    monkeypatch.setenv("DCGAME_COMPILE_HELPERS", "0")
    idle = compilation.compile_notice_seconds("lanes", 1)
    monkeypatch.setattr(compilation, "load_factor", lambda processes=1: 3.0)
    assert compilation.compile_notice_seconds("lanes", 1) == pytest.approx(3.0 * idle)
    assert compilation.compile_estimate("lanes") == pytest.approx(3.0 * idle)


def test_a_gain_table_kernel_is_announced_at_its_share_of_an_exact_one(monkeypatch):
    from dcgame.components.control import BeliefLQR, GainTableLQR

    assert compilation.kernel_weight((None, None, BeliefLQR(), None, None)) == 1.0
    table = (None, None, GainTableLQR.__new__(GainTableLQR), None, None)
    assert compilation.kernel_weight(table) == compilation.GAIN_TABLE_KERNEL_SHARE
    monkeypatch.setattr(compilation, "callables_ready", lambda lanes: True)
    monkeypatch.setattr(compilation, "compile_scale", lambda: 1.0)
    monkeypatch.setenv("DCGAME_COMPILE_HELPERS", "0")
    exact = compilation.compile_notice_seconds("lanes", 1)
    assert compilation.compile_notice_seconds("lanes", 1, 1.0) == exact
    share = compilation.GAIN_TABLE_KERNEL_SHARE
    assert compilation.compile_notice_seconds("lanes", 2, 1.0 + share) == pytest.approx((1.0 + share) * exact)
    assert f"~{(1 + share) * exact:.0f} s (2 kernels" in compilation.compile_notice("lanes", 2, 1.0 + share)
