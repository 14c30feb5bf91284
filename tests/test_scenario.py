"""Scenario files: loading, strict validation with field paths, overrides, round trip, docs."""

from __future__ import annotations

import copy
import itertools
import math
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from dvnfc_cli import scenario as scn
from dvnfc_cli.cli import app
from dvnfc_cli.commands.scenarios import (
    format_corpus,
    list_corpus,
    validate_files,
    validation_to_json,
)
from dvnfc_cli.config import (
    BoxConfig,
    CameraConfig,
    ControllerConfig,
    DetectorConfig,
    DistractorConfig,
    FaultConfig,
    FaultKind,
    FusionConfig,
    HumanConfig,
    KalmanConfig,
    Keyframe,
    Scenario,
    SimConfig,
    TowerConfig,
    TrackerConfig,
    UavModelConfig,
    UavSpec,
    Variant,
    WorldConfig,
)
from dvnfc_cli.errors import InputError, ScenarioError
from dvnfc_cli.scenario import (
    default_scenario_path,
    dump_scenario_yaml,
    list_scenarios,
    load_scenario,
    render_scenario_docs,
    resolve_scenario,
    scenario_from_dict,
    scenario_key_table,
    scenario_to_dict,
)

BASE: dict[str, Any] = {
    "name": "base",
    "duration_s": 60.0,
    "world": {
        "tower": {"position_m": [10.0, 0.0, 0.0]},
        "obstacles": [{"center_m": [0, 10, 1], "half_size_m": [1, 1, 1]}],
    },
    "human": {
        "path": [
            {"t_s": 0.0, "position_m": [0, 0, 0]},
            {"t_s": 10.0, "position_m": [0, 0, 0]},
            {"t_s": 58.0, "position_m": [8, 0, 0]},
            {"t_s": 59.0, "position_m": [8, 0, 1]},
        ]
    },
    "uavs": [
        {"id": "uav1", "start_m": [-4.0, -3.0, 0.2]},
        {"id": "uav2", "start_m": [-6.0, 4.0, 0.2]},
        {"id": "uav3", "start_m": [3.0, 7.0, 0.2]},
    ],
    "faults": [{"kind": "camera_dropout", "uav": "uav2", "from_s": 30.0, "to_s": 40.0}],
    "expect": {"visibility_any_min": 0.99, "collisions_max": 0},
}


def _write(tmp_path: Path, data: Any, name: str = "s.yaml") -> Path:
    path = tmp_path / name
    path.write_text(
        data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False), encoding="utf-8"
    )
    return path


def _edit(fn: Callable[[dict[str, Any]], None]) -> dict[str, Any]:
    data = copy.deepcopy(BASE)
    fn(data)
    return data


def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    """Set a dotted/indexed path in raw data (test helper, independent of the code under test)."""

    def apply(data: dict[str, Any]) -> None:
        node: Any = data
        parts = path.replace("[", ".").replace("]", "").split(".")
        for p in parts[:-1]:
            node = node[int(p)] if p.isdigit() else node.setdefault(p, {})
        last = parts[-1]
        if last.isdigit():
            node[int(last)] = value
        else:
            node[last] = value

    return apply


def _delete(path: str, key: str) -> Callable[[dict[str, Any]], None]:
    def apply(data: dict[str, Any]) -> None:
        node: Any = data
        for p in path.replace("[", ".").replace("]", "").split("."):
            if p:
                node = node[int(p)] if p.isdigit() else node[p]
        del node[key]

    return apply


# ---------------------------------------------------------------------------------------------
# The default scenario
# ---------------------------------------------------------------------------------------------


def _feet_at(path: tuple[Keyframe, ...], t: float) -> tuple[float, float, float]:
    if t <= path[0].t_s:
        return path[0].position_m
    for a, b in itertools.pairwise(path):
        if t <= b.t_s:
            w = (t - a.t_s) / (b.t_s - a.t_s)
            return tuple(pa + w * (pb - pa) for pa, pb in zip(a.position_m, b.position_m, strict=True))  # type: ignore[return-value]
    return path[-1].position_m


def test_default_scenario_loads_and_follows_the_paper() -> None:
    sc = load_scenario(default_scenario_path())
    assert sc.name == "tower_inspection"
    assert sc.duration_s == 130.0 and sc.seed == 0
    tower = sc.world.tower
    assert tower is not None
    assert (
        tower.position_m == (10.0, 0.0, 0.0) and tower.height_m == 12.0 and tower.platform_heights_m == (6.0,)
    )
    path = sc.human.path
    assert sc.human.uniform == "orange"
    # stands until 10 s, climbing from 59 s, on the walkway at 79 s, back on the ground at the start by 130 s
    assert path[0].position_m == path[1].position_m == (0.0, 0.0, 0.0) and path[1].t_s == 10.0
    z_at = {kf.t_s: kf.position_m[2] for kf in path}
    assert z_at[59.0] == 0.0 and z_at[79.0] == pytest.approx(6.0) and z_at[90.0] == pytest.approx(6.0)
    assert z_at[108.0] == pytest.approx(6.0) and z_at[120.0] == 0.0
    assert path[-1].t_s == 130.0 and path[-1].position_m == (0.0, 0.0, 0.0)
    sideways = math.dist(_feet_at(path, 79.5), _feet_at(path, 90.0))
    assert 1.5 <= sideways <= 2.5

    hw0, hw1, h = tower.base_half_width_m, tower.top_half_width_m, tower.height_m
    cx, cy, _ = tower.position_m
    prev = _feet_at(path, 0.0)
    for k in range(1, 1301):
        t = k * 0.1
        x, y, z = _feet_at(path, t)
        assert math.dist((x, y, z), prev) / 0.1 < 1.5, f"faster than a walk at t={t}"
        prev = (x, y, z)
        half = hw0 + (hw1 - hw0) * min(max(z, 0.0), h) / h
        assert max(abs(x - cx), abs(y - cy)) > half + 0.3, f"feet inside the tower at t={t}"
        if z >= 5.99:  # on the walkway: between the face and the walkway's outer edge
            assert half < max(abs(x - cx), abs(y - cy)) < half + tower.platform_overhang_m
    # three UAVs on the ground away from him; only uav1 looks at him at first
    hfov_half = math.degrees(math.atan(math.tan(math.radians(sc.camera.vfov_deg / 2)) * 4 / 3))
    facing = []
    for uav in sc.uavs:
        assert uav.start_m[2] == pytest.approx(0.2)
        assert math.dist(uav.start_m[:2], (0.0, 0.0)) >= 4.0
        bearing = math.degrees(math.atan2(-uav.start_m[1], -uav.start_m[0]))
        assert uav.yaw_deg is not None
        off = abs((bearing - uav.yaw_deg + 180.0) % 360.0 - 180.0)
        facing.append(off < hfov_half)
    assert [u.id for u in sc.uavs] == ["uav1", "uav2", "uav3"] and facing == [True, False, False]
    assert sc.expect == {
        "visibility_any_min": 0.99,
        "collisions_max": 0.0,
        "min_obstacle_clearance_m_min": 0.5,
        "min_uav_separation_m_min": 1.0,
        "min_human_distance_m_min": 2.0,
        "settling_time_s_max": 6.0,
        "human_rmse_m_max": 0.35,
    }


