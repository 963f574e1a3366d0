"""The output folder under faults (issue 33): a kill at every write and delete of a run, the
folder policy, leftovers, and environment failures injected as ``OSError``.

A "kill" is injected, not timed: every rename, unlink, rmdir and tree removal under the output
folder is counted, and the k-th raises :class:`Killed` (a ``BaseException``, which dcgame catches
nowhere); from then on every such operation raises too, as nothing runs in a killed process.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
from pathlib import Path

import pytest

from dcgame import preflight
from dcgame.cli import main
from dcgame.experiment.presets import paper_study_data
from dcgame.experiment.toml import dumps_toml

TABLES = ("mc_runs.csv", "mc_summary.csv", "mc_delays.csv", "mc_runs.parquet", "mc_delays.parquet")


def _study(tmp_path: Path, count: int = 6, name: str = "study.toml", manifest: bool = True,
           part: str = "mc") -> Path:  # fmt: skip
    """The paper plant, a fixed and a periodic scenario, two r_s, ``count`` seeds, horizon 60."""
    data = paper_study_data()
    data.update(horizon=60, outputs={"columns": "extended", "figures": False, "manifest": manifest})
    data["controller"] = {"r_s": [0.25, 4.0], "baseline_r_s": 0.25}
    data["schedules"] = [{"name": "fixed", "kind": "fixed", "mode": "nominal"},
                         {"name": "H20", "kind": "periodic", "H": 20}]  # fmt: skip
    data["scenarios"] = [{"schedule": "fixed", "beta": 1}, {"schedule": "H20", "beta": 4}]
    data["parts"] = [{"name": part, "seeds": {"start": 1018, "count": count},
                      "tables": ["runs", "summary", "delays"]}]  # fmt: skip
    path = tmp_path / name
    path.write_text(dumps_toml(data))
    return path


def _argv(study: Path, out: Path, *extra: str) -> list[str]:
    return ["run", str(study), "--out", str(out), "--no-figures", "--chunk-size", "2", *extra]


def _tables(folder: Path) -> dict[str, bytes]:
    return {name: (folder / name).read_bytes() for name in TABLES}


def _all_entries(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> tuple[Path, dict[str, bytes]]:
    tmp = tmp_path_factory.mktemp("clean")
    study = _study(tmp)
    out = tmp / "out"
    assert main(_argv(study, out)) == 0
    return study, _tables(out)


class Killed(BaseException):
    """The injected kill."""


class Killer:
    """Counts the file-system operations under ``root`` (and those of a tree removal); the
    ``at``-th and every later one raise :class:`Killed`."""

    def __init__(self, root: Path, at: int | None) -> None:
        self.root, self.at, self.count, self.dead = str(root), at, 0, False

    def wrap(self, function):
        def operation(*args, **kwargs):
            ours = "dir_fd" in kwargs or any(os.fspath(a).startswith(self.root) for a in args
                                             if isinstance(a, str | os.PathLike))  # fmt: skip
            if ours:
                if self.dead:
                    raise Killed
                self.count += 1
                if self.count == self.at:
                    self.dead = True
                    raise Killed
            return function(*args, **kwargs)

        return operation

    def install(self, monkeypatch) -> None:
        for name in ("replace", "rename", "unlink", "remove", "rmdir"):
            monkeypatch.setattr(os, name, self.wrap(getattr(os, name)))
        monkeypatch.setattr(shutil, "rmtree", self.wrap(shutil.rmtree))


def _leftovers(out: Path) -> list[str]:
    return [e for e in _all_entries(out) if Path(e).name.startswith(".") or "_campaign" in e
            or e == "dcgame-error.log"]  # fmt: skip


def test_a_kill_at_every_write_and_delete_leaves_a_folder_the_same_command_resumes_or_completes(
    tmp_path: Path, clean, capsys
) -> None:
    study, expected = clean
    counter = Killer(tmp_path / "count", None)
    with pytest.MonkeyPatch.context() as patch:
        counter.install(patch)
        assert main(_argv(study, tmp_path / "count")) == 0
    points = counter.count
    assert points >= 15  # three chunks, the description, five tables, the manifest, the clean-up
    for at in range(1, points + 1):
        out = tmp_path / f"kill{at}"
        with pytest.MonkeyPatch.context() as patch:
            Killer(out, at).install(patch)
            with pytest.raises(Killed):
                main(_argv(study, out))
        if (out / "manifest.json").exists():  # a folder holding a manifest holds a complete run
            assert _tables(out) == expected, at
        capsys.readouterr()
        assert main(_argv(study, out)) == 0, (at, capsys.readouterr().err)
        assert _tables(out) == expected, at
        assert json.loads((out / "manifest.json").read_text())["files"][:5] == list(TABLES)
        assert _leftovers(out) == [], (at, _leftovers(out))


def test_without_a_manifest_a_kill_in_the_clean_up_still_leaves_a_resumable_folder(
    tmp_path: Path, clean, capsys
) -> None:
    """``outputs.manifest = false``: nothing marks the run complete, so the clean-up itself must
    never leave chunks without their campaign.json (it renames the campaign folder first)."""
    _, expected = clean
    study = _study(tmp_path, manifest=False)
    counter = Killer(tmp_path / "count", None)
    with pytest.MonkeyPatch.context() as patch:
        counter.install(patch)
        assert main(_argv(study, tmp_path / "count")) == 0
    for at in range(counter.count - 8, counter.count + 1):  # the clean-up's rename and removals
        out = tmp_path / f"kill{at}"
        with pytest.MonkeyPatch.context() as patch:
            Killer(out, at).install(patch)
            with pytest.raises(Killed):
                main(_argv(study, out))
        capsys.readouterr()
        assert main(_argv(study, out)) == 0, (at, capsys.readouterr().err)
        assert _tables(out) == expected and _leftovers(out) == [], at


def test_a_rerun_after_a_kill_in_the_clean_up_keeps_the_manifest_and_says_complete(
    tmp_path: Path, clean, capsys
) -> None:
    """What removing the campaign folder in the wrong order left: chunks without campaign.json."""
    study, expected = clean
    out = tmp_path / "out"
    with pytest.MonkeyPatch.context() as patch:  # stop just before the clean-up
        patch.setattr(preflight, "finish_output_folder", lambda folder, parts: None)
        assert main(_argv(study, out)) == 0
    (out / "mc_campaign" / "campaign.json").unlink()
    manifest = (out / "manifest.json").read_bytes()
    capsys.readouterr()
    assert main(_argv(study, out)) == 0
    captured = capsys.readouterr()
    assert captured.out == f"{out}: holds this run, complete (manifest.json); nothing to do " \
                           "(--overwrite runs it again)\n"  # fmt: skip
    assert (out / "manifest.json").read_bytes() == manifest and _tables(out) == expected
    assert _leftovers(out) == []


def test_temporary_files_and_an_empty_error_log_do_not_survive_a_successful_rerun(
    tmp_path: Path, clean
) -> None:
    study, expected = clean
    out = tmp_path / "out"
    with pytest.MonkeyPatch.context() as patch:  # killed while writing the tables
        Killer(out, 9).install(patch)
        with pytest.raises(Killed):
            main(_argv(study, out))
    assert (out / "mc_campaign").is_dir() and not (out / "manifest.json").exists()
    for name in (".mc_runs.csv.k3j2h1.tmp", ".manifest.json.a8d7f6.tmp", "mc_campaign/.campaign.json.q1.tmp"):
        (out / name).write_bytes(b"half")
    (out / "dcgame-error.log").write_bytes(b"")  # what a log on a full disk left
    assert main(_argv(study, out)) == 0
    assert _tables(out) == expected
    assert _leftovers(out) == []


# --------------------------------------------------------------------------- the folder policy


def _one_error_line(err: str, start: str) -> str:
    """The one line after the progress bar's carriage-return redraws (stderr is not a terminal)."""
    lines = err.rsplit("\r", 1)[-1].strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(start), lines[0]
    return lines[0]


