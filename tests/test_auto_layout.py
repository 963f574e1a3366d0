"""``kernel="auto"``: the 16-lane kernel for large runs and whenever it is compiled already, the
1-lane layout for a small run that would have to compile it (dcgame.engine.auto_layout).

What makes the choice safe is that both layouts give bit-identical results; the last test checks
that on every example study (every component the examples use: the Kalman bank, tempered Bayes,
CUSUM, Shiryaev-Roberts, the window GLR, the oracle, the belief LQR, the probing and Markov-jump
remedies and their metrics).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pandas as pd
import pytest

from dcgame import engine
from dcgame.engine import SMALL_RUN_STEPS, auto_layout
from dcgame.experiment import runner
from dcgame.experiment.api import Study
from dcgame.experiment.runner import Sweep, resolved_kernel
from dcgame.model import paper_model
from dcgame.schedules import FixedSchedule, PeriodicSchedule
from dcgame.studies.paper import part1_sweep

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def small_sweep(horizon: int = 40) -> Sweep:
    from dcgame.experiment.spec import Scenario

    scenarios = (Scenario("fixed_beta1", FixedSchedule(0), 1.0),
                 Scenario("H20_beta4", PeriodicSchedule(20), 4.0))  # fmt: skip
    return Sweep(paper_model(), scenarios, (0.25, 4.0), (1018, 1019), horizon, 0.25)


def test_the_rule_lanes_from_the_threshold_or_when_ready_else_one_lane():
    asked: list[int] = []

    def ready(answer: bool):
        def ask() -> bool:
            asked.append(1)
            return answer

        return ask

    assert auto_layout(SMALL_RUN_STEPS, ready(False)) == "lanes"
    assert asked == []  # a large run does not look at the cache
    assert auto_layout(SMALL_RUN_STEPS - 1, ready(False)) == "scalar"
    assert auto_layout(SMALL_RUN_STEPS - 1, ready(True)) == "lanes"
    assert auto_layout(0, ready(True)) == "lanes"
    assert len(asked) == 3


def test_a_study_resolves_its_parts_together_and_an_explicit_layout_is_kept(monkeypatch):
    sweep = small_sweep()
    steps = sweep.n_trajectories * sweep.horizon
    half = dataclasses.replace(sweep, horizon=-(-SMALL_RUN_STEPS // (2 * sweep.n_trajectories)))
    assert steps < SMALL_RUN_STEPS and 2 * half.n_trajectories * half.horizon >= SMALL_RUN_STEPS
    monkeypatch.setattr(engine, "lanes_ready", lambda components: False)  # a new installation
    assert resolved_kernel(sweep) == "scalar"
    assert resolved_kernel(half) == "scalar"
    assert resolved_kernel(half, half) == "lanes"  # two parts of one study: one layout for both
    assert resolved_kernel(dataclasses.replace(sweep, kernel="lanes")) == "lanes"
    monkeypatch.setattr(engine, "lanes_ready", lambda components: True)  # compiled before
    assert resolved_kernel(sweep) == "lanes"
    assert resolved_kernel(dataclasses.replace(sweep, kernel="scalar")) == "scalar"


def test_readiness_asks_each_component_combination_once(monkeypatch):
    from dcgame.components.control import BeliefLQR

    sweep = small_sweep()
    other = dataclasses.replace(  # a compile-time constant of the control law: another kernel
        sweep, scenarios=tuple(dataclasses.replace(s, control=BeliefLQR(warm_start="predict"))
                               for s in sweep.scenarios),
    )  # fmt: skip
    seen: list[tuple[str, ...]] = []

    def ready(components) -> bool:
        seen.append(tuple(type(c).__name__ for c in components))
        return True

    monkeypatch.setattr(engine, "lanes_ready", ready)
    paper = ("KalmanBank", "TemperedBayes", "BeliefLQR", "NoExcitation", "DetectionMetrics")
    assert resolved_kernel(sweep, sweep) == "lanes"
    assert seen == [paper]  # two parts with one combination: one kernel, asked once
    seen.clear()
    assert resolved_kernel(sweep, other, sweep) == "lanes"
    assert seen == [paper, paper]  # the warm start's constant selects a second kernel
    seen.clear()
    monkeypatch.setattr(engine, "lanes_ready", lambda components: seen.append(1) or False)
    assert resolved_kernel(sweep, other) == "scalar"
    assert seen == [1]  # the first cold kernel decides


def test_a_kernel_never_generated_is_not_ready_and_is_not_generated_to_find_out(monkeypatch, tmp_path):
    from dcgame.engine import compilation, compose, resolve_components

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(compilation, "kernel_directory", lambda: tmp_path / "dcgame-kernels")
    monkeypatch.setattr(compose, "_kernel_source", lambda *a: pytest.fail("source generated"))
    components = resolve_components(paper_model())
    assert engine.lanes_ready(components) is False
    assert not (tmp_path / "dcgame-kernels").exists()


def test_simulate_runs_the_layout_the_rule_picks(monkeypatch):
    from dcgame.engine import api

    seen: list[int] = []
    real = api.simulate_compiled

    def recording(*args):
        seen.append(args[-1])  # the lane width
        return real(*args)

    monkeypatch.setattr(api, "simulate_compiled", recording)
    sweep = part1_sweep()
    batch, _ = sweep.streaming_batch()
    monkeypatch.setattr(api, "lanes_ready", lambda components: False)
    small = engine.simulate(sweep.model, batch)
    monkeypatch.setattr(api, "lanes_ready", lambda components: True)
    fast = engine.simulate(sweep.model, batch)
    assert seen == [1, 16]
    assert small.aggregate_delay.tobytes() == fast.aggregate_delay.tobytes()


def test_both_layouts_give_bit_identical_tables_on_the_remedies_example():
    from dcgame.commands import remedies as command
    from dcgame.remedies.study import default_transition

    config, table, base = command._study_parts(str(EXAMPLES / "remedies.toml"), 2, 1018)
    remedy_set = (
        command.remedies_from_table(table)
        if table is not None
        else command.default_remedies(default_transition(200.0, config.model.n_modes))
    )
    sweep, _ = command.remedies_sweep(config, tuple(remedy_set), base, (1018, 1019))
    one, sixteen = (
        runner.run_campaign(dataclasses.replace(sweep, kernel=k), None, progress=False, announce=None)
        for k in ("scalar", "lanes")
    )
    assert len(one.runs) > 0
    pd.testing.assert_frame_equal(one.runs, sixteen.runs, check_exact=True)
    pd.testing.assert_frame_equal(one.delays, sixteen.delays, check_exact=True)


@pytest.mark.parametrize("example", ["paper.toml", "motor.toml", "detectors.toml"])
def test_both_layouts_give_bit_identical_tables_on_every_example(example):
    study = Study.from_toml(EXAMPLES / example)
    cfg = study.config
    parts = tuple(dataclasses.replace(p, seeds=p.seeds[:2]) for p in cfg.parts)
    study = Study(dataclasses.replace(cfg, parts=parts))
    for part in study.config.parts:
        one, _ = study.run_part(part, kernel="scalar")
        sixteen, _ = study.run_part(part, kernel="lanes")
        assert len(one.runs) > 0
        pd.testing.assert_frame_equal(one.runs, sixteen.runs, check_exact=True)
        pd.testing.assert_frame_equal(one.delays, sixteen.delays, check_exact=True)


def test_a_study_compiles_one_layout_for_all_its_parts(monkeypatch):
    """Study.run resolves the layout once: the warm-up and every part use the same family."""
    from dcgame.experiment.presets import paper_study

    used: list[str] = []
    real_warm, real_campaign = runner.warm_up, runner.run_campaign

    def warm(sweep, **kwargs):
        used.append(sweep.kernel)
        return real_warm(sweep, **kwargs)

    def campaign(sweep, *args, **kwargs):
        used.append(sweep.kernel)
        return real_campaign(sweep, *args, **kwargs)

    import dcgame.experiment.api as api

    monkeypatch.setattr(api, "warm_up", warm)
    monkeypatch.setattr(api, "run_campaign", campaign)
    monkeypatch.setattr(api, "resolved_kernel", lambda *sweeps: "scalar")
    Study(paper_study(1)).run()
    assert used == ["scalar"] * 4  # two parts: warm-up, then the campaign
