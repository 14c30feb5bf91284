"""`dvnfc replay bag`: the central invariant (open-loop replay of a simulate log reproduces the
recorded detections, estimates and desired poses exactly), traces, time windows, bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from log_payloads import STACK_OUTPUTS, payloads
from typer.testing import CliRunner

from dvnfc_cli.cli import app
from dvnfc_cli.replay import Replayer

runner = CliRunner()
REALDATA = Path(__file__).resolve().parents[1].parent / "shared" / "realdata"


def _sim(out: Path, *args: str) -> Path:
    result = runner.invoke(app, ["simulate", "--out", str(out), *args])
    assert result.exit_code in (0, 1), result.stderr
    return out / "run.mcap"


@pytest.fixture(scope="module")
def rendered_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _sim(tmp_path_factory.mktemp("rlog") / "run", "--duration", "4")


@pytest.fixture(scope="module")
def jpeg_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Lossy images: the stack saw the decoded JPEG, whose bytes the log holds."""
    return _sim(tmp_path_factory.mktemp("jlog") / "run", "--duration", "4", "--images", "jpeg")


@pytest.fixture(scope="module")
def geometric_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _sim(
        tmp_path_factory.mktemp("glog") / "run",
        "--duration",
        "10",
        "--camera",
        "geometric",
        "--images",
        "none",
    )


@pytest.mark.parametrize(
    "which",
    [
        "rendered_log",
        # its own 4 s rendered run: the fast subset stays under 3 min
        pytest.param("jpeg_log", marks=pytest.mark.slow),
        "geometric_log",
    ],
)
def test_open_loop_replay_reproduces_the_recorded_stack_outputs_exactly(
    which: str, request: pytest.FixtureRequest, tmp_path: Path
) -> None:
    log: Path = request.getfixturevalue(which)
    result = runner.invoke(app, ["replay", "bag", str(log), "--out", str(tmp_path / "rp"), "--json"])
    assert result.exit_code in (0, 1), result.stderr  # 1: the short log misses its expect
    a, b = payloads(log), payloads(tmp_path / "rp" / "run.mcap")
    compared = 0
    for k in ("uav1", "uav2", "uav3"):
        for suffix in STACK_OUTPUTS:
            topic = f"/{k}/{suffix}"
            if topic in a:
                assert b[topic] == a[topic], topic
                compared += len(a[topic])
    assert compared > 100
    assert any(f"/{k}/desired_pose" in a for k in ("uav1", "uav2", "uav3"))

    def ticks(p: dict[str, list[tuple[int, bytes]]]) -> list[tuple[int, str, bool, bool, bool]]:
        rows = [(t, json.loads(bytes(d[8:]).rstrip(b"\x00").decode())) for t, d in p["/dvnfc/camera_tick"]]
        return [(t, j["uav"], j["detected"], j["blob"], j["gated"]) for t, j in rows]

    assert ticks(b) == ticks(a)  # the camera ticks say the same (a detection read back keeps its blob flag)
    summary = json.loads(result.stdout)
    assert summary["metrics"]["human_rmse_m"] < 0.35


