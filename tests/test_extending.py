"""docs/extending.md, executed: a Page–Hinkley detector rule and a MAP-mode LQR control law written
as plug-ins outside src/ (``tests/plugins/``), loaded the ways a user loads them.

Both run through the numpy reference driver and both compiled layouts of ``simulate`` and must
agree to 1e-12; a study file that names them and lists their files in ``plugins = [...]`` runs
from ``dcgame run``, and ``dcgame check`` passes them. The two plug-in files are the code the
document shows (checked below). One component combination is compiled (both layouts) for the whole
file: every test here reuses it.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dcgame.cli import main
from dcgame.components import build_component, component_names
from dcgame.components.plugins import load_plugin
from dcgame.engine import simulate
from dcgame.studies.paper import part1_sweep

ROOT = Path(__file__).resolve().parents[1]
PLUGINS = Path(__file__).resolve().parent / "plugins"


@pytest.fixture(scope="module")
def plugins():
    """The two plug-in modules, loaded by path as ``plugins = [...]`` does."""
    return load_plugin(str(PLUGINS / "page_hinkley.py")), load_plugin(str(PLUGINS / "map_lqr.py"))


@pytest.fixture(scope="module")
def paper():
    sweep = part1_sweep()
    batch, _ = sweep.batch()
    return sweep.model, batch


@pytest.fixture(scope="module")
def runs(paper, plugins):
    model, batch = paper
    page_hinkley, map_lqr = plugins
    options = {"detector": page_hinkley.PageHinkley(), "control": map_lqr.MapLQR(), "traces": True}
    return {
        "numpy": simulate(model, batch, backend="numpy", **options),
        "scalar": simulate(model, batch, backend="numba", kernel="scalar", **options),
        "lanes": simulate(model, batch, backend="numba", kernel="lanes", **options),
    }


@pytest.mark.parametrize("layout", ["scalar", "lanes"])
def test_the_plugins_agree_between_reference_and_compiled_paths(runs, layout):
    reference, compiled = runs["numpy"], runs[layout]
    for name in ("J_total", "E_pi", "E_K"):
        np.testing.assert_allclose(
            getattr(compiled, name), getattr(reference, name), rtol=1e-12, err_msg=name
        )
    for name in ("belief", "gain", "input", "state", "estimate", "loglik"):
        np.testing.assert_allclose(
            compiled.traces[name], reference.traces[name], rtol=1e-12, atol=1e-12, err_msg=name
        )
    np.testing.assert_array_equal(compiled.delays, reference.delays)


def test_the_plugins_do_what_they_say(paper, runs):
    """The belief is a floored one-hot that detects every switch of the periodic scenarios, and
    the gain is the LQR gain of the most probable mode (an independent DARE solve per mode)."""
    from scipy.linalg import solve_discrete_are

    model, batch = paper
    toy = runs["scalar"]
    belief, gain = toy.traces["belief"], toy.traces["gain"]
    assert np.all((belief > 1 - 1e-9) | (belief < 1e-9))
    periodic = batch.schedules[batch.schedule_index].max(axis=1) > 0
    assert np.isfinite(toy.delays[periodic][:, 0]).all() and np.nanmax(toy.delays) < 60
    row, k = 20, 250
    i = int(np.argmax(belief[row, k]))
    A, B, Q, R = model.A[i], model.B[i], model.Q[i], batch.R[row]
    P = solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    np.testing.assert_allclose(gain[row, k], K, rtol=1e-9)
    np.testing.assert_allclose(toy.traces["input"][row, k], -K @ toy.traces["estimate"][row, k], rtol=1e-9)


def test_the_plugins_are_registered_by_name(plugins):
    assert "page_hinkley" in component_names("detector")
    assert "map_lqr" in component_names("control")
    rule = build_component("detector", "page_hinkley", {"threshold": 5.0}, field="detectors[0]")
    assert isinstance(rule, plugins[0].PageHinkley) and rule.threshold == 5.0


def test_extending_md_shows_exactly_the_plugin_files():
    doc = (ROOT / "docs" / "extending.md").read_text(encoding="utf-8")
    blocks = [b.strip() for b in re.findall(r"```python\n(.*?)```", doc, flags=re.S)]
    for name in ("page_hinkley.py", "map_lqr.py"):
        assert (PLUGINS / name).read_text(encoding="utf-8").strip() in blocks, name


def _plugin_study(plugin_refs):
    from dcgame.experiment.presets import paper_study_data

    data = paper_study_data(2)
    data["plugins"] = list(plugin_refs)
    for scenario in data["scenarios"]:
        scenario["rule"] = "page_hinkley"
        scenario["control"] = "map_lqr"
    return data


def test_a_study_with_plugins_round_trips_and_runs_the_compiled_numbers(runs, plugins):
    """``plugins = [...]`` is kept by the study file written back; the runner's tables equal the
    direct compiled ``simulate`` call of the same batch, bit for bit."""
    import tomllib

    from dcgame.experiment.runner import run_sweep
    from dcgame.experiment.toml import dumps_study, parse_study

    refs = [str(PLUGINS / "page_hinkley.py"), str(PLUGINS / "map_lqr.py")]
    config = parse_study(_plugin_study(refs))
    assert config.plugins == tuple(refs)
    assert parse_study(tomllib.loads(dumps_study(config))) == config
    sweep = dataclasses.replace(config.sweep("part1"), kernel="scalar")
    assert sweep.scenarios[0].rule == plugins[0].PageHinkley()
    result = run_sweep(sweep)
    np.testing.assert_array_equal(result.runs["J_total"].to_numpy(), runs["scalar"].J_total)
    np.testing.assert_array_equal(result.runs["E_K"].to_numpy(), runs["scalar"].E_K)


def test_dcgame_run_loads_the_plugins_a_study_file_lists(tmp_path, monkeypatch, runs, plugins):
    """From the command line: the plug-ins are found relative to the study file's folder (not the
    current directory), the tables hold the compiled numbers, and the manifest holds the plug-ins'
    files and SHA-256 digests."""
    import hashlib

    from dcgame.experiment.toml import dumps_toml

    folder = tmp_path / "study"
    folder.mkdir()
    refs = [os.path.relpath(PLUGINS / name, folder) for name in ("page_hinkley.py", "map_lqr.py")]
    data = _plugin_study(refs)
    data["parts"] = [dict(p, tables=["runs"]) for p in data["parts"] if p["name"] == "part1"]
    data["outputs"] = {"columns": "extended", "figures": False}
    (folder / "plugins.toml").write_text(dumps_toml(data), encoding="utf-8")
    elsewhere = tmp_path / "cwd"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert main(["run", str(folder / "plugins.toml"), "--out", "out", "--no-figures"]) == 0
    table = pd.read_csv(elsewhere / "out" / "part1_runs.csv")
    np.testing.assert_allclose(table["J_total"].to_numpy(), runs["scalar"].J_total, rtol=1e-14)
    manifest = json.loads((elsewhere / "out" / "manifest.json").read_text())
    for module in ("page_hinkley", "map_lqr"):
        source = manifest["plugins"][module]
        assert source["sha256"] == hashlib.sha256((PLUGINS / f"{module}.py").read_bytes()).hexdigest()
        assert Path(source["file"]) == (PLUGINS / f"{module}.py").resolve()
    assert manifest["resolved"]["plugins"] == refs


def test_dcgame_check_passes_the_plugins(capsys, plugins, runs):
    code = main(
        ["check", str(PLUGINS / "page_hinkley.py") + ":PageHinkley", str(PLUGINS / "map_lqr.py") + ":MapLQR"]
    )
    out = capsys.readouterr().out
    assert code == 0, out
    assert out.count("largest difference from numpy: scalar") == 3
    assert "within the tolerance 1e-10" in out


def test_dcgame_check_fails_a_component_whose_paths_disagree(tmp_path, capsys, plugins, runs):
    """A MAP-LQR whose numpy reference is off by 1e-6 (its compiled form is the example's, so no new
    kernel compiles): exit status 1 and the difference printed."""
    (tmp_path / "off_by_a_bit.py").write_text(
        "import dataclasses\nfrom typing import ClassVar\n\nfrom map_lqr import MapLQR\n\n\n"
        "@dataclasses.dataclass(frozen=True)\nclass OffByABit(MapLQR):\n"
        '    name: ClassVar[str] = "off_by_a_bit"\n\n'
        "    def reference_step(self, k, setup, state, modes, belief, x_hat):\n"
        "        estimate, u, K, state = super().reference_step(k, setup, state, modes, belief, x_hat)\n"
        "        return estimate, u * (1 + 1e-6), K, state\n",
        encoding="utf-8",
    )
    code = main(["check", str(tmp_path / "off_by_a_bit.py") + ":OffByABit",
                 str(PLUGINS / "page_hinkley.py") + ":PageHinkley"])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 1, out
    assert "EXCEEDS the tolerance" in out and "traces.input" in out


@pytest.mark.parametrize(
    "spec, message",
    [
        ("page_hinkley.py:NoSuchClass", "has no 'NoSuchClass'"),
        ("page_hinkley.py:GaussianLikelihood", "is not a step component"),
        ("nowhere.py:Rule", "no such file"),
        ("page_hinkley.py", "expected MODULE:CLASS"),
    ],
)
def test_dcgame_check_refuses_a_bad_spec_with_exit_2(spec, message, capsys, monkeypatch, plugins):
    monkeypatch.chdir(PLUGINS)
    assert main(["check", spec]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err