def test_a_different_finished_run_is_refused_and_kept_unless_overwrite(tmp_path: Path, clean, capsys) -> None:
    study, expected = clean
    out = tmp_path / "out"
    assert main(_argv(study, out)) == 0
    before = {e: (out / e).read_bytes() for e in _all_entries(out)}
    other = _study(tmp_path, count=4, name="other.toml")
    capsys.readouterr()
    assert main(_argv(other, out)) == 2
    err = capsys.readouterr().err
    line = _one_error_line(err, f"dcgame run: error: --out: '{out}' holds a different finished run")
    assert line.endswith("use another folder, or --overwrite to replace it")
    assert {e: (out / e).read_bytes() for e in _all_entries(out)} == before
    assert main(["reproduce", "--out", str(out), "--mc", "1", "--no-figures"]) == 2
    _one_error_line(capsys.readouterr().err, "dcgame reproduce: error: --out:")
    assert {e: (out / e).read_bytes() for e in _all_entries(out)} == before
    assert main(_argv(other, out, "--overwrite")) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["command"][2] == str(other) and _tables(out) != expected
    assert main(_argv(study, out, "--overwrite")) == 0 and _tables(out) == expected
    renamed = _study(tmp_path, name="renamed.toml", part="other")
    assert main(_argv(renamed, out, "--overwrite")) == 0  # the old run's files go, not only replaced
    renamed_files = ["manifest.json", *(name.replace("mc_", "other_") for name in TABLES)]
    assert sorted(p.name for p in out.iterdir()) == sorted(renamed_files)


