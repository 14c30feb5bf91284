"""The scenario corpus (scenarios/*.yaml): validity, coverage of issue 6, and (slow) each scenario
meeting its own `expect` block (and its golden, where one is recorded) in closed loop.

The slow closed-loop tests run in geometric mode (the corpus's golden mode), except the
distractor test: only the rendered camera sees distractors (the geometric camera projects the
worker alone), so it renders.
"""

from __future__ import annotations

import itertools
import json
import re
from pathlib import Path
from typing import Any

import pytest

from dvnfc_cli.commands.simulate import SimulateRequest, run_simulation
from dvnfc_cli.config import FaultKind, Scenario
from dvnfc_cli.scenario import load_scenario, packaged_scenario_dir

CORPUS_DIR = packaged_scenario_dir()
FILES = sorted(CORPUS_DIR.glob("*.yaml"))
GOLDEN_ROOT = Path(__file__).resolve().parents[1] / "golden"

# The expectation keys every corpus scenario must bound (issue 6: in view, no collision, apart,
# an estimate error bound per scenario).
REQUIRED_EXPECT = ("visibility_any_min", "collisions_max", "min_uav_separation_m_min", "human_rmse_m_max")


def _load(path: Path) -> Scenario:
    return load_scenario(path)


def _by_name() -> dict[str, Scenario]:
    return {sc.name: sc for sc in map(_load, FILES)}


def _run(name: str, out: Path, *overrides: str, camera: str = "geometric") -> dict[str, Any]:
    return run_simulation(
        SimulateRequest(
            scenario=str(CORPUS_DIR / f"{name}.yaml"),
            out_dir=out,
            camera=camera,
            images="none",
            overrides=overrides,
            force=True,
        )
    )


# -- fast: the files -----------------------------------------------------------------------------


def test_corpus_has_at_least_twelve_scenarios() -> None:
    assert len(FILES) >= 12, [f.name for f in FILES]
    assert (CORPUS_DIR / "tower_inspection.yaml").is_file()


@pytest.mark.parametrize("path", FILES, ids=[f.stem for f in FILES])
def test_every_file_validates_with_an_expect_block(path: Path) -> None:
    sc = _load(path)
    assert sc.name == path.stem  # `dvnfc simulate NAME` finds the file by its name
    assert re.fullmatch(r"[a-z0-9_]+", sc.name)
    assert sc.description.strip()
    missing = [k for k in REQUIRED_EXPECT if k not in sc.expect]
    assert not missing, f"{path.name}: expect lacks {missing}"
    assert sc.expect["collisions_max"] == 0
    assert sc.expect["min_uav_separation_m_min"] >= 1.0
    assert sc.expect["visibility_any_min"] >= 0.95


def test_names_are_unique() -> None:
    names = [_load(f).name for f in FILES]
    assert len(names) == len(set(names))


def test_short_enough_for_the_golden_budget() -> None:
    """Every scenario but the paper's 130 s one runs at most 60 s of simulated time."""
    long = {
        n: sc.duration_s for n, sc in _by_name().items() if n != "tower_inspection" and sc.duration_s > 60
    }
    assert not long