@pytest.mark.slow  # a few seconds: the fast subset stays under 3 min on a slow day
def test_open_loop_replay_is_judged_by_the_logs_expect_like_score(
    geometric_log: Path, tmp_path: Path
) -> None:
    """10 s of the paper's scenario miss its settling bound: the replay says so and exits 1,
    with the failures `dvnfc score` finds in the recorded run; with the bound lifted it passes."""
    out = tmp_path / "rp"
    result = runner.invoke(app, ["replay", "bag", str(geometric_log), "--out", str(out), "--json"])
    assert result.exit_code == 1, result.stderr
    summary = json.loads(result.stdout)
    assert summary["pass"] is False
    assert "dvnfc: streams (dvnfc log): UAVs uav1, uav2, uav3" in result.stderr  # what it used
    m = summary["metrics"]
    assert 0.0 < m["controller_step_ms_p50"] <= m["controller_step_ms_p99"]  # the replayed controller's
    scored = runner.invoke(app, ["score", str(geometric_log.parent), "--json"])
    assert scored.exit_code == 1
    expected = sorted(f["metric"] for f in json.loads(scored.stdout)["failures"])
    assert sorted(f["metric"] for f in summary["failures"]) == expected
    assert "settling_time_s" in expected
    assert json.loads((out / "summary.json").read_text())["failures"] == summary["failures"]
    # the same log replayed under a scenario without that bound passes
    sc = tmp_path / "sc.yaml"
    sc.write_text((geometric_log.parent / "scenario.yaml").read_text())
    args = ["replay", "bag", str(geometric_log), "--scenario", str(sc), "--out", str(tmp_path / "ok")]
    lifted = runner.invoke(app, [*args, "--set", "expect={collisions_max: 0}", "--json"])
    assert lifted.exit_code == 0, lifted.stderr
    assert json.loads(lifted.stdout)["pass"] is True
    # on a terminal: the metric table of a scored replay, its misses marked as simulate marks them
    shown = runner.invoke(app, ["replay", "bag", str(geometric_log), "--out", str(tmp_path / "txt")])
    assert shown.exit_code == 1
    rows = {line.split()[0]: line for line in shown.stdout.splitlines() if line.startswith("  ")}
    assert f"{m['human_rmse_m']:.4g}" in rows["human_rmse_m"] and "FAIL" not in rows["human_rmse_m"]
    assert "FAIL" in rows["settling_time_s"]
    assert shown.stdout.splitlines()[-1].startswith("FAIL  (10.0 s replayed in ")  # the verdict
    assert (
        runner.invoke(app, [*args, "--set", "expect={}", "--force"])
        .stdout.splitlines()[-1]
        .startswith("PASS  (")
    )


@pytest.mark.slow  # two replays of a log
def test_a_whole_log_replayed_under_a_longer_scenario_is_not_partial(
    geometric_log: Path, tmp_path: Path
) -> None:
    """The log's completeness is judged by the duration it was recorded with, not by the one of
    --scenario (or --set duration_s): a whole 10 s log is whole under a 50 s scenario too."""
    longer = Path(__file__).resolve().parents[1] / "scenarios" / "tower_occlusion.yaml"
    for extra in (["--scenario", str(longer)], ["--set", "duration_s=30"]):
        out = tmp_path / extra[0].strip("-")
        result = runner.invoke(
            app, ["replay", "bag", str(geometric_log), *extra, "--out", str(out), "--json"]
        )
        assert result.exit_code in (0, 1), result.stderr
        summary = json.loads(result.stdout)
        assert summary["partial"] is False
        assert "duration_s" not in {f["metric"] for f in summary["failures"]}


def test_detector_settings_on_a_log_without_images_are_said_to_do_nothing(
    geometric_log: Path, tmp_path: Path
) -> None:
    args = ["replay", "bag", str(geometric_log), "--out", str(tmp_path / "d"), "--to", "2"]
    result = runner.invoke(app, [*args, "--set", "detector.min_area_px=100000"])
    assert result.exit_code in (0, 1), result.stderr
    assert "detector.min_area_px of --set does not act in this replay" in result.stderr
    plain = runner.invoke(app, [*args, "--force", "--set", "controller.standoff_m=6"])
    assert "does not act" not in plain.stderr


