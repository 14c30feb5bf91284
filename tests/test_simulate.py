"""`dvnfc simulate` end to end: run directory, log contents, determinism, refusals, Ctrl-C."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from log_payloads import payloads
from numpy.typing import NDArray
from spec_contract import SPEC_METRICS
from typer.testing import CliRunner

from dvnfc_cli.cli import app
from dvnfc_cli.scenario import METRIC_NAMES

runner = CliRunner()


def _simulate(out: Path, *args: str) -> tuple[int, str, str]:
    result = runner.invoke(app, ["simulate", "--out", str(out), *args])
    return result.exit_code, result.stdout, result.stderr


@pytest.fixture(scope="module")
def geometric_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "run"
    code, _, stderr = _simulate(out, "--camera", "geometric", "--duration", "12", "--json")
    assert code in (0, 1), stderr
    return out


def test_run_directory_holds_what_spec_lists(geometric_run: Path) -> None:
    assert (geometric_run / "run.mcap").stat().st_size > 0
    summary = json.loads((geometric_run / "summary.json").read_text())
    for name in SPEC_METRICS:
        assert name in summary["metrics"], name
        assert name in METRIC_NAMES
    assert summary["partial"] is False
    assert summary["scenario"] == "tower_inspection" and summary["seed"] == 0
    assert summary["duration_s"] == pytest.approx(12.0)
    # the fused estimate tracks the worker (the geometric camera's noise model is small)
    assert summary["metrics"]["human_rmse_m"] < 0.35
    assert summary["metrics"]["collisions"] == 0
    # the log was written by the writer process, which reports the CPU it used
    assert 0.0 < summary["timing_s"]["log_writer_cpu_s"] < 60.0
    assert (geometric_run / "scenario.yaml").read_text().startswith("name: tower_inspection")
    for name in ("human_gt", "uav1", "uav2", "uav3", "uav1_human_est"):
        lines = (geometric_run / "trajectories" / f"{name}.tum").read_text().splitlines()
        assert len([ln for ln in lines if not ln.startswith("#")]) > 10


def test_log_is_ros2_mcap_with_spec_topics_and_scenario(geometric_run: Path) -> None:
    from rosbags.highlevel import AnyReader

    from dvnfc_cli.io.mcap_log import read_metadata

    with AnyReader([geometric_run / "run.mcap"]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        n = sum(1 for _ in reader.messages())
    assert n > 1000
    for k in ("uav1", "uav2", "uav3"):
        assert topics[f"/{k}/odom"] == "nav_msgs/msg/Odometry"
        assert topics[f"/{k}/ground_truth/pose"] == "geometry_msgs/msg/PoseStamped"
        assert topics[f"/{k}/camera/camera_info"] == "sensor_msgs/msg/CameraInfo"
        assert topics[f"/{k}/human_estimate"] == "geometry_msgs/msg/PoseWithCovarianceStamped"
        assert topics[f"/{k}/desired_pose"] == "geometry_msgs/msg/PoseStamped"
        assert topics[f"/{k}/detection"] == "geometry_msgs/msg/PointStamped"
    assert topics["/human/ground_truth/pose"] == "geometry_msgs/msg/PoseStamped"
    meta = read_metadata(geometric_run / "run.mcap")
    assert "name: tower_inspection" in meta["scenario"]["yaml"]
    assert meta["dvnfc"]["version"]


def test_every_stack_output_topic_is_in_the_log_even_without_a_message(tmp_path: Path) -> None:
    """uav2 and uav3 face away from the worker: in 1 s they detect nothing, yet SPEC's
    `/K/detection` (and the other stack outputs) are there, with no messages."""
    from rosbags.highlevel import AnyReader

    code, _, stderr = _simulate(tmp_path / "r", "--camera", "geometric", "--duration", "1")
    assert code in (0, 1), stderr
    with AnyReader([tmp_path / "r" / "run.mcap"]) as reader:
        conns = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
    for k in ("uav1", "uav2", "uav3"):
        assert conns[f"/{k}/detection"][0] == "geometry_msgs/msg/PointStamped"
        assert conns[f"/{k}/detection/covariance"][0] == "geometry_msgs/msg/PoseWithCovarianceStamped"
        assert conns[f"/{k}/human_estimate"][0] == "geometry_msgs/msg/PoseWithCovarianceStamped"
        assert conns[f"/{k}/human_estimate/state"][0] == "std_msgs/msg/Float64MultiArray"
        assert conns[f"/{k}/desired_pose"][0] == "geometry_msgs/msg/PoseStamped"
    assert conns["/uav1/detection"][1] > 0
    assert conns["/uav2/detection"][1] == conns["/uav3/detection"][1] == 0


def test_a_bare_rerun_file_name_goes_into_the_run_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SPEC's layout has RUN/run.rrd 'only with --rerun': `--rerun run.rrd` writes it there."""
    from dvnfc_cli.commands.simulate import rerun_path_in

    assert rerun_path_in(Path("R"), Path("run.rrd")) == Path("R/run.rrd")
    assert rerun_path_in(Path("R"), Path("viz/a.rrd")) == Path("viz/a.rrd")
    assert rerun_path_in(Path("R"), Path("/abs/a.rrd")) == Path("/abs/a.rrd")
    assert rerun_path_in(Path("R"), None) is None
    monkeypatch.chdir(tmp_path)
    code, _, stderr = _simulate(Path("r"), "--camera", "geometric", "--duration", "0.5", "--rerun", "run.rrd")
    assert code in (0, 1), stderr
    assert (tmp_path / "r" / "run.rrd").read_bytes()[:4] == b"RRF2"
    assert not (tmp_path / "run.rrd").exists()