def test_base_loads_with_numbers_normalised(tmp_path: Path) -> None:
    text = yaml.safe_dump(_edit(_set("duration_s", 100))) + "controller: {delta_min: 1e-6, lambda2: 5e-16}\n"
    sc = load_scenario(_write(tmp_path, text))
    assert isinstance(sc.duration_s, float) and sc.duration_s == 100.0
    assert sc.controller.delta_min == 1e-6 and sc.controller.lambda2 == 5e-16
    assert sc.expect["collisions_max"] == 0.0 and isinstance(sc.expect["collisions_max"], float)
    assert sc.faults == (FaultConfig(FaultKind.CAMERA_DROPOUT, uav="uav2", from_s=30.0, to_s=40.0),)
    assert sc.controller.standoff_m == ControllerConfig().standoff_m  # defaults come from config.py


# ---------------------------------------------------------------------------------------------
# Errors: one line, the exact field path
# ---------------------------------------------------------------------------------------------

ERROR_CASES: list[tuple[str, Any, str, str]] = [
    (
        "typo key",
        _edit(_set("controller", {"standof_m": 5.0})),
        "controller.standof_m",
        "unknown key 'standof_m' (did you mean 'standoff_m'?)",
    ),
    ("typo top key", _edit(_set("duraton_s", 5.0)), "duraton_s", "did you mean 'duration_s'?"),
    (
        "typo nested list key",
        _edit(_set("uavs[1].strt_m", [0, 0, 0])),
        "uavs[1].strt_m",
        "did you mean 'start_m'?",
    ),
    (
        "wrong type str for int",
        _edit(_set("camera.width_px", "big")),
        "camera.width_px",
        "expected an integer, got string 'big'",
    ),
    ("float for int", _edit(_set("seed", 1.5)), "seed", "expected an integer, got 1.5"),
    (
        "bool for float",
        _edit(_set("controller.lambda1", True)),
        "controller.lambda1",
        "expected a number, got true",
    ),
    (
        "bool for int",
        _edit(_set("controller.window", False)),
        "controller.window",
        "expected an integer, got false",
    ),
    ("int for bool", _edit(_set("fusion.enabled", 1)), "fusion.enabled", "expected true or false, got 1"),
    ("string for str list", _edit(_set("uavs", "uav1")), "uavs", "expected a list"),
    ("mapping expected", _edit(_set("camera", [1, 2])), "camera", "expected a mapping, got a list"),
    (
        "NaN",
        yaml.safe_dump(_edit(_delete("", "duration_s"))) + "duration_s: .nan\n",
        "duration_s",
        "must be a finite number, got nan",
    ),
    (
        "inf in a vector",
        yaml.safe_dump(_edit(_delete("", "uavs"))) + "uavs: [{id: uav1, start_m: [0.0, -.inf, 0.2]}]\n",
        "uavs[0].start_m[1]",
        "must be a finite number",
    ),
    (
        "vector length",
        _edit(_set("uavs[0].start_m", [1.0, 2.0])),
        "uavs[0].start_m",
        "expected a list of 3 numbers [x, y, z], got 2 values",
    ),
    (
        "vector element",
        _edit(_set("uavs[2].start_m", [1.0, "a", 0.0])),
        "uavs[2].start_m[1]",
        "expected a number",
    ),
    (
        "bad enum",
        _edit(_set("controller.variant", "fast")),
        "controller.variant",
        "string 'fast' is not one of: dvnfc, paper, rigid",
    ),
    (
        "bad fault kind",
        _edit(_set("faults[0].kind", "explosion")),
        "faults[0].kind",
        "is not one of: camera_dropout, comm_loss, uav_failure, odom_noise",
    ),
    ("missing required", _edit(_delete("", "uavs")), "uavs", "missing required key"),
    (
        "missing required nested",
        _edit(_delete("human.path[2]", "t_s")),
        "human.path[2].t_s",
        "missing required key",
    ),
    (
        "keyframe time not increasing",
        _edit(_set("human.path[3].t_s", 58.0)),
        "human.path[3].t_s",
        "must be greater than 58.0",
    ),
    (
        "keyframe time decreasing",
        _edit(_set("human.path[2].t_s", 5)),
        "human.path[2].t_s",
        "must be greater than 10.0",
    ),
    (
        "worker faster than a sprint (a typo in t_s)",
        _edit(_set("human.path[2].t_s", 10.6)),
        "human.path[2]",
        "8 m in 0.6 s from the keyframe before is 13.3 m/s; a worker moves at most 8 m/s",
    ),
    ("first keyframe negative", _edit(_set("human.path[0].t_s", -1.0)), "human.path[0].t_s", "must be >= 0"),
    (
        "feet below ground",
        _edit(_set("human.path[1].position_m", [0, 0, -1])),
        "human.path[1].position_m",
        "z must be",
    ),
    ("empty path", _edit(_set("human.path", [])), "human.path", "at least one keyframe"),
    (
        "bad uniform",
        _edit(_set("human.uniform", "green")),
        "human.uniform",
        "is not one of: orange, blue, gray",
    ),
    (
        "UAV inside tower",
        _edit(_set("uavs[1].start_m", [10.0, 0.5, 0.2])),
        "uavs[1].start_m",
        "inside the tower",
    ),
    (
        # the slab of core.obstacles between z = 2 and 4 m reaches 1.333 m from the axis (x = 8.667):
        # 0.267 m from it, less than the collision radius 0.35 m
        "UAV touching tower",
        _edit(_set("uavs[2].start_m", [8.4, 0.0, 3.0])),
        "uavs[2].start_m",
        "inside the tower",
    ),
    (
        "UAV inside obstacle",
        _edit(_set("uavs[0].start_m", [0.5, 10.5, 0.2])),
        "uavs[0].start_m",
        "inside world.obstacles[0]",
    ),
    ("UAV below ground", _edit(_set("uavs[0].start_m", [0, -5, -0.1])), "uavs[0].start_m", "z must be >= 0"),
    (
        # his axis from the feet at the origin up 1.8 m; 0.35 m collision radius + 0.3 m half width
        "UAV starting in the worker",
        _edit(_set("uavs[1].start_m", [0.5, 0.3, 1.5])),
        "uavs[1].start_m",
        "within 0.65 m of the worker where he starts (human.path[0]",
    ),
    (
        "worker walking through an obstacle",
        _edit(_set("human.path[2].position_m", [0, 12, 0])),
        "human.path[2].position_m",
        "the way from human.path[1] to here runs through world.obstacles[0]",
    ),
    (
        "worker starting in an obstacle",
        _edit(_set("human.path[0].position_m", [0.5, 10, 0])),
        "human.path[0].position_m",
        "his start is in world.obstacles[0]",
    ),
    (
        "UAVs on top of each other",
        _edit(_set("uavs[2].start_m", [-4.0, -3.2, 0.2])),
        "uavs[2].start_m",
        "of uavs[0].start_m",
    ),
    ("duplicate UAV id", _edit(_set("uavs[2].id", "uav1")), "uavs[2].id", "duplicate UAV id 'uav1'"),
    ("bad UAV id", _edit(_set("uavs[0].id", "UAV-1")), "uavs[0].id", "must match [a-z0-9_]+"),
    ("bad name", _edit(_set("name", "Tower-1")), "name", "must match [a-z0-9_]+"),
    ("duration zero", _edit(_set("duration_s", 0)), "duration_s", "must be > 0, got 0.0"),
    ("rate zero", _edit(_set("camera.rate_hz", 0.0)), "camera.rate_hz", "must be > 0"),
    ("comm rate negative", _edit(_set("fusion.comm_rate_hz", -30.0)), "fusion.comm_rate_hz", "must be > 0"),
    ("camera size", _edit(_set("camera.height_px", 0)), "camera.height_px", "must be >= 16"),
    ("1x1 camera", _edit(_set("camera.width_px", 1)), "camera.width_px", "must be >= 16, got 1"),
    ("drop prob", _edit(_set("fusion.comm_drop_prob", 1.5)), "fusion.comm_drop_prob", "must be in [0, 1]"),
    ("window", _edit(_set("controller.window", 0)), "controller.window", "must be >= 1"),
    ("keep", _edit(_set("controller.keep", 22)), "controller.keep", "0 <= keep < window (22)"),
    ("imax", _edit(_set("controller.imax_stopped", 0)), "controller.imax_stopped", "must be >= 1"),
    ("eta", _edit(_set("controller.eta_minus", 1.5)), "controller.eta_minus", "must be in (0, 1)"),
    (
        "inertia element",
        _edit(_set("uav_model.inertia_kgm2", [0.02, 0.0, 0.03])),
        "uav_model.inertia_kgm2[1]",
        "must be > 0",
    ),
    ("cannot lift", _edit(_set("uav_model.mass_kg", 10.0)), "uav_model.max_rotor_thrust_n", "cannot lift"),
    (
        "tower taper",
        _edit(_set("world.tower.top_half_width_m", 2.0)),
        "world.tower.top_half_width_m",
        "tapers",
    ),
    (
        "platform above tower",
        _edit(_set("world.tower.platform_heights_m", [6.0, 13.0])),
        "world.tower.platform_heights_m[1]",
        "must be in (0, height_m",
    ),
    (
        "tower typo",
        _edit(_set("world.tower.heigth_m", 5.0)),
        "world.tower.heigth_m",
        "did you mean 'height_m'?",
    ),
    (
        "obstacle size",
        _edit(_set("world.obstacles[0].half_size_m", [1, 0, 1])),
        "world.obstacles[0].half_size_m[1]",
        "must be > 0",
    ),
    ("unknown fault uav", _edit(_set("faults[0].uav", "uav9")), "faults[0].uav", "unknown UAV 'uav9'"),
    (
        "fault missing uav",
        _edit(_delete("faults[0]", "uav")),
        "faults[0].uav",
        "required for a camera_dropout fault",
    ),
    ("fault missing to_s", _edit(_delete("faults[0]", "to_s")), "faults[0].to_s", "required"),
    (
        "fault interval",
        _edit(_set("faults[0].to_s", 30.0)),
        "faults[0].to_s",
        "must be greater than from_s (30.0)",
    ),
    (
        "fault foreign field",
        _edit(_set("faults[0].at_s", 35.0)),
        "faults[0].at_s",
        "not used by a camera_dropout",
    ),
    (
        "comm_loss interval",
        _edit(_set("faults", [{"kind": "comm_loss", "from_s": 60.0, "to_s": 50.0}])),
        "faults[0].to_s",
        "must be greater than from_s",
    ),
    (
        "uav_failure without at_s",
        _edit(_set("faults", [{"kind": "uav_failure", "uav": "uav3"}])),
        "faults[0].at_s",
        "required for a uav_failure fault",
    ),
    (
        "uav_failure without uav",
        _edit(_set("faults", [{"kind": "uav_failure", "at_s": 70.0}])),
        "faults[0].uav",
        "required",
    ),
    (
        "uav_failure mode",
        _edit(_set("faults", [{"kind": "uav_failure", "uav": "uav3", "at_s": 7, "mode": "crash"}])),
        "faults[0].mode",
        "is not one of: hold, land",
    ),
    (
        "odom noise sigma",
        _edit(_set("faults", [{"kind": "odom_noise", "sigma_m": -0.1}])),
        "faults[0].sigma_m",
        "must be >= 0",
    ),
    ("odom noise no sigma", _edit(_set("faults", [{"kind": "odom_noise"}])), "faults[0].sigma_m", "required"),
    ("expect suffix", _edit(_set("expect.collisions", 0)), "expect.collisions", "must end in _min or _max"),
    (
        "expect unknown metric",
        _edit(_set("expect.visibilty_any_min", 0.9)),
        "expect.visibilty_any_min",
        "unknown metric 'visibilty_any' (did you mean 'visibility_any_min'?)",
    ),
    (
        "expect value type",
        _edit(_set("expect.collisions_max", "zero")),
        "expect.collisions_max",
        "expected a number",
    ),
    (
        "detector profile file missing",
        _edit(_set("detector", {"profile": "no_such_profile.yaml"})),
        "detector.profile",
        "no such file",
    ),
    (
        "detector profile unknown",
        _edit(_set("detector", {"profile": "purple"})),
        "detector.profile",
        "unknown",
    ),
    (
        "distractor colour",
        _edit(
            _set(
                "world.distractors",
                [{"center_m": [3, 3, 0.5], "half_size_m": [0.3, 0.3, 0.5], "color": "uv"}],
            )
        ),
        "world.distractors[0].color",
        "unknown colour 'uv'",
    ),
    (
        "distractor hex colour",
        _edit(
            _set(
                "world.distractors",
                [{"center_m": [3, 3, 0.5], "half_size_m": [0.3, 0.3, 0.5], "color": "#-12345"}],
            )
        ),
        "world.distractors[0].color",
        "unknown colour",
    ),
    (
        "keyframe far away",
        _edit(_set("human.path[1].position_m", [1e300, 0, 0])),
        "human.path[1].position_m[0]",
        "within",
    ),
    (
        "closing kernel too big",
        _edit(_set("detector", {"close_px": 256})),
        "detector.close_px",
        "must be <= 255",
    ),
    ("camera too wide", _edit(_set("camera.width_px", 10**12)), "camera.width_px", "must be <= 8192"),
    (
        "rigid offsets count",
        _edit(_set("controller.rigid_offsets_m", [[5, 0, 2]])),
        "controller.rigid_offsets_m",
        "one offset per UAV (3)",
    ),
]


