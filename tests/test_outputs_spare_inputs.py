"""No output option writes over what the command reads: `--trace`, `--rerun`, `score --report`
and `--plot` naming the replayed log, the scenario file or one of the run's own files are one
error line (exit 2) before anything is written. Also: a closed loop of an open-loop replay's
log re-simulates with the camera of the run it came from; a closed loop of a cut log is a
partial run and exit 2, as its open-loop replay is; a Replayer dropped without close() lets go
of its reader thread and its log."""

from __future__ import annotations

import gc
import hashlib
import json
import os
import shutil
import threading
from pathlib import Path

import pytest
from cli_run import dvnfc, short_default_run

from dvnfc_cli.replay import Replayer


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def short_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3 s geometric run (~2 s)."""
    return short_default_run(tmp_path_factory.mktemp("spare") / "sim", 3)


@pytest.mark.parametrize("closed", [False, True], ids=["open-loop", "closed-loop"])
@pytest.mark.parametrize("option", ["--trace", "--rerun"])
def test_a_replay_output_naming_the_replayed_log_is_refused(
    short_log: Path, tmp_path: Path, option: str, closed: bool
) -> None:
    log = tmp_path / "in.mcap"
    shutil.copyfile(short_log / "run.mcap", log)
    before = _digest(log)
    args = ["replay", "bag", str(log), "--out", str(tmp_path / "out"), option, str(log)]
    code, _o, err = dvnfc(*args, *(["--closed-loop"] if closed else []))
    assert code == 2, err
    assert "is an input of this command" in err and len(err.strip().splitlines()) == 1, err
    assert _digest(log) == before  # the log was emptied (open loop) or replaced (closed loop)
    assert not (tmp_path / "out").exists()


def test_a_hard_link_of_the_log_is_the_log(short_log: Path, tmp_path: Path) -> None:
    log = tmp_path / "in.mcap"
    shutil.copyfile(short_log / "run.mcap", log)
    os.link(log, tmp_path / "same.mcap")
    code, _o, err = dvnfc(
        "replay", "bag", str(log), "--out", str(tmp_path / "o"), "--trace", str(tmp_path / "same.mcap")
    )
    assert code == 2 and "is an input" in err, err
    assert (tmp_path / "same.mcap").stat().st_size == log.stat().st_size > 0


@pytest.mark.parametrize("own", ["summary.json", "run.mcap", "scenario.yaml", "trajectories/uav1.tum"])
def test_a_trace_into_the_replays_own_files_is_refused(short_log: Path, tmp_path: Path, own: str) -> None:
    out = tmp_path / "out"
    code, _o, err = dvnfc("replay", "bag", str(short_log), "--out", str(out), "--trace", str(out / own))
    assert code == 2 and "the run's own" in err, err


def test_a_trace_and_a_recording_in_one_file_are_refused(short_log: Path, tmp_path: Path) -> None:
    both = str(tmp_path / "both.rrd")
    code, _o, err = dvnfc(
        "replay", "bag", str(short_log), "--out", str(tmp_path / "o"), "--trace", both, "--rerun", both
    )
    assert code == 2 and "also the --rerun recording" in err, err


def test_a_recording_over_the_scenario_file_is_refused(tmp_path: Path) -> None:
    scenario = tmp_path / "mine.yaml"
    shutil.copyfile(Path(__file__).parents[1] / "scenarios" / "tower_inspection.yaml", scenario)
    before = _digest(scenario)
    code, _o, err = dvnfc(
        "simulate", str(scenario), "--camera", "geometric", "--duration", "1", "--out", str(tmp_path / "r"),
        "--rerun", str(scenario),
    )  # fmt: skip
    assert code == 2 and "is an input of this command" in err, err
    assert _digest(scenario) == before


@pytest.mark.parametrize(
    ("option", "target"),
    [("--report", "run.mcap"), ("--report", "summary.json"), ("--report", "trajectories/uav1.tum")],
)
def test_score_never_writes_over_the_run_it_scores(
    short_log: Path, tmp_path: Path, option: str, target: str
) -> None:
    run = tmp_path / "run"
    shutil.copytree(short_log, run)
    before = _digest(run / target)
    code, _o, err = dvnfc("score", str(run), option, str(run / target))
    assert code == 2 and "is " in err and "input of this command" in err, err
    assert _digest(run / target) == before  # `--report RUN/run.mcap` replaced the log with the report
    code, _o, err = dvnfc("score", str(run), "--report", str(run / "report.md"))  # beside it: fine
    assert code in (0, 1) and (run / "report.md").is_file(), err


def test_dot_slash_rerun_name_is_the_current_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    code, _o, err = dvnfc(
        "simulate", "--camera", "geometric", "--duration", "1", "--out", "r", "--rerun", "./mine.rrd"
    )
    assert code in (0, 1), err
    assert (tmp_path / "mine.rrd").is_file() and not (tmp_path / "r" / "mine.rrd").exists()
    (tmp_path / "d").mkdir()
    code, _o, err = dvnfc(
        "simulate", "--camera", "geometric", "--duration", "1", "--out", "r2", "--rerun", "d/"
    )  # fmt: skip
    assert code == 2 and "names a directory" in err, err
    assert not (tmp_path / "r2").exists()


def test_closed_loop_of_an_open_loop_replay_keeps_the_source_camera(short_log: Path, tmp_path: Path) -> None:
    code, _o, err = dvnfc("replay", "bag", str(short_log), "--out", str(tmp_path / "open"))
    assert code in (0, 1), err
    code, stdout, err = dvnfc(
        "replay", "bag", str(tmp_path / "open"), "--closed-loop", "--out", str(tmp_path / "cl"), "--json"
    )
    assert code in (0, 1), err
    summary = json.loads(stdout)
    assert summary["camera"] == "geometric", err  # the open-loop log had no `run` record: rendered, png
    assert "geometric camera" in err
    original = (short_log / "trajectories" / "uav1.tum").read_text()
    assert (tmp_path / "cl" / "trajectories" / "uav1.tum").read_text() == original


def test_closed_loop_of_a_cut_log_is_a_partial_run_and_exit_2(short_log: Path, tmp_path: Path) -> None:
    data = (short_log / "run.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    code, stdout, err = dvnfc(
        "replay", "bag", str(cut), "--closed-loop", "--out", str(tmp_path / "cl"), "--json"
    )
    assert code == 2, err
    assert "truncated/corrupt" in err.splitlines()[-1] and "partial run" in err.splitlines()[-1]
    assert "an interrupted run" not in err  # the note says the log is damaged
    summary = json.loads(stdout)
    written = json.loads((tmp_path / "cl" / "summary.json").read_text())
    assert summary["partial"] is written["partial"] is True and written["pass"] is False
    assert written["partial_reason"] == "the log could not be read to its end"
    assert any(f["metric"] == "duration_s" for f in written["failures"])


def _reader_threads() -> int:
    return sum(t.name == "dvnfc-replay-reader" for t in threading.enumerate())


def test_a_replayer_dropped_unclosed_releases_its_thread_and_log(short_log: Path) -> None:
    gc.collect()
    threads, fds = _reader_threads(), len(os.listdir("/proc/self/fd"))
    for _ in range(5):
        rp = Replayer(short_log / "run.mcap")
        assert rp.step() is not None
    del rp
    for _ in range(50):  # collected (a collection that runs other code may need another), then
        gc.collect()  # the threads see their stop flag within 0.1 s
        if _reader_threads() == threads:
            break
        threading.Event().wait(0.05)
    assert _reader_threads() == threads  # they read ahead until the process ended
    assert len(os.listdir("/proc/self/fd")) <= fds