def test_same_seed_gives_identicalpayloads(geometric_run: Path, tmp_path: Path) -> None:
    code, _, stderr = _simulate(tmp_path / "again", "--camera", "geometric", "--duration", "12")
    assert code in (0, 1), stderr
    a, b = payloads(geometric_run / "run.mcap"), payloads(tmp_path / "again" / "run.mcap")
    assert a.keys() == b.keys()
    for topic in a:
        assert a[topic] == b[topic], topic


def test_another_seed_changes_the_noise(tmp_path: Path) -> None:
    code, _, stderr = _simulate(tmp_path / "s1", "--camera", "geometric", "--duration", "2", "--seed", "1")
    assert code in (0, 1), stderr
    code, _, stderr = _simulate(tmp_path / "s2", "--camera", "geometric", "--duration", "2", "--seed", "2")
    assert code in (0, 1), stderr
    a, b = payloads(tmp_path / "s1" / "run.mcap"), payloads(tmp_path / "s2" / "run.mcap")
    assert a["/uav1/odom"] != b["/uav1/odom"]


def test_refuses_to_overwrite_a_run_without_force(geometric_run: Path) -> None:
    before = (geometric_run / "run.mcap").read_bytes()
    code, _, stderr = _simulate(geometric_run, "--camera", "geometric", "--duration", "1")
    assert code == 2
    assert "--force" in stderr and len(stderr.strip().splitlines()) == 1
    assert (geometric_run / "run.mcap").read_bytes() == before


def test_bad_override_is_one_line_exit_2(tmp_path: Path) -> None:
    code, _, stderr = _simulate(tmp_path / "r", "--set", "controller.standof_m=3")
    assert code == 2
    assert "controller.standof_m" in stderr and "standoff_m" in stderr
    assert len(stderr.strip().splitlines()) == 1 and "Traceback" not in stderr
    assert not (tmp_path / "r" / "run.mcap").exists()


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--seed", "abc"], "'--seed'"),
        (["--camera", "fisheye"], "'fisheye'"),
        (["--duration"], "--duration"),
        (["--no-such-option"], "--no-such-option"),
    ],
)
def test_bad_option_is_one_line_exit_2(tmp_path: Path, args: list[str], says: str) -> None:
    code, _, stderr = _simulate(tmp_path / "r", *args)
    assert code == 2 and says in stderr and "--help)" in stderr
    assert len(stderr.strip().splitlines()) == 1, stderr


