"""Property-based tests: random valid studies run; random corruptions of a valid file are refused
with a message that names the corrupted field."""

from __future__ import annotations

import copy
import math
import tomllib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dcgame.errors import DcgameError
from dcgame.experiment.api import Study
from dcgame.experiment.toml import dumps_toml, parse_study

SETTINGS = settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def valid_studies(draw) -> dict:
    """Small studies valid by construction: B_i = b_i I with b_i > 0 (so every averaged B̄ is
    invertible and (Ā, B̄) stabilisable), C_i = c_i I with c_i ≠ 0 (observable)."""
    M = draw(st.integers(2, 3))
    n = draw(st.integers(1, 3))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    modes = []
    for i in range(M):
        A = rng.uniform(-0.6, 0.6, size=(n, n)) + np.eye(n) * rng.uniform(0.5, 1.1)
        modes.append({
            "name": f"m{i}", "A": A.tolist(), "B": (np.eye(n) * rng.uniform(0.5, 1.5)).tolist(),
            "C": (np.eye(n) * rng.choice([-1, 1]) * rng.uniform(0.5, 1.5)).tolist(),
        })  # fmt: skip
    T = draw(st.integers(2, 30))
    kinds = draw(st.lists(st.sampled_from(["fixed", "periodic", "switch_times", "markov"]), min_size=1,
                          max_size=3, unique=True))  # fmt: skip
    schedules = []
    for kind in kinds:
        s: dict = {"name": kind, "kind": kind}
        if kind == "fixed":
            s["mode"] = draw(st.integers(0, M - 1))
        elif kind == "periodic":
            s["H"] = draw(st.integers(1, 12))
            s["cycle"] = draw(st.lists(st.integers(0, M - 1), min_size=1, max_size=4))
        elif kind == "switch_times":
            times = sorted(draw(st.sets(st.integers(1, T - 1), max_size=3)))
            s["times"] = times
            s["modes"] = [draw(st.integers(0, M - 1)) for _ in times]
        else:
            P = rng.dirichlet(np.ones(M), size=M)
            P[:, -1] = 1.0 - P[:, :-1].sum(axis=1)
            s["transition"] = P.tolist()
            s["seed"] = draw(st.integers(0, 1000))
            s["redraw"] = draw(st.sampled_from(["once", "per_seed"]))
        schedules.append(s)
    r_s = sorted(draw(st.sets(st.sampled_from([0.1, 0.5, 1.0, 3.0]), min_size=1, max_size=2)))
    detector: dict = {"beta": draw(st.sampled_from([1, [1, 8], 0.5]))}
    if draw(st.booleans()):
        detector["transition"] = (np.full((M, M), 0.1 / (M - 1)) + np.eye(M) * (0.9 - 0.1 / (M - 1))).tolist()
    return {
        "horizon": T,
        "plant": {"W": 0.01, "V": 0.02, "likelihood_cov": 0.1, "x0": [1.0] * n, "modes": modes},
        "observer": {"kind": draw(st.sampled_from(["kalman", "steady_kalman"]))},
        "detector": detector,
        "controller": {"r_s": r_s},
        "schedules": schedules,
        "seeds": draw(st.lists(st.integers(0, 50), min_size=1, max_size=2, unique=True)),
    }


@SETTINGS
@given(valid_studies())
def test_random_valid_studies_run(data: dict) -> None:
    study = Study.from_dict(tomllib.loads(dumps_toml(data)))
    cfg = study.config
    result = study.run()
    part = cfg.parts[0]
    (runs,) = [t for name, t in result.tables.items() if name.endswith(("_runs", "_costs"))]
    assert len(runs) == len(cfg.scenarios) * len(cfg.r_s) * len(part.seeds)
    finite = runs["diverged_at"].isna()
    assert np.all(np.isfinite(runs.loc[finite, "J_total"]))
    base = runs[(runs["r_s"] == cfg.baseline_r_s) & finite]["relative_cost_pct"]
    np.testing.assert_allclose(base, 100.0, rtol=1e-13)
    if "study_summary" in result.tables:
        summary = result["study_summary"]
        assert (summary["n_diverged"] + 0 <= summary["n_seeds"]).all()


def valid_base() -> dict:
    return {
        "horizon": 20,
        "plant": {
            "W": 0.01, "V": 0.03, "likelihood_cov": 0.12, "x0": [1.0, 0.0],
            "modes": [{"name": "a", "A": [[1.0, 0.1], [0.0, 0.9]], "B": [[0.0], [1.0]], "C": [[1.0, 0.0]]},
                      {"name": "b", "A": [[1.1, 0.1], [0.0, 0.8]], "B": [[0.0], [0.7]], "C": [[0.9, 0.0]]}],
        },
        "detector": {"beta": 1, "floor": 1e-12, "threshold": 0.99},
        "controller": {"r_s": [0.5, 1.0]},
        "schedules": [{"name": "p", "kind": "periodic", "H": 5},
                      {"name": "mk", "kind": "markov", "transition": [[0.9, 0.1], [0.2, 0.8]], "seed": 1}],
        "seeds": [1],
    }  # fmt: skip


