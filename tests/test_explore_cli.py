"""``dcgame explore`` on the command line: argument errors, and a real server process on loopback."""

from __future__ import annotations

import json
import subprocess
import sys
import urllib.error
import urllib.request

import pytest

from dcgame.cli import main


def test_bad_port_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as info:
        main(["explore", "--port", "70000"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--port: expected a port number from 0 to 65535, got '70000'" in err


def test_a_missing_study_file_is_one_line_and_status_2(tmp_path, capsys):
    assert main(["explore", "--study", str(tmp_path / "nope.toml"), "--no-warmup"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("dcgame explore: error: ")


def test_the_command_serves_on_loopback_until_stopped():
    proc = subprocess.Popen(
        [sys.executable, "-m", "dcgame", "explore", "--port", "0", "--no-warmup"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        line = proc.stdout.readline()
        assert line.startswith("dcgame explore: serving http://127.0.0.1:"), line
        url = line.split()[3]
        with urllib.request.urlopen(url + "api/health", timeout=30) as r:
            assert json.loads(r.read())["ok"] is True
        with urllib.request.urlopen(url + "api/info", timeout=30) as r:
            info = json.loads(r.read())
        assert info["defaults"]["beta"] == 4.0 and info["baseline_r_s"] == 0.25
        # a request addressed to another host name (DNS rebinding) is refused
        request = urllib.request.Request(url + "api/health", headers={"Host": "evil.example:80"})
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(request, timeout=30)
        assert err.value.code == 403
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        proc.stdout.close()
        proc.stderr.close()