def test_corpus_covers_issue_6() -> None:
    by = _by_name()
    scs = list(by.values())

    def faults(kind: FaultKind) -> list[tuple[str, Any]]:
        return [(sc.name, f) for sc in scs for f in sc.faults if f.kind is kind]

    # a camera dropout on one UAV
    assert any(f.uav is not None for _, f in faults(FaultKind.CAMERA_DROPOUT))
    # communication loss for 10 s
    assert any(f.to_s - f.from_s >= 10.0 for _, f in faults(FaultKind.COMM_LOSS))
    # 100 ms latency with 20 % drops
    assert any(
        sc.fusion.comm_latency_s == pytest.approx(0.1) and sc.fusion.comm_drop_prob == 0.2 for sc in scs
    )
    # one UAV failing mid-run
    assert any(0 < f.at_s < by[n].duration_s for n, f in faults(FaultKind.UAV_FAILURE))
    # odometry noise above the default
    assert any(f.sigma_m > by[n].sim.odom_sigma_m for n, f in faults(FaultKind.ODOM_NOISE))
    # teams of two and of four
    assert {2, 3, 4} <= {len(sc.uavs) for sc in scs}
    # blue and gray uniforms with matching detector profiles; no grey steel in gray's scenes
    for colour in ("blue", "gray"):
        matching = [sc for sc in scs if sc.human.uniform == colour]
        assert matching and all(sc.detector.profile == colour for sc in matching)
    assert all(sc.world.tower is None for sc in scs if sc.detector.profile == "gray")
    # orange distractors near the path
    assert any(d.color == "orange" for sc in scs for d in sc.world.distractors)

    # a fast walk: some keyframe segment at >= 1.5 m/s
    def top_speed(sc: Scenario) -> float:
        p = sc.human.path
        return max(
            (
                sum((b - a) ** 2 for a, b in zip(k0.position_m, k1.position_m, strict=True)) ** 0.5
                / (k1.t_s - k0.t_s)
                for k0, k1 in itertools.pairwise(p)
            ),
            default=0.0,
        )

    assert any(top_speed(sc) >= 1.5 - 1e-9 for sc in scs)
    # climbing only: the worker's feet leave the ground and he never walks horizontally far
    climb = by["climb_only"]
    xs = [k.position_m for k in climb.human.path]
    assert max(z for _, _, z in xs) >= 6.0
    assert max(abs(x - xs[0][0]) + abs(y - xs[0][1]) for x, y, _ in xs) < 1.0
    # the comparison needs scenarios with the tower or an obstacle
    assert sum(sc.world.tower is not None or bool(sc.world.obstacles) for sc in scs) >= 8


# -- slow: closed loop ---------------------------------------------------------------------------


def _has_golden(name: str) -> bool:
    from dvnfc_cli.score.golden import is_golden_dir

    return is_golden_dir(GOLDEN_ROOT / name)


WITH_GOLDEN = [f for f in FILES if _has_golden(f.stem)]
WITHOUT_GOLDEN = [f for f in FILES if not _has_golden(f.stem)]


@pytest.mark.parametrize("path", WITH_GOLDEN, ids=[f.stem for f in WITH_GOLDEN])
def test_golden_run_meets_the_scenario_expect(path: Path) -> None:
    """A recorded golden is a run of the scenario: its metrics must meet the scenario's `expect`.

    Together with tests/test_golden_corpus.py (the scenario re-run matches its golden within the
    golden's tolerances) this checks that the corpus meets its own expectations without running
    every scenario twice in CI; scenarios without a golden are run below."""
    from dvnfc_cli.score.golden import load_golden
    from dvnfc_cli.score.run_metrics import check_expectations

    golden = load_golden(GOLDEN_ROOT / path.stem)
    assert golden.provenance.get("camera") == "geometric"
    sc = _load(path)
    assert golden.provenance.get("seed") == sc.seed
    assert golden.provenance.get("duration_s") == pytest.approx(sc.duration_s)
    assert check_expectations(golden.metrics, sc.expect) == []


@pytest.mark.slow
@pytest.mark.parametrize("path", WITHOUT_GOLDEN, ids=[f.stem for f in WITHOUT_GOLDEN])
def test_scenario_without_golden_meets_its_expect(path: Path, tmp_path: Path) -> None:
    """Geometric camera (the corpus's golden mode)."""
    summary = _run(path.stem, tmp_path / "run")
    assert summary["pass"], summary["failures"]