@pytest.mark.parametrize(
    ("data", "field", "message"), [c[1:] for c in ERROR_CASES], ids=[c[0] for c in ERROR_CASES]
)
def test_validation_error_names_the_field(tmp_path: Path, data: Any, field: str, message: str) -> None:
    path = _write(tmp_path, data)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    err = info.value
    assert err.field == field
    assert message in err.reason
    assert isinstance(err, InputError) and err.exit_code == 2
    text = str(err)
    assert text.startswith(f"scenario {path}: {field}: ") and "\n" not in text


def test_exact_spec_message(tmp_path: Path) -> None:
    path = _write(tmp_path, _edit(_set("human.path[3].t_s", 58.0)), "tower.yaml")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(info.value) == f"scenario {path}: human.path[3].t_s: must be greater than 58.0"


def test_first_error_is_reported(tmp_path: Path) -> None:
    # an unknown key is reported before the missing key it probably replaces
    data = _edit(_delete("uavs[0]", "start_m"))
    data["uavs"][0]["strat_m"] = [0, 0, 0]
    with pytest.raises(ScenarioError) as info:
        load_scenario(_write(tmp_path, data))
    assert info.value.field == "uavs[0].strat_m"


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("name: a\nseed: 1\nseed: 2\nuavs: []\n", "line 3, column 1: duplicate key 'seed'"),
        ("name: a\nuavs: [\n  {id: uav1\n", "invalid YAML at line"),
        ("name: a\ncamera: {width_px: 1, width_px: 2}\n", "line 2, column 23: duplicate key 'width_px'"),
        ("- just\n- a list\n", "expected a mapping at the top level, got a list"),
        ("", "empty (a scenario needs at least `name` and `uavs`)"),
    ],
)
def test_unparsable_files(tmp_path: Path, text: str, needle: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert needle in str(info.value) and str(info.value).startswith(f"scenario {path}: ")


def test_unreadable_file(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario(tmp_path / "missing.yaml")
    with pytest.raises(ScenarioError, match="directory"):
        load_scenario(tmp_path)
    bad = tmp_path / "latin1.yaml"
    bad.write_bytes(b"name: caf\xe9\n")
    with pytest.raises(ScenarioError, match="not UTF-8"):
        load_scenario(bad)


def test_yaml_tags_are_not_executed(tmp_path: Path) -> None:
    path = _write(tmp_path, "name: !!python/object/apply:os.system ['echo hi']\nuavs: []\n")
    with pytest.raises(ScenarioError, match="invalid YAML"):
        load_scenario(path)


# ---------------------------------------------------------------------------------------------
# Overrides
# ---------------------------------------------------------------------------------------------


def test_overrides_apply(tmp_path: Path) -> None:
    path = _write(tmp_path, BASE)
    sc = load_scenario(
        path,
        [
            "controller.lambda1=1.0",
            "human.path[2].t_s=12",
            "uavs[0].start_m=[1, 2, 3]",
            "uavs[3]={id: uav4, start_m: [0, -8, 0.2], yaw_deg: 90}",
            "controller.variant=rigid",
            "expect.human_rmse_m_max=0.5",
            "world.obstacles=[]",
            "faults[0].to_s=45",
            "description=two words",
        ],
    )
    assert sc.controller.lambda1 == 1.0 and sc.controller.variant is Variant.RIGID
    assert sc.human.path[2].t_s == 12.0 and sc.human.path[2].position_m == (8.0, 0.0, 0.0)
    assert sc.uavs[0].start_m == (1.0, 2.0, 3.0)
    assert sc.uavs[3] == UavSpec("uav4", (0.0, -8.0, 0.2), 90.0)
    assert sc.expect == {"visibility_any_min": 0.99, "collisions_max": 0.0, "human_rmse_m_max": 0.5}
    assert sc.world.obstacles == () and sc.faults[0].to_s == 45.0 and sc.description == "two words"
    assert load_scenario(path, ["world.tower=null"]).world.tower is None
    assert load_scenario(path, ["world.tower="]).world.tower is None


def test_overrides_start_from_defaults(tmp_path: Path) -> None:
    data = _edit(_delete("", "human"))
    data["world"] = {}
    path = _write(tmp_path, data)
    sc = load_scenario(
        path, ["world.tower.height_m=15", "human.path[0].position_m=[1, 0, 0]", "camera.rate_hz=15"]
    )
    assert sc.world.tower == TowerConfig(height_m=15.0)
    assert sc.human.path == (Keyframe(HumanConfig().path[0].t_s, (1.0, 0.0, 0.0)),)
    assert sc.camera.rate_hz == 15.0
    # later overrides win
    assert load_scenario(path, ["seed=3", "seed=4"]).seed == 4


@pytest.mark.parametrize(
    ("override", "field", "message"),
    [
        (
            "controller.lamda1=1.0",
            "controller.lamda1",
            "unknown key 'lamda1' (did you mean 'lambda1'?) (from --set)",
        ),
        ("contoller.lambda1=1.0", "contoller", "did you mean 'controller'?"),
        ("human.path[9].t_s=12", "human.path[9]", "index out of range: human.path has 4 entries"),
        ("uavs[0].start_m[3]=1", "uavs[0].start_m[3]", "index out of range"),
        ("seed.x=1", "seed.x", "seed is not a mapping"),
        ("camera[0]=1", "camera[0]", "camera is not a list"),
        ("controller.window=abc", "controller.window", "expected an integer, got string 'abc' (from --set)"),
        ("controller.lambda1=true", "controller.lambda1", "expected a number, got true (from --set)"),
        (
            "uavs[0].start_m=[1, 2]",
            "uavs[0].start_m",
            "expected a list of 3 numbers [x, y, z], got 2 values (from --set)",
        ),
        ("uavs[1].start_m=[10, 0, 1]", "uavs[1].start_m", "inside the tower"),
        ("human.path[3].t_s=1", "human.path[3].t_s", "must be greater than 58.0 (from --set)"),
        ("camera={widht_px: 3}", "camera.widht_px", "(did you mean 'width_px'?) (from --set)"),
        ("faults[0].uav=uav7", "faults[0].uav", "unknown UAV 'uav7'"),
        ("controller.lambda1", "", "--set expects key.path=value"),
        ("controller..lambda1=1", "controller..lambda1", "not a key path"),
        ("seed=[1", "seed", "cannot parse value"),
        ("camera={rate_hz: 10, rate_hz: 20}", "camera", "at line 1, column 15: duplicate key 'rate_hz'"),
    ],
)
def test_bad_overrides(tmp_path: Path, override: str, field: str, message: str) -> None:
    path = _write(tmp_path, BASE)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, [override])
    assert info.value.field == field
    assert message in info.value.reason
    if "--set expects" not in message:
        assert "(from --set)" in str(info.value)
    else:  # the override that cannot be read is named: nothing to say about what came after it
        assert str(info.value).endswith(f"got {override!r}")
    assert str(info.value).startswith(f"scenario {path}: ")


@pytest.mark.parametrize(
    ("override", "field", "top"),
    [
        ("duration_s=1e308", "duration_s", "1000000"),  # no integer count of control ticks
        ("controller.standoff_m=1e300", "controller.standoff_m", "100000"),  # a singular cost
        ("fusion.comm_latency_s=1e300", "fusion.comm_latency_s", "1000000"),
        ("sim.odom_sigma_m=1e300", "sim.odom_sigma_m", "100000"),
        ("uav_model.arm_m=2e5", "uav_model.arm_m", "100000"),
        ("human.path[1].t_s=2e6", "human.path[1].t_s", "1000000"),
        ("uav_model.kx=1e300", "uav_model.kx", "1e+15"),  # unitless: NaN thrusts mid-run
    ],
)
def test_numbers_beyond_their_units_bound_are_refused(
    tmp_path: Path, override: str, field: str, top: str
) -> None:
    """Values the arithmetic of a run cannot hold fail here, naming the field, not mid-run."""
    with pytest.raises(ScenarioError) as info:
        load_scenario(_write(tmp_path, BASE), [override])
    assert info.value.field == field
    assert f"must be within +-{top}, got " in info.value.reason
    load_scenario(_write(tmp_path, BASE), ["duration_s=1e6", "controller.standoff_m=1e4"])  # the bounds hold
    load_scenario(_write(tmp_path, BASE), ["seed=12345678901234"])  # a seed is any integer


def test_a_duration_option_beyond_the_bound_names_the_option() -> None:
    for argv in (
        ["simulate", "--camera", "geometric", "--duration", "1e308"],
        ["sweep", "tower_inspection", "--duration", "2e6", "--seeds", "0"],
        ["compare", "tower_inspection", "--duration", "inf", "--seeds", "0"],
    ):
        result = CliRunner().invoke(app, argv)
        assert result.exit_code == 2, result.output
        assert "--duration must be a finite number of seconds in (0, 1000000], got " in result.stderr


def test_error_in_file_is_not_blamed_on_an_override(tmp_path: Path) -> None:
    path = _write(tmp_path, _edit(_set("camera.rate_hz", 0)))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, ["controller.lambda1=1"])
    assert info.value.field == "camera.rate_hz" and "from --set" not in str(info.value)


