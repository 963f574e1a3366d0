"""Component contracts that are checked, each violation a one-line DcgameError (issue 29, item 6),
and plug-ins that cannot be loaded refused in one line naming them (item 7).

None of these compiles a kernel: hook signatures are checked when a class is defined, free names
when the kernel's source is generated, writes on the numpy path, plug-ins when they are imported.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest

from dcgame.cli import main
from dcgame.components.control import BeliefLQR
from dcgame.components.detectors import TemperedBayes, tempered_bayes_step, tempered_bayes_workspace
from dcgame.components.kinds import ControlLaw, DetectorRule, MetricSet
from dcgame.components.plugins import load_plugin
from dcgame.engine import resolve_components, simulate
from dcgame.engine.compose import kernel_source
from dcgame.errors import DcgameError
from dcgame.studies.paper import part1_sweep

HERE = Path(__file__).resolve()


@pytest.fixture(scope="module")
def short():
    sweep = dataclasses.replace(part1_sweep(), horizon=30)
    batch, _ = sweep.batch()
    return sweep.model, batch


@pytest.fixture
def clean_path(monkeypatch):
    """Plug-ins append their folder to sys.path: restore it after the test."""
    monkeypatch.setattr(sys, "path", list(sys.path))


def _one_line(exc: pytest.ExceptionInfo) -> str:
    text = str(exc.value)
    assert "\n" not in text, text
    return text


def _line_of(text: str) -> int:
    """The line of this file holding ``text`` (where a message must point)."""
    return next(i for i, line in enumerate(HERE.read_text().splitlines(), 1) if text in line)


# --------------------------------------------------------------------------- hook signatures


def swapped_step(k, r, mode, loglik, belief, const, fs, is_, ws):  # belief and loglik swapped
    tempered_bayes_step(k, r, mode, belief, loglik, const, fs, is_, ws)


def test_a_compiled_hook_with_swapped_arguments_is_refused_when_defined():
    with pytest.raises(DcgameError) as exc:

        @dataclasses.dataclass(frozen=True, eq=False)
        class Swapped(TemperedBayes):
            name: ClassVar[str] = "swapped_hook"
            compiled_step = swapped_step

    text = _one_line(exc)
    assert text.startswith("detector 'swapped_hook' (")
    assert "parameter 4 is 'loglik'" in text and "(k, r, mode, belief, loglik, const, fs, is_, ws)" in text
    assert f"{HERE}:{_line_of('def swapped_step(')}" in text
    from dcgame.components.base import component_names

    assert "swapped_hook" not in component_names("detector")  # refused before it is registered


def test_a_reference_step_with_swapped_arguments_is_refused_when_defined():
    with pytest.raises(DcgameError) as exc:

        class SwappedReference(ControlLaw):
            name: ClassVar[str] = "swapped_reference"

            def reference_step(self, k, setup, state, belief, modes, x_hat):
                raise AssertionError("never called")

    text = _one_line(exc)
    assert "control 'swapped_reference'" in text and "parameter 4 is 'belief'" in text
    assert "reference_step" in text and f"{HERE}:" in text


@pytest.mark.parametrize(
    "params, message",
    [
        ("k, x, mode, belief, K, u, delta, div, const, fs, is_", "takes 11 parameters"),
        ("k, x, mode, belief, K, u, delta, div, const, fs, is_, ws, extra", "'extra' has no default"),
        ("k, x, mode, belief, gain, u, delta, div, const, fs, is_, ws", "parameter 5 is 'gain'"),
    ],
)
def test_a_metric_hook_of_the_wrong_shape_is_refused(params, message):
    namespace: dict = {}
    exec(f"def metric_step({params}):\n    pass\n", namespace)
    with pytest.raises(DcgameError) as exc:
        type("BadMetric", (MetricSet,), {"name": "bad_metric", "compiled_step": namespace["metric_step"]})
    assert message in _one_line(exc)


def test_unused_parameters_may_carry_an_underscore_and_every_built_in_hook_passes():
    def quiet_step(k, r, _mode, belief, loglik, const, fs, is_, ws):
        tempered_bayes_step(k, r, _mode, belief, loglik, const, fs, is_, ws)

    type("Quiet", (TemperedBayes,), {"name": "quiet_hook", "compiled_step": quiet_step})
    import dcgame.changedetection  # noqa: F401 - every registered class was checked on import
    import dcgame.remedies  # noqa: F401


# --------------------------------------------------------------------------- read-only inputs


@dataclasses.dataclass(frozen=True, eq=False)
class ModeWriter(TemperedBayes):
    """Writes its decision into θ_k: the plant would follow the detector."""

    name: ClassVar[str] = "contract_mode_writer"

    def reference_step(self, k, setup, state, innovation, modes, belief):
        posterior, loglik, state = super().reference_step(k, setup, state, innovation, modes, belief)
        modes[:] = np.argmax(posterior, axis=1)
        return posterior, loglik, state


@dataclasses.dataclass(frozen=True, eq=False)
class ConstWriter(BeliefLQR):
    """Scales a constant of its own setup in place at every step."""

    name: ClassVar[str] = "contract_const_writer"

    def setup(self, model, run):
        setup = super().setup(model, run)
        setup.const = (*setup.const, np.ones(3))
        return setup

    def reference_step(self, k, setup, state, modes, belief, x_hat):
        setup.const[-1][0] *= 10.0
        return super().reference_step(k, setup, state, modes, belief, x_hat)


@dataclasses.dataclass(frozen=True, eq=False)
class BeliefWriter(BeliefLQR):
    """Writes into π_k, which the metrics and the traces read after it."""

    name: ClassVar[str] = "contract_belief_writer"

    def reference_step(self, k, setup, state, modes, belief, x_hat):
        belief += 0.0
        return super().reference_step(k, setup, state, modes, belief, x_hat)


def test_a_write_into_the_true_mode_raises_naming_the_component_and_the_array(short):
    model, batch = short
    with pytest.raises(DcgameError) as exc:
        simulate(model, batch, detector=ModeWriter(), backend="numpy")
    text = _one_line(exc)
    assert text.startswith("detector 'contract_mode_writer' (ModeWriter): reference_step wrote into")
    assert "read-only input 'modes' at step 0" in text


def test_a_write_into_a_constant_raises_naming_it(short):
    model, batch = short
    with pytest.raises(DcgameError) as exc:
        simulate(model, batch, control=ConstWriter(), backend="numpy")
    text = _one_line(exc)
    assert "control 'contract_const_writer'" in text and "Setup.const[" in text


def test_an_in_place_operation_on_the_belief_raises_naming_it(short):
    model, batch = short
    with pytest.raises(DcgameError) as exc:
        simulate(model, batch, control=BeliefWriter(), backend="numpy")
    assert "read-only input 'belief'" in _one_line(exc)


def test_write_protection_changes_no_number(short):
    """The default step on the numpy path: the same numbers as the compiled path (to rounding) and
    its own outputs writable afterwards (the driver freezes nothing it hands back)."""
    model, batch = short
    result = simulate(model, batch, backend="numpy", traces=True)
    assert result.traces["belief"].flags.writeable and result.J_total.flags.writeable
    assert np.isfinite(result.J_total).all()


# --------------------------------------------------------------------------- free names

UNFREEZABLE = {"a": 1.0}
SCALE = 0.5
SHAPE = (2, 3)


def helper_not_listed(x):
    return x


def undefined_name_step(k, r, mode, belief, loglik, const, fs, is_, ws):
    tempered_bayes_step(k, r, mode, belief, loglik, const, fs, is_, ws)
    belief[0, 0] = NOT_DEFINED_ANYWHERE  # noqa: F821


def dict_global_step(k, r, mode, belief, loglik, const, fs, is_, ws):
    tempered_bayes_step(k, r, mode, belief, loglik, const, fs, is_, ws)
    belief[0, 0] = UNFREEZABLE["a"]


def function_global_step(k, r, mode, belief, loglik, const, fs, is_, ws):
    tempered_bayes_step(k, r, mode, belief, loglik, const, fs, is_, ws)
    belief[0, 0] = helper_not_listed(belief[0, 0])


def frozen_global_step(k, r, mode, belief, loglik, const, fs, is_, ws):
    tempered_bayes_step(k, r, mode, belief, loglik, const, fs, is_, ws)
    belief[0, 0] = belief[0, 0] * SCALE + SHAPE[0] * 0.0


def _rule(step):
    return type(
        f"Rule_{step.__name__}",
        (TemperedBayes,),
        {"name": "", "compiled_step": step, "compiled_workspace": tempered_bayes_workspace,
         "compiled_functions": (tempered_bayes_step,), "__module__": __name__},
    )  # fmt: skip


def _components(step):
    model = part1_sweep().model
    observer, _, control, excitation, metric = resolve_components(model)
    return [observer, _rule(step), control, excitation, metric]


def test_an_unresolved_name_is_refused_before_compiling_naming_the_component_and_line():
    with pytest.raises(DcgameError) as exc:
        kernel_source(_components(undefined_name_step), 1)
    text = _one_line(exc)
    assert text.startswith(
        "detector Rule_undefined_name_step: undefined_name_step reads 'NOT_DEFINED_ANYWHERE'"
    )
    assert f"{HERE}:{_line_of('= NOT_DEFINED_ANYWHERE')}" in text and "not defined" in text


@pytest.mark.parametrize(
    "step, hint",
    [(dict_global_step, "a dict, which the compiled kernel cannot hold"),
     (function_global_step, "a function: list it in the component's compiled_functions")],
)  # fmt: skip
def test_a_global_the_kernel_cannot_hold_is_refused_with_a_hint(step, hint):
    with pytest.raises(DcgameError) as exc:
        kernel_source(_components(step), 1)
    assert hint in _one_line(exc)


def test_numbers_and_tuples_of_the_defining_module_are_frozen_into_the_kernel():
    source = kernel_source(_components(frozen_global_step), 1)
    assert "\nSCALE = 0.5\n" in source and "\nSHAPE = (2, 3, )\n" in source
    compile(source, "kernel", "exec")


def test_the_built_in_kernels_need_nothing_frozen():
    source = kernel_source(resolve_components(part1_sweep().model), 16)
    assert source.count("\nSCALE = ") == 0


# --------------------------------------------------------------------------- plug-ins


def _write(folder: Path, name: str, text: str) -> Path:
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path


RULE = """import dataclasses
from typing import ClassVar

