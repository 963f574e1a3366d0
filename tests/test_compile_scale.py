"""The compile notices learn this installation's speed: after a timed cold compile, the reference
times (``compilation.COMPILE_SECONDS``, ``CALLABLES_SECONDS``) are scaled by measured / announced."""

from __future__ import annotations

import math
import types

import pytest

from dcgame.engine import compilation
from dcgame.experiment import runner


@pytest.fixture
def kernel_dir(tmp_path, monkeypatch):
    monkeypatch.setattr(compilation, "kernel_directory", lambda: tmp_path)
    return tmp_path


def reference(lanes: int, callables: bool = True) -> float:
    return compilation.COMPILE_SECONDS[lanes] + (compilation.CALLABLES_SECONDS if callables else 0.0)


def test_without_a_record_the_notices_use_the_reference_times(kernel_dir):
    assert compilation.compile_scale() == 1.0
    assert compilation.compile_seconds(16) == reference(16)
    assert compilation.compile_seconds(1, callables=False) == reference(1, callables=False)


def test_a_measured_compile_scales_later_notices_and_records_compose(kernel_dir):
    announced = compilation.compile_seconds(1)  # 31 s on the reference machine
    assert compilation.record_compile(announced, 0.5 * announced) == pytest.approx(0.5, abs=1e-4)
    assert compilation.compile_seconds(16) == pytest.approx(0.5 * reference(16), rel=1e-3)
    # The next compile was announced with the scale already applied; measured on time: unchanged.
    again = compilation.compile_seconds(16, callables=False)
    assert compilation.record_compile(again, again) == pytest.approx(0.5, abs=1e-4)
    # Measured twice as long as announced: back to the reference.
    assert compilation.record_compile(again, 2 * again) == pytest.approx(1.0, abs=1e-3)


@pytest.mark.parametrize(("measured", "expected"), [(1000.0, 4.0), (1.0, 0.25)])
def test_one_compile_cannot_move_the_scale_outside_its_range(kernel_dir, measured, expected):
    assert compilation.record_compile(20.0, measured) == expected
    assert compilation.compile_scale() == expected


def test_a_short_run_is_not_a_measured_compile(kernel_dir):
    assert compilation.record_compile(20.0, compilation.MIN_MEASURED_COMPILE_S / 2) is None
    assert compilation.record_compile(0.0, 10.0) is None
    assert not (kernel_dir / "compile_scale").exists() and compilation.compile_scale() == 1.0


@pytest.mark.parametrize("text", ["", "fast", "nan", "\xff"])
def test_an_unreadable_record_means_the_reference_times(kernel_dir, text):
    (kernel_dir / "compile_scale").write_text(text, encoding="utf-8")
    assert compilation.compile_scale() == 1.0
    assert math.isfinite(compilation.compile_seconds(16))


def test_an_unwritable_record_leaves_the_notices_as_they_were(kernel_dir):
    (kernel_dir / "compile_scale").mkdir()  # a folder where the record should be
    compilation.record_compile(20.0, 10.0)  # no error
    assert compilation.compile_scale() == 1.0


def test_warm_up_records_its_cold_compile_against_what_it_announced(monkeypatch, kernel_dir):
    from dcgame.experiment.spec import Scenario
    from dcgame.model import paper_model
    from dcgame.schedules import FixedSchedule

    sweep = runner.Sweep(
        paper_model(), (Scenario("fixed", FixedSchedule(0), 1.0),), (0.25,), (1018,), 20, 0.25
    )
    notices: list[str] = []
    monkeypatch.setattr(runner, "_WARMED", set())  # as in a fresh process
    monkeypatch.setattr(runner, "kernels_cold", lambda kernel, sweep=None: True)
    monkeypatch.setattr(runner, "_cold_combinations", lambda kernel, combinations: [0])
    monkeypatch.setattr(runner, "_start_helpers_early", lambda tiny, combinations: {})
    monkeypatch.setattr(runner, "_compile_cold", lambda *args: None)
    monkeypatch.setattr(runner, "run_sweep", lambda tiny: None)
    clock = iter([100.0, 112.0])  # the compile took 12 s of wall time
    monkeypatch.setattr(runner, "time", types.SimpleNamespace(perf_counter=lambda: next(clock)))
    kernel = runner.resolved_kernel(sweep)
    announced = runner.compile_notice_seconds(kernel, 1)
    assert runner.warm_up(sweep, announce=notices.append) is True
    assert notices == [f"compiling kernels, once per installation: ~{announced:.0f} s"]
    assert compilation.compile_scale() == pytest.approx(12.0 / announced, abs=1e-4)
    assert runner.compile_notice_seconds(kernel, 1) == pytest.approx(12.0, abs=1e-3)