def test_a_foreign_non_empty_folder_is_refused_unless_overwrite(tmp_path: Path, clean, capsys) -> None:
    study, expected = clean
    home = tmp_path / "home"
    home.mkdir()
    (home / "notes.txt").write_text("mine")
    assert main(_argv(study, home)) == 2
    err = capsys.readouterr().err
    _one_error_line(err, f"dcgame run: error: --out: '{home}' is not empty and holds no run")
    assert _all_entries(home) == ["notes.txt"]
    assert main(_argv(study, home, "--overwrite")) == 0
    assert (home / "notes.txt").read_text() == "mine" and _tables(home) == expected


def test_an_unfinished_run_of_other_parts_is_refused(tmp_path: Path, clean, capsys) -> None:
    study, _ = clean
    out = tmp_path / "out"
    (out / "part2_campaign").mkdir(parents=True)
    (out / "part2_campaign" / "campaign.json").write_text("{}")
    assert main(_argv(study, out)) == 2
    err = capsys.readouterr().err
    _one_error_line(err, f"dcgame run: error: --out: '{out}' holds an unfinished run of other")


def test_the_same_finished_run_again_is_reported_complete_without_work(tmp_path: Path, clean, capsys) -> None:
    study, expected = clean
    out = tmp_path / "out"
    assert main(_argv(study, out)) == 0
    stamps = {e: (out / e).stat().st_mtime_ns for e in _all_entries(out)}
    capsys.readouterr()
    assert main(_argv(study, out)) == 0
    captured = capsys.readouterr()
    assert "holds this run, complete" in captured.out and captured.err == ""
    assert {e: (out / e).stat().st_mtime_ns for e in _all_entries(out)} == stamps
    (out / "mc_summary.csv").unlink()  # no longer complete: a file its manifest lists is gone
    assert main(_argv(study, out)) == 0
    assert "holds this run, complete" not in capsys.readouterr().out
    assert _tables(out) == expected and (out / "manifest.json").exists()


# --------------------------------------------------------------------------- the environment


def _fail(monkeypatch, name: str, code: int, *, when, with_name: bool = True) -> None:
    real = getattr(os, name)

    def operation(*args, **kwargs):
        if when(*args):
            path = os.fspath(args[-1]) if with_name and isinstance(args[-1], str | os.PathLike) else None
            raise OSError(code, os.strerror(code), *([path] if path else []))
        return real(*args, **kwargs)

    monkeypatch.setattr(os, name, operation)


