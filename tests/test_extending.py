"""docs/extending.md, executed: a new detector rule and a new control law defined here, outside src/.

Both run through the numpy reference driver and both compiled layouts of ``simulate`` and must
agree to 1e-12; both are registered under their names, so study files can name them. The code
between the ``# --- extending.md`` markers is the code the document shows (checked below).
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest

from dcgame.components import build_component, component_names
from dcgame.components.control import BeliefLQR, belief_lqr_step, belief_lqr_workspace, lqr_input_lanes
from dcgame.components.detectors import TemperedBayes, gaussian_loglik_lanes, tempered_update_lanes
from dcgame.engine import simulate
from dcgame.studies.paper import part1_sweep

ROOT = Path(__file__).resolve().parents[1]

# --- extending.md: detector rule


def smoothed_bayes_step(k, r, mode, belief, loglik, const, fs, is_, ws):
    """Compiled: the tempered update, then π_k ← (1 − α)·π_k + α·π_{k−1}, lane by lane."""
    whitener, log_norm, transition, floor, use_transition, alpha = const
    prior, logw, acc, qq, s2, previous = ws
    M = belief.shape[0]
    Lq = belief.shape[1]
    for i in range(M):
        for q in range(Lq):
            previous[i, q] = belief[i, q]
    gaussian_loglik_lanes(r, whitener, log_norm, loglik)
    tempered_update_lanes(belief, loglik, fs[0], floor, transition, use_transition, prior, logw, acc, qq, s2)
    for i in range(M):
        for q in range(Lq):
            belief[i, q] = (1.0 - alpha) * belief[i, q] + alpha * previous[i, q]


def smoothed_bayes_workspace(const):
    """Scratch: the tempered rule's, plus a copy of π_{k−1} (M, L)."""
    M = const[0].shape[0]
    return (
        np.empty((M, LANES)), np.empty((M, LANES)), np.empty(LANES), np.empty(LANES), np.empty(LANES),  # noqa: F821
        np.empty((M, LANES)),  # noqa: F821
    )  # fmt: skip


@dataclasses.dataclass(frozen=True, eq=False)
class SmoothedBayes(TemperedBayes):
    """Tempered Bayes whose posterior is blended with the previous belief (weight ``alpha``)."""

    name: ClassVar[str] = "smoothed_bayes"
    compiled_step = smoothed_bayes_step
    compiled_workspace = smoothed_bayes_workspace
    compiled_functions = (gaussian_loglik_lanes, tempered_update_lanes)

    alpha: float = 0.3

    def setup(self, model, run):
        setup = super().setup(model, run)
        setup.const = (*setup.const, float(self.alpha))
        return setup

    def reference_step(self, k, setup, state, innovation, modes, belief):
        posterior, loglik, state = super().reference_step(k, setup, state, innovation, modes, belief)
        return (1.0 - self.alpha) * posterior + self.alpha * belief, loglik, state


# --- extending.md: control law


def scaled_lqr_step(k, mode, belief, x_hat, est, u, K, const, fs, is_, ws):
    """Compiled: the exact belief LQR, then the gain scaled, K ← c·K(π) and u = −K x̂."""
    lqr_const, factor = const
    belief_lqr_step(k, mode, belief, x_hat, est, u, K, lqr_const, fs, is_, ws)
    m = K.shape[0]
    n = K.shape[1]
    Lq = K.shape[2]
    for a in range(m):
        for j in range(n):
            for q in range(Lq):
                K[a, j, q] = factor * K[a, j, q]
    lqr_input_lanes(belief, x_hat, K, est, u)


def scaled_lqr_workspace(const):
    """The exact law's scratch."""
    return belief_lqr_workspace(const[0])


@dataclasses.dataclass(frozen=True, eq=False)
class ScaledLQR(BeliefLQR):
    """u = −c·K(π) x̂: the belief-weighted LQR gain scaled by ``factor`` c."""

    name: ClassVar[str] = "scaled_lqr"
    compiled_step = scaled_lqr_step
    compiled_workspace = scaled_lqr_workspace
    compiled_functions = (belief_lqr_step, belief_lqr_workspace, lqr_input_lanes)

    factor: float = 0.8

    def setup(self, model, run):
        setup = super().setup(model, run)
        setup.const = (setup.const, float(self.factor))
        return setup

    def reference_step(self, k, setup, state, modes, belief, x_hat):
        estimate, _, K, state = super().reference_step(k, setup, state, modes, belief, x_hat)
        K = self.factor * K
        return estimate, -(K @ estimate[..., None])[..., 0], K, state