def test_scenario_from_dict_does_not_mutate_its_input() -> None:
    data = copy.deepcopy(BASE)
    sc = scenario_from_dict(data, source="run.mcap", overrides=["seed=7", "uavs[0].id=lead"])
    assert data == BASE and sc.seed == 7 and sc.uavs[0].id == "lead"
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict({**BASE, "seed": "x"}, source="run.mcap")
    assert str(info.value).startswith("scenario run.mcap: seed: ")


# ---------------------------------------------------------------------------------------------
# Round trip, resolved dump
# ---------------------------------------------------------------------------------------------


def _rich_scenario() -> Scenario:
    return Scenario(
        name="rich",
        description="every kind of value: 'quotes', colons: yes, unicode \u00e9",
        duration_s=42.5,
        seed=123,
        uavs=(UavSpec("uav1", (-4.0, -3.0, 0.2)), UavSpec("uav2", (-6.0, 4.0, 0.2), yaw_deg=-170.25)),
        human=HumanConfig(
            uniform="blue", path=(Keyframe(0.0, (0.0, 0.0, 0.0)), Keyframe(1.001, (0.1, 1e-9, 2.0)))
        ),
        world=WorldConfig(
            tower=TowerConfig(position_m=(20.0, 1.0, 0.0), platform_heights_m=(3.0, 6.0, 9.5)),
            obstacles=(BoxConfig((0.0, 20.0, 1.0), (1.0, 2.0, 1.0)),),
            distractors=(DistractorConfig((3.0, -3.0, 0.3), (0.2, 0.2, 0.3)),),
        ),
        controller=ControllerConfig(
            variant=Variant.RIGID, lambda2=0.1 + 0.2, rigid_offsets_m=((5.0, 0.0, 2.0), (-5.0, 0.0, 2.0))
        ),
        faults=(
            FaultConfig(FaultKind.COMM_LOSS, from_s=5.0, to_s=6.0),
            FaultConfig(FaultKind.UAV_FAILURE, uav="uav2", at_s=7.0, mode="land"),
            FaultConfig(FaultKind.ODOM_NOISE, sigma_m=0.05),
        ),
        expect={"visibility_any_min": 0.9, "collisions_max": 0.0},
    )


