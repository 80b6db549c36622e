"""The command line: every subcommand has --help; bad input exits 2 with one line."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from avpviz import cli

COMMANDS = ["audit", "model", "simulate", "compare", "fit", "fetch", "reproduce", "app"]


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_has_help(command, capsys):
    with pytest.raises(SystemExit) as info:
        cli.main([command, "--help"])
    assert info.value.code == 0
    assert f"usage: avpviz {command}" in capsys.readouterr().out


@pytest.mark.parametrize("convention, stable", [("paper", False), ("textbook", True)])
def test_model_json(convention, stable, capsys):
    assert cli.main(["model", "--convention", convention, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["stable"] is stable
    assert report["convention"] == convention


def test_model_rejects_zero_speed(capsys):
    assert cli.main(["model", "--vx", "0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("avpviz model: ") and err.count("\n") == 1


def test_app_rejects_bad_port(capsys):
    assert cli.main(["app", "--port", "70000"]) == 2
    assert "port must be 1-65535, not 70000" in capsys.readouterr().err


@pytest.mark.slow
def test_console_script_no_traceback(tmp_path):
    bad = tmp_path / "x.csv"
    bad.write_bytes(b"\x00\x01binary")
    proc = subprocess.run(
        [sys.executable, "-m", "avpviz.cli", "audit", str(bad)], capture_output=True, text=True
    )
    assert proc.returncode == 2
    assert proc.stderr == "avpviz audit: x.csv: is a binary file, not a CSV text file\n"


def test_version_is_the_installed_package_version(capsys):
    from importlib.metadata import version

    with pytest.raises(SystemExit) as info:
        cli.main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out == f"avpviz {version('avpviz')}\n"