# (path to the field, a corrupting value, the field name the message must start with)
CORRUPTIONS = [
    (("horizon",), 0, "horizon"),
    (("horizon",), -7, "horizon"),
    (("horizon",), "long", "horizon"),
    (("divergence_bound",), -1.0, "divergence_bound"),
    (("plant", "W"), [[0.01, 0.02], [0.0, 0.01]], "plant.W"),
    (("plant", "W"), math.nan, "plant.W"),
    (("plant", "V"), 0.0, "plant.V"),
    (("plant", "x0"), [1.0, 2.0, 3.0], "plant.x0"),
    (("plant", "modes", 0, "A"), [[1.0, 0.0]], "plant.modes[0].A"),
    (("plant", "modes", 1, "A"), [[1.0, 0.0], [0.0, math.inf]], "plant.modes[1].A"),
    (("plant", "modes", 1, "B"), [[0.0, 1.0], [1.0, 0.0]], "plant.modes[1].B"),
    (("plant", "modes", 1, "C"), [[0.0, 1.0, 0.0]], "plant.modes[1].C"),
    (("plant", "modes", 1, "C"), [[0.0, 1.0]], "plant.modes[1]"),  # hides the unstable state 1.1
    (("plant", "modes", 0, "likelihood_cov"), -0.1, "plant.modes[0].likelihood_cov"),
    (("detector", "beta"), 0.0, "detector.beta"),
    (("detector", "beta"), [1, -2], "detector.beta[1]"),
    (("detector", "floor"), 0.5, "detector.floor"),
    (("detector", "threshold"), 1.0, "detector.threshold"),
    (("detector", "transition"), [[0.5, 0.6], [0.5, 0.5]], "detector.transition"),
    (("controller", "r_s"), [0.5, -1.0], "controller.r_s[1]"),
    (("controller", "R"), [[1.0, 0.0], [0.0, 1.0]], "controller.R"),
    (("schedules", 0, "H"), 0, "schedules[0].H"),
    (("schedules", 0, "cycle"), [0, 5], "schedules[0].cycle[1]"),
    (("schedules", 1, "transition"), [[0.9, 0.1], [0.2, 0.7]], "schedules[1].transition"),
    (("schedules", 1, "seed"), -4, "schedules[1].seed"),
    (("seeds",), [], "seeds"),
]
TYPO_TARGETS = [(), ("plant",), ("plant", "modes", 1), ("detector",), ("controller",), ("schedules", 0)]


def _set(data: dict, path: tuple, value) -> None:
    target = data
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value


def _path_text(path: tuple) -> str:
    text = ""
    for key in path:
        text += f"[{key}]" if isinstance(key, int) else (f".{key}" if text else key)
    return text


def _typo(word: str, draw) -> str:
    i = draw(st.integers(0, len(word) - 1))
    op = draw(st.sampled_from(["drop", "double", "swap"]))
    if op == "drop" and len(word) > 3:
        return word[:i] + word[i + 1 :]
    if op == "swap" and i + 1 < len(word):
        return word[:i] + word[i + 1] + word[i] + word[i + 2 :]
    return word[:i] + word[i] + word[i:]


@SETTINGS
@given(st.sampled_from(CORRUPTIONS))
def test_random_corruptions_are_refused_naming_the_field(corruption) -> None:
    path, value, field = corruption
    data = valid_base()
    parse_study(data)  # the base is valid
    _set(data, path, value)
    text = dumps_toml(data)
    with pytest.raises(DcgameError) as info:
        parse_study(tomllib.loads(text))
    assert str(info.value).startswith(field + ":") or str(info.value).startswith(field + " "), str(info.value)


@SETTINGS
@given(st.data())
def test_misspelt_keys_are_refused_with_a_suggestion(data) -> None:
    study = valid_base()
    where = data.draw(st.sampled_from(TYPO_TARGETS))
    table = study
    for key in where:
        table = table[key]
    long_keys = [k for k in table if len(k) >= 4]
    if not long_keys:
        return
    key = data.draw(st.sampled_from(long_keys))
    wrong = _typo(key, data.draw)
    if wrong == key or wrong in table:
        return
    broken = copy.deepcopy(study)
    target = broken
    for k in where:
        target = target[k]
    target[wrong] = target.pop(key)
    with pytest.raises(DcgameError) as info:
        parse_study(tomllib.loads(dumps_toml(broken)))
    field = _path_text((*where, wrong))
    assert str(info.value) == f"{field}: unknown key; did you mean {key!r}?"