@pytest.mark.parametrize("which", ["default", "rich"])
def test_round_trip(tmp_path: Path, which: str) -> None:
    sc = load_scenario(default_scenario_path()) if which == "default" else _rich_scenario()
    text = dump_scenario_yaml(sc)
    again = load_scenario(_write(tmp_path, text))
    assert again == sc
    assert scenario_from_dict(scenario_to_dict(sc)) == sc
    assert dump_scenario_yaml(again) == text  # deterministic, a fixed point


def test_resolved_dict_has_every_key_and_plain_types() -> None:
    d = scenario_to_dict(_rich_scenario())
    assert list(d)[:4] == ["name", "description", "duration_s", "seed"]
    assert d["controller"]["variant"] == "rigid" and type(d["controller"]["variant"]) is str
    assert d["faults"][0]["kind"] == "comm_loss" and d["faults"][0]["uav"] is None
    assert d["uavs"][0]["start_m"] == [-4.0, -3.0, 0.2] and d["uavs"][0]["yaw_deg"] is None

    def leaves(node: Any, prefix: str) -> set[str]:
        if isinstance(node, dict) and not prefix.endswith("expect"):
            out = set()
            for k, v in node.items():
                out |= leaves(v, f"{prefix}.{k}" if prefix else k)
            return out if prefix.endswith("[i]") else out | {prefix}
        if isinstance(node, list) and node and isinstance(node[0], dict):
            return set().union(*(leaves(v, f"{prefix}[i]") for v in node)) | {prefix}
        return {prefix}

    table = {row.path for row in scenario_key_table() if "<metric>" not in row.path}
    assert leaves(d, "") - {""} == table


# ---------------------------------------------------------------------------------------------
# Corpus
# ---------------------------------------------------------------------------------------------


def test_resolve_scenario(tmp_path: Path) -> None:
    default = default_scenario_path()
    assert resolve_scenario(None) == default and default.is_file() and default.name == "tower_inspection.yaml"
    assert resolve_scenario("tower_inspection").resolve() == default.resolve()
    own = _write(tmp_path, BASE, "mine.yaml")
    assert resolve_scenario(str(own)) == own
    assert resolve_scenario("mine", dirs=[tmp_path]) == own
    assert resolve_scenario("base", dirs=[tmp_path]) == own  # by the `name` key too
    with pytest.raises(ScenarioError, match="did you mean 'tower_inspection'"):
        resolve_scenario("tower_inspektion")
    with pytest.raises(ScenarioError, match="no such file"):
        resolve_scenario(str(tmp_path / "nope.yaml"))


