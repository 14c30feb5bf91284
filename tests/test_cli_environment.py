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
