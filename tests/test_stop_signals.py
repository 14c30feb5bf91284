"""SIGTERM (what `kill`, `timeout`, a cancelled CI job and `docker stop` send) and Ctrl-C stop
`simulate` and `replay bag` between two steps of the loop: the run's files are completed (a
readable run.mcap with its summary section, summary.json `partial: true`, the trajectories), the
exit is 128 + the signal (143, 130), and a signal never lands inside a compiled kernel."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from log_payloads import payloads

DATASET = Path(__file__).resolve().parents[1] / "datasets" / "tower_10s" / "run.mcap"


def _start(
    argv: list[str], out: Path, after_s: float, started: Path | None = None
) -> subprocess.Popen[bytes]:
    """`dvnfc ARGV`, once `started` (default: its run.mcap) has content and `after_s` more
    seconds have passed."""
    started = started if started is not None else out / "run.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "dvnfc_cli.cli", *argv, "--out", str(out), "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        start_new_session=True,
    )
    deadline = time.monotonic() + 120
    while not _has_content(started) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.1)
    time.sleep(after_s)
    return proc


def _has_content(path: Path) -> bool:
    try:
        return path.stat().st_size > 0
    except FileNotFoundError:
        return False


def _check_stopped(proc: subprocess.Popen[bytes], out: Path, signum: int) -> dict[str, object]:
    proc.send_signal(signum)
    stdout, stderr = proc.communicate(timeout=120)
    word = "terminated" if signum == signal.SIGTERM else "interrupted"
    assert proc.returncode == 128 + signum, stderr.decode()
    assert stderr.decode().strip().splitlines()[-1] == f"dvnfc: {word}; the partial run is in {out}"
    assert b"Traceback" not in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["partial"] is True and summary["pass"] is False
    assert json.loads(stdout)["partial"] is True  # --json printed the partial summary
    assert (out / "trajectories").is_dir()
    return summary


@pytest.mark.slow  # a whole subprocess simulate
def test_sigterm_stops_a_simulation_like_ctrl_c(tmp_path: Path) -> None:
    out = tmp_path / "sim"
    proc = _start(["simulate", "--camera", "geometric"], out, after_s=3.0)
    summary = _check_stopped(proc, out, signal.SIGTERM)
    assert 0 < float(summary["duration_s"]) < 130  # type: ignore[arg-type]
    topics = payloads(out / "run.mcap")  # mcap's seeking reader: needs the summary section
    assert len(topics["/uav1/odom"]) > 50


@pytest.mark.slow  # a whole subprocess replay
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_a_replay_between_two_steps(tmp_path: Path, signum: int) -> None:
    out = tmp_path / "rp"
    trace = tmp_path / "t.jsonl"  # its first lines: the replay's loop is running (about 1 s of it)
    proc = _start(["replay", "bag", str(DATASET), "--trace", str(trace)], out, after_s=0.0, started=trace)
    if proc.poll() is not None:
        pytest.skip("the replay finished before the signal could be sent")
    _check_stopped(proc, out, signum)
    topics = payloads(out / "run.mcap")
    assert topics  # a complete, readable log of what was replayed
    lines = trace.read_text().splitlines()
    assert all(json.loads(x)["uav"] for x in lines)  # the trace ends on a whole line


def test_the_first_signal_asks_and_the_second_raises() -> None:
    from dvnfc_cli.signals import StopSignals

    stops = StopSignals()
    asked: list[bool] = []
    stops.on_request = lambda: asked.append(True)
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    with stops.installed():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)  # the handler runs between bytecodes of the main thread
        assert stops.requested and stops.signum == signal.SIGTERM and asked == [True]
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.5)
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before


_INTERRUPT_IMPORT = """
import sys

class InterruptCli:  # a Ctrl-C while the command-line layer is being imported
    def find_spec(self, name, path=None, target=None):
        if name == "dvnfc_cli.cli":
            raise KeyboardInterrupt
        return None

sys.meta_path.insert(0, InterruptCli())
from dvnfc_cli.entry import main
main()
"""


_SIGNAL_WHILE_STARTING = """
import os, signal, sys
from dvnfc_cli.cli import main
from dvnfc_cli.replay import Replayer

span_ns = Replayer.span_ns
signum = int(sys.argv[1])

def signalled_span_ns(self):  # the signal comes while the replay is still starting
    os.kill(os.getpid(), signum)
    return span_ns(self)

Replayer.span_ns = signalled_span_ns
sys.argv = ["dvnfc", "replay", "bag", sys.argv[2], "--out", sys.argv[3], "--json"]
main()
"""


@pytest.mark.slow  # a replay in a subprocess per signal
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_while_a_replay_starts_stops_it_at_its_first_step(tmp_path: Path, signum: int) -> None:
    out = tmp_path / "rp"
    done = subprocess.run(
        [sys.executable, "-c", _SIGNAL_WHILE_STARTING, str(int(signum)), str(DATASET), str(out)],
        capture_output=True,
        timeout=300,
    )
    word = "terminated" if signum == signal.SIGTERM else "interrupted"
    assert done.returncode == 128 + signum, done.stderr.decode()
    assert done.stderr.decode().strip().splitlines()[-1] == f"dvnfc: {word}; the partial run is in {out}"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["partial"] is True and summary["partial_reason"] == "interrupted"
    assert summary["metrics"]["steps"] == 0
    assert json.loads(done.stdout)["partial"] is True
    payloads(out / "run.mcap")  # complete and readable (mcap's seeking reader needs the summary)


_SIGNAL_INSIDE_AN_IMPORT = """
import os, signal, sys, time