def _ros2_messages(mcap_path: Path, topic: str) -> list[tuple[int, Any]]:
    """(log time ns, decoded message) of one topic, read with the mcap library."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with mcap_path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(m.log_time, msg) for _, _, m, msg in reader.iter_decoded_messages(topics=[topic])]


def _events(mcap_path: Path) -> list[dict[str, Any]]:
    return [json.loads(msg.data) for _, msg in _ros2_messages(mcap_path, "/dvnfc/events")]


def _camera_ticks(mcap_path: Path) -> list[tuple[float, dict[str, Any]]]:
    return [(t * 1e-9, json.loads(msg.data)) for t, msg in _ros2_messages(mcap_path, "/dvnfc/camera_tick")]


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["hold", "land"])
def test_one_uav_failed_the_rest_keep_him_in_view(mode: str, tmp_path: Path) -> None:
    sc = _by_name()["uav_failure"]
    fault = next(f for f in sc.faults if f.kind is FaultKind.UAV_FAILURE)
    summary = _run("uav_failure", tmp_path / "run", f"faults[0].mode={mode}")
    m = summary["metrics"]
    assert m["visibility_any"] >= 0.95
    assert m["collisions"] == 0
    assert m["min_uav_separation_m"] >= 1.0
    # the log says who failed, when and how; the failed camera stops ticking at the failure
    log = tmp_path / "run" / "run.mcap"
    ev = [e for e in _events(log) if e["kind"] == "uav_failure"]
    assert len(ev) == 1 and ev[0]["uav"] == fault.uav and ev[0]["mode"] == mode
    assert ev[0]["t_ns"] * 1e-9 == pytest.approx(fault.at_s, abs=0.011)
    ticks = [t for t, d in _camera_ticks(log) if d["uav"] == fault.uav]
    assert ticks and max(ticks) < fault.at_s
    # the others go on to the end
    others = {d["uav"] for t, d in _camera_ticks(log) if t > fault.at_s + 1.0}
    assert others == {u.id for u in sc.uavs} - {fault.uav}


@pytest.mark.slow
def test_camera_dropout_and_comm_loss_are_in_the_log(tmp_path: Path) -> None:
    """The dropped window is visible tick by tick, and cut links are counted."""
    sc = _by_name()["camera_dropout"]
    f = sc.faults[0]
    summary = _run("camera_dropout", tmp_path / "cam", "duration_s=26")
    log = tmp_path / "cam" / "run.mcap"
    edges = [(e["edge"], e["uav"], e["t_ns"] * 1e-9) for e in _events(log) if e["kind"] == "camera_dropout"]
    assert [(a, b) for a, b, _ in edges] == [("start", f.uav), ("end", f.uav)]
    assert edges[0][2] == pytest.approx(f.from_s, abs=0.011) and edges[1][2] == pytest.approx(
        f.to_s, abs=0.011
    )
    mine = [(t, d) for t, d in _camera_ticks(log) if d["uav"] == f.uav]
    inside = [d for t, d in mine if f.from_s + 0.05 < t < f.to_s - 0.05]
    assert inside and all(d["dropped"] and not d["detected"] for d in inside)
    assert not any(d["dropped"] for t, d in mine if t < f.from_s - 0.05 or t > f.to_s + 0.05)
    assert summary["metrics"]["visibility_any"] >= sc.expect["visibility_any_min"]

    summary = _run("comm_loss", tmp_path / "comm", "duration_s=26")
    comms = summary["counters"]["comms"]
    f = _by_name()["comm_loss"].faults[0]
    n = len(_by_name()["comm_loss"].uavs)
    # every link of every broadcast in the window is cut: 30 Hz x 10 s x n (n - 1) links
    expected = round((f.to_s - f.from_s) * 30.0) * n * (n - 1)
    assert comms["dropped_link"] == pytest.approx(expected, rel=0.02)
    assert comms["dropped_random"] == 0


def _ticks_in_view(run_dir: Path, sc: Scenario) -> dict[str, float]:
    """Per UAV, the fraction of its 10 Hz samples (after take-off) with a distractor's centre in
    its image, from the run's true trajectories."""
    import numpy as np

    from dvnfc_cli.core.geometry import quat_to_rot
    from dvnfc_cli.sim.world import World

    world = World(sc)
    K = world.intrinsics
    centres = np.array([d.center_m for d in sc.world.distractors])
    out = {}
    for u in sc.uavs:
        traj = np.loadtxt(run_dir / "trajectories" / f"{u.id}.tum")
        R_bc, p_bc = world.camera_mount(u.id)
        rows = traj[(traj[:, 0] >= sc.sim.approach_s)][::10]
        seen = 0
        for row in rows:
            R_wb = quat_to_rot(row[4:8])
            q = (centres - (row[1:4] + R_wb @ p_bc)) @ (R_wb @ R_bc)  # camera frame, one row each
            front = q[:, 2] > 0.05
            uv = np.stack([K.fx_px * q[:, 0] / q[:, 2] + K.cx_px, K.fy_px * q[:, 1] / q[:, 2] + K.cy_px], 1)
            inside = (
                front & (uv[:, 0] >= 0) & (uv[:, 0] < K.width_px) & (uv[:, 1] >= 0) & (uv[:, 1] < K.height_px)
            )
            seen += bool(inside.any())
        out[u.id] = seen / max(len(rows), 1)
    return out


