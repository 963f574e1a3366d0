"""``dcgame run --check`` counts the cold-compile time in its estimate (issue 28, item 9).

The "not compiled" states are faked (monkeypatched), never produced by a real cold compile: a
kernel never generated, and one generated but neither loaded nor in numba's cache.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from dcgame import preflight
from dcgame.cli import main
from dcgame.engine import api as engine_api
from dcgame.engine import compilation, compose
from dcgame.experiment import runner
from dcgame.experiment.api import Study

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture
def nothing_runs(monkeypatch):
    """--check must compile and simulate nothing: any attempt fails the test."""

    def refuse(*args, **kwargs):
        raise AssertionError("--check compiled or simulated")

    for name in ("warm_up", "_compile_cold", "run_sweep", "simulate"):
        monkeypatch.setattr(runner, name, refuse)
    monkeypatch.setattr(engine_api, "simulate_compiled", refuse)


def _never_generated(monkeypatch) -> None:
    """A new installation: no kernel generated, no C callables compiled."""
    monkeypatch.setattr(compose, "generated", lambda components, lanes: False)
    monkeypatch.setattr(compilation, "callables_ready", lambda lanes: False)


def _generated_not_cached(monkeypatch) -> None:
    """Kernels generated (their source is there) but neither loaded nor in numba's cache."""

    def status(components, lanes):
        path = str(compose.compile_key(components))  # one kernel per combination
        return {"loaded": False, "cached": False, "path": path, "lanes": lanes, "estimate_s": 1.0,
                "callables_ready": True}  # fmt: skip

    monkeypatch.setattr(compose, "generated", lambda components, lanes: True)
    monkeypatch.setattr(compose, "compile_status", status)
    monkeypatch.setattr(engine_api, "compile_status", status)
    monkeypatch.setattr(compilation, "callables_ready", lambda lanes: True)


def _all_compiled(monkeypatch) -> None:
    def status(components, lanes):
        return {"loaded": True, "cached": True, "path": "x", "lanes": lanes, "estimate_s": 0.0,
                "callables_ready": True}  # fmt: skip

    monkeypatch.setattr(compose, "generated", lambda components, lanes: True)
    monkeypatch.setattr(compose, "compile_status", status)
    monkeypatch.setattr(engine_api, "compile_status", status)
    monkeypatch.setattr(compilation, "callables_ready", lambda lanes: True)


def _estimate_line(capsys) -> str:
    out = capsys.readouterr().out
    (line,) = [line for line in out.splitlines() if line.startswith("estimate: ")]
    return line


def _notice_seconds(kernel: str, kernels: int) -> int:
    """The N of the compile notice ``compiling kernels, once per installation: ~N s``."""
    return int(re.search(r"~(\d+) s", runner.compile_notice(kernel, kernels)).group(1))


@pytest.mark.parametrize("state", [_never_generated, _generated_not_cached])
def test_check_adds_the_compile_notices_time_when_kernels_are_cold(monkeypatch, capsys, nothing_runs, state,
                                                                  tmp_path) -> None:  # fmt: skip
    state(monkeypatch)
    study = EXAMPLES / "paper.toml"
    out = tmp_path / "never"
    assert main(["run", str(study), "--check", "--out", str(out)]) == 0
    line = _estimate_line(capsys)
    # The paper's parts share one component combination: one cold kernel, in the layout the run
    # would choose (the 1-lane one for a small run whose 16-lane kernel is not compiled).
    config = Study.from_toml(study).config
    kernel = runner.resolved_kernel(*(config.sweep(p) for p in config.parts))
    assert kernel == "scalar"
    compiling = runner.compile_notice_seconds(kernel, 1)
    assert compiling > 0 and f"~{compiling:.0f} s" == f"~{_notice_seconds(kernel, 1)} s"
    base, _ = preflight.check_study_run(config, figures=True)
    assert line.endswith(f"estimated time {preflight.format_seconds(base.seconds + compiling)} "
                         f"(includes ~{compiling:.0f} s compiling)")  # fmt: skip
    assert not out.exists()


def test_check_says_nothing_of_compiling_when_every_kernel_is_compiled(monkeypatch, capsys,
                                                                       nothing_runs) -> None:  # fmt: skip
    _all_compiled(monkeypatch)
    study = EXAMPLES / "paper.toml"
    assert main(["run", str(study), "--check"]) == 0
    line = _estimate_line(capsys)
    base, _ = preflight.check_study_run(Study.from_toml(study).config, figures=True)
    assert "compiling" not in line
    assert line.endswith(f"estimated time {preflight.format_seconds(base.seconds)}")
    assert Study.from_toml(study).compile_estimate() == (0.0, 0)


def test_every_cold_kernel_of_a_study_is_counted_once(monkeypatch, nothing_runs) -> None:
    """[[detectors]]: one kernel per component combination (two CUSUM thresholds share one)."""
    _never_generated(monkeypatch)
    study = Study.from_toml(EXAMPLES / "detectors.toml")
    sweeps = [study.config.sweep(p) for p in study.config.parts]
    combinations = {compose.compile_key(c) for s in sweeps for c in runner._sweep_components(s)}
    seconds, kernels = study.compile_estimate()
    kernel = runner.resolved_kernel(*sweeps)
    assert kernels == len(combinations) > 1
    assert seconds == runner.compile_notice_seconds(kernel, kernels)
    assert f"~{seconds:.0f} s" in runner.compile_notice(kernel, kernels)


def test_describe_puts_the_compile_time_in_the_estimated_time() -> None:
    estimate = preflight.RunEstimate(10, 10, 1e3, 1e3, 1e6, seconds=3.2)
    assert estimate.describe().endswith("estimated time 3 s")
    assert estimate.describe(compiling=38.4).endswith("estimated time 42 s (includes ~38 s compiling)")
    assert estimate.describe(compiling=0.0) == estimate.describe()