signum = int(sys.argv[1])

class BrokenByTheSignal:  # as `import mujoco` does: its module init turns the stop into ImportError
    def find_spec(self, name, path=None, target=None):
        if name == "mujoco":
            try:
                os.kill(os.getpid(), signum)
                time.sleep(5.0)  # the stop is raised in here
            except KeyboardInterrupt as err:
                raise ImportError("initialization failed") from err
        return None

sys.meta_path.insert(0, BrokenByTheSignal())
from dvnfc_cli.cli import main
sys.argv = ["dvnfc", "simulate", "--camera", "geometric", "--duration", "2", "--out", sys.argv[2]]
main()
"""


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
@pytest.mark.slow  # a few seconds: the fast subset stays under 3 min on a slow day
def test_a_signal_that_breaks_an_import_while_simulate_starts_is_still_a_stop(
    tmp_path: Path, signum: int
) -> None:
    out = tmp_path / "run"
    done = subprocess.run(
        [sys.executable, "-c", _SIGNAL_INSIDE_AN_IMPORT, str(int(signum)), str(out)],
        capture_output=True,
        timeout=300,
    )
    word = "terminated" if signum == signal.SIGTERM else "interrupted"
    assert done.returncode == 128 + signum, done.stderr.decode()
    assert done.stderr.decode() == f"dvnfc: {word}; the partial run is in {out}\n"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["partial"] is True and summary["duration_s"] == 0.0
    assert payloads(out / "run.mcap") == {}  # an empty but complete log
    scored = subprocess.run(
        [sys.executable, "-m", "dvnfc_cli.cli", "score", str(out), "--json"], capture_output=True, timeout=120
    )
    assert scored.returncode == 1, scored.stderr.decode()  # scored as the partial run it is, not exit 2
    report = json.loads(scored.stdout)
    assert report["partial"] is True
    (reached,) = (f for f in report["failures"] if f["metric"] == "duration_s")
    assert (reached["value"], reached["bound"], reached["excess"]) == (0.0, ">= 2 (interrupted)", 2.0)


_TERMINATE_IMPORT = """
import os, signal, sys, time

class TerminateCli:  # a SIGTERM while the command-line layer is being imported
    def find_spec(self, name, path=None, target=None):
        if name == "dvnfc_cli.cli":
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1.0)  # the handler runs here
        return None

sys.meta_path.insert(0, TerminateCli())
from dvnfc_cli.entry import main
main()
"""


def test_sigterm_while_the_cli_loads_is_one_line_and_exit_143() -> None:
    done = subprocess.run([sys.executable, "-c", _TERMINATE_IMPORT], capture_output=True, timeout=60)
    assert done.returncode == 143
    assert done.stderr.decode() == "dvnfc: terminated\n"


def test_ctrl_c_while_the_cli_loads_is_one_line_and_exit_130() -> None:
    done = subprocess.run([sys.executable, "-c", _INTERRUPT_IMPORT], capture_output=True, timeout=60)
    assert done.returncode == 130
    assert done.stderr.decode() == "dvnfc: interrupted\n"


def test_a_press_while_a_run_ends_is_dropped_alone_and_stops_a_sequence() -> None:
    """Ctrl-C while a run's files are being completed waits for them; for a lone run it is then
    dropped (the run is over and whole), in a sequence of runs (golden check) it stops the
    sequence right after that run instead of being lost until the next one."""
    from dvnfc_cli.errors import Stopped
    from dvnfc_cli.signals import finalising, runs_in_sequence

    done = []
    with finalising():
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)
        done.append("alone")
    with pytest.raises(Stopped) as stop, runs_in_sequence(), finalising():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)
        done.append("in a sequence")
    assert done == ["alone", "in a sequence"]  # both blocks ran to their end
    assert stop.value.signum == signal.SIGTERM
    with finalising():  # outside the sequence again: dropped
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)


@pytest.mark.slow  # a golden check run and a half
def test_an_interrupted_golden_check_with_json_prints_the_goldens_checked(tmp_path: Path) -> None:
    """Ctrl-C in the second golden's run: exit 130, one line saying how far it got, and --json
    prints the result so far (`partial`, the first golden checked, the one it stopped in)."""
    out = tmp_path / "check"
    proc = _start(
        ["golden", "check", "comm_loss", "climb_only"],
        out,
        1.0,
        started=out / "climb_only" / "run.mcap",
    )
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr.decode()
    assert stderr.decode().strip().splitlines()[-1] == (
        "dvnfc: error: golden check interrupted: 1 of 2 goldens checked, 0 failed"
    )
    result = json.loads(stdout)  # in the order given: comm_loss checked, climb_only under way
    assert result["partial"] is True and result["checked"] == ["comm_loss"]
    assert result["stopped_in"] == "climb_only" and result["failed"] == []