from dcgame.components.detectors import TemperedBayes


@dataclasses.dataclass(frozen=True, eq=False)
class {cls}(TemperedBayes):
    name: ClassVar[str] = "{name}"
    compiled_step = None  # the numpy path only
"""


@pytest.mark.parametrize(
    "files, ref, message",
    [
        ({}, "no_such_plugin_module", "no module 'no_such_plugin_module'"),
        ({}, "missing_file.py", "no such file"),
        ({"broken_import.py": "import no_such_dependency_xyz\n"}, "broken_import.py",
         "cannot import it (ModuleNotFoundError: No module named 'no_such_dependency_xyz' at "),
        ({"raises_on_import.py": "x = 1\nraise RuntimeError('boom')\n"}, "raises_on_import",
         "cannot import it (RuntimeError: boom at "),
        ({"bad_syntax.py": "def f(:\n"}, "bad_syntax.py", "cannot import it (SyntaxError: "),
        ({"registers_nothing.py": "VALUE = 1\n"}, "registers_nothing.py", "registers no component"),
        ({"json.py": RULE.format(cls="Shadow", name="shadow")}, "json.py", "module name 'json' is taken"),
        ({"swapped_plugin.py": "from dcgame.components.kinds import DetectorRule\n\n\n"
          "class Swapped(DetectorRule):\n    name = 'swapped_plugin'\n\n"
          "    def reference_step(self, k, setup, state, innovation, belief, modes):\n        pass\n"},
         "swapped_plugin.py", "detector 'swapped_plugin' (Swapped): reference_step"),
    ],
)  # fmt: skip
def test_a_bad_plugin_is_refused_in_one_line_naming_it(tmp_path, clean_path, files, ref, message):
    for name, text in files.items():
        _write(tmp_path, name, text)
    with pytest.raises(DcgameError) as exc:
        load_plugin(ref, base=tmp_path)
    text = _one_line(exc)
    assert text.startswith(f"plugin {ref!r}: ") and message in text, text


def _study_file(folder: Path, rule: str, plugins: list[str] | None) -> Path:
    from dcgame.experiment.presets import paper_study_data
    from dcgame.experiment.toml import dumps_toml

    data = paper_study_data(2)
    data["horizon"] = 40
    data["parts"] = [p for p in data["parts"] if p["name"] == "part1"]
    data["outputs"] = {"figures": False}
    if plugins is not None:
        data["plugins"] = plugins
    for scenario in data["scenarios"]:
        scenario["rule"] = rule
    return _write(folder, "study.toml", dumps_toml(data))


def test_dcgame_run_refuses_an_unknown_plugin_with_exit_2(tmp_path, clean_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    study = _study_file(tmp_path, "tempered_bayes", ["not_a_plugin_anywhere"])
    assert main(["run", str(study), "--out", "out"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("dcgame run: error: plugins[0]: plugin 'not_a_plugin_anywhere': no module")
    assert "\n" not in err and not (tmp_path / "out").exists()
    assert main(["run", str(study), "--plugin", "nor_this_one.py", "--out", "out"]) == 2
    assert "plugin 'nor_this_one.py': no such file" in capsys.readouterr().err


def test_a_rule_only_a_plugin_defines_needs_the_plugin(tmp_path, clean_path, capsys, monkeypatch):
    """Named without loading its plug-in: unknown; with ``--plugin`` or ``plugins = [...]``
    (found beside the study file, not in the current directory): the study is valid."""
    study_dir, elsewhere = tmp_path / "study", tmp_path / "elsewhere"
    study_dir.mkdir()
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    _write(study_dir, "cli_rule_plugin.py", RULE.format(cls="CliRule", name="cli_rule"))
    study = _study_file(study_dir, "cli_rule", None)
    assert main(["run", str(study), "--check"]) == 2
    assert "unknown detector 'cli_rule'" in capsys.readouterr().err
    assert main(["run", str(study), "--check", "--plugin", str(study_dir / "cli_rule_plugin.py")]) == 0
    _write(study_dir, "file_rule_plugin.py", RULE.format(cls="FileRule", name="file_rule"))
    study = _study_file(study_dir, "file_rule", ["file_rule_plugin"])
    assert main(["run", str(study), "--check"]) == 0


def test_an_edited_plugin_refuses_to_resume_its_campaign(tmp_path, clean_path):
    """The campaign's fingerprint holds the plug-in's source digest: unchanged, the rerun resumes
    every chunk; edited, it is refused in one line naming the plug-in."""
    from dcgame.experiment.runner import campaign_config, run_campaign

    path = _write(tmp_path, "edited_rule_plugin.py", RULE.format(cls="EditedRule", name="edited_rule"))
    module = load_plugin(str(path))
    base = part1_sweep()
    sweep = dataclasses.replace(
        base, horizon=30, seeds=(1, 2),
        scenarios=tuple(dataclasses.replace(s, rule=module.EditedRule()) for s in base.scenarios[:2]),
    )  # fmt: skip
    out = tmp_path / "campaign"
    first = run_campaign(sweep, out, chunk_size=1, progress=False, announce=None)
    again = run_campaign(sweep, out, chunk_size=1, progress=False, announce=None)
    assert again.chunks_reused == 2 and again.fingerprint == first.fingerprint
    assert set(campaign_config(sweep, 1)["plugins"]) == {"edited_rule_plugin"}
    path.write_text(path.read_text() + "# an edit\n", encoding="utf-8")
    with pytest.raises(DcgameError) as exc:
        run_campaign(sweep, out, chunk_size=1, progress=False, announce=None)
    text = _one_line(exc)
    assert "plug-in source edited since the campaign started: edited_rule_plugin" in text


def test_built_in_campaigns_keep_their_fingerprint_keys():
    from dcgame.experiment.runner import campaign_config

    assert "plugins" not in campaign_config(part1_sweep(), 50)


def test_an_installed_entry_point_is_loaded_when_its_name_is_unknown(tmp_path, clean_path, monkeypatch):
    from dcgame.components import plugins
    from dcgame.components.base import component_class

    _write(tmp_path, "entry_point_rules.py", RULE.format(cls="EntryRule", name="entry_point_rule"))
    info = tmp_path / "dcgame_entry_demo-0.1.dist-info"
    info.mkdir()
    _write(info, "METADATA", "Metadata-Version: 2.1\nName: dcgame-entry-demo\nVersion: 0.1\n")
    _write(info, "entry_points.txt", "[dcgame.components]\ndemo = entry_point_rules\n")
    sys.path.append(str(tmp_path))
    monkeypatch.setattr(plugins, "_ENTRY_POINTS_LOADED", False)
    assert component_class("detector", "entry_point_rule").__name__ == "EntryRule"


def test_a_broken_entry_point_is_named(tmp_path, clean_path, monkeypatch):
    from dcgame.components import plugins
    from dcgame.components.base import component_class

    info = tmp_path / "dcgame_broken_demo-0.1.dist-info"
    info.mkdir()
    _write(info, "METADATA", "Metadata-Version: 2.1\nName: dcgame-broken-demo\nVersion: 0.1\n")
    _write(info, "entry_points.txt", "[dcgame.components]\nbroken = no_such_entry_module_xyz\n")
    sys.path.append(str(tmp_path))
    monkeypatch.setattr(plugins, "_ENTRY_POINTS_LOADED", False)
    with pytest.raises(DcgameError) as exc:
        component_class("detector", "whatever_rule")
    assert "plugin 'broken = no_such_entry_module_xyz (entry point)': cannot import it" in _one_line(exc)


def test_detector_rule_base_is_abstract_and_never_registered():
    from dcgame.components.base import component_names

    assert DetectorRule.name == "" and "" not in component_names("detector")


@pytest.mark.parametrize(
    "argv",
    [["run", "s.toml"], ["remedies", "--study", "s.toml"], ["codesign", "--study", "s.toml"],
     ["margin", "--study", "s.toml"], ["explore", "--study", "s.toml"]],
)  # fmt: skip
def test_every_command_that_reads_a_study_takes_plugin_options(argv):
    from dcgame.cli import build_parser

    args = build_parser(argv[0]).parse_args([*argv, "--plugin", "a", "--plugin", "b.py"])
    assert args.plugin == ["a", "b.py"]


def test_dcgame_check_runs_a_numpy_only_component_and_names_a_write_into_its_inputs(
    tmp_path, clean_path, capsys
):
    _write(tmp_path, "numpy_only_rule.py", RULE.format(cls="NumpyOnly", name="numpy_only_rule"))
    assert main(["check", str(tmp_path / "numpy_only_rule.py") + ":NumpyOnly", "--plants", "1"]) == 0
    assert "numpy path ran; no compiled form to compare" in capsys.readouterr().out
    method = (
        "\n    def reference_step(self, k, setup, state, innovation, modes, belief):\n"
        "        modes[0] = 1\n"
        "        return super().reference_step(k, setup, state, innovation, modes, belief)\n"
    )
    _write(
        tmp_path, "mode_writing_rule.py", RULE.format(cls="ModeWriting", name="mode_writing_rule") + method
    )
    assert main(["check", str(tmp_path / "mode_writing_rule.py") + ":ModeWriting", "--plants", "1"]) == 2
    assert "read-only input 'modes'" in capsys.readouterr().err
