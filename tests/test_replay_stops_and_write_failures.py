"""A replay whose outputs cannot be written (a full disk, a file size limit) is one error line
and exit 2 with the partial run's summary, never a traceback or a warning per message; a stop
while a run's summary is being completed never leaves one that says the run passed."""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
from pathlib import Path

import pytest
from cli_run import dvnfc, short_default_run

from dvnfc_cli.commands import replay as replay_command
from dvnfc_cli.errors import Stopped


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 6 s geometric run (~2 s)."""
    return short_default_run(tmp_path_factory.mktemp("wf") / "sim", 6) / "run.mcap"


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full")
@pytest.mark.parametrize("closed", [False, True], ids=["open-loop", "closed-loop"])
def test_a_trace_on_a_full_disk_is_one_error_line(log: Path, tmp_path: Path, closed: bool) -> None:
    args = ["replay", "bag", str(log), "--out", str(tmp_path / "o"), "--trace", "/dev/full"]
    code, _o, err = dvnfc(*args, *(["--closed-loop"] if closed else []))
    assert code == 2, err
    assert (
        err.strip().splitlines()[-1]
        == "dvnfc: error: /dev/full: cannot write the trace: No space left on device"
    )
    assert "Traceback" not in err
    assert (tmp_path / "o" / "summary.json").is_file()


def test_a_log_that_outgrows_the_file_size_limit_is_one_error_line(log: Path, tmp_path: Path) -> None:
    """RLIMIT_FSIZE (`ulimit -f`) stops the replay's log part-way: one error line (not a warning
    for each message that followed, not a traceback), and the rest of the run is written."""
    out = tmp_path / "o"
    limit = log.stat().st_size // 4

    def cap() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "dvnfc_cli.entry", "replay", "bag", str(log), "--out", str(out), "--json"]
    proc = subprocess.run(cmd, capture_output=True, text=True, preexec_fn=cap, env=env, timeout=300)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert lines[-1].startswith(f"dvnfc: error: {out / 'run.mcap'}: writing the log failed: "), proc.stderr
    assert "Traceback" not in proc.stderr and "warning" not in proc.stderr, proc.stderr
    written = json.loads((out / "summary.json").read_text())
    assert written["partial"] is True and written["pass"] is False
    assert written["partial_reason"].startswith("an output could not be written (")
    assert json.loads(proc.stdout)["partial"] is True  # --json: the partial run's summary
    assert (out / "trajectories" / "uav1.tum").is_file()


def test_a_stop_while_a_replays_summary_is_completed_leaves_no_pass(
    log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The loop's summary lacks SPEC's metrics and the expectations: on disk it says partial
    until the complete one replaces it (a Ctrl-C there left `partial: false, pass: true`)."""

    def stopped(*_a: object, **_k: object) -> None:
        raise Stopped()

    monkeypatch.setattr(replay_command, "_with_spec_metrics", stopped)
    code, _o, _e = dvnfc("replay", "bag", str(log), "--out", str(tmp_path / "o"))
    assert code == 130
    written = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert written["partial"] is True and written["pass"] is False
    assert written["partial_reason"] == replay_command.STOPPED_WHILE_SUMMING_UP
    monkeypatch.undo()
    code, _o, err = dvnfc("replay", "bag", str(log), "--out", str(tmp_path / "whole"))
    assert code in (0, 1), err
    whole = json.loads((tmp_path / "whole" / "summary.json").read_text())
    assert whole["partial"] is False and "visibility_any" in whole["metrics"]


def test_a_stop_while_a_closed_loops_trace_is_written_says_so(
    log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def stopped(*_a: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(replay_command, "_trace_closed_loop", stopped)
    out = tmp_path / "cl"
    args = ["--closed-loop", "--out", str(out), "--trace", str(tmp_path / "t.jsonl"), "--json"]
    code, stdout, _e = dvnfc("replay", "bag", str(log), *args)
    assert code == 130
    written = json.loads((out / "summary.json").read_text())
    assert written["partial"] is True and written["pass"] is False
    assert "stopped while the trace was written" in written["partial_reason"]
    assert json.loads(stdout)["partial_reason"] == written["partial_reason"]


def test_a_forced_stop_while_the_trajectories_are_written_is_a_partial_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A third Ctrl-C inside the trajectories' writing cut them short: the summary said the run
    was whole and passed."""
    from dvnfc_cli.commands import simulate as simulate_command

    def stopped(*_a: object) -> None:
        raise Stopped()

    monkeypatch.setattr(simulate_command.TumSink, "write", stopped)
    out = tmp_path / "r"
    args = ["--camera", "geometric", "--duration", "1", "--out", str(out), "--set", "expect={}"]
    code, _o, _e = dvnfc("simulate", *args)
    assert code == 130
    written = json.loads((out / "summary.json").read_text())
    assert written["partial"] is True and written["pass"] is False