def test_unwritable_rerun_recording_is_refused_before_the_run(tmp_path: Path) -> None:
    code, _, stderr = _simulate(tmp_path / "r", "--camera", "geometric", "--rerun", str(tmp_path))
    assert code == 2 and "cannot write the rerun recording" in stderr
    assert len(stderr.strip().splitlines()) == 1, stderr  # nothing from rerun's own logger
    assert not (tmp_path / "r" / "run.mcap").exists()


def test_the_rendered_help_still_shows_for_a_bare_group() -> None:
    result = runner.invoke(app, ["replay"])
    assert result.exit_code == 2 and "bag" in result.output


@pytest.mark.parametrize(
    "command",
    [[], ["simulate"], ["score"], ["replay", "bag"], ["golden", "check"], ["sweep"], ["compare"], ["detect"]],
)
def test_help_shows_no_value_type_for_a_flag(command: list[str]) -> None:
    """typer's rich help printed `--json <bool>` as if the flag took a value; options with values
    keep their type."""
    result = runner.invoke(app, [*command, "--help"], env={"COLUMNS": "120"})
    assert result.exit_code == 0, result.output
    assert "<bool>" not in result.output
    assert "--help" in result.output
    if command == ["simulate"]:
        assert "<path>" in result.output and "<int>" in result.output


def test_rendered_run_detects_the_worker_from_images(tmp_path: Path) -> None:
    code, stdout, stderr = _simulate(tmp_path / "r", "--duration", "2", "--json")
    assert code in (0, 1), stderr
    summary = json.loads(stdout)
    assert summary["metrics"]["detections"] > 50  # uav1 sees him from the start
    assert summary["metrics"]["false_detections"] == 0
    topics = payloads(tmp_path / "r" / "run.mcap")
    assert "/uav1/camera/image_raw/compressed" in topics
    assert not any(t.endswith("compressedDepth") for t in topics)


def test_rendered_depth_is_a_raw_16uc1_image_in_the_sensors_steps(tmp_path: Path) -> None:
    """SPEC's `/K/camera/depth` Image: millimetres, 0 for the sky; with depth_step_b_per_m = 0
    every millimetre, with the default b the readings are the inverse-depth steps."""
    from rosbags.highlevel import AnyReader

    def last_depth(out: Path, *sets: str) -> NDArray[np.uint16]:
        args = [a for s in sets for a in ("--set", s)]
        code, _, stderr = _simulate(out, "--duration", "0.5", "--set", "camera.max_depth_m=12", *args)
        assert code in (0, 1), stderr
        with AnyReader([out / "run.mcap"]) as reader:
            conns = [c for c in reader.connections if c.topic == "/uav1/camera/depth"]
            assert [c.msgtype for c in conns] == ["sensor_msgs/msg/Image"]
            msgs = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=conns)]
        assert len(msgs) == 16  # 30 Hz over 0.5 s, both ends
        m = msgs[-1]
        assert (m.encoding, m.height, m.width, m.step, m.is_bigendian) == ("16UC1", 240, 320, 640, 0)
        mm: NDArray[np.uint16] = np.frombuffer(m.data, dtype="<u2").reshape(240, 320)
        assert mm.max() <= 12000 + 0.0004 * 12.0**2 * 1000  # max_depth_m and half a step
        assert (mm == 0).mean() > 0.05  # the sky and the far ground: invalid
        assert np.median(mm[mm > 0]) > 200  # the ground seen from the landing feet and above
        return mm

    exact = last_depth(tmp_path / "exact", "camera.depth_step_b_per_m=0")
    stepped = last_depth(tmp_path / "stepped")
    assert np.array_equal(exact == 0, stepped == 0)
    valid = exact > 0
    n_exact, n_stepped = len(np.unique(exact[valid])), len(np.unique(stepped[valid]))
    assert n_stepped < 0.5 * n_exact
    d = exact[valid].astype(np.float64) / 1000.0
    err = (stepped[valid].astype(np.float64) - exact[valid]) / 1000.0
    assert np.all(np.abs(err) <= 0.0004 * d**2 + 0.001)  # half a step b d^2, and a millimetre