def test_list_shows_the_camera_mounts_the_replay_uses(geometric_log: Path) -> None:
    """A dvnfc log's mounts are the recorded ones (its metadata), as the replay says: --list
    names them so, with the same numbers as the log's /tf_static."""
    result = runner.invoke(app, ["replay", "bag", str(geometric_log), "--list", "--json"])
    assert result.exit_code == 0, result.stderr
    mounts = json.loads(result.stdout)["camera_mounts"]
    assert sorted(mounts) == ["uav1", "uav2", "uav3"]
    assert all(m["source"] == "recorded" for m in mounts.values())
    np.testing.assert_allclose(mounts["uav1"]["p_body_cam_m"], [0.12, 0.0, -0.05], atol=1e-12)
    text = runner.invoke(app, ["replay", "bag", str(geometric_log), "--list"]).stdout
    assert "uav1 camera mount (recorded in the log): p [0.120, 0.000, -0.050] m" in text


def test_open_loop_replay_of_a_dvnfc_log_refuses_other_uavs(geometric_log: Path, tmp_path: Path) -> None:
    """A scenario naming other UAVs would give a run whose stack steps and metadata disagree
    (score refused it): exit 2, as --closed-loop does, and no run directory."""
    two = Path(__file__).resolve().parents[1] / "scenarios" / "team_of_two.yaml"
    out = tmp_path / "two"
    result = runner.invoke(
        app, ["replay", "bag", str(geometric_log), "--scenario", str(two), "--out", str(out)]
    )
    assert result.exit_code == 2, result.stderr
    assert "the scenario's UAV ids (uav1, uav2) are not the log's (uav1, uav2, uav3)" in result.stderr
    assert not out.exists()
    renamed = ["--set", "uavs[2].id=uav9", "--out", str(out)]
    result = runner.invoke(app, ["replay", "bag", str(geometric_log), *renamed])
    assert result.exit_code == 2 and "(uav1, uav2, uav9) are not the log's" in result.stderr