@pytest.mark.slow
def test_distractors_in_view_false_detections_reported_estimate_within_bound(tmp_path: Path) -> None:
    """Rendered (only the rendered camera sees the orange cones and tarp)."""
    sc = _by_name()["orange_distractors"]
    summary = _run("orange_distractors", tmp_path / "run", camera="rendered")
    m = summary["metrics"]
    # the distractors are in view: every UAV has one in its image for a good part of the run
    in_view = _ticks_in_view(tmp_path / "run", sc)
    assert min(in_view.values()) >= 0.5, in_view
    assert isinstance(m["false_detections"], int) and m["false_detections"] >= 0
    assert m["human_rmse_m"] <= sc.expect["human_rmse_m_max"]
    assert m["visibility_any"] >= sc.expect["visibility_any_min"]
    assert summary["pass"], summary["failures"]


@pytest.mark.slow
def test_distractors_near_the_path_need_the_association_step(tmp_path: Path) -> None:
    """Cones 1.5 m from his path: a UAV on that side sees them larger than the worker. With the
    paper's rule (largest blob, no gate) the cones win and the estimate leaves its bound; the
    nearest-to-prediction choice with the innovation gate keeps the worker."""
    bound = _by_name()["orange_distractors"].expect["human_rmse_m_max"]
    sets = [f"world.distractors[{i}].center_m[1]=1.5" for i in range(3)]
    largest = _run(
        "orange_distractors",
        tmp_path / "largest",
        *sets,
        "detector.max_candidates=1",
        "kalman.gate_nis=1e12",
        camera="rendered",
    )
    assert largest["metrics"]["false_detections"] > 0
    assert largest["metrics"]["human_rmse_m"] > bound
    summary = _run("orange_distractors", tmp_path / "run", *sets, camera="rendered")
    m = summary["metrics"]
    assert m["false_detections"] < largest["metrics"]["false_detections"]
    assert m["human_rmse_m"] <= bound
    assert m["visibility_any"] >= 0.95


def test_odom_noise_window_switches_the_level_on_and_off(tmp_path: Path) -> None:
    """`odom_noise` with from_s / to_s: the reported covariance and the injected error follow the
    window on that UAV only, and the window's edges are in the log."""
    sets = ["duration_s=14", "faults=[{kind: odom_noise, uav: uav1, sigma_m: 0.6, from_s: 3.0, to_s: 9.0}]"]
    _run("tower_inspection", tmp_path / "run", *sets)
    log = tmp_path / "run" / "run.mcap"
    edges = [(e["edge"], e["uav"], e["t_ns"] * 1e-9) for e in _events(log) if e["kind"] == "odom_noise"]
    assert [(a, b) for a, b, _ in edges] == [("start", "uav1"), ("end", "uav1")]
    # per UAV: (t_s, reported position sigma, x) of every /K/odom message
    sigma = {
        uav: [
            (t * 1e-9, float(m.pose.covariance[0]) ** 0.5, float(m.pose.pose.position.x))
            for t, m in _ros2_messages(log, f"/{uav}/odom")
        ]
        for uav in ("uav1", "uav2")
    }
    truth_x = {t * 1e-9: float(m.pose.position.x) for t, m in _ros2_messages(log, "/uav1/ground_truth/pose")}
    inside = [s for t, s, _ in sigma["uav1"] if 3.05 < t < 8.95]
    outside = [s for t, s, _ in sigma["uav1"] if t < 2.95 or t > 9.05]
    assert inside and all(s == pytest.approx(0.6) for s in inside)
    assert outside and all(s == pytest.approx(0.02) for s in outside)
    assert all(s == pytest.approx(0.02) for _, s, _ in sigma["uav2"])  # the other UAV untouched
    # the injected error itself grows in the window (Gauss-Markov, 2 s correlation time)
    err = {t: abs(x - truth_x[t]) for t, _, x in sigma["uav1"] if t in truth_x}
    late_inside = max(e for t, e in err.items() if 6.0 < t < 9.0)
    before = max(e for t, e in err.items() if t < 3.0)
    assert late_inside > 5 * before