@pytest.mark.slow  # a few seconds: the fast subset stays under 3 min on a slow day
def test_ctrl_c_finalises_the_log_and_exits_130(tmp_path: Path) -> None:
    out = tmp_path / "int"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "dvnfc_cli.cli",
            "simulate",
            "--camera",
            "geometric",
            "--out",
            str(out),
            "--json",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
    )
    deadline = time.monotonic() + 60
    while not (out / "run.mcap").exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(3.0)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr.decode()
    summary = json.loads((out / "summary.json").read_text())
    printed = json.loads(stdout)  # --json: the partial summary, as for a finished run
    assert printed["partial"] is True and printed["run_dir"] == str(out)
    assert printed["metrics"] == summary["metrics"]
    assert summary["partial"] is True and summary["pass"] is False
    assert 0 < summary["duration_s"] < 130
    topics = payloads(out / "run.mcap")
    assert len(topics["/uav1/odom"]) > 50
    assert sorted(p.name for p in out.iterdir()) == [
        "run.mcap",
        "scenario.yaml",
        "summary.json",
        "trajectories",
    ]


def _start_simulate(out: Path) -> subprocess.Popen[bytes]:
    """`dvnfc simulate` in a process group of its own, once its log exists and has run a while."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "dvnfc_cli.cli", "simulate", "--camera", "geometric", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        start_new_session=True,
    )
    deadline = time.monotonic() + 60
    while not (out / "run.mcap").exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(3.0)
    return proc


@pytest.mark.slow  # a whole subprocess simulate (the in-process start-up Ctrl-C tests are fast)
def test_ctrl_c_on_the_whole_process_group_still_finalises_the_log(tmp_path: Path) -> None:
    """A terminal's Ctrl-C signals every process of the foreground group: the log writer
    process must not die of it before the parent has handed it everything."""
    out = tmp_path / "grp"
    proc = _start_simulate(out)
    os.killpg(proc.pid, signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr.decode()
    assert json.loads((out / "summary.json").read_text())["partial"] is True
    topics = payloads(out / "run.mcap")  # mcap's seeking reader: needs the summary section
    assert len(topics["/uav1/odom"]) > 50
    assert len(topics["/uav1/odom"]) == len(topics["/uav1/ground_truth/pose"])


@pytest.mark.slow  # a whole subprocess simulate (the in-process start-up Ctrl-C tests are fast)
def test_two_quick_ctrl_c_still_leave_the_summary_and_trajectories(tmp_path: Path) -> None:
    """A second Ctrl-C 20 ms after the first lands while the run's files are being completed:
    it is ignored there (and after the exit code is decided), so the run keeps its summary and
    trajectories and the exit is 130, not a death by SIGINT."""
    out = tmp_path / "twice"
    proc = _start_simulate(out)
    proc.send_signal(signal.SIGINT)
    time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr.decode()
    assert json.loads((out / "summary.json").read_text())["partial"] is True
    assert (out / "trajectories" / "uav1.tum").is_file() and (out / "trajectories" / "human_gt.tum").is_file()


def test_ctrl_c_while_finalising_is_ignored_until_pressed_three_times() -> None:
    from dvnfc_cli.signals import FORCE_AFTER, finalising

    assert FORCE_AFTER == 3
    before = signal.getsignal(signal.SIGINT)
    with finalising():
        for _ in range(FORCE_AFTER - 1):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)  # the handler runs between bytecodes of the main thread
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.5)
    assert signal.getsignal(signal.SIGINT) is before


@pytest.mark.slow  # a whole subprocess simulate (the in-process start-up Ctrl-C tests are fast)
def test_a_killed_simulate_still_leaves_a_complete_log(tmp_path: Path) -> None:
    """SIGKILL of the simulation: the writer process sees its input close and finalises the
    MCAP with every batch it was sent (a complete file with summary and footer)."""
    out = tmp_path / "kill"
    proc = _start_simulate(out)
    proc.kill()
    _, stderr = proc.communicate(timeout=60)  # the writer shares this stderr: waits for it too
    assert b"Traceback" not in stderr, stderr.decode()  # it finishes quietly, parent gone or not
    from dvnfc_cli.io.mcap_log import ScanStatus, iter_records_tolerant

    deadline = time.monotonic() + 60
    status = ScanStatus()
    while time.monotonic() < deadline:  # the orphaned writer finishes on its own
        status = ScanStatus()
        for _ in iter_records_tolerant(out / "run.mcap", status):
            pass
        if status.complete:
            break
        time.sleep(0.5)
    assert status.complete, status.error  # footer and summary written
    assert len(payloads(out / "run.mcap")["/uav1/odom"]) > 50
    assert not (out / "summary.json").exists()  # nothing pretends the run finished
    scored = runner.invoke(app, ["score", str(out), "--json"])  # nor does score
    doc = json.loads(scored.stdout)
    assert scored.exit_code == 1 and doc["partial"] is True and doc["pass"] is False
    (cut,) = [f for f in doc["failures"] if f["check"] == "complete"]
    assert cut["metric"] == "duration_s" and 0 < cut["value"] < 130 and cut["excess"] > 0
    assert "no summary.json" in cut["bound"]


# --- Ctrl-C and failures during start-up (kernels loading, world being built) -------------------


def _quick(out: Path) -> Any:
    from dvnfc_cli.commands.simulate import SimulateRequest

    return SimulateRequest(out_dir=out, duration_s=2.0, camera="geometric", images="none")


def _readable_log(path: Path) -> int:
    from mcap.reader import make_reader

    with path.open("rb") as f:
        return sum(1 for _ in make_reader(f).iter_messages())


@pytest.mark.parametrize("presses", [1, 2])
def test_ctrl_c_while_starting_leaves_a_partial_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, presses: int
) -> None:
    """One Ctrl-C while the kernels load: the run stops before its first tick; a second one
    aborts the start-up at once. Both: exit 130's KeyboardInterrupt, a readable run.mcap and a
    summary.json that says partial."""
    from dvnfc_cli.commands import kernels
    from dvnfc_cli.commands.simulate import run_simulation

    real = kernels.prepare_kernels

    def pressed(*, notice: bool) -> None:
        for _ in range(presses):
            os.kill(os.getpid(), signal.SIGINT)
        real(notice=notice)

    monkeypatch.setattr(kernels, "prepare_kernels", pressed)
    out = tmp_path / "run"
    before = signal.getsignal(signal.SIGINT)  # SIG_IGN in a job started in the background (CI)
    with pytest.raises(KeyboardInterrupt):
        run_simulation(_quick(out))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["partial"] is True and summary["pass"] is False
    assert summary["duration_s"] == 0.0
    assert set(SPEC_METRICS) <= set(summary["metrics"])
    n = _readable_log(out / "run.mcap")
    assert n <= 10  # at most the first tick's messages
    assert signal.getsignal(signal.SIGINT) is before  # simulate put back what it found


def test_a_failed_start_takes_back_its_files(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The world cannot be built: one error, and the run directory is not left half made (the
    same command then runs without --force)."""
    from dvnfc_cli.commands.simulate import run_simulation
    from dvnfc_cli.errors import ScenarioError
    from dvnfc_cli.sim import loop

    real = loop.Simulation

    def refuse(*args: object, **kwargs: object) -> None:
        raise ScenarioError("the MuJoCo world could not be built: test", field="world")

    monkeypatch.setattr(loop, "Simulation", refuse)
    out = tmp_path / "new" / "run"
    with pytest.raises(ScenarioError):
        run_simulation(_quick(out))
    assert not out.exists()
    existing = tmp_path / "mine"
    existing.mkdir()
    (existing / "notes.txt").write_text("keep")
    with pytest.raises(ScenarioError):
        run_simulation(_quick(existing))
    assert sorted(p.name for p in existing.iterdir()) == ["notes.txt"]
    monkeypatch.setattr(loop, "Simulation", real)
    summary = run_simulation(_quick(out))
    assert summary["partial"] is False and (out / "summary.json").exists()