def test_open_loop_replay_shows_a_progress_bar_on_a_terminal(
    geometric_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from dvnfc_cli.commands.replay import ReplayRequest, run_replay

    run_replay(ReplayRequest(geometric_log, out_dir=tmp_path / "a", to_s=2.0), progress=True)
    bar = capsys.readouterr().err
    assert "t=" in bar and "/2s" in bar and "100%" in bar, bar
    run_replay(ReplayRequest(geometric_log, out_dir=tmp_path / "b", to_s=2.0))
    assert "%" not in capsys.readouterr().err  # none off a terminal


def test_replayer_steps_like_a_notebook_would(rendered_log: Path) -> None:
    with Replayer(rendered_log) as rp:
        first = rp.step()
        assert first is not None and first.step.uav_id in rp.uav_ids
        n = 1 + sum(1 for _ in iter(rp.step, None))
    assert n == len(payloads(rendered_log)["/dvnfc/camera_tick"])


def test_trace_has_one_line_per_stack_step_and_window(geometric_log: Path, tmp_path: Path) -> None:
    trace = tmp_path / "t.jsonl"
    result = runner.invoke(
        app,
        [
            "replay",
            "bag",
            str(geometric_log),
            "--out",
            str(tmp_path / "w"),
            "--from",
            "2",
            "--to",
            "5",
            "--trace",
            str(trace),
        ],
    )
    assert result.exit_code in (0, 1), result.stderr  # 1: the short log misses its expect
    lines = [json.loads(x) for x in trace.read_text().splitlines()]
    assert len(lines) == 3 * 90  # three UAVs, 30 Hz, 3 s
    assert all(2e9 <= r["t_ns"] < 5e9 for r in lines)
    keys = {"t_ns", "uav", "estimate_x", "estimate_P", "cost", "iterations", "desired_p_world_m", "gated"}
    keys |= {"local_estimate_x", "teammates"}
    assert keys <= set(lines[0])
    # the teammates' messages each step took in: from the others, sent before the step
    heard = [(r, m) for r in lines for m in r["teammates"]]
    assert len(heard) > len(lines)  # three UAVs: about two messages per step
    assert all(m["sender"] != r["uav"] and m["received_ns"] <= r["t_ns"] for r, m in heard)
    assert all(m["estimate_t_ns"] <= m["received_ns"] and len(m["estimate_x"]) == 6 for _r, m in heard)


def test_truncated_log_keeps_what_was_written_and_exits_2(geometric_log: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    data = geometric_log.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    result = runner.invoke(app, ["replay", "bag", str(cut), "--out", str(tmp_path / "c")])
    assert result.exit_code == 2
    assert "cut.mcap" in result.stderr and len(result.stderr.strip().splitlines()) == 1
    summary = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert summary["partial"] is True and summary["metrics"]["steps"] > 0
    assert len(payloads(tmp_path / "c" / "run.mcap")["/uav1/human_estimate"]) > 10


@pytest.mark.slow  # two replays of the 10 s log (~2.6 s): the fast subset stays under 3 min
def test_topic_map_chooses_the_streams_of_a_replay(geometric_log: Path, tmp_path: Path) -> None:
    """--topics drives the replay itself (not only --list): a map naming only uav1's streams
    replays uav1 alone."""
    topics = tmp_path / "map.yaml"
    topics.write_text(
        "uavs:\n  uav1:\n    odom: /uav1/odom\n    detection: /uav1/detection\n"
        "    detection_covariance: /uav1/detection/covariance\n"
    )
    out = tmp_path / "m"
    args = ["replay", "bag", str(geometric_log), "--topics", str(topics), "--out", str(out)]
    result = runner.invoke(app, [*args, "--json"])
    assert result.exit_code in (0, 1), result.stderr  # 1: the short log misses its expect
    topics_out = set(payloads(out / "run.mcap"))
    assert "/uav1/human_estimate" in topics_out
    assert not any(t.startswith(("/uav2/", "/uav3/")) and "estimate" in t for t in topics_out)
    assert "warning" not in result.stderr
    # a map without the detections of a log without images: said, not 0 detections in silence
    blind = tmp_path / "blind.yaml"
    blind.write_text("uavs:\n  uav1:\n    odom: /uav1/odom\n")
    result = runner.invoke(
        app, ["replay", "bag", str(geometric_log), "--topics", str(blind), "--out", str(tmp_path / "b")]
    )
    assert "uav1: neither an image nor a detection stream" in result.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text("uavs:\n  uav2:\n    odom: /uav9/odom\n")
    result = runner.invoke(
        app, ["replay", "bag", str(geometric_log), "--topics", str(bad), "--out", str(out)]
    )
    assert result.exit_code == 2 and "bad.yaml" in result.stderr and "/uav9/odom" in result.stderr


@pytest.mark.parametrize(
    ("window", "says"),
    [
        (["--from", "nan"], "--from must be a finite"),
        (["--to", "inf"], "--to must be a finite"),
        (["--from", "-1"], "--from must be a finite"),
        (["--from", "5", "--to", "2"], "must be after --from"),
        (["--from", "500"], "past the end of the log"),
        (["--to", "0"], "--to 0 is an empty window"),
    ],
)
def test_bad_replay_window_is_exit_2(
    geometric_log: Path, tmp_path: Path, window: list[str], says: str
) -> None:
    result = runner.invoke(app, ["replay", "bag", str(geometric_log), *window, "--out", str(tmp_path / "w")])
    assert result.exit_code == 2 and says in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "w").exists()  # refused before anything was written


def test_unwritable_outputs_are_exit_2(geometric_log: Path, tmp_path: Path) -> None:
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    result = runner.invoke(app, ["replay", "bag", str(geometric_log), "--out", str(a_file)])
    assert result.exit_code == 2 and "cannot create the run directory" in result.stderr
    result = runner.invoke(
        app,
        [
            "replay",
            "bag",
            str(geometric_log),
            "--to",
            "1",
            "--out",
            str(tmp_path / "o"),
            "--trace",
            str(tmp_path),
        ],
    )
    assert result.exit_code == 2 and "cannot write the trace" in result.stderr


def test_an_existing_run_directory_that_cannot_be_written_is_exit_2(
    geometric_log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A directory that exists but refuses files (permissions, a read-only mount; the tests may
    run as root, for whom neither is easy to make, so the OS's refusal is stood in for)."""
    import errno
    import tempfile

    from dvnfc_cli.commands import simulate as simulate_cmd

    real = tempfile.TemporaryFile
    out = tmp_path / "ro"
    out.mkdir()

    def refuse(*args: object, **kwargs: object) -> object:
        if Path(str(kwargs.get("dir"))) == out:
            raise OSError(errno.EROFS, "Read-only file system")
        return real(*args, **kwargs)  # type: ignore[call-overload]

    monkeypatch.setattr(simulate_cmd.tempfile, "TemporaryFile", refuse)
    for argv in (
        ["replay", "bag", str(geometric_log), "--out", str(out)],
        ["simulate", "--camera", "geometric", "--duration", "0.5", "--out", str(out)],
    ):
        result = runner.invoke(app, argv)
        assert result.exit_code == 2, result.output
        assert (
            result.stderr
            == f"dvnfc: error: {out}: cannot write into the run directory: Read-only file system\n"
        )
        assert list(out.iterdir()) == []


def test_missing_file_is_exit_2(tmp_path: Path) -> None:
    result = runner.invoke(app, ["replay", "bag", str(tmp_path / "nope.bag"), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2 and "nope.bag" in result.stderr


@pytest.mark.skipif(not REALDATA.is_dir(), reason="../shared/realdata is absent on this machine")
def test_real_jpeg_bag_goes_through_the_detector(tmp_path: Path) -> None:
    bag = REALDATA / "fiducials_raspicam" / "aruco_images.bag"
    result = runner.invoke(app, ["replay", "bag", str(bag), "--out", str(tmp_path / "a"), "--json"])
    assert result.exit_code == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["metrics"]["frames"] == 1  # one real JPEG frame, decoded and run through the stack


@pytest.mark.skipif(not REALDATA.is_dir(), reason="../shared/realdata is absent on this machine")
def test_malformed_images_are_skipped_with_a_warning(tmp_path: Path) -> None:
    src = REALDATA / "rosbags_rs_ros2_formats" / "test_bag_sqlite3"
    bag = tmp_path / "bag"
    shutil.copytree(src, bag)
    result = runner.invoke(app, ["replay", "bag", str(bag), "--out", str(tmp_path / "m"), "--json"])
    assert result.exit_code == 0, result.stderr
    assert "warning" in result.stderr and "/test/sensor_msgs/image" in result.stderr
    summary = json.loads(result.stdout)
    assert sum(summary["counters"]["warnings"].values()) >= 1


def _tum(path: Path) -> np.ndarray:
    return np.loadtxt(path, comments="#")


def test_closed_loop_replay_without_changes_gives_the_runs_trajectories(
    geometric_log: Path, tmp_path: Path
) -> None:
    import numpy as np

    result = runner.invoke(
        app, ["replay", "bag", str(geometric_log), "--closed-loop", "--out", str(tmp_path / "cl")]
    )
    assert result.exit_code in (0, 1), result.stderr
    assert "dvnfc: closed loop: UAVs uav1, uav2, uav3 re-simulated in the log's scenario (" in result.stderr
    assert "geometric camera, seed " in result.stderr
    for k in ("uav1", "uav2", "uav3"):
        a = _tum(geometric_log.parent / "trajectories" / f"{k}.tum")
        b = _tum(tmp_path / "cl" / "trajectories" / f"{k}.tum")
        assert a.shape == b.shape
        assert np.abs(a[:, :4] - b[:, :4]).max() < 1e-3


def test_closed_loop_replay_with_a_changed_standoff_moves_the_formation(
    geometric_log: Path, tmp_path: Path
) -> None:
    import numpy as np

    result = runner.invoke(
        app,
        [
            "replay",
            "bag",
            str(geometric_log),
            "--closed-loop",
            "--set",
            "controller.standoff_m=7",
            "--out",
            str(tmp_path / "far"),
            "--json",
        ],
    )
    assert result.exit_code in (0, 1), result.stderr
    human = _tum(tmp_path / "far" / "trajectories" / "human_gt.tum")
    uav = _tum(tmp_path / "far" / "trajectories" / "uav1.tum")
    late = uav[:, 0] > 9.0
    d = np.linalg.norm(uav[late, 1:4] - human[late, 1:4], axis=1)
    assert abs(float(d.mean()) - 7.0) < 1.0


def test_replay_writes_a_rerun_recording(geometric_log: Path, tmp_path: Path) -> None:
    rrd = tmp_path / "replay.rrd"
    result = runner.invoke(
        app,
        ["replay", "bag", str(geometric_log), "--out", str(tmp_path / "v"), "--to", "3", "--rerun", str(rrd)],
    )
    assert result.exit_code in (0, 1), result.stderr  # 1: the short log misses its expect
    assert rrd.stat().st_size > 1000 and rrd.read_bytes()[:4] == b"RRF2"


def test_replay_rerun_recording_shows_the_logs_camera_images(tmp_path: Path) -> None:
    """The camera views hold the frames the stacks saw, not only the detector's overlays."""
    from test_viz import _column

    rrd = tmp_path / "rep.rrd"
    dataset = Path(__file__).resolve().parents[1] / "datasets" / "tower_10s" / "run.mcap"
    argv = ["replay", "bag", str(dataset), "--out", str(tmp_path / "rp"), "--to", "2", "--rerun", str(rrd)]
    result = runner.invoke(app, argv)
    assert result.exit_code in (0, 1), result.stderr
    for u in ("uav1", "uav2", "uav3"):
        times, blobs = _column(rrd, f"/world/{u}/camera/image", "EncodedImage:blob")
        assert sum(t is not None for t in times) >= 5, u  # 2 s of 30 Hz frames, drawn at 10 Hz
        assert bytes(blobs[0][0])[:2] == b"\xff\xd8"  # JPEG


@pytest.mark.slow  # a replay writing a rerun recording (~2.5 s): the fast subset stays under 3 min
def test_replay_rerun_recording_has_the_3d_scene(geometric_log: Path, tmp_path: Path) -> None:
    """A replay's recording draws the worker and the UAVs (positions, paths, camera frusta) from
    the log, not only the camera ticks' overlays."""
    from test_viz import _column

    rrd = tmp_path / "rep.rrd"
    result = runner.invoke(
        app, ["replay", "bag", str(geometric_log), "--out", str(tmp_path / "rp"), "--rerun", str(rrd)]
    )
    assert result.exit_code in (0, 1), result.stderr  # 1: the short log misses its expect

    def timed_rows(entity: str, column: str) -> int:
        times, _ = _column(rrd, entity, column)
        return sum(t is not None for t in times)

    # the log has 10 s: the recording's 10 Hz decimation gives about 100 timed rows each
    assert timed_rows("/world/human/position", "Points3D:positions") > 50
    for u in ("uav1", "uav2", "uav3"):
        assert timed_rows(f"/world/{u}/position", "Points3D:positions") > 50
        assert timed_rows(f"/world/{u}/camera", "Transform3D:translation") > 50  # the frustum moves
    # each UAV is drawn where the log's true pose has it at that stamp (it was drawn at the
    # previous control tick's, 10 ms late: the odometry of a tick comes before its true pose)
    truth = {t: p for t, p in _tum_rows(tmp_path / "rp" / "trajectories" / "uav1.tum")}
    times, values = _column(rrd, "/world/uav1/position", "Points3D:positions")
    drawn = [(t, v[0]) for t, v in zip(times, values, strict=True) if t is not None]
    assert len(drawn) > 50
    for t_ns, p in drawn:
        assert np.allclose(p, truth[round(t_ns / 1e6)], atol=1e-5), t_ns


def _tum_rows(path: Path) -> list[tuple[int, list[float]]]:
    """(stamp in ms, position) of each row of a TUM file."""
    rows = []
    for line in path.read_text().splitlines():
        if line and not line.startswith("#"):
            v = [float(x) for x in line.split()]
            rows.append((round(v[0] * 1e3), v[1:4]))
    return rows


@pytest.mark.slow  # a 24 s closed-loop run with a failure, and two replays
def test_a_window_after_a_failure_knows_the_uav_failed(tmp_path: Path) -> None:
    """--from after uav3's failure (18 s): the event is carried into the window's log (at its
    start, its own time in its data), so the scored run counts uav3 as failed, as the whole run
    does; /tf_static is the replay's own, not doubled by a copy of the source's (a replay of the
    replay has as many)."""
    from mcap.reader import make_reader

    scn = Path(__file__).resolve().parents[1] / "scenarios" / "uav_failure.yaml"
    log = _sim(tmp_path / "src", str(scn), "--duration", "24", "--camera", "geometric", "--images", "none")
    out = tmp_path / "w"
    args = ["replay", "bag", str(log), "--from", "20", "--out", str(out), "--json"]
    result = runner.invoke(app, [*args, "--set", "expect={}"])
    assert result.exit_code == 0, result.stderr
    window = json.loads(result.stdout)["metrics"]
    from mcap_ros2.decoder import DecoderFactory

    def events(path: Path) -> list[tuple[int, dict[str, Any]]]:
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            return [
                (m.log_time, json.loads(d.data))
                for _s, _c, m, d in reader.iter_decoded_messages(["/dvnfc/events"])
            ]

    failures = [(t, e) for t, e in events(out / "run.mcap") if e.get("kind") == "uav_failure"]
    assert len(failures) == 1 and failures[0][1]["uav"] == "uav3"
    assert failures[0][0] > max(t for t, _e in events(log))  # at the window's start, after the failure
    assert failures[0][1]["t_ns"] == 18_000_000_000
    scored = runner.invoke(app, ["score", str(out), "--json"])
    assert json.loads(scored.stdout)["metrics"]["standoff_error_rmse_m"] == window["standoff_error_rmse_m"]
    assert window["standoff_error_rmse_m"] < 0.6  # the landed uav3 (5 m off) is not counted

    def n_static(path: Path) -> int:
        with open(path, "rb") as f:
            return sum(1 for _ in make_reader(f).iter_messages(topics=["/tf_static"]))

    again = tmp_path / "again"
    assert runner.invoke(app, ["replay", "bag", str(out / "run.mcap"), "--out", str(again)]).exit_code in (
        0,
        1,
    )
    assert n_static(again / "run.mcap") == n_static(out / "run.mcap") > 0  # not doubled


def test_a_trace_line_writes_a_teammates_non_finite_numbers_as_null() -> None:
    """A damaged log's /K/received may hold NaN (json reads it): the stack ignores such a
    message, and its trace line still is strict JSON."""
    from dvnfc_cli.records import Detection, Estimate, StackStep, TeammateMessage
    from dvnfc_cli.replay import ReplayStep, trace_record

    est = Estimate(t_ns=1, uav_id="uav2", x=np.array([np.nan, 0.0, 0.0, 0.0, 0.0, 0.0]), P=np.eye(6))
    msg = TeammateMessage(2, est, np.array([np.inf, 1.0, 2.0]))
    step = StackStep(3, "uav1", Detection(3, "uav1", None, None, None), None, None, None, None, False)
    line = json.loads(json.dumps(trace_record(ReplayStep(step, None, None, (msg,))), allow_nan=False))
    (mate,) = line["teammates"]
    assert mate["estimate_x"][:2] == [None, 0.0] and mate["sender_p_world_m"] == [None, 1.0, 2.0]
