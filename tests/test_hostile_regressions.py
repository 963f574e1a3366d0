"""The four hostile edits of examples/paper.toml reported in issue 14, indistinguishable modes,
the last-resort handler, warning capture and the memory/time estimate."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from dcgame import preflight
from dcgame.cli import main
from dcgame.errors import DcgameError
from dcgame.model import paper_model
from dcgame.studyfile import dumps_toml, load_study_file

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def paper_with(tmp_path: Path, edit) -> Path:
    data = load_study_file(EXAMPLES / "paper.toml")
    edit(data)
    path = tmp_path / "study.toml"
    path.write_text(dumps_toml(data))
    return path


def run_refused(tmp_path: Path, study: Path, capsys, *extra: str) -> str:
    """Run (not only --check) and return the one stderr line of a refusal; nothing may be written."""
    out = tmp_path / "out"
    status = main(["run", str(study), "--out", str(out), "--no-figures", *extra])
    err = capsys.readouterr().err
    assert status == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err  # no traceback, no warning, no progress-bar residue
    assert not out.exists()
    return lines[0]


def test_regression_r_s_1e_minus_300_is_refused_naming_r_s(tmp_path: Path, capsys) -> None:
    # was: exit 1 with a traceback ending in numpy.linalg.LinAlgError: Singular matrix
    study = paper_with(tmp_path, lambda d: d["controller"].update(r_s=[1e-300, 0.25, 0.5, 1.0]))
    line = run_refused(tmp_path, study, capsys)
    assert line.startswith("dcgame run: error: controller.r_s[0]: 1e-300 ")
    assert "LinAlgError" not in line and "Singular" not in line


def test_regression_a_hundred_billion_seeds_are_refused_before_allocating(tmp_path: Path, capsys) -> None:
    # was: exit 1 with a traceback ending in MemoryError, after allocating for a while
    def edit(d):
        d["parts"][1]["seeds"] = {"start": 1018, "count": 100_000_000_000}

    line = run_refused(tmp_path, paper_with(tmp_path, edit), capsys)
    assert line.startswith("dcgame run: error: parts[1].seeds.count: 100000000000 seeds need at least ")
    assert "use fewer seeds" in line


def test_regression_an_entry_1e300_in_A_is_named_as_overflowing(tmp_path: Path, capsys) -> None:
    # was: a raw numpy RuntimeWarning on stderr, then "(A, C) is not observable (the eigenvalue 1e+300 ...)"
    def edit(d):
        d["plant"]["modes"][1]["A"][1][2] = 1e300

    line = run_refused(tmp_path, paper_with(tmp_path, edit), capsys)
    assert line.startswith("dcgame run: error: plant.modes[1].A[1][2]: the entry 1e+300 is too large: ")
    assert "overflows" in line and "observable" not in line and "RuntimeWarning" not in line


def test_regression_r_s_1e300_is_refused_before_the_run_starts(tmp_path: Path, capsys) -> None:
    # was: refused only after the run started (progress-bar residue) with "DARE: doubling overflowed;
    # is (A, B) stabilisable ...", although the pair is stabilisable and the weight is absurd
    study = paper_with(tmp_path, lambda d: d["controller"].update(r_s=[0.25, 1e300, 1.0]))
    line = run_refused(tmp_path, study, capsys)
    assert line.startswith("dcgame run: error: controller.r_s[1]: 1e+300 ")
    assert "DARE" not in line and "stabilisable" not in line


@pytest.mark.parametrize("r_s, index, side", [([1e-13, 0.25], 0, "small"), ([0.25, 1e16], 1, "large")])
def test_a_weight_out_of_scale_for_the_plant_is_refused_by_its_ratio(r_s, index, side) -> None:
    model = paper_model()
    scale = preflight.control_scale(model)
    # closed form: s = max_i ||B_i^T Q_i B_i|| = 2 * max_i ||B_i||^2 for Q_i = 2 I
    assert scale == pytest.approx(2 * max(float(np.sum(model.B[i] ** 2)) for i in range(2)), rel=1e-12)
    with pytest.raises(DcgameError, match=rf"^controller\.r_s\[{index}\]: .* too {side} for this plant"):
        preflight.check_control_weights(model, r_s, np.eye(1))


def test_the_paper_grid_and_a_wide_solvable_grid_pass() -> None:
    model = paper_model()
    preflight.check_control_weights(model, [0.25, 16.0], np.eye(1))
    preflight.check_control_weights(model, [1e-6, 1e8], np.eye(1))


def test_identical_modes_warn_and_nearly_identical_do_not() -> None:
    model = paper_model()
    same = type(model)(A=np.stack([model.A[0]] * 2), B=np.stack([model.B[0]] * 2),
                       C=np.stack([model.C[0]] * 2), W=model.W, V=model.V,
                       likelihood_cov=model.likelihood_cov, Q=model.Q, x0=model.x0)  # fmt: skip
    assert preflight.indistinguishable_modes(same) == [(0, 1, 0.0)]
    with pytest.warns(preflight.DcgameWarning, match=r"^plant\.modes\[0\] and plant\.modes\[1\] "):
        preflight.warn_indistinguishable(same)
    A = model.A.copy()
    A[1] = A[0] * (1 + 1e-6)  # relative difference 1e-6, far above the documented 1e-9
    close = type(model)(A=A, B=np.stack([model.B[0]] * 2), C=np.stack([model.C[0]] * 2), W=model.W,
                        V=model.V, likelihood_cov=model.likelihood_cov, Q=model.Q, x0=model.x0)  # fmt: skip
    assert preflight.indistinguishable_modes(close) == []
    assert preflight.indistinguishable_modes(model) == []


def test_an_unexpected_exception_is_one_line_and_a_log_in_out(tmp_path: Path, capsys, monkeypatch) -> None:
    import dcgame.commands.run as run_command

    def boom(args):
        Path(args.out).mkdir()
        raise RuntimeError("boom\nsecond line")

    monkeypatch.setattr(run_command, "run", boom)
    out = tmp_path / "out"
    status = main(["run", str(EXAMPLES / "paper.toml"), "--out", str(out)])
    err = capsys.readouterr().err
    assert status == 1
    log = out / "dcgame-error.log"
    assert err == f"dcgame run: internal error: RuntimeError: boom — please report, details in {log}\n"
    text = log.read_text()
    assert "Traceback (most recent call last)" in text and "RuntimeError: boom" in text
    assert "command: dcgame run" in text


def test_an_unexpected_exception_before_out_exists_logs_to_the_temp_folder(tmp_path: Path, capsys,
                                                                           monkeypatch) -> None:  # fmt: skip
    import tempfile

    import dcgame.commands.reproduce as reproduce_command

    monkeypatch.setattr(reproduce_command, "run", lambda args: [][1])
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    out = tmp_path / "never"
    assert main(["reproduce", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    logs = list((tmp_path / "tmp").glob("dcgame-error-*.log"))
    assert len(logs) == 1 and not out.exists()
    assert err == (
        f"dcgame reproduce: internal error: IndexError: list index out of range — please report, "
        f"details in {logs[0]}\n"
    )


def _command_options() -> dict[str, tuple[list[str], bool]]:
    """Per CLI command: its required positional arguments' destinations, and whether it has --out."""
    from dcgame.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    return {
        name: ([a.dest for a in parser._actions if not a.option_strings],
               any(a.dest == "out" for a in parser._actions))
        for name, parser in sub.choices.items()
    }  # fmt: skip