@pytest.mark.parametrize(
    ("option", "value"),
    [("--seed", "-3"), ("--duration", "-1"), ("--duration", "inf"), ("--duration", "nan")],
)
def test_bad_seed_or_duration_is_blamed_on_the_option(tmp_path: Path, option: str, value: str) -> None:
    result = runner.invoke(
        app, ["simulate", "--camera", "geometric", option, value, "--out", str(tmp_path / "r")]
    )
    assert result.exit_code == 2
    line = result.stderr.strip()
    assert len(line.splitlines()) == 1 and option in line and "--set" not in line
    assert not (tmp_path / "r").exists()


def test_a_rerun_path_under_a_file_is_refused_and_leaves_no_run_directory(tmp_path: Path) -> None:
    blocker = tmp_path / "ro_file"
    blocker.write_text("")
    out = tmp_path / "X"
    result = runner.invoke(
        app, ["simulate", "--camera", "geometric", "--out", str(out), "--rerun", str(blocker / "x.rrd")]
    )
    assert result.exit_code == 2
    assert "is a file, not a directory" in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.parametrize(("option", "value"), [("--duration", "1"), ("--seed", "3")])
def test_a_bad_set_that_an_option_replaces_is_still_refused(tmp_path: Path, option: str, value: str) -> None:
    key = "duration_s" if option == "--duration" else "seed"
    out = tmp_path / "o"
    result = runner.invoke(
        app, ["simulate", "--camera", "geometric", option, value, "--set", f"{key}=abc", "--out", str(out)]
    )
    assert result.exit_code == 2
    kind = "a number" if key == "duration_s" else "an integer"
    assert result.stderr.endswith(f": {key}: expected {kind}, got string 'abc' (from --set)\n")
    assert not out.exists()