def test_list_and_validate(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    a = _write(tmp_path, _edit(_set("description", "first\n  one")), "a.yaml")
    b = _write(tmp_path, _edit(_set("seed", -1)), "b.yaml")
    _write(tmp_path, "not: [valid", "c.yml")
    infos = list_scenarios([tmp_path, tmp_path])  # each file once
    assert [(i.name, i.path.name, i.description) for i in infos] == [
        ("base", "a.yaml", "first one"),
        ("base", "b.yaml", ""),
        ("c", "c.yml", "(unreadable)"),
    ]
    assert any(i.path.resolve() == default_scenario_path().resolve() for i in list_scenarios())
    rows = list_corpus([tmp_path])
    assert [r["valid"] for r in rows] == [True, False, False]
    # both declare `base`: the bare name runs a.yaml, and b.yaml is marked
    assert [r.get("runs_as_name") for r in rows] == [True, False, None]
    listing = format_corpus(rows)
    assert listing.count("give this one by its path") == 1
    assert f"`base` runs {a}" in listing  # which file the name runs, not "runs as `base`"
    # a third file named like the name but declaring another: the bare name runs it (by its stem)
    _write(tmp_path, _edit(_set("name", "other")), "base.yaml")
    rows = list_corpus([tmp_path])
    assert [r.get("name_runs") for r in rows if r["name"] == "base"] == [str(tmp_path / "base.yaml")] * 2
    assert format_corpus(rows).count(f"`base` runs {tmp_path / 'base.yaml'}") == 2
    assert listing.index("b.yaml") < listing.index("give this one") < listing.index("c.yml")
    assert "seed: must be >= 0" in str(rows[1]["error"])
    results = validate_files([a, b, "tower_inspection"])
    assert [r.error is None for r in results] == [True, False, True]
    assert results[1].error is not None and results[1].error.field == "seed"
    checked = CliRunner().invoke(app, ["scenarios", "validate", str(a), str(b), "tower_inspection"])
    assert checked.exit_code == 2  # ok on stdout, the bad file's one line on stderr, in order
    assert checked.stdout.splitlines() == [f"ok   {a}", f"ok   {results[2].path}"]
    assert checked.stderr.splitlines() == [f"dvnfc: error: {results[1].error}"]
    assert validation_to_json(results)[1]["field"] == "seed"
    # the command marks the invalid file (it listed it like the others)
    (tmp_path / "scenarios").mkdir()
    _write(tmp_path / "scenarios", _edit(_set("seed", -1)), "b.yaml")
    monkeypatch.chdir(tmp_path)
    listed = CliRunner().invoke(app, ["scenarios", "list"])
    assert listed.exit_code == 0
    line = next(x for x in listed.stdout.splitlines() if "scenarios/b.yaml" in x)
    assert line.endswith("[INVALID]") and "seed: must be >= 0" in listed.stdout


# ---------------------------------------------------------------------------------------------
# Docs
# ---------------------------------------------------------------------------------------------

DOCS = Path(__file__).resolve().parent.parent / "docs" / "scenarios.md"


def test_docs_in_step_with_the_schema() -> None:
    text = DOCS.read_text(encoding="utf-8")
    assert render_scenario_docs(text) == text, (
        "docs/scenarios.md is stale: python -m dvnfc_cli.scenario --write-docs"
    )
    table = scenario_key_table()
    for row in table:
        assert f"| `{row.path}` |" in text
    paths = [row.path for row in table]
    assert len(paths) == len(set(paths))
    assert {"controller.standoff_m", "human.path[i].t_s", "uavs[i].start_m", "world.tower.height_m"} <= set(
        paths
    )


def test_every_key_has_a_meaning() -> None:
    missing = [row.path for row in scenario_key_table() if not row.doc]
    assert not missing, f"give these config.py fields an attribute docstring: {missing}"
    stale = set(scn._KEY_DOCS) - {row.path for row in scenario_key_table()}
    assert not stale


def test_key_table_defaults_come_from_config() -> None:
    rows = {row.path: row for row in scenario_key_table()}
    assert rows["controller.standoff_m"].default == repr(ControllerConfig().standoff_m)
    assert rows["name"].default == "required" and rows["world.tower"].default == "null"
    assert rows["controller.variant"].type == "enum: dvnfc, paper, rigid"
    assert rows["uavs[i].start_m"].type == "[x, y, z] float"
    assert scn.unit_of("controller.standoff_m") == "m" and scn.unit_of("tracker.max_jerk_mps3") == "m/s^3"


def test_default_scenario_found_from_any_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert resolve_scenario("tower_inspection").resolve() == default_scenario_path().resolve()
    assert [i.name for i in list_scenarios()].count("tower_inspection") == 1
    local = tmp_path / "scenarios"
    local.mkdir()
    _write(local, BASE, "tower_inspection.yaml")  # a local file of the same name wins
    assert resolve_scenario("tower_inspection") == Path("scenarios/tower_inspection.yaml")


# ---------------------------------------------------------------------------------------------
# Bounds the stack and the world need: a scenario that validates must run
# ---------------------------------------------------------------------------------------------

LONG = 65

NEW_BOUND_ERRORS = [
    ("camera.pixel_sigma_px=0", "camera.pixel_sigma_px", "covariance would be singular"),
    ("camera.pixel_sigma_px=-1", "camera.pixel_sigma_px", "must be > 0"),
    ("camera.max_depth_m=70", "camera.max_depth_m", "must be <= 65.535"),
    ("camera.depth_step_b_per_m=-0.001", "camera.depth_step_b_per_m", "must be >= 0"),
    ("camera.depth_step_b_per_m=0.02", "camera.depth_step_b_per_m", "must be <= 0.01"),
    ("detector.max_candidates=0", "detector.max_candidates", "must be >= 1"),
    ("kalman.gate_nis=0", "kalman.gate_nis", "must be > 0"),
    ("tracker.horizon_steps=1001", "tracker.horizon_steps", "must be <= 1000"),
    ("controller.imax_moving=1000000000000", "controller.imax_moving", "must be <= 100000"),
    ("controller.imax_stopped=100001", "controller.imax_stopped", "must be <= 100000"),
    ("tracker.replan_hz=0", "tracker.replan_hz", "must be > 0"),
    ("uav_model.max_tilt_deg=90", "uav_model.max_tilt_deg", "must be in (0, 90)"),
    ("sim.physics_hz=200000", "sim.physics_hz", "must be <= 100000"),
    (
        "sim.physics_hz=750",
        "sim.physics_hz",
        "whole multiple of tracker.rate_hz (100.0), got 750.0 (nearest valid: 700 or 800)",
    ),
    ("sim.physics_hz=50", "sim.physics_hz", "(nearest valid: 100)"),
    ("tracker.rate_hz=7", "sim.physics_hz", "(nearest valid: 497 or 504)"),
    (
        "camera.rate_hz=101",
        "camera.rate_hz",
        "must be <= tracker.rate_hz (100.0), got 101.0: the simulation loop ticks",
    ),
    ("fusion.comm_rate_hz=200", "fusion.comm_rate_hz", "at most one broadcast per tick"),
    ("sim.clearance_rate_hz=200", "sim.clearance_rate_hz", "at most one clearance sample per tick"),
    ("tracker.replan_hz=150", "tracker.replan_hz", "must be <= tracker.rate_hz"),
    ("tracker.rate_hz=20", "camera.rate_hz", "must be <= tracker.rate_hz (20.0)"),
    ("world.tower.height_m=0.14", "world.tower.height_m", "must be >= 0.141"),
    ("world.tower.base_half_width_m=0.07", "world.tower.base_half_width_m", "must be >= 0.0727"),
    ("world.tower.top_half_width_m=0.0726", "world.tower.top_half_width_m", "no room for its lattice"),
    (f"name={'a' * LONG}", "name", "must be at most 64 characters"),
    (f"uavs[0].id={'u' * LONG}", "uavs[0].id", "must be at most 64 characters"),
    (
        "uavs[0].start_m=[11.9, 0, 6.0]",
        "uavs[0].start_m",
        "inside the walkway at world.tower.platform_heights_m[0] = 6.0 m",
    ),
    ("uavs[0].start_m=[10, 2.1, 6.2]", "uavs[0].start_m", "inside the walkway"),
    (
        "world.distractors=[{center_m: [-4, -3, 0.3], half_size_m: [0.2, 0.2, 0.3]}]",
        "uavs[0].start_m",
        "inside world.distractors[0]",
    ),
]


@pytest.mark.parametrize(
    ("override", "field", "message"), NEW_BOUND_ERRORS, ids=[c[0][:40] for c in NEW_BOUND_ERRORS]
)
def test_bounds_the_stack_needs(tmp_path: Path, override: str, field: str, message: str) -> None:
    path = _write(tmp_path, BASE)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, [override])
    assert info.value.field == field
    assert message in info.value.reason
    assert "\n" not in str(info.value)


def test_zero_depth_noise_is_rejected_only_when_both_terms_are_zero(tmp_path: Path) -> None:
    path = _write(tmp_path, BASE)
    load_scenario(path, ["camera.depth_sigma_a_m=0"])
    load_scenario(path, ["camera.depth_sigma_b_per_m=0"])
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, ["camera.depth_sigma_a_m=0", "camera.depth_sigma_b_per_m=0"])
    assert info.value.field == "camera.depth_sigma_a_m"
    assert "must not both be 0" in info.value.reason and "singular" in info.value.reason


@pytest.mark.parametrize(
    "overrides",
    [
        [
            "camera.rate_hz=100",
            "fusion.comm_rate_hz=100",
            "sim.clearance_rate_hz=100",
            "tracker.replan_hz=100",
        ],
        ["sim.physics_hz=100"],
        ["tracker.rate_hz=50"],
        ["tracker.rate_hz=30", "sim.physics_hz=300", "tracker.replan_hz=10"],
        ["tracker.rate_hz=33.3", "sim.physics_hz=99.9", "camera.rate_hz=30", "fusion.comm_rate_hz=30"],
        ["camera.max_depth_m=65.535", "tracker.horizon_steps=1000", "sim.physics_hz=100000"],
        ["controller.imax_moving=100000", "controller.imax_stopped=100000"],
        ["camera.depth_step_b_per_m=0.01"],
        ["camera.depth_step_b_per_m=0"],
        [f"name={'a' * 64}", f"uavs[0].id={'u' * 64}"],
        [
            "world.tower={base_half_width_m: 0.0727, top_half_width_m: 0.0727, height_m: 0.141, "
            "platform_heights_m: []}"
        ],
        ["uavs[0].start_m=[11.9, 0, 5.5]"],  # under the walkway, 0.4 m from it
        ["uavs[0].start_m=[8.3, 0, 3.0]"],  # beside the tapered tower, clear of its 2..4 m section
        ["uavs[0].start_m=[1.3, 11.3, 1.0]"],  # 0.42 m from an edge of obstacles[0]
    ],
)
def test_edge_values_that_validate(tmp_path: Path, overrides: list[str]) -> None:
    load_scenario(_write(tmp_path, BASE), overrides)