def test_every_command_is_covered_by_the_last_resort_test() -> None:
    from dcgame.cli import COMMANDS

    options = _command_options()
    assert sorted(options) == sorted(COMMANDS)
    # init writes one file, explore serves pages, check prints a comparison, compile fills the cache.
    assert {name for name, (_, out) in options.items() if not out} == {"init", "explore", "check", "compile"}


@pytest.mark.parametrize("command", sorted(_command_options()))
def test_an_unexpected_exception_in_any_command_is_one_line_and_a_log(command, tmp_path: Path, capsys,
                                                                      monkeypatch) -> None:  # fmt: skip
    """The last-resort handler of every command: a bug (here RuntimeError raised by the command's
    ``run``) is one stderr line, exit status 1, nothing on stdout, the traceback only in the log:
    OUT/dcgame-error.log for a command with --out (the command had created OUT), the temporary
    folder for those without (init writes one file, explore serves pages, check and compile
    print)."""
    import importlib
    import tempfile

    positionals, has_out = _command_options()[command]
    module = importlib.import_module(f"dcgame.commands.{command}")
    out = tmp_path / "out"

    def boom(args):
        if has_out:
            Path(args.out).mkdir()
        raise RuntimeError(f"boom in {command}")

    monkeypatch.setattr(module, "run", boom)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    values = {"study": str(EXAMPLES / "paper.toml"), "path": str(tmp_path / "new.toml"),
              "studies": str(EXAMPLES / "paper.toml"),
              "components": "dcgame.changedetection.components:CusumDetector"}  # fmt: skip
    argv = [command, *(values[p] for p in positionals), *(["--out", str(out)] if has_out else [])]
    assert main(argv) == 1
    captured = capsys.readouterr()
    logs = [out / "dcgame-error.log"] if has_out else list((tmp_path / "tmp").glob("dcgame-error-*.log"))
    assert len(logs) == 1 and logs[0].exists()
    assert captured.out == ""
    assert captured.err == (
        f"dcgame {command}: internal error: RuntimeError: boom in {command} — please report, "
        f"details in {logs[0]}\n"
    )
    text = logs[0].read_text()
    assert "Traceback (most recent call last)" in text and f"RuntimeError: boom in {command}" in text
    assert f"command: dcgame {' '.join(argv)}" in text