@pytest.mark.parametrize(
    ("name", "code", "target"),
    [("fsync", errno.ENOSPC, None), ("replace", errno.EROFS, ".runs.parquet"),
     ("replace", errno.EACCES, "mc_summary.csv"), ("replace", errno.EDQUOT, "manifest.json")],
    ids=["ENOSPC-chunk", "EROFS-chunk", "EACCES-table", "EDQUOT-manifest"],
)  # fmt: skip
def test_an_environment_failure_is_one_line_exit_2_and_the_folder_resumes(
    tmp_path: Path, clean, capsys, monkeypatch, name: str, code: int, target: str | None
) -> None:
    study, expected = clean
    out = tmp_path / "out"
    calls = []

    def when(*args) -> bool:
        if target is None:  # fsync(fd): the second chunk's first file
            calls.append(1)
            return len(calls) == 4
        return os.fspath(args[-1]).endswith(target)

    with pytest.MonkeyPatch.context() as patch:
        _fail(patch, name, code, when=when, with_name=target is not None)
        assert main(_argv(study, out)) == 2
    err = capsys.readouterr().err
    line = _one_error_line(err, "dcgame run: error: ")
    assert f"({errno.errorcode[code]})" in line and os.strerror(code) in line
    assert (target or str(out)) in line and "run the same command again to resume" in line
    assert not (out / "manifest.json").exists() and not (out / "dcgame-error.log").exists()
    assert main(_argv(study, out)) == 0
    assert _tables(out) == expected and _leftovers(out) == []


def test_a_name_too_long_is_one_line_and_the_error_handler_survives_it(tmp_path: Path, clean, capsys) -> None:
    study, _ = clean
    out = tmp_path / ("x" * 300)
    assert main(_argv(study, out)) == 2
    line = _one_error_line(capsys.readouterr().err, "dcgame run: error: --out: ")
    assert "File name too long" in line
    log = preflight.write_error_log(RuntimeError("boom"), ["run"], out)  # raised OSError before
    assert log is not None and log.parent == Path(preflight.tempfile.gettempdir())
    log.unlink()


def test_an_error_log_that_cannot_be_written_is_not_left_empty(tmp_path: Path, monkeypatch) -> None:
    def full(self, text, encoding=None):
        self.open("w").close()  # created, then the disk is full
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(Path, "write_text", full)
    assert preflight.write_error_log(RuntimeError("boom"), ["run"], tmp_path) is None
    assert list(tmp_path.iterdir()) == []


def test_a_study_file_nested_1000_deep_is_one_line(tmp_path: Path, capsys) -> None:
    study = tmp_path / "deep.toml"
    study.write_text("title = " + "[" * 1000 + "]" * 1000 + "\n")
    assert main(["run", str(study), "--out", str(tmp_path / "out"), "--check"]) == 2
    line = _one_error_line(capsys.readouterr().err, f"dcgame run: error: {study}: ")
    assert "nested too deeply" in line
    tables = tmp_path / "tables.toml"
    tables.write_text("[" + ".".join(["t"] * 1000) + "]\nx = 1\n")
    assert main(["run", str(tables), "--out", str(tmp_path / "out"), "--check"]) == 2
    line = _one_error_line(capsys.readouterr().err, f"dcgame run: error: {tables}: t.t.t")
    assert "nested more than 64 levels deep" in line
    assert not (tmp_path / "out").exists()


def test_a_dangling_out_symlink_is_named_as_such(tmp_path: Path, clean, capsys) -> None:
    study, _ = clean
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "gone")
    assert main(_argv(study, link)) == 2
    line = _one_error_line(capsys.readouterr().err, "dcgame run: error: --out: ")
    assert line.endswith(f"'{link}' is a symbolic link to '{tmp_path / 'gone'}', which does not exist")