def test_thinnest_valid_tower_builds_in_mujoco() -> None:
    from dvnfc_cli.sim.world import World

    for position in ([0, 0, 0], [-9999.0, 9999.0, 9999.0]):
        tower = (
            f"world.tower={{position_m: {position}, height_m: 0.141, base_half_width_m: 0.0727, "
            "top_half_width_m: 0.0727, platform_heights_m: [0.141]}"
        )
        sc = scenario_from_dict(BASE, overrides=[tower, "world.obstacles=[]"])
        World(sc)


def _numeric_keys() -> list[str]:
    hints = {
        "camera": scn._hints(CameraConfig),
        "detector": scn._hints(DetectorConfig),
        "kalman": scn._hints(KalmanConfig),
        "fusion": scn._hints(FusionConfig),
        "controller": scn._hints(ControllerConfig),
        "tracker": scn._hints(TrackerConfig),
        "uav_model": scn._hints(UavModelConfig),
        "sim": scn._hints(SimConfig),
    }
    numeric = (int, float, int | None, float | None)
    return [f"{section}.{k}" for section, h in hints.items() for k, tp in h.items() if tp in numeric]


def _build_stack(sc: Scenario) -> None:
    """What the closed loop builds from a scenario, and one step of each part."""
    from dvnfc_cli.core.cost import FormationProblem, cost
    from dvnfc_cli.core.detector import PROFILES, Detector
    from dvnfc_cli.core.flight import FlightController
    from dvnfc_cli.core.formation import FormationController
    from dvnfc_cli.core.fusion import Fusion
    from dvnfc_cli.core.obstacles import world_geometry
    from dvnfc_cli.records import Estimate, TeammateMessage

    FlightController(sc.uav_model, sc.tracker, np.zeros(3), 0.0).step(
        0, np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3)
    )
    Detector(PROFILES["orange"], sc.detector)
    geometry = world_geometry(sc.world)
    FormationController("uav1", 0, len(sc.uavs), sc.controller, sc.camera, geometry)
    fusion = Fusion("uav1", sc.fusion)
    mate = Estimate(t_ns=0, uav_id="mate", x=np.zeros(6), P=np.eye(6))
    fusion.receive(TeammateMessage(received_ns=0, estimate=mate, sender_p_world_m=np.zeros(3)))
    own = Estimate(t_ns=5_000_000, uav_id="uav1", x=np.zeros(6), P=np.eye(6))
    for k in range(1, 3):
        fusion.step(k * 10_000_000, own)
    if sc.controller.variant != Variant.RIGID:
        problem = FormationProblem(
            x_h_world_m=np.array([0.0, 0.0, 1.0]),
            cov_h_m2=0.01 * np.eye(3),
            r_prev_world_m=np.array([4.0, 1.0, 4.0]),
            cov_r_m2=0.01 * np.eye(3),
            teammates_p_world_m=np.array([[-4.0, 1.0, 4.0]]),
            geometry=geometry,
            camera=sc.camera,
            cfg=sc.controller,
        )
        assert math.isfinite(cost(np.array([4.0, 1.0, 4.0]), problem))


@pytest.mark.parametrize("variant", ["dvnfc", "paper"])
def test_no_core_check_fires_on_a_validated_scenario(variant: str) -> None:
    """Each numeric key at edge values: whatever validates builds the stack without an error (the
    core's own checks in so3, tracker, formation, detector and fusion, and its divisions)."""
    rejected = 0
    for key in _numeric_keys():
        for value in (-1, 0, 95):
            try:
                sc = scenario_from_dict(BASE, overrides=[f"controller.variant={variant}", f"{key}={value}"])
            except ScenarioError:
                rejected += 1
                continue
            try:
                _build_stack(sc)
            except Exception as err:  # the test reports any error
                pytest.fail(f"{key}={value} validates but the stack fails: {type(err).__name__}: {err}")
    assert rejected > 0


# ---------------------------------------------------------------------------------------------
# detector.profile files
# ---------------------------------------------------------------------------------------------

PROFILE_TEXT = "ranges:\n  - {h: [170, 8], s: [120, 255], v: [80, 255]}\n"


def test_relative_profile_is_relative_to_the_scenario_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    scen = tmp_path / "scen"
    (scen / "profiles").mkdir(parents=True)
    (scen / "profiles" / "red.yaml").write_text(PROFILE_TEXT)
    path = _write(scen, _edit(_set("detector", {"profile": "profiles/red.yaml"})))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    sc = load_scenario(path)
    assert sc.detector.profile == str(scen / "profiles" / "red.yaml")
    # the resolved scenario (a run's scenario.yaml) works from anywhere
    dumped = _write(tmp_path, dump_scenario_yaml(sc), "resolved.yaml")
    assert load_scenario(dumped) == sc
    # a relative path given with a relative scenario path
    monkeypatch.chdir(tmp_path)
    assert load_scenario(Path("scen") / path.name).detector.profile == str(scen / "profiles" / "red.yaml")


def test_profile_from_set_is_relative_to_the_current_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    scen = tmp_path / "scen"
    scen.mkdir()
    path = _write(scen, BASE)
    (tmp_path / "mine.yaml").write_text(PROFILE_TEXT)
    monkeypatch.chdir(tmp_path)
    assert load_scenario(path, ["detector.profile=mine.yaml"]).detector.profile == str(tmp_path / "mine.yaml")
    assert load_scenario(path, ["detector={profile: mine.yaml}"]).detector.profile == str(
        tmp_path / "mine.yaml"
    )
    with pytest.raises(ScenarioError) as info:  # not next to the scenario file
        load_scenario(_write(scen, _edit(_set("detector", {"profile": "mine.yaml"}))))
    assert info.value.field == "detector.profile"
    assert f"profile {scen / 'mine.yaml'}: no such file" in info.value.reason


def test_builtin_and_unknown_profile_names_are_kept(tmp_path: Path) -> None:
    path = _write(tmp_path, _edit(_set("detector", {"profile": "blue"})))
    assert load_scenario(path).detector.profile == "blue"
    with pytest.raises(ScenarioError, match="unknown profile 'purple'"):
        load_scenario(path, ["detector.profile=purple"])


def test_an_error_a_set_caused_elsewhere_names_the_set(tmp_path: Path) -> None:
    """`--set human.path[0].t_s=70` makes path[1] invalid: its error says which --set did it; an
    error the file has anyway does not blame the --set."""
    default = scn.default_scenario_path()
    with pytest.raises(ScenarioError) as caused:
        load_scenario(default, ["human.path[0].t_s=70"])
    assert caused.value.field == "human.path[1].t_s"
    assert str(caused.value).endswith("(after setting human.path[0].t_s)")
    bad = tmp_path / "bad.yaml"
    text = default.read_text().replace("duration_s: 130.0", "duration_s: -1.0")
    assert text != default.read_text()
    bad.write_text(text)
    with pytest.raises(ScenarioError) as own:
        load_scenario(bad, ["controller.lambda1=1.0"])
    assert own.value.field == "duration_s" and "--set" not in str(own.value)