def test_numpy_warnings_go_to_the_manifest_not_the_terminal(tmp_path: Path, capsys, monkeypatch) -> None:
    from dcgame.study import Study

    original = Study.run

    def noisy(self, *args, **kwargs):
        np.float64(1e308) * np.float64(10.0)  # RuntimeWarning: overflow encountered
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Study, "run", noisy)
    data = load_study_file(EXAMPLES / "paper.toml")
    data.update(horizon=30)
    data["controller"].update(r_s=[0.25, 1.0])
    data["parts"][1]["seeds"] = {"start": 1018, "count": 2}
    study = tmp_path / "s.toml"
    study.write_text(dumps_toml(data))
    assert main(["run", str(study), "--out", str(tmp_path / "out"), "--no-figures"]) == 0
    err = capsys.readouterr().err
    assert "RuntimeWarning" not in err and "overflow" not in err
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    (entry,) = manifest["numerical_warnings"]
    assert entry["category"] == "RuntimeWarning" and "overflow" in entry["message"] and entry["count"] == 1


def test_warnings_not_taken_by_a_manifest_become_one_note(capsys) -> None:
    with preflight.capture_warnings("dcgame x"):
        warnings.warn("first", RuntimeWarning, stacklevel=1)
        warnings.warn("first", RuntimeWarning, stacklevel=1)
        warnings.warn(preflight.DcgameWarning("a package warning"), stacklevel=1)
    err = capsys.readouterr().err.splitlines()
    assert err[0] == "dcgame x: warning: a package warning"
    assert err[1].startswith("dcgame x: note: 2 numerical warning(s) from numpy/scipy while running (first: ")
    assert len(err) == 2


def test_the_estimate_grows_by_the_documented_bytes_per_trajectory() -> None:
    kwargs = dict(n_states=3, n_inputs=1, n_outputs=2, n_modes=2, horizon=600)
    small = preflight.estimate_run(parts=[(1000, 10, 2)], batch_trajectories=100, batch_seeds=5, **kwargs)
    large = preflight.estimate_run(parts=[(11000, 110, 2)], batch_trajectories=100, batch_seeds=5, **kwargs)
    per = preflight.TABLE_BYTES_PER_TRAJECTORY + 2 * preflight.TABLE_BYTES_PER_SWITCH
    assert large.kept_bytes - small.kept_bytes == 10000 * per
    assert large.batch_bytes == small.batch_bytes  # chunking: the batch does not grow with the run


def test_the_refusal_names_an_option_that_makes_the_run_fit(monkeypatch) -> None:
    monkeypatch.setenv("DCGAME_MEMORY_LIMIT", str(int(preflight.current_rss() + 2e9)))  # 2 GB beside us
    with pytest.raises(DcgameError, match=r"^--mc: the run needs about .* use --mc (\d+) or fewer$") as info:
        preflight.check_reproduce_run(n_seeds=10**7, chunk_size=50, figures=False)
    suggested = int(str(info.value).rsplit("--mc ", 1)[1].split()[0])
    assert 0 < suggested < 10**7
    preflight.check_reproduce_run(n_seeds=suggested, chunk_size=50, figures=False)  # fits, with a 10 % margin
    with pytest.raises(DcgameError):
        preflight.check_reproduce_run(n_seeds=int(suggested * 1.25) + 10, chunk_size=50, figures=False)


