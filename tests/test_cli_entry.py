"""The CLI's entry points: a named command builds its own parser only; the console script exits
with the command's status."""

from __future__ import annotations

import importlib
import subprocess
import sys
import types

import pytest

from dcgame import cli


def imported_commands(monkeypatch, argv) -> list[str]:
    seen: list[str] = []
    real = importlib.import_module

    def recording(name, package=None):
        seen.append(name)
        return real(name, package)

    # Only the CLI's own imports are recorded: the module-level importlib is left alone.
    monkeypatch.setattr(cli, "importlib", types.SimpleNamespace(import_module=recording))
    with pytest.raises(SystemExit) as exit_:
        cli.main(argv)
    assert exit_.value.code in (0, 2)
    return seen


def test_a_named_command_imports_only_its_own_module(monkeypatch, capsys):
    assert imported_commands(monkeypatch, ["init", "--help"]) == ["dcgame.commands.init"]
    assert "usage: dcgame init" in capsys.readouterr().out


def test_no_command_or_an_unknown_one_builds_every_command(monkeypatch, capsys):
    everything = [f"dcgame.commands.{name}" for name in cli.COMMANDS]
    assert imported_commands(monkeypatch, ["--help"]) == everything
    listed = capsys.readouterr().out
    assert all(name in listed for name in cli.COMMANDS)
    assert imported_commands(monkeypatch, ["reproduc"]) == everything
    err = capsys.readouterr().err
    assert err.startswith("dcgame: error: argument COMMAND: invalid choice: 'reproduc'")
    assert err.count("\n") == 1


def test_the_console_script_returns_the_commands_status():
    command = [sys.executable, "-m", "dcgame", "reproduce", "--mc", "0"]
    bad = subprocess.run(command, capture_output=True, text=True)
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines()[-1].startswith("dcgame reproduce: error: argument --mc: ")
    ok = subprocess.run([sys.executable, "-m", "dcgame", "--version"], capture_output=True, text=True)
    assert ok.returncode == 0 and ok.stdout.startswith("dcgame ")


@pytest.mark.parametrize(
    ("argv", "status"),
    [(["init", "-"], 0), (["--version"], 0), (["reproduce", "--help"], 0), (["reproduce", "--mc", "x"], 2)],
)
def test_the_console_script_freezes_the_heap_on_every_way_out(monkeypatch, capsys, argv, status):
    """A return and argparse's SystemExit (help, version, a usage error) alike: the objects left
    are frozen out of the collector before the interpreter's exit."""
    import gc

    gc.unfreeze()
    monkeypatch.setattr(sys, "argv", ["dcgame", *argv])
    try:
        try:
            code = cli.console_main()
        except SystemExit as exc:
            code = exc.code
        assert code == status
        assert gc.get_freeze_count() > 0
    finally:
        gc.unfreeze()  # the rest of the test session collects as before
