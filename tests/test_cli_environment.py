"""The command line in a hostile environment: a current directory that was deleted is one
error line and exit 2 for every command (a traceback from numba's compiler or Path.resolve)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest


@pytest.mark.parametrize("args", [["scenarios", "list"], ["score", "/nonexistent/run"]])
def test_a_deleted_current_directory_is_one_error_line(tmp_path: Path, args: list[str]) -> None:
    gone = tmp_path / "gone"
    gone.mkdir()
    code = "import os, sys; os.chdir(sys.argv[1]); os.rmdir(sys.argv[1]); sys.argv[1:2] = []; " + (
        "from dvnfc_cli.cli import main; main()"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code, str(gone), *args], capture_output=True, text=True, timeout=120,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])},
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip() == (
        "dvnfc: error: the current directory cannot be used (No such file or directory): cd to another"
    )


def _dvnfc(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "dvnfc_cli.cli", *args], capture_output=True, text=True, timeout=120
    )


@pytest.mark.parametrize(
    ("args", "command"),
    [(["simulate", "--seed"], "simulate"), (["replay", "bag", "x.mcap", "--from"], "replay bag")],
)
def test_an_option_without_its_value_names_the_command(args: list[str], command: str) -> None:
    """click raises these without the command's context: the line said `(see dvnfc --help)`."""
    proc = _dvnfc(*args)
    assert proc.returncode == 2
    assert proc.stderr == (
        f"dvnfc: error: {command}: Option '{args[-1]}' requires an argument. (see dvnfc {command} --help)\n"
    )


def test_no_command_prints_the_help_and_nothing_on_stderr() -> None:
    proc = _dvnfc()
    assert proc.returncode == 2 and "Usage: " in proc.stdout, proc
    assert proc.stderr == ""  # a blank line came after the help
