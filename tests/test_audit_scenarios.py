"""Regression tests from an audit of `dvnfc simulate` / `dvnfc scenarios validate` with scenarios
outside the corpus. Each test names the defect it pins down; they fail until it is fixed.

Contract (SPEC "Conventions", "Scenario files"): a scenario that `scenarios validate` accepts must
run under `simulate` without a crash; bad input is exit 2 with one stderr line naming the file and
the field path, never a traceback; Ctrl-C exits 130 leaving a readable run directory with
`summary.json` `"partial": true`.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from dvnfc_cli.cli import app
from dvnfc_cli.errors import ScenarioError
from dvnfc_cli.scenario import load_scenario

runner = CliRunner()

BASE = """\
name: audit
duration_s: {duration}
sim: {{approach_s: 0.5}}
human:
  path: [{{t_s: 0, position_m: [0, 0, 0]}}, {{t_s: 1, position_m: [1, 0, 0]}}]
uavs:
  - {{id: uav1, start_m: [-5, 0, 0.2]}}
  - {{id: uav2, start_m: [0, -5, 0.2]}}
"""


def _write(tmp_path: Path, text: str, name: str = "audit.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _base(tmp_path: Path, duration: float = 1.5, extra: str = "") -> Path:
    return _write(tmp_path, BASE.format(duration=duration) + extra)


def _simulate(scenario: Path, out: Path, *args: str) -> tuple[int, str, str]:
    result = runner.invoke(
        app, ["simulate", str(scenario), "--camera", "geometric", "--out", str(out), *args]
    )
    exc = result.exception
    if exc is not None and not isinstance(exc, SystemExit):  # an uncaught error: a traceback in a shell
        return result.exit_code, result.stdout, result.stderr + f"\nTraceback: {type(exc).__name__}: {exc}"
    return result.exit_code, result.stdout, result.stderr


def _assert_ran_or_rejected(scenario: Path, out: Path, *args: str) -> None:
    """validate and simulate agree: either both reject (exit 2, one line, no traceback), or the
    run finishes (exit 0/1) with a complete run directory."""
    v = runner.invoke(app, ["scenarios", "validate", str(scenario)])
    code, _, stderr = _simulate(scenario, out, *args)
    assert "Traceback" not in stderr, stderr[-2000:]
    if v.exit_code == 2:
        assert code == 2, (code, stderr)
        assert len(stderr.strip().splitlines()) == 1, stderr
        return
    assert v.exit_code == 0
    assert code in (0, 1), f"validate said ok, simulate exited {code}: {stderr.strip()[-500:]}"
    assert (out / "summary.json").is_file()
    assert (out / "run.mcap").is_file()


# --------------------------------------------------------------------------------------------
# Defect 1: documented-valid zero noise levels crash simulate with ZeroDivisionError (exit 1 and
# a traceback). docs/scenarios.md: "noise levels ... are not negative" -> 0 is valid.
# core/cost.py: f * f / pixel_sigma_px**2 and 1 / s_par**2.
# Fixed by rejecting them: camera.pixel_sigma_px > 0, depth_sigma_a_m and depth_sigma_b_per_m not
# both 0 (the observation model's covariance would be singular).
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "overrides",
    [
        ["camera.pixel_sigma_px=0"],
        ["camera.depth_sigma_a_m=0", "camera.depth_sigma_b_per_m=0"],
    ],
    ids=["pixel_sigma_0", "depth_sigma_0"],
)
def test_zero_camera_noise_is_rejected(tmp_path: Path, overrides: list[str]) -> None:
    """Zero camera noise is bad input: `scenarios validate` and `simulate` (the keys in the file,
    or given with --set) all exit 2 with one line naming the file, the field and why (a singular
    observation covariance). The audit first expected zero noise to run; the decision is to reject
    it, so this test expects exit 2."""
    # DEFECT: zero camera noise (valid) -> ZeroDivisionError traceback in core/cost.py, exit 1
    field = overrides[0].split("=")[0]
    camera = ", ".join(o.split("=")[0].split(".")[1] + ": " + o.split("=")[1] for o in overrides)
    in_file = _write(tmp_path, BASE.format(duration=1.5) + f"camera: {{{camera}}}\n", "zero_noise.yaml")
    v = runner.invoke(app, ["scenarios", "validate", str(in_file)])
    assert v.exit_code == 2, v.output
    assert f"scenario {in_file}: {field}: " in v.stderr and "singular" in v.stderr, v.stderr
    for path, args in ((in_file, []), (_base(tmp_path), [a for o in overrides for a in ("--set", o)])):
        code, _, stderr = _simulate(path, tmp_path / "run", *args)
        assert "Traceback" not in stderr, stderr[-2000:]
        assert code == 2, stderr
        lines = stderr.strip().splitlines()
        assert len(lines) == 1, stderr
        assert f"scenario {path}: {field}: " in lines[0] and "singular" in lines[0], lines[0]


# --------------------------------------------------------------------------------------------
# Defect 2: keys without bounds in scenario._BOUNDS: validate says ok, simulate crashes with a
# traceback (ZeroDivisionError) or exits 2 with a message that names no file.
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "override",
    [
        "tracker.replan_hz=0",  # ZeroDivisionError in core/tracker.py
        "fusion.process_step_s=0",  # ZeroDivisionError in core/fusion.py
        "uav_model.max_tilt_deg=0",  # InputError from core/so3.py after validate said ok
        "uav_model.max_tilt_deg=95",
        "uav_model.max_int_accel_mps2=-1",
        "tracker.max_yaw_accel_radps2=0",  # InputError from core/tracker.py
        "fusion.lost_pos_sigma_m=-1",
        "kalman.gate_floor_sigma_m=-1",
        "kalman.gate_timeout_s=-1",
        "detector.max_candidates=-3",
        "detector.max_candidates=0",
        "detector.same_object_m=-1",
        "controller.smoothness_scale_m=-5",
        "controller.standoff_smoothing_m=-1",
        "controller.safety_buffer_m=-0.1",
        "controller.los_margin_m=-0.2",
        "controller.los_trim_m=-1",
    ],
)
def test_unbounded_keys_are_validated(tmp_path: Path, override: str) -> None:
    # DEFECT: scenario._BOUNDS misses these keys; validate accepts what the stack rejects
    path = _base(tmp_path)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path, [override])
    assert err.value.field == override.split("=")[0]


# --------------------------------------------------------------------------------------------
# Defect 3: UAV start inside a walkway (the tower check ignores platform_overhang_m) or inside a
# distractor box validates, then the run starts in collision (negative clearance, collisions 1).
# --------------------------------------------------------------------------------------------


def test_start_inside_walkway_is_rejected(tmp_path: Path) -> None:
    # DEFECT: _check_uavs only tests the base footprint; the 6 m walkway reaches 2.0 m from the axis
    path = _write(
        tmp_path,
        "name: walkway_start\nduration_s: 1\n"
        "world: {tower: {position_m: [10, 0, 0], height_m: 12, platform_heights_m: [6.0]}}\n"
        "uavs: [{id: uav1, start_m: [11.9, 0, 6.0]}]\n",
    )
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert err.value.field == "uavs[0].start_m"


def test_start_inside_distractor_is_rejected(tmp_path: Path) -> None:
    # DEFECT: distractors are solid (they count in `collisions`) but starts are not checked against them
    path = _write(
        tmp_path,
        "name: distractor_start\nduration_s: 1\n"
        "world: {distractors: [{center_m: [-5, 0, 0.5], half_size_m: [1, 1, 1]}]}\n"
        "uavs: [{id: uav1, start_m: [-5, 0, 0.2]}]\n",
    )
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert err.value.field == "uavs[0].start_m"


# --------------------------------------------------------------------------------------------
# Defect 4: a thin tower (base_half_width_m < ~0.075 m) validates, then MuJoCo refuses the world:
# exit 2 naming `scenario <scenario>` instead of the file, and the half-made run directory
# (run.mcap, scenario.yaml) makes the next attempt fail with "already holds a run".
# --------------------------------------------------------------------------------------------


def test_thin_tower_validate_and_simulate_agree(tmp_path: Path) -> None:
    # DEFECT: sim/world.py _tower_xml degenerate braces; validation has no lower bound
    path = _write(
        tmp_path,
        "name: thin_tower\nduration_s: 0.5\n"
        "world: {tower: {height_m: 12, base_half_width_m: 0.05, top_half_width_m: 0.05}}\n"
        "uavs: [{id: uav1, start_m: [-4, 0, 0.2]}]\n",
    )
    out = tmp_path / "run"
    _assert_ran_or_rejected(path, out)
    code, _, stderr = _simulate(path, out)
    if code == 2:
        assert str(path) in stderr, stderr  # names the file, not `<scenario>`
        assert "already holds a run" not in stderr, stderr


# --------------------------------------------------------------------------------------------
# Defect 5: sim.physics_hz not an integer multiple of tracker.rate_hz: the physics clock runs
# away from the control clock (physics 50 Hz: MuJoCo time 2.0 s after a 1.0 s run; 150 Hz: 1.33 s).
# sim/loop.py phys_per_ctrl = max(1, round(physics_hz / rate_hz)) with timestep 1 / physics_hz.
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("physics_hz", [50, 150, 750])
def test_physics_clock_matches_control_clock(tmp_path: Path, physics_hz: int) -> None:
    # DEFECT: World timestep * steps per tick != control period
    from dvnfc_cli.sim.loop import SimOptions, Simulation

    path = _base(tmp_path, duration=1.0)
    try:
        sc = load_scenario(path, [f"sim.physics_hz={physics_hz}"])
    except ScenarioError:
        return  # rejecting a non-integer ratio is a fix too
    sim = Simulation(sc, SimOptions(camera="geometric"), [])
    try:
        sim.run()
        assert sim.world.data.time == pytest.approx(1.0, abs=0.02)
    finally:
        sim.close()


# --------------------------------------------------------------------------------------------
# Defect 6: a relative detector.profile path is resolved against the current directory, not the
# scenario file: the same file validates from its own directory and fails from anywhere else.
# --------------------------------------------------------------------------------------------


def test_relative_profile_path_is_relative_to_the_scenario(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # DEFECT: io/profiles.load_profile(Path(text)) from the CWD
    d = tmp_path / "scen"
    d.mkdir()
    (d / "red_vest.yaml").write_text("ranges:\n  - {h: [170, 8], s: [120, 255], v: [80, 255]}\n")
    path = _write(
        d,
        "name: profile_rel\nduration_s: 1\ndetector: {profile: red_vest.yaml}\n"
        "uavs: [{id: uav1, start_m: [-4, 0, 0.2]}]\n",
    )
    monkeypatch.chdir(tmp_path)
    load_scenario(path)  # raises ScenarioError today: "profile red_vest.yaml: no such file"


# --------------------------------------------------------------------------------------------
# Defect 7: camera.rate_hz above tracker.rate_hz validates but is silently capped at the control
# rate (500 Hz camera -> 100 frames per second).
# --------------------------------------------------------------------------------------------


def test_camera_rate_above_control_rate(tmp_path: Path) -> None:
    # DEFECT: sim/loop.py one camera tick per control tick at most; validation allows any rate
    path = _base(tmp_path, duration=1.0)
    try:
        load_scenario(path, ["camera.rate_hz=500"])
    except ScenarioError as err:
        assert err.field == "camera.rate_hz"
        return
    out = tmp_path / "run"
    code, _, stderr = _simulate(path, out, "--set", "camera.rate_hz=500")
    assert code in (0, 1), stderr
    from mcap.reader import make_reader

    with (out / "run.mcap").open("rb") as f:
        n = sum(1 for _ in make_reader(f).iter_messages(topics=["/uav1/camera/camera_info"]))
    assert n >= 450, f"{n} camera frames in 1 s at camera.rate_hz 500"


# --------------------------------------------------------------------------------------------
# Defect 8: ids/names that validate but cannot be written: a 300-character UAV id runs the whole
# simulation, then fails writing trajectories/<id>.tum (File name too long): exit 2, no summary.json.
# --------------------------------------------------------------------------------------------


def test_long_uav_id_validates_only_if_it_runs(tmp_path: Path) -> None:
    # DEFECT: no length limit on name / uavs[i].id (commands/simulate.py TumSink.write)
    path = _write(
        tmp_path,
        f"name: long_id\nduration_s: 0.2\nuavs: [{{id: {'u' * 300}, start_m: [-4, 0, 0.2]}}]\n",
    )
    _assert_ran_or_rejected(path, tmp_path / "run")


# --------------------------------------------------------------------------------------------
# Defect 9: visibility_any / visibility_all count any blob the detector found, including a
# distractor far from the worker: with the worker 60 m away (never visible, gt_visibility_any 0,
# every detection false) the run reports visibility_any 1.0 and passes visibility_any_min 0.99.
# --------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_visibility_does_not_count_false_detections(tmp_path: Path) -> None:
    # DEFECT: score/run_metrics.compute_metrics uses cam_detected regardless of the detection's error
    path = _write(
        tmp_path,
        "name: decoy\nduration_s: 1.5\n"
        "world: {distractors: [{center_m: [0, 0, 0.5], half_size_m: [0.3, 0.3, 0.5], color: orange}]}\n"
        "human: {path: [{t_s: 0, position_m: [0, 60, 0]}]}\n"
        "uavs: [{id: uav1, start_m: [-5, 0, 0.2], yaw_deg: 0}]\n"
        "expect: {visibility_any_min: 0.99}\n",
    )
    out = tmp_path / "run"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.run(
        [sys.executable, "-m", "dvnfc_cli.cli", "simulate", str(path), "--out", str(out)],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    summary = json.loads((out / "summary.json").read_text())
    m = summary["metrics"]
    assert m["gt_visibility_any"] == 0.0
    assert m["detections"] == m["false_detections"] > 0
    assert m["visibility_any"] <= m["gt_visibility_any"], m
    assert proc.returncode == 1, "the worker was never seen: visibility_any_min 0.99 must fail"


# --------------------------------------------------------------------------------------------
# Defect 10: Ctrl-C between the run directory's creation and the first tick (kernel loading and
# world building, ~20 s with a cold numba cache) either leaves run.mcap + scenario.yaml without
# summary.json, or is swallowed by llvmlite ("Exception ignored on calling ctypes callback
# function") so the run goes on to the end and exits 0 with "partial": false.
# commands/simulate.py simulate_scenario installs its SIGINT handler only after prepare_kernels()
# and Simulation(...).
# --------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_ctrl_c_during_startup_leaves_partial_summary(tmp_path: Path) -> None:
    # DEFECT: SIGINT before sim.run() -> no summary.json, or ignored during numba compilation
    path = _base(tmp_path, duration=30.0)
    out = tmp_path / "run"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba_cache")}
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "dvnfc_cli.cli",
            "simulate",
            str(path),
            "--camera",
            "geometric",
            "--out",
            str(out),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=env,
    )
    try:
        deadline = time.monotonic() + 60
        while not (out / "run.mcap").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(4.0)  # inside kernel loading with a cold cache
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err.decode()[-1000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["partial"] is True


@pytest.mark.parametrize("uid", ["human", "human_gt", "dvnfc", "tf", "uav1_human_est"])
def test_uav_ids_that_would_share_the_workers_topics_or_files_are_refused(tmp_path: Path, uid: str) -> None:
    """`human` put that UAV's true pose on /human/ground_truth/pose (score then read the worker
    as two tracks); `uav1_human_est` and `human_gt` clashed with trajectory files after the run."""
    path = _write(tmp_path, BASE.format(duration=1.0).replace("id: uav2", f"id: {uid}"))
    r = runner.invoke(app, ["scenarios", "validate", str(path)])
    assert r.exit_code == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "uavs[1].id" in lines[0] and "reserved" in lines[0], r.stderr


def test_a_start_on_the_ground_stands_the_uav_on_its_feet(tmp_path: Path) -> None:
    """z = 0 validates (the ground); the UAV starts standing on its feet, not sunk into the
    ground and thrown out of it by the contact (rms jerk 684 m/s^3 before)."""
    from dvnfc_cli.config import UAV_REST_HEIGHT_M
    from dvnfc_cli.sim.world import World

    path = _write(tmp_path, BASE.format(duration=1.0).replace("[-5, 0, 0.2]", "[-5, 0, 0.0]"))
    world = World(load_scenario(path))
    world.reset()
    assert world.uav_state("uav1").p_world_m == pytest.approx([-5.0, 0.0, UAV_REST_HEIGHT_M])
    world.step({}, n_steps=100)  # rotors off: it stays where it stands
    assert world.on_ground("uav1")
    assert world.uav_state("uav1").p_world_m[2] == pytest.approx(UAV_REST_HEIGHT_M, abs=2e-3)
    assert float(np.linalg.norm(world.uav_state("uav1").v_world_mps)) < 0.05


def test_without_a_detector_profile_the_detector_looks_for_the_uniforms_colour(tmp_path: Path) -> None:
    """`human: {uniform: blue}` alone: the rendered camera's detector looked for orange and never
    saw him (the geometric camera ignores colour, so only rendered runs showed it)."""
    blue = _write(tmp_path, BASE.format(duration=1.0) + "detector: {min_area_px: 30}\n").read_text()
    blue = blue.replace("human:\n", "human:\n  uniform: blue\n")
    path = _write(tmp_path, blue, "blue.yaml")
    sc = load_scenario(path)
    assert sc.human.uniform == "blue" and sc.detector.profile == "blue"
    assert load_scenario(path, ["detector.profile=orange"]).detector.profile == "orange"  # given: kept
    assert load_scenario(_base(tmp_path)).detector.profile == "orange"


def test_every_trajectory_file_is_written_even_without_poses(tmp_path: Path) -> None:
    """A run in which no UAV ever published an estimate (here: too short for one to fly within
    the cameras' 1 m range of the worker) left out `<uav>_human_est.tum`, which SPEC's run
    directory lists: now it is there, header only."""
    code, _o, err = _simulate(
        _base(tmp_path, duration=0.02), tmp_path / "run", "--set", "camera.max_depth_m=1"
    )
    assert code in (0, 1), err
    names = sorted(p.name for p in (tmp_path / "run" / "trajectories").iterdir())
    assert names == ["human_gt.tum", "uav1.tum", "uav1_human_est.tum", "uav2.tum", "uav2_human_est.tum"]
    est = (tmp_path / "run" / "trajectories" / "uav1_human_est.tum").read_text()
    assert est == "# t x y z qx qy qz qw\n"


def test_default_run_directories_of_the_same_second_do_not_collide(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from dvnfc_cli.commands.simulate import default_run_dir

    monkeypatch.chdir(tmp_path)
    first = default_run_dir("demo")
    first.mkdir(parents=True)
    second = default_run_dir("demo")
    if second.name.startswith(first.name):  # the same second (else a new stamp: no clash anyway)
        assert second == first.with_name(first.name + "-2")
    assert not second.exists() and second.parent == Path("runs")


@pytest.mark.parametrize(
    ("text", "value"),
    [("seed: 010", 10), ("seed: 0o10", 8), ("duration_s: 1e1", 10.0), ("duration_s: 90", 90.0)],
)
def test_numbers_read_as_yaml_1_2(tmp_path: Path, text: str, value: float) -> None:
    """`seed: 010` was eight (YAML 1.1 octal) and `duration_s: 1:30` ninety (base 60)."""
    key = text.split(":")[0]
    path = _write(tmp_path, BASE.format(duration=1.0).replace("duration_s: 1.0\n", "") + text + "\n")
    assert getattr(load_scenario(path), key) == value


def test_base_60_is_not_a_number(tmp_path: Path) -> None:
    path = _write(tmp_path, BASE.format(duration=1.0).replace("duration_s: 1.0", "duration_s: 1:30"))
    r = runner.invoke(app, ["scenarios", "validate", str(path)])
    assert r.exit_code == 2 and "duration_s" in r.stderr and "1:30" in r.stderr, r.stderr


@pytest.mark.parametrize(("written", "read"), [("Orange", "orange"), ("grey", "gray"), ("BLUE", "blue")])
def test_the_uniform_colour_reads_like_a_distractor_colour(tmp_path: Path, written: str, read: str) -> None:
    """`uniform: Orange` and `grey` were refused while a distractor's `color` took them."""
    text = BASE.format(duration=1.0).replace("human:\n", f"human:\n  uniform: {written}\n")
    sc = load_scenario(_write(tmp_path, text))
    assert sc.human.uniform == read and sc.detector.profile == read