def test_a_field_made_invalid_names_the_options_that_set_it() -> None:
    """`(after --set camera.vfov_deg, --duration)`: --seed and --duration are not --set."""
    from dvnfc_cli.commands.simulate import SimulateRequest, resolve_request
    from dvnfc_cli.errors import ScenarioError

    req = SimulateRequest(scenario="team_of_two", duration_s=1.0, seed=3, overrides=("camera.vfov_deg=5",))
    with pytest.raises(ScenarioError) as info:
        resolve_request(req)
    text = str(info.value)
    assert "controller.fov_margin_deg" in text
    assert text.endswith("(after --set camera.vfov_deg, --seed, --duration)")


@pytest.mark.parametrize("rerun", ["a_directory", "a_file/run.rrd"])
def test_force_with_an_unwritable_rerun_path_keeps_the_old_run(tmp_path: Path, rerun: str) -> None:
    (tmp_path / "a_directory").mkdir()
    (tmp_path / "a_file").write_text("x")
    out = tmp_path / "run"
    (out / "trajectories").mkdir(parents=True)
    old = {"run.mcap": b"old log", "summary.json": b"{}", "scenario.yaml": b"name: x\n"}
    for name, data in old.items():
        (out / name).write_bytes(data)
    argv = ["simulate", "--camera", "geometric", "--duration", "0.5", "--out", str(out), "--force"]
    result = CliRunner().invoke(app, [*argv, "--rerun", str(tmp_path / rerun)])
    assert result.exit_code == 2, result.output
    assert "cannot write the rerun recording" in result.stderr
    assert {name: (out / name).read_bytes() for name in old} == old  # checked before anything is replaced
    assert (out / "trajectories").is_dir()