# --- extending.md: end


def assert_close(actual, desired, **kwargs):
    np.testing.assert_allclose(actual, desired, **kwargs)


@pytest.fixture(scope="module")
def paper():
    sweep = part1_sweep()
    batch, _ = sweep.batch()
    return sweep.model, batch


@pytest.fixture(scope="module")
def runs(paper):
    model, batch = paper
    options = {"detector": SmoothedBayes(alpha=0.3), "control": ScaledLQR(factor=0.8), "traces": True}
    return {
        "numpy": simulate(model, batch, backend="numpy", **options),
        "scalar": simulate(model, batch, backend="numba", kernel="scalar", **options),
        "lanes": simulate(model, batch, backend="numba", kernel="lanes", **options),
    }


@pytest.mark.parametrize("layout", ["scalar", "lanes"])
def test_toy_components_agree_between_reference_and_compiled_paths(runs, layout):
    reference, compiled = runs["numpy"], runs[layout]
    for name in ("J_total", "E_pi", "E_K"):
        np.testing.assert_allclose(
            getattr(compiled, name), getattr(reference, name), rtol=1e-12, err_msg=name
        )
    for name in ("belief", "gain", "input", "state"):
        np.testing.assert_allclose(
            compiled.traces[name], reference.traces[name], rtol=1e-12, atol=1e-12, err_msg=name
        )
    np.testing.assert_array_equal(compiled.delays, reference.delays)


def test_toy_components_change_the_numbers(paper, runs):
    """They are really used: the gain is the scaled one, and the belief is not the plain rule's."""
    model, batch = paper
    plain = simulate(model, batch, traces=True, kernel="scalar")
    toy = runs["scalar"]
    assert not np.allclose(toy.traces["belief"], plain.traces["belief"])
    # ScaledLQR's gain is 0.8 K(π) of its own belief: check it against an independent DARE solve.
    from dcgame.controller import belief_gain

    row, k = 5, 300
    K_exact, _ = belief_gain(toy.traces["belief"][row, k][None], model, batch.R[row][None])
    np.testing.assert_allclose(toy.traces["gain"][row, k], 0.8 * K_exact[0], rtol=1e-10)


def test_toy_components_are_registered_by_name():
    assert "smoothed_bayes" in component_names("detector")
    assert "scaled_lqr" in component_names("control")
    rule = build_component("detector", "smoothed_bayes", {"alpha": 0.5}, field="detectors[0]")
    assert isinstance(rule, SmoothedBayes) and rule.alpha == 0.5


def test_extending_md_shows_exactly_this_code():
    doc = (ROOT / "docs" / "extending.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", doc, flags=re.S)
    source = Path(__file__).read_text(encoding="utf-8")
    shown = source.split("# --- extending.md: detector rule\n")[1].split("# --- extending.md: end")[0]
    pieces = [p.strip() for p in re.split(r"# --- extending.md: control law\n", shown)]
    assert [b.strip() for b in blocks[:2]] == pieces


def test_a_study_file_names_the_toy_components_and_runs_them(runs):
    """By registered name in a study file (scenario keys ``rule`` and ``control``): the runner's
    tables equal the direct compiled ``simulate`` call of the same batch, bit for bit."""
    import tomllib

    from dcgame.experiment.presets import paper_study_data
    from dcgame.experiment.runner import run_sweep
    from dcgame.experiment.toml import dumps_study, parse_study

    data = paper_study_data(2)
    for scenario in data["scenarios"]:
        scenario["rule"] = {"name": "smoothed_bayes", "alpha": 0.3}
        scenario["control"] = {"name": "scaled_lqr", "factor": 0.8}
    config = parse_study(data)
    assert parse_study(tomllib.loads(dumps_study(config))) == config
    sweep = dataclasses.replace(config.sweep("part1"), kernel="scalar")
    assert sweep.scenarios[0].rule == SmoothedBayes(alpha=0.3)
    result = run_sweep(sweep)
    np.testing.assert_array_equal(result.runs["J_total"].to_numpy(), runs["scalar"].J_total)
    np.testing.assert_array_equal(result.runs["E_K"].to_numpy(), runs["scalar"].E_K)
