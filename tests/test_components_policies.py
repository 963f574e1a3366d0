"""The context-dependent β policies as compiled detector components, against their numpy policies."""

from __future__ import annotations

import numpy as np
import pytest

import dcgame.engine.api as api_module
from dcgame.components import build_component
from dcgame.components.detectors import EntropyBayes, WeakEvidenceBayes
from dcgame.engine import simulate
from dcgame.errors import DcgameError
from dcgame.policies import EntropyBeta, WeakEvidenceBeta
from dcgame.studies.paper import part1_sweep


def assert_close(actual, desired, **kwargs):
    np.testing.assert_allclose(actual, desired, **kwargs)


@pytest.fixture(scope="module")
def paper():
    sweep = part1_sweep()
    batch, _ = sweep.batch()
    return sweep, batch


def compiled_calls(monkeypatch) -> list:
    calls: list = []
    original = api_module.simulate_compiled
    monkeypatch.setattr(api_module, "simulate_compiled", lambda *a: calls.append(a[2][1]) or original(*a))
    return calls


@pytest.mark.parametrize(
    ("policy", "component"),
    [
        (WeakEvidenceBeta(window=5, level=2.0, boost=4.0), WeakEvidenceBayes),
        (EntropyBeta(boost=3.0), EntropyBayes),
    ],
)
def test_policy_runs_compiled_and_equals_its_numpy_reference(paper, monkeypatch, policy, component):
    sweep, batch = paper
    calls = compiled_calls(monkeypatch)
    compiled = simulate(sweep.model, batch, detector=sweep.detector, beta_policy=policy, kernel="scalar")
    assert len(calls) == 1 and type(calls[0]) is component  # auto chose the compiled component
    reference = simulate(sweep.model, batch, detector=sweep.detector, beta_policy=policy, backend="numpy")
    for name in ("J_total", "E_pi", "E_K"):
        np.testing.assert_allclose(
            getattr(compiled, name), getattr(reference, name), rtol=1e-12, err_msg=name
        )
    np.testing.assert_array_equal(compiled.delays, reference.delays)
    # The policy changes the run: not the fixed-β numbers.
    plain = simulate(sweep.model, batch, detector=sweep.detector, kernel="scalar")
    assert not np.allclose(compiled.E_pi, plain.E_pi)


def test_policy_traces_keep_the_beta_trace_on_the_numpy_path(paper):
    sweep, batch = paper
    result = simulate(sweep.model, batch, detector=sweep.detector, beta_policy=EntropyBeta(), traces=True)
    assert result.traces["beta"].shape == (batch.size, batch.horizon)
    assert np.all(result.traces["beta"] >= batch.beta[:, None])


def test_policy_components_are_registered_and_validated():
    rule = build_component("detector", "weak_evidence", {"window": 7}, field="detector")
    assert isinstance(rule, WeakEvidenceBayes) and rule.policy() == WeakEvidenceBeta(window=7)
    sweep = part1_sweep()
    batch, _ = sweep.batch()
    with pytest.raises(DcgameError, match="^detector.boost: expected a finite value >= 1, got 0.5$"):
        simulate(sweep.model, batch, detector=EntropyBayes(boost=0.5))