def test_every_yaml_reader_reports_syntax_errors_alike(tmp_path: Path) -> None:
    """Scenario, detector profile, topic map and golden tolerances: one line with the position."""
    from dvnfc_cli.io.discovery import load_topic_map
    from dvnfc_cli.io.profiles import load_profile
    from dvnfc_cli.score.golden import load_tolerance

    bad = tmp_path / "bad.yaml"
    bad.write_text("a: 1\na: [\n")
    texts = []
    for load in (load_scenario, load_profile, load_topic_map, load_tolerance):
        with pytest.raises(InputError) as info:
            load(bad if load is not load_profile else str(bad))
        texts.append(str(info.value))
    for text in texts:
        assert "YAML at line 3, column 1: expected the node content" in text, text
        assert "\n" not in text


@pytest.mark.parametrize(
    ("expect", "message"),
    [
        ({"collisions_max": -1}, "expect.collisions_max: -1 is below its least value 0: no run can meet it"),
        ({"visibility_any_min": 1.5}, "expect.visibility_any_min: 1.5 is above its largest value 1"),
        (
            {"visibility_any_min": 0.9, "visibility_any_max": 0.5},
            "expect.visibility_any_min: 0.9 is greater than expect.visibility_any_max (0.5): no run can meet",
        ),
    ],
)
def test_an_expectation_no_run_can_meet_is_refused(expect: dict[str, float], message: str) -> None:
    doc = yaml.safe_load(scn.resolve_scenario("team_of_two").read_text())
    doc["expect"] = expect
    with pytest.raises(ScenarioError, match=re.escape(message)):
        scn.scenario_from_dict(doc, source="x.yaml")


def test_expectations_at_the_edge_of_a_metric_are_fine() -> None:
    doc = yaml.safe_load(scn.resolve_scenario("team_of_two").read_text())
    doc["expect"] = {"collisions_max": 0, "visibility_any_min": 1.0, "min_obstacle_clearance_m_max": -0.5}
    assert scn.scenario_from_dict(doc, source="x.yaml").expect["collisions_max"] == 0


@pytest.mark.slow  # 3000-deep documents through the loader and two CLI commands
def test_yaml_nested_too_deeply_is_one_line_everywhere(tmp_path: Path) -> None:
    """PyYAML recurses once per level: a RecursionError (thousands of traceback lines) before."""
    deep = "[" * 3000 + "]" * 3000
    path = tmp_path / "deep.yaml"
    path.write_text(f"name: d\nuavs: [{{id: uav1, start_m: [5, 5, 0.2]}}]\ndescription: {deep}\n")
    with pytest.raises(ScenarioError, match="lists or mappings nested too deeply to read"):
        load_scenario(path)
    with pytest.raises(ScenarioError) as info:
        load_scenario(_write(tmp_path, BASE), [f"description={deep}"])
    assert "nested too deeply" in info.value.reason and len(str(info.value)) < 300  # the value cut short
    topic_map = tmp_path / "map.yaml"
    topic_map.write_text(f"uavs: {deep}\n")
    profile = tmp_path / "profile.yaml"
    profile.write_text(f"ranges: {deep}\n")
    for argv in (["scenarios", "validate", str(path)], ["detect", str(path), "--profile", str(profile)]):
        result = CliRunner().invoke(app, argv)
        assert result.exit_code == 2 and "nested too deeply" in result.stderr, result.output
        assert len(result.stderr.splitlines()) == 1
    from dvnfc_cli.io.discovery import load_topic_map

    with pytest.raises(InputError, match="nested too deeply"):
        load_topic_map(topic_map)


def test_a_device_given_as_a_scenario_is_named_for_what_it_is() -> None:
    with pytest.raises(ScenarioError, match=r"/dev/null: is not a regular file \(a device or a pipe\)"):
        scn.resolve_scenario("/dev/null")


def test_a_lone_surrogate_is_not_valid_text_and_still_lists(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """YAML's "\\ud800" escape makes a string no file or terminal can hold: `scenarios list`
    printed a UnicodeEncodeError traceback."""
    (tmp_path / "scenarios").mkdir()
    bad = tmp_path / "scenarios" / "surr.yaml"
    bad.write_text('name: u\ndescription: "\\ud800 lone"\nuavs: [{id: uav1, start_m: [5, 5, 0.2]}]\n')
    with pytest.raises(ScenarioError, match="description: not valid Unicode text: surrogates not allowed"):
        load_scenario(bad)
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["scenarios", "list"])
    assert result.exit_code == 0, result.output
    assert "\\ud800 lone" in result.stdout and "[INVALID]" in result.stdout


def test_a_duration_shorter_than_one_control_tick_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"duration_s: must be at least one control period \(0.01 s"):
        load_scenario(_write(tmp_path, BASE), ["duration_s=0.005"])
    load_scenario(_write(tmp_path, BASE), ["duration_s=0.01"])


def test_a_tracker_horizon_the_mpc_cannot_solve_is_refused(tmp_path: Path) -> None:
    """horizon_s 999999 is within the time bound, but the MPC's Riccati equation has no solution
    for such a step: a LinAlgError traceback when the run started."""
    with pytest.raises(ScenarioError, match=r"tracker.horizon_s: must be <= 1000.0"):
        load_scenario(_write(tmp_path, BASE), ["tracker.horizon_s=999999"])
    from dvnfc_cli.core.flight import FlightController

    sc = load_scenario(_write(tmp_path, BASE), ["tracker.horizon_s=1000"])
    FlightController(sc.uav_model, sc.tracker, np.zeros(3), 0.0)  # the largest one builds


@pytest.mark.parametrize(
    ("faults", "message"),
    [
        (
            "[{kind: odom_noise, sigma_m: 0.1}, "
            "{kind: odom_noise, uav: uav1, sigma_m: 0.5, from_s: 0, to_s: 5}]",
            "faults[1]: never applies: faults[0] comes first and covers its UAVs and window",
        ),
        (
            "[{kind: odom_noise, uav: uav1, sigma_m: 0.1, from_s: 0, to_s: 10}, "
            "{kind: odom_noise, uav: uav1, sigma_m: 0.5, from_s: 2, to_s: 5}]",
            "faults[1]: never applies: faults[0]",
        ),
        (
            "[{kind: uav_failure, uav: uav2, at_s: 5}, {kind: uav_failure, uav: uav2, at_s: 8}]",
            "faults[1]: uav2 already fails in faults[0]",
        ),
    ],
)
def test_a_fault_that_can_never_apply_is_refused(tmp_path: Path, faults: str, message: str) -> None:
    with pytest.raises(ScenarioError, match=re.escape(message)):
        load_scenario(_write(tmp_path, BASE), [f"faults={faults}"])


def test_faults_that_do_apply_in_order_are_kept(tmp_path: Path) -> None:
    """The windowed entry first, then the global one: each applies somewhere."""
    sc = load_scenario(
        _write(tmp_path, BASE),
        [
            "faults=[{kind: odom_noise, uav: uav1, sigma_m: 0.5, from_s: 0, to_s: 5}, "
            "{kind: odom_noise, uav: uav2, sigma_m: 0.3, from_s: 2, to_s: 4}, "
            "{kind: odom_noise, sigma_m: 0.1}]"
        ],
    )
    assert len(sc.faults) == 3


def test_the_worker_may_walk_over_a_flat_box_and_past_a_uav(tmp_path: Path) -> None:
    """A tarp 4 cm high across his way is walked over, and a UAV 0.7 m from his start (more than
    its collision radius and half his width) may stand there: both validate."""
    data = copy.deepcopy(BASE)
    data["world"]["distractors"] = [
        {"center_m": [4, 0, 0.02], "half_size_m": [1, 1, 0.02], "color": "orange"}
    ]
    data["uavs"][1]["start_m"] = [0.7, 0.0, 0.2]
    sc = load_scenario(_write(tmp_path, data))
    assert sc.world.distractors[0].half_size_m[2] == 0.02