def test_the_log_has_the_tf_tree_a_3d_viewer_needs(geometric_run: Path) -> None:
    """/tf (world -> K/base_link, the true pose of /K/ground_truth/pose at every control tick) and
    /tf_static (K/base_link -> K/camera_optical_frame, the camera mount of the metadata): the
    frames that /K/odom and /K/camera/* name are all in one tree."""
    from rosbags.highlevel import AnyReader

    from dvnfc_cli.core.geometry import quat_to_rot
    from dvnfc_cli.io.mcap_log import read_metadata

    truth: dict[tuple[str, int], tuple[float, ...]] = {}
    tf: dict[tuple[str, int], tuple[float, ...]] = {}
    static: dict[str, tuple[str, tuple[float, ...]]] = {}
    frames: set[str] = set()
    with AnyReader([geometric_run / "run.mcap"]) as reader:
        for conn, t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic.endswith("/ground_truth/pose") and conn.topic != "/human/ground_truth/pose":
                p, q = msg.pose.position, msg.pose.orientation
                truth[(conn.topic.split("/")[1], t)] = (p.x, p.y, p.z, q.x, q.y, q.z, q.w)
            elif conn.topic in ("/tf", "/tf_static"):
                (tr,) = msg.transforms
                v, q = tr.transform.translation, tr.transform.rotation
                values = (v.x, v.y, v.z, q.x, q.y, q.z, q.w)
                if conn.topic == "/tf":
                    assert (
                        tr.header.frame_id == "world"
                        and tr.header.stamp.sec * 10**9 + tr.header.stamp.nanosec == t
                    )
                    tf[(tr.child_frame_id.split("/")[0], t)] = values
                else:
                    static[tr.child_frame_id] = (tr.header.frame_id, values)
            elif conn.topic.endswith("/camera/camera_info") or conn.topic.endswith("/odom"):
                frames.add(msg.child_frame_id if conn.topic.endswith("/odom") else msg.header.frame_id)
    assert tf == truth and len(tf) > 1000
    meta = read_metadata(geometric_run / "run.mcap")
    for k in ("uav1", "uav2", "uav3"):
        parent, (x, y, z, *q) = static[f"{k}/camera_optical_frame"]
        assert parent == f"{k}/base_link"
        mount = meta[f"camera_mount/{k}"]
        assert [x, y, z] == json.loads(mount["p_body_cam_m"])
        assert np.allclose(quat_to_rot(np.array(q)), json.loads(mount["R_body_cam"]), atol=1e-12)
    assert frames == {
        f"{k}/{f}" for k in ("uav1", "uav2", "uav3") for f in ("base_link", "camera_optical_frame")
    }


def test_a_control_period_of_no_whole_nanoseconds_does_not_drift(tmp_path: Path) -> None:
    """90 Hz: tick k is at k / 90 s exactly, and a 2 s run ends at 2 s (k * 11111111 ns ended it
    at 1.99999998 s, and a golden of it lost its last row)."""
    from rosbags.highlevel import AnyReader

    out = tmp_path / "r"
    code, _, stderr = _simulate(
        out,
        "--camera",
        "geometric",
        "--duration",
        "2",
        "--set",
        "tracker.rate_hz=90",
        "--set",
        "sim.physics_hz=450",
    )
    assert code in (0, 1), stderr
    assert json.loads((out / "summary.json").read_text())["duration_s"] == 2.0
    with AnyReader([out / "run.mcap"]) as reader:
        (conn,) = [c for c in reader.connections if c.topic == "/uav1/odom"]
        stamps = [t for _, t, _ in reader.messages(connections=[conn])]
    assert stamps == [round(k * 1e9 / 90) for k in range(181)]


@pytest.mark.parametrize(
    "rerun", ["run.mcap", "summary.json", "RUN/scenario.yaml", "RUN/trajectories/uav1.tum"]
)
def test_a_rerun_recording_cannot_be_one_of_the_runs_own_files(tmp_path: Path, rerun: str) -> None:
    """--rerun run.mcap wrote the recording over the log (a QA round): refused before anything."""
    out = tmp_path / "run"
    path = rerun.replace("RUN", str(out))
    code, _, stderr = _simulate(out, "--camera", "geometric", "--duration", "0.5", "--rerun", path)
    assert code == 2, stderr
    assert (
        stderr.startswith("dvnfc: error: ")
        and "is the run's own " in stderr
        and len(stderr.splitlines()) == 1
    )
    assert not out.exists()
    dataset = Path(__file__).resolve().parents[1] / "datasets" / "tower_10s" / "run.mcap"
    result = runner.invoke(app, ["replay", "bag", str(dataset), "--out", str(out), "--rerun", path])
    assert result.exit_code == 2 and "is the run's own " in result.stderr
    assert not out.exists()