def test_a_chunk_too_large_for_memory_suggests_a_smaller_chunk_size(monkeypatch) -> None:
    monkeypatch.setenv("DCGAME_MEMORY_LIMIT", str(int(1e15)))
    n = 20000
    full, _ = preflight.check_reproduce_run(n_seeds=n, chunk_size=n, figures=False)
    # memory for the tables and half the chunk: the tables fit, the one-chunk batch does not
    limit = full.base_bytes + full.kept_bytes + 0.5 * full.batch_bytes
    monkeypatch.setenv("DCGAME_MEMORY_LIMIT", str(int(limit)))
    with pytest.raises(DcgameError, match=r"^--mc: .* use --chunk-size (\d+) or less ") as info:
        preflight.check_reproduce_run(n_seeds=n, chunk_size=n, figures=False)
    chunk = int(str(info.value).split("--chunk-size ")[1].split()[0])
    assert 0 < chunk < n / 2
    preflight.check_reproduce_run(n_seeds=n, chunk_size=chunk, figures=False)  # fits


def test_a_long_run_says_so_and_a_short_one_does_not(monkeypatch) -> None:
    monkeypatch.setenv("DCGAME_MEMORY_LIMIT", str(int(1e15)))
    _, notes = preflight.check_reproduce_run(n_seeds=20, chunk_size=50)
    assert notes == []
    estimate, notes = preflight.check_reproduce_run(n_seeds=10**6, chunk_size=50)
    assert estimate.seconds > 3600
    assert len(notes) == 1 and notes[0].startswith("note: this run is estimated to take ")


def test_reproduce_refuses_an_absurd_mc_before_any_work(tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    assert main(["reproduce", "--mc", str(10**12), "--out", str(out)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("dcgame reproduce: error: --mc: the run needs about ")
    assert not out.exists()


def test_periodic_switch_count_in_closed_form_matches_the_schedule() -> None:
    from dcgame.schedules import PeriodicSchedule

    for H, cycle, T in [(200, (0, 1), 600), (1, (0, 1), 97), (3, (0, 0, 1), 50), (7, (0, 1, 2, 1), 1000),
                        (5, (1,), 40), (10**6, (0, 1), 600)]:  # fmt: skip
        schedule = PeriodicSchedule(H, cycle)
        assert preflight.schedule_switches(schedule, T) == schedule.count_switches(T)


def test_check_entries_names_the_offending_entry() -> None:
    A = np.eye(3)
    A[2, 1] = -3e200
    with pytest.raises(
        DcgameError, match=r"^plant\.modes\[0\]\.A\[2\]\[1\]: the entry -3e\+200 is too large"
    ):
        preflight.check_entries("plant.modes[0].A", A)
    A[2, 1] = 1e-200
    with pytest.raises(DcgameError, match=r"^plant\.modes\[0\]\.A\[2\]\[1\]: the entry 1e-200 is too small"):
        preflight.check_entries("plant.modes[0].A", A)
    preflight.check_entries("x", [0.0, 1e149, -1e-149, math.pi])


def test_a_study_that_cannot_fit_names_its_seeds_and_a_count_that_fits(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    monkeypatch.setenv("DCGAME_MEMORY_LIMIT", str(int(preflight.current_rss() + 2e9)))  # 2 GB beside us

    def with_count(count: int) -> Path:
        def edit(d):
            d["parts"][1]["seeds"] = {"start": 1018, "count": count}

        return paper_with(tmp_path, edit)

    out = tmp_path / "out"
    assert main(["run", str(with_count(100_000)), "--out", str(out), "--check"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("dcgame run: error: parts[1].seeds: the run needs about ")
    fit = int(line.split("use at most ")[1].split()[0])
    assert 0 < fit < 100_000 and not out.exists()
    assert main(["run", str(with_count(fit)), "--out", str(out), "--check"]) == 0
    assert "study file is valid" in capsys.readouterr().out
