"""Scenario files (SPEC "Scenario files"): safe YAML loading into `config.Scenario`, strict
validation with field paths, `--set` overrides, the fully resolved dump, the scenario corpus
and the generated key reference of docs/scenarios.md.

The schema is the dataclasses of `dvnfc_cli.config` (introspected with `typing.get_type_hints`):
every default is stated there once and nowhere here. Validation runs in two passes over the raw
YAML data, each reporting the first error it finds as `ScenarioError(message, file=, field=)`:

1. structure: unknown keys (with the closest known key), missing required keys, types (an int is
   a valid float, a bool is never a number), finite numbers, vector lengths, enum values;
2. semantics: names and ids, positive rates and sizes, strictly increasing keyframe times, UAV
   starts outside the tower and obstacles, fault fields per kind, `expect` metric names.

Regenerate the key table of docs/scenarios.md with `python -m dvnfc_cli.scenario --write-docs`.
"""

from __future__ import annotations

import argparse
import ast
import copy
import dataclasses
import difflib
import enum
import inspect
import math
import os
import re
import sys
import types
import typing
from collections.abc import Callable, Iterator, Sequence
from functools import cache
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import yaml

from dvnfc_cli import config
from dvnfc_cli.config import UAV_REST_HEIGHT_M, FaultKind, Scenario
from dvnfc_cli.errors import InputError, ScenarioError
from dvnfc_cli.io import text_files
from dvnfc_cli.io.yaml_text import load_yaml, yaml_error_text
from dvnfc_cli.sim.colors import UNIFORM_RGB, color_rgb

if TYPE_CHECKING:
    from dvnfc_cli.core.obstacles import WorldGeometry

__all__ = [
    "METRIC_NAMES",
    "KeyDoc",
    "ScenarioInfo",
    "default_scenario_path",
    "dump_scenario_yaml",
    "list_scenarios",
    "load_scenario",
    "parse_override",
    "render_key_reference",
    "render_scenario_docs",
    "resolve_scenario",
    "scenario_from_dict",
    "scenario_key_table",
    "scenario_to_dict",
    "write_scenario_docs",
]

METRIC_NAMES: tuple[str, ...] = (
    "visibility_any",
    "visibility_all",
    "gt_visibility_any",
    "human_rmse_m",
    "human_error_max_m",
    "standoff_error_rmse_m",
    "settling_time_s",
    "min_uav_separation_m",
    "min_obstacle_clearance_m",
    "min_human_distance_m",
    "collisions",
    "detections",
    "false_detections",
    "realtime_factor",
    "controller_step_ms_p50",
    "controller_step_ms_p99",
    "path_length_m",
    "rms_jerk_mps3",
)
"""Metric names of summary.json that an `expect` bound may name (`<metric>_min` / `<metric>_max`)."""

_METRIC_RANGE: dict[str, tuple[float, float]] = {
    **{name: (0.0, math.inf) for name in METRIC_NAMES},
    "visibility_any": (0.0, 1.0),
    "visibility_all": (0.0, 1.0),
    "gt_visibility_any": (0.0, 1.0),
    "min_obstacle_clearance_m": (-math.inf, math.inf),  # negative: a UAV inside the geometry
}
"""The values a metric can take: an `expect` bound outside them can never be met (a typo)."""

UNIFORMS: tuple[str, ...] = tuple(UNIFORM_RGB)
MAX_IMAGE_SIDE_PX = 8192
"""Largest camera image side: MuJoCo's offscreen buffer (and a 16-bit PNG frame) stays sane."""
MIN_IMAGE_SIDE_PX = 16
"""Smallest camera image side: a 1x1 camera ran and never saw anything (the worker is a blob of
at least `detector.min_area_px`, 20 px, and the detector's opening and closing need room)."""
FAILURE_MODES: tuple[str, ...] = ("hold", "land")
_NAME_RE = re.compile(r"[a-z0-9_]+")
MAX_NAME_LEN = 64
"""Longest scenario `name` and UAV id: they name files and directories (`runs/<name>-<stamp>/`,
`trajectories/<id>_human_est.tum`), which file systems limit to 255 bytes."""
RESERVED_UAV_IDS = frozenset({"human", "human_gt", "dvnfc", "tf", "tf_static", "rosout", "parameter_events"})
"""UAV ids that would clash with the run log's other namespaces (`/human/ground_truth/pose`,
`/dvnfc/status`, `/tf`) or trajectory files (`human_gt.tum`)."""
EST_TRACK_SUFFIX = "_human_est"
"""A UAV id may not end in this: `<id>_human_est.tum` is another UAV's estimate file."""
MAX_DEPTH_M = 65.535
"""Largest camera.max_depth_m: the rendered depth goes through 16-bit millimetres (16UC1), so a
farther reading would be clipped to this, not read as invalid."""
MAX_SEARCH_YAW_RATE_DPS = 180.0
"""Fastest controller.search_yaw_rate_dps: half a turn a second."""
MAX_DEPTH_STEP_B_PER_M = 0.01
"""Coarsest camera.depth_step_b_per_m: 1 m between readings at 10 m."""
WORKER_PATH_STEP_M = 0.05
"""The worker's path is checked against the boxes this far apart, and may touch one this deep."""
WORKER_BODY_CHECK_HEIGHTS = (0.3, 1.0)
"""Heights over his feet, in human.torso_height_m, that must stay out of the boxes: knees, torso."""
WORKER_HEIGHT = 1.8
WORKER_HALF_WIDTH = 0.3
"""The worker's height and half width, in human.torso_height_m (a UAV must not start in him)."""
MAX_SEARCH_HEIGHT_M = 100.0
"""Highest controller.search_heights_m entry, above the take-off hold point."""
MAX_HORIZON_STEPS = 1000
"""Largest tracker.horizon_steps: the condensed MPC builds dense (3 n x 3 n) matrices."""
MAX_HORIZON_S = 1000.0
"""Longest tracker.horizon_s: the MPC's terminal cost (a discrete Riccati equation over a step of
horizon_s / horizon_steps) has no solution for steps of hours (horizon_s 999999 failed mid-start)."""
MAX_IRPROP_ITERATIONS = 100_000
"""Largest controller.imax_moving / imax_stopped: a step that runs them all then takes tens of
milliseconds (500 times the default), and the compiled solver cannot be stopped mid-step."""
MAX_PHYSICS_HZ = 100_000.0
"""Highest `sim.physics_hz` (a 10 us step): the control clock (`tracker.rate_hz`, at most the
physics rate) counts whole nanoseconds per tick."""
_DEFAULT_SCENARIO = "tower_inspection"
FROM_SET = " (from --set)"
"""How an error in a field that an override set ends."""
AFTER_SETTING = " (after setting "
"""How an error in a field no override set, but one made invalid, ends: `(after setting a.b, c)`;
`with_override_origins` names the options instead."""
_G_MPS2 = 9.81


class _FlowList(list[Any]):
    pass


class _FlowDict(dict[str, Any]):
    pass


class _Dumper(yaml.SafeDumper):
    pass


_Dumper.add_representer(
    _FlowList, lambda d, v: d.represent_sequence("tag:yaml.org,2002:seq", v, flow_style=True)
)
_Dumper.add_representer(
    _FlowDict, lambda d, v: d.represent_mapping("tag:yaml.org,2002:map", v.items(), flow_style=True)
)


# ---------------------------------------------------------------------------------------------
# Structural validation: raw YAML data -> config dataclasses
# ---------------------------------------------------------------------------------------------


class _Invalid(Exception):
    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


def _key(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _idx(path: str, i: int) -> str:
    return f"{path}[{i}]"


@cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls, vars(config))


def _fields(cls: type) -> dict[str, dataclasses.Field[Any]]:
    return {f.name: f for f in dataclasses.fields(cls)}


def _required(f: dataclasses.Field[Any]) -> bool:
    return f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING


def _field_default(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def _optional_inner(tp: Any) -> Any | None:
    """X for `X | None`, None for any other type."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) != 1 or len(args) == len(typing.get_args(tp)):
            raise TypeError(f"unsupported union in the scenario schema: {tp!r}")
        return args[0]
    return None


def _variable_tuple_item(tp: Any) -> Any | None:
    """X for `tuple[X, ...]`, None for any other type."""
    args = typing.get_args(tp)
    if typing.get_origin(tp) is tuple and len(args) == 2 and args[1] is Ellipsis:
        return args[0]
    return None


def _is_enum(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, enum.Enum)


def _describe(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return f"string {value!r}"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "a mapping"
    return type(value).__name__


def _unknown_key(name: str, known: Sequence[str]) -> str:
    close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
    if close:
        return f"unknown key {name!r} (did you mean {close[0]!r}?)"
    return f"unknown key {name!r} (known keys: {', '.join(known)})"


def _convert(value: Any, tp: Any, path: str) -> Any:
    inner = _optional_inner(tp)
    if inner is not None:
        return None if value is None else _convert(value, inner, path)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return _convert_dataclass(value, tp, path)
    origin = typing.get_origin(tp)
    if origin is tuple:
        return _convert_tuple(value, tp, path)
    if origin is dict:
        return _convert_dict(value, tp, path)
    if tp is bool:
        if not isinstance(value, bool):
            raise _Invalid(path, f"expected true or false, got {_describe(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _Invalid(path, f"expected an integer, got {_describe(value)}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise _Invalid(path, f"expected a number, got {_describe(value)}")
        number = float(value)
        if not math.isfinite(number):
            raise _Invalid(path, f"must be a finite number, got {number!r}")
        return number
    if _is_enum(tp):
        allowed = [m.value for m in tp]
        if not isinstance(value, str) or value not in allowed:
            raise _Invalid(path, f"{_describe(value)} is not one of: {', '.join(allowed)}")
        return tp(value)
    if tp is str:
        if not isinstance(value, str):
            raise _Invalid(path, f"expected a string, got {_describe(value)}")
        try:  # YAML's "\ud800" escape gives a lone surrogate, which no file or terminal can hold
            value.encode("utf-8")
        except UnicodeEncodeError as err:
            raise _Invalid(path, f"not valid Unicode text: {err.reason} at character {err.start}") from None
        return value
    raise TypeError(f"unsupported type {tp!r} in the scenario schema at {path}")


def _convert_dataclass(value: Any, cls: type, path: str) -> Any:
    if not isinstance(value, dict):
        where = "" if path else " at the top level"
        raise _Invalid(path, f"expected a mapping{where}, got {_describe(value)}")
    flds = _fields(cls)
    for k in value:
        if not isinstance(k, str) or k not in flds:
            raise _Invalid(_key(path, str(k)), _unknown_key(str(k), list(flds)))
    for name, f in flds.items():
        if name not in value and _required(f):
            raise _Invalid(_key(path, name), "missing required key")
    hints = _hints(cls)
    kwargs = {k: _convert(v, hints[k], _key(path, k)) for k, v in value.items()}
    return cls(**kwargs)


def _convert_tuple(value: Any, tp: Any, path: str) -> tuple[Any, ...]:
    item = _variable_tuple_item(tp)
    if item is not None:
        if not isinstance(value, list):
            raise _Invalid(path, f"expected a list, got {_describe(value)}")
        return tuple(_convert(v, item, _idx(path, i)) for i, v in enumerate(value))
    args = typing.get_args(tp)
    if not isinstance(value, list) or len(value) != len(args):
        got = f"{len(value)} values" if isinstance(value, list) else _describe(value)
        shape = "[x, y, z]" if len(args) == 3 else f"{len(args)} values"
        raise _Invalid(path, f"expected a list of {len(args)} numbers {shape}, got {got}")
    return tuple(_convert(v, a, _idx(path, i)) for i, (v, a) in enumerate(zip(value, args, strict=True)))


def _convert_dict(value: Any, tp: Any, path: str) -> dict[str, Any]:
    key_tp, value_tp = typing.get_args(tp)
    if key_tp is not str:
        raise TypeError(f"unsupported mapping key type {key_tp!r} at {path}")
    if not isinstance(value, dict):
        raise _Invalid(path, f"expected a mapping, got {_describe(value)}")
    out: dict[str, Any] = {}
    for k, v in value.items():
        if not isinstance(k, str):
            raise _Invalid(_key(path, str(k)), f"keys must be strings, got {_describe(k)}")
        out[k] = _convert(v, value_tp, _key(path, k))
    return out


# ---------------------------------------------------------------------------------------------
# Semantic validation of a structurally valid Scenario
# ---------------------------------------------------------------------------------------------

MAX_WORKER_SPEED_MPS = 8.0
"""Fastest the worker may move between two keyframes: a sprint. Faster is a typo (an 11 m step in
0.6 s passed, and the estimate could not follow him)."""

# (path, rule): "pos" > 0, "nonneg" >= 0, "ge1" >= 1, "image_side" >= MIN_IMAGE_SIDE_PX. Tuple
# values are checked per element.
_BOUNDS: tuple[tuple[str, str], ...] = (
    ("duration_s", "pos"),
    ("seed", "nonneg"),
    ("human.torso_height_m", "pos"),
    ("camera.width_px", "image_side"),
    ("camera.height_px", "image_side"),
    ("camera.rate_hz", "pos"),
    ("camera.max_depth_m", "pos"),
    ("camera.depth_step_b_per_m", "nonneg"),
    ("controller.search_yaw_rate_dps", "nonneg"),
    ("controller.search_heights_m", "nonneg"),
    ("controller.search_approach_m", "pos"),
    ("controller.avoid_radius_m", "nonneg"),
    ("controller.avoid_horizon_s", "nonneg"),
    ("controller.avoid_worker_radius_m", "nonneg"),
    ("camera.depth_sigma_a_m", "nonneg"),
    ("camera.depth_sigma_b_per_m", "nonneg"),
    ("detector.min_area_px", "nonneg"),
    ("detector.open_px", "nonneg"),
    ("detector.close_px", "nonneg"),
    ("detector.reference_short_side_px", "ge1"),
    ("detector.body_half_depth_m", "nonneg"),
    ("detector.max_candidates", "ge1"),
    ("detector.same_object_m", "nonneg"),
    ("detector.max_area_m2", "nonneg"),
    ("detector.depth_jump_ratio", "pos"),
    ("kalman.accel_sigma_mps2", "pos"),
    ("kalman.init_vel_sigma_mps", "pos"),
    ("kalman.max_gap_s", "pos"),
    ("kalman.gate_nis", "pos"),
    ("kalman.gate_floor_sigma_m", "nonneg"),
    ("kalman.gate_timeout_s", "nonneg"),
    ("fusion.comm_rate_hz", "pos"),
    ("fusion.comm_latency_s", "nonneg"),
    ("fusion.max_age_s", "pos"),
    ("fusion.process_pos_sigma_m", "nonneg"),
    ("fusion.process_vel_sigma_mps", "nonneg"),
    ("fusion.process_step_s", "pos"),
    ("fusion.lost_pos_sigma_m", "pos"),
    ("controller.standoff_m", "pos"),
    ("controller.lambda1", "nonneg"),
    ("controller.lambda2", "nonneg"),
    ("controller.lambda3", "nonneg"),
    ("controller.imax_moving", "ge1"),
    ("controller.imax_stopped", "ge1"),
    ("controller.delta_min", "pos"),
    ("controller.delta_max", "pos"),
    ("controller.delta_init", "pos"),
    ("controller.eps", "nonneg"),
    ("controller.window", "ge1"),
    ("controller.keep", "nonneg"),
    ("controller.moving_speed_mps", "nonneg"),
    ("controller.min_separation_m", "nonneg"),
    ("controller.min_clearance_m", "nonneg"),
    ("controller.min_altitude_m", "nonneg"),
    ("controller.observation_weight", "nonneg"),
    ("controller.safety_weight", "nonneg"),
    ("controller.fov_margin_deg", "nonneg"),
    ("controller.fov_body_below_m", "nonneg"),
    ("controller.fov_body_above_m", "nonneg"),
    ("controller.height_weight", "nonneg"),
    ("controller.viewer_timeout_s", "nonneg"),
    ("controller.link_loss_s", "nonneg"),
    ("controller.lead_s", "nonneg"),
    ("controller.restart_error_m", "nonneg"),
    ("controller.smoothness_scale_m", "nonneg"),
    ("controller.standoff_smoothing_m", "nonneg"),
    ("controller.safety_buffer_m", "nonneg"),
    ("controller.los_margin_m", "nonneg"),
    ("controller.los_trim_m", "nonneg"),
    ("tracker.rate_hz", "pos"),
    ("tracker.horizon_s", "pos"),
    ("tracker.horizon_steps", "ge1"),
    ("tracker.max_speed_xy_mps", "pos"),
    ("tracker.max_accel_xy_mps2", "pos"),
    ("tracker.max_speed_z_mps", "pos"),
    ("tracker.max_accel_z_mps2", "pos"),
    ("tracker.max_jerk_mps3", "pos"),
    ("tracker.max_yaw_rate_radps", "pos"),
    ("tracker.max_yaw_accel_radps2", "pos"),
    ("tracker.replan_hz", "pos"),
    ("uav_model.mass_kg", "pos"),
    ("uav_model.inertia_kgm2", "pos"),
    ("uav_model.arm_m", "pos"),
    ("uav_model.yaw_moment_coeff_m", "pos"),
    ("uav_model.max_rotor_thrust_n", "pos"),
    ("uav_model.motor_time_constant_s", "nonneg"),
    ("uav_model.drag_coeff_nspm", "nonneg"),
    ("uav_model.collision_radius_m", "pos"),
    ("uav_model.kx", "pos"),
    ("uav_model.kv", "pos"),
    ("uav_model.ki", "nonneg"),
    ("uav_model.kr", "pos"),
    ("uav_model.kw", "pos"),
    ("uav_model.max_int_accel_mps2", "nonneg"),
    ("sim.physics_hz", "pos"),
    ("sim.odom_sigma_m", "nonneg"),
    ("sim.odom_vel_sigma_mps", "nonneg"),
    ("sim.takeoff_altitude_m", "nonneg"),
    ("sim.approach_s", "nonneg"),
    ("sim.clearance_rate_hz", "pos"),
    ("sim.settle_tol_m", "pos"),
)
_RULES: dict[str, tuple[Callable[[float], bool], str]] = {
    "pos": (lambda v: v > 0, "> 0"),
    "nonneg": (lambda v: v >= 0, ">= 0"),
    "ge1": (lambda v: v >= 1, ">= 1"),
    "image_side": (lambda v: v >= MIN_IMAGE_SIDE_PX, f">= {MIN_IMAGE_SIDE_PX}"),
}


def _get(obj: Any, path: str) -> Any:
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


_UPPER_BOUNDS: tuple[tuple[str, float, str], ...] = (
    ("detector.open_px", config.MAX_MORPH_PX, " (a kernel side in px)"),
    ("detector.close_px", config.MAX_MORPH_PX, " (a kernel side in px)"),
    ("camera.width_px", MAX_IMAGE_SIDE_PX, ""),
    ("camera.height_px", MAX_IMAGE_SIDE_PX, ""),
    ("camera.max_depth_m", MAX_DEPTH_M, " (the rendered depth is 16-bit millimetres)"),
    ("camera.depth_step_b_per_m", MAX_DEPTH_STEP_B_PER_M, ""),
    ("controller.search_yaw_rate_dps", MAX_SEARCH_YAW_RATE_DPS, ""),
    ("controller.imax_moving", MAX_IRPROP_ITERATIONS, " (iRPROP+ iterations per controller step)"),
    ("controller.imax_stopped", MAX_IRPROP_ITERATIONS, " (iRPROP+ iterations per controller step)"),
    ("tracker.horizon_steps", MAX_HORIZON_STEPS, " (the MPC's matrices grow with its square)"),
    ("tracker.horizon_s", MAX_HORIZON_S, " (the MPC's terminal cost has no solution beyond)"),
)
"""(path, largest value, why): the keys with an upper bound of their own."""


def _check_bounds(sc: Scenario) -> None:
    for path, rule in _BOUNDS:
        ok, text = _RULES[rule]
        value = _get(sc, path)
        if value is None:  # an optional key left unset
            continue
        items = list(enumerate(value)) if isinstance(value, tuple) else [(None, value)]
        for i, v in items:
            if not ok(v):
                raise _Invalid(path if i is None else _idx(path, i), f"must be {text}, got {v!r}")
    for path, top, why in _UPPER_BOUNDS:
        value = _get(sc, path)
        if value > top:
            raise _Invalid(path, f"must be <= {top}{why}, got {value!r}")


WORLD_EXTENT_M = 10_000.0
"""Every position of a scenario lies within this distance of the origin on each axis."""

MAX_MAGNITUDE_BY_UNIT: tuple[tuple[str, float], ...] = (
    ("_m", 10 * WORLD_EXTENT_M),
    ("_s", 1e6),
    ("_hz", 1e5),
    ("_mps", 1e4),
    ("_mps2", 1e5),
    ("_mps3", 1e6),
)
"""The largest magnitude of a number by the unit its key ends in: lengths, times (a run of up to
about 11 days), rates, speeds. Far beyond any real scenario, and far from where the run's
arithmetic overflows (`duration_s: 1e308` has no integer count of ticks, a standoff of 1e300 m
a singular cost), which would otherwise fail mid-run instead of here."""
MAX_MAGNITUDE_OTHER = 1e15
"""The largest magnitude of any other number but the seed (gains, weights, pixels, counts): a
gain of 1e300 made NaN thrusts mid-run; 1e12 is a gate that never closes (kalman.gate_nis)."""


def check_duration_option(duration_s: float | None) -> None:
    """`--duration` of simulate, sweep and compare, checked as the option it is (the scenario's
    own check would name a --set): a finite number of seconds > 0, within the `_s` bound."""
    top = dict(MAX_MAGNITUDE_BY_UNIT)["_s"]
    if duration_s is not None and not (math.isfinite(duration_s) and 0 < duration_s <= top):
        raise InputError(
            f"--duration must be a finite number of seconds in (0, {top:.12g}], got {duration_s!r}"
        )


def _numbers(value: Any, path: str) -> Iterator[tuple[str, float]]:
    """(field path, value) of every number in a scenario's dataclass tree."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        for f in dataclasses.fields(value):
            yield from _numbers(getattr(value, f.name), _key(path, f.name))
    elif isinstance(value, tuple):
        for i, item in enumerate(value):
            yield from _numbers(item, _idx(path, i))
    elif isinstance(value, float | int) and not isinstance(value, bool):
        yield path, float(value)


def _check_magnitudes(sc: Scenario) -> None:
    for field, v in _numbers(sc, ""):
        name = field.rsplit(".", 1)[-1].split("[", 1)[0]  # uavs[0].start_m[2] -> start_m
        top = next((t for suffix, t in MAX_MAGNITUDE_BY_UNIT if name.endswith(suffix)), MAX_MAGNITUDE_OTHER)
        if name != "seed" and abs(v) > top:
            raise _Invalid(field, f"must be within +-{top:.12g}, got {v!r}")


def _check_extent(sc: Scenario) -> None:
    points: list[tuple[str, config.Vec3]] = []
    if sc.world.tower is not None:
        points.append(("world.tower.position_m", sc.world.tower.position_m))
    for group in ("obstacles", "distractors"):
        points += [
            (_idx(f"world.{group}", i) + ".center_m", b.center_m)
            for i, b in enumerate(getattr(sc.world, group))
        ]
    points += [(_idx("human.path", i) + ".position_m", k.position_m) for i, k in enumerate(sc.human.path)]
    points += [(_idx("uavs", i) + ".start_m", u.start_m) for i, u in enumerate(sc.uavs)]
    for field, p in points:
        for k, v in enumerate(p):
            if abs(v) > WORLD_EXTENT_M:
                raise _Invalid(_idx(field, k), f"must be within +-{WORLD_EXTENT_M:g} m, got {v!r}")


_TOWER_MIN_LATTICE_M = 1e-3
"""The tower's lattice needs its legs this far from the tower's axis (half width minus the legs'
inset `core.obstacles.TOWER_LEG_INSET_M`) and this long: MuJoCo refuses shorter capsules ("fromto points
too close"), and the MJCF's 10 significant digits resolve 1e-6 m at the world's extent."""


def _check_world(sc: Scenario) -> None:
    tower = sc.world.tower
    if tower is not None:
        from dvnfc_cli.core.obstacles import TOWER_LEG_INSET_M, TOWER_LEG_RADIUS_M

        base = "world.tower"
        # rounded: 0.141 m, not 0.14100000000000001
        min_height = round(2.0 * TOWER_LEG_RADIUS_M + _TOWER_MIN_LATTICE_M, 6)
        if tower.height_m < min_height:
            raise _Invalid(
                f"{base}.height_m",
                f"must be >= {min_height:.4g} (the tower's legs, capsules of radius "
                f"{TOWER_LEG_RADIUS_M:g} m, need a length), got {tower.height_m!r}",
            )
        min_half_width = round(TOWER_LEG_INSET_M + _TOWER_MIN_LATTICE_M, 6)
        for name in ("base_half_width_m", "top_half_width_m"):
            value = getattr(tower, name)
            if value < min_half_width:
                raise _Invalid(
                    f"{base}.{name}",
                    f"must be >= {min_half_width:.4g} (the tower's legs stand {TOWER_LEG_INSET_M:.4g} m "
                    f"inside its faces: a thinner tower leaves no room for its lattice), got {value!r}",
                )
        if tower.top_half_width_m > tower.base_half_width_m:
            raise _Invalid(
                f"{base}.top_half_width_m",
                f"must be <= base_half_width_m ({tower.base_half_width_m!r}): the tower tapers upwards",
            )
        if tower.platform_overhang_m < 0:
            raise _Invalid(f"{base}.platform_overhang_m", f"must be >= 0, got {tower.platform_overhang_m!r}")
        for i, h in enumerate(tower.platform_heights_m):
            if not 0 < h <= tower.height_m:
                raise _Invalid(
                    _idx(f"{base}.platform_heights_m", i),
                    f"must be in (0, height_m = {tower.height_m!r}], got {h!r}",
                )
    for group in ("obstacles", "distractors"):
        for i, box in enumerate(getattr(sc.world, group)):
            for k, h in enumerate(box.half_size_m):
                if h <= 0:
                    raise _Invalid(
                        _idx(_idx(f"world.{group}", i) + ".half_size_m", k), f"must be > 0, got {h!r}"
                    )
    for i, d in enumerate(sc.world.distractors):
        field = _idx("world.distractors", i) + ".color"
        if not d.color:
            raise _Invalid(field, "must not be empty")
        try:
            color_rgb(d.color, field=field)
        except ScenarioError as err:
            raise _Invalid(field, err.reason) from None


def _check_human(sc: Scenario) -> None:
    if sc.human.uniform not in UNIFORMS:
        raise _Invalid("human.uniform", f"{sc.human.uniform!r} is not one of: {', '.join(UNIFORMS)}")
    path = sc.human.path
    if not path:
        raise _Invalid("human.path", "must have at least one keyframe")
    if path[0].t_s < 0:
        raise _Invalid("human.path[0].t_s", f"must be >= 0, got {path[0].t_s!r}")
    for i, kf in enumerate(path):
        if i > 0 and kf.t_s <= path[i - 1].t_s:
            raise _Invalid(_idx("human.path", i) + ".t_s", f"must be greater than {path[i - 1].t_s!r}")
        if kf.position_m[2] < 0:
            raise _Invalid(
                _idx("human.path", i) + ".position_m",
                f"z must be >= 0 (the ground), got {kf.position_m[2]!r}",
            )
    # he walks round the obstacles and distractors, or over a flat one, not through them (the
    # tower he climbs): his knees and his torso centre stay out of every box
    import numpy as np

    up = [np.array([0.0, 0.0, h * sc.human.torso_height_m]) for h in WORKER_BODY_CHECK_HEIGHTS]
    for what, box in _solids(sc.world):
        if not what.startswith(("world.obstacles", "world.distractors")):
            continue
        for i, kf in enumerate(path):
            a = np.asarray(path[i - 1].position_m if i else kf.position_m, dtype=float)
            z = np.asarray(kf.position_m, dtype=float)
            if any(
                box.segment_distance_m(a + h, z + h, WORKER_PATH_STEP_M) < -WORKER_PATH_STEP_M for h in up
            ):
                where = f"the way from human.path[{i - 1}] to here runs through" if i else "his start is in"
                raise _Invalid(
                    _idx("human.path", i) + ".position_m",
                    f"{list(kf.position_m)}: {where} {what} "
                    "(the worker walks round the boxes, or over a flat one)",
                )
    for i in range(1, len(path)):
        prev, kf = path[i - 1], path[i]
        dist_m = math.dist(kf.position_m, prev.position_m)
        speed = dist_m / (kf.t_s - prev.t_s)
        if speed > MAX_WORKER_SPEED_MPS:
            raise _Invalid(
                _idx("human.path", i),
                f"{dist_m:.3g} m in {kf.t_s - prev.t_s:.3g} s from the keyframe before is "
                f"{speed:.3g} m/s; a worker moves at most {MAX_WORKER_SPEED_MPS:g} m/s (a typo in t_s?)",
            )


def is_valid_name(value: str) -> bool:
    """Whether `value` passes as a scenario `name` ([a-z0-9_]+, at most MAX_NAME_LEN)."""
    return _NAME_RE.fullmatch(value) is not None and len(value) <= MAX_NAME_LEN


def _is_reserved_uav_id(uid: str) -> bool:
    return uid in RESERVED_UAV_IDS or uid.endswith(EST_TRACK_SUFFIX)


def is_valid_uav_id(uid: str) -> bool:
    """Whether `uid` passes as a UAV id: a valid name that is not reserved for the worker."""
    return is_valid_name(uid) and not _is_reserved_uav_id(uid)


def _check_name(field: str, value: str) -> None:
    if not _NAME_RE.fullmatch(value):
        raise _Invalid(field, f"{value!r} must match [a-z0-9_]+")
    if len(value) > MAX_NAME_LEN:
        raise _Invalid(
            field, f"must be at most {MAX_NAME_LEN} characters (it names files), got {len(value)} characters"
        )


def _solids(world: config.WorldConfig) -> list[tuple[str, WorldGeometry]]:
    """What a UAV's collision sphere collides with in the MuJoCo world (the ground aside), as
    `(what, WorldGeometry of one box)`: the boxes of `core.obstacles` (the tower's slabs, which hold
    its lattice, its walkways, the obstacles) and the distractor boxes, which are solid too."""
    from dvnfc_cli.core.obstacles import Box, WorldGeometry, platform_boxes, tower_boxes

    boxes: list[tuple[str, Box]] = []
    tower = world.tower
    if tower is not None:
        boxes += [("the tower", b) for b in tower_boxes(tower)]
        boxes += [
            (f"the walkway at world.tower.platform_heights_m[{i}] = {h!r} m", b)
            for i, (h, b) in enumerate(zip(tower.platform_heights_m, platform_boxes(tower), strict=True))
        ]
    for group in ("obstacles", "distractors"):
        boxes += [
            (_idx(f"world.{group}", j), Box(b.center_m, b.half_size_m))
            for j, b in enumerate(getattr(world, group))
        ]
    return [(what, WorldGeometry((b,))) for what, b in boxes]


def _check_uavs(sc: Scenario) -> None:
    if not sc.uavs:
        raise _Invalid("uavs", "must list at least one UAV")
    radius = sc.uav_model.collision_radius_m
    solids = _solids(sc.world)
    seen: dict[str, int] = {}
    for i, uav in enumerate(sc.uavs):
        base = _idx("uavs", i)
        _check_name(f"{base}.id", uav.id)
        if _is_reserved_uav_id(uav.id):
            raise _Invalid(
                f"{base}.id",
                f"{uav.id!r} is reserved (it would share the run log's topics or trajectory files "
                f"with the worker's: {', '.join(sorted(RESERVED_UAV_IDS))}, or end in {EST_TRACK_SUFFIX})",
            )
        if uav.id in seen:
            raise _Invalid(f"{base}.id", f"duplicate UAV id {uav.id!r} (also uavs[{seen[uav.id]}])")
        seen[uav.id] = i
        p = uav.start_m
        if p[2] < 0:
            raise _Invalid(f"{base}.start_m", f"z must be >= 0 (the ground), got {p[2]!r}")
        for what, solid in solids:
            if solid.distance_m(p) < radius:
                raise _Invalid(
                    f"{base}.start_m",
                    f"{list(p)} is inside {what} (or within the UAV collision radius {radius!r} m of it)",
                )
        feet = sc.human.path[0].position_m
        s = sc.human.torso_height_m
        lift = min(max(p[2] - feet[2], 0.0), WORKER_HEIGHT * s)  # nearest point of his axis
        near_m = radius + WORKER_HALF_WIDTH * s
        if math.dist(p, (feet[0], feet[1], feet[2] + lift)) < near_m:
            raise _Invalid(
                f"{base}.start_m",
                f"{list(p)} is within {round(near_m, 3)!r} m of the worker where he starts (human.path[0]: "
                "the UAV's collision radius and half his width)",
            )
        for j in range(i):
            other = sc.uavs[j].start_m
            if math.dist(p, other) < 2.0 * radius:
                raise _Invalid(
                    f"{base}.start_m",
                    f"{list(p)} is within {2.0 * radius!r} m (two collision radii) of uavs[{j}].start_m",
                )


def _check_controller(sc: Scenario) -> None:
    c = sc.controller
    if not 0 <= c.keep < c.window:
        raise _Invalid("controller.keep", f"must satisfy 0 <= keep < window ({c.window}), got {c.keep}")
    if c.eta_plus <= 1.0:
        raise _Invalid("controller.eta_plus", f"must be > 1, got {c.eta_plus!r}")
    if not 0.0 < c.eta_minus < 1.0:
        raise _Invalid("controller.eta_minus", f"must be in (0, 1), got {c.eta_minus!r}")
    if c.delta_min > c.delta_max:
        raise _Invalid("controller.delta_min", f"must be <= delta_max ({c.delta_max!r}), got {c.delta_min!r}")
    if c.fov_margin_deg >= sc.camera.vfov_deg / 2.0:
        raise _Invalid(
            "controller.fov_margin_deg",
            f"must be < half the camera vfov ({sc.camera.vfov_deg / 2.0!r} deg), got {c.fov_margin_deg!r}",
        )
    for i, h in enumerate(c.search_heights_m):
        if h > MAX_SEARCH_HEIGHT_M:
            raise _Invalid(
                _idx("controller.search_heights_m", i), f"must be <= {MAX_SEARCH_HEIGHT_M}, got {h!r}"
            )
    if c.rigid_offsets_m and len(c.rigid_offsets_m) != len(sc.uavs):
        raise _Invalid(
            "controller.rigid_offsets_m",
            f"must be empty or give one offset per UAV ({len(sc.uavs)}), got {len(c.rigid_offsets_m)}",
        )


def _check_camera_fusion_model(sc: Scenario) -> None:
    cam = sc.camera
    if not 0.0 < cam.vfov_deg < 180.0:
        raise _Invalid("camera.vfov_deg", f"must be in (0, 180), got {cam.vfov_deg!r}")
    if not -90.0 <= cam.pitch_deg <= 90.0:
        raise _Invalid("camera.pitch_deg", f"must be in [-90, 90], got {cam.pitch_deg!r}")
    if not cam.pixel_sigma_px > 0.0:
        raise _Invalid(
            "camera.pixel_sigma_px",
            f"must be > 0, got {cam.pixel_sigma_px!r} (without pixel noise the observation model's "
            "covariance would be singular)",
        )
    if cam.depth_sigma_a_m == 0.0 and cam.depth_sigma_b_per_m == 0.0:
        raise _Invalid(
            "camera.depth_sigma_a_m",
            "depth_sigma_a_m and depth_sigma_b_per_m must not both be 0 (without depth noise the "
            "observation model's covariance would be singular)",
        )
    if not sc.detector.profile:
        raise _Invalid("detector.profile", "must not be empty")
    from dvnfc_cli.io.profiles import load_profile

    try:
        load_profile(sc.detector.profile)  # a name, or a file that exists and parses
    except InputError as err:
        raise _Invalid("detector.profile", str(err)) from None
    if not 0.0 <= sc.fusion.comm_drop_prob <= 1.0:
        raise _Invalid("fusion.comm_drop_prob", f"must be in [0, 1], got {sc.fusion.comm_drop_prob!r}")
    m = sc.uav_model
    if 4.0 * m.max_rotor_thrust_n <= m.mass_kg * _G_MPS2:
        raise _Invalid(
            "uav_model.max_rotor_thrust_n",
            f"4 rotors of {m.max_rotor_thrust_n!r} N cannot lift {m.mass_kg!r} kg",
        )
    if not 0.0 < m.max_tilt_deg < 90.0:
        raise _Invalid("uav_model.max_tilt_deg", f"must be in (0, 90), got {m.max_tilt_deg!r}")


# Rates the closed loop (sim/loop.py) serves on the control clock, at most once per control tick.
_PER_TICK_RATES: tuple[tuple[str, str], ...] = (
    ("camera.rate_hz", "at most one camera frame per tick"),
    ("fusion.comm_rate_hz", "at most one broadcast per tick"),
    ("sim.clearance_rate_hz", "at most one clearance sample per tick"),
    ("tracker.replan_hz", "the MPC is re-solved at most once per tick"),
)


def _check_rates(sc: Scenario) -> None:
    rate = sc.tracker.rate_hz
    physics = sc.sim.physics_hz
    if sc.duration_s * rate < 1.0 - 1e-9:  # a run is whole control ticks (rounded): at least one
        raise _Invalid(
            "duration_s",
            f"must be at least one control period ({1.0 / rate:g} s at tracker.rate_hz {rate:g}), "
            f"got {sc.duration_s!r}",
        )
    if physics > MAX_PHYSICS_HZ:
        raise _Invalid("sim.physics_hz", f"must be <= {MAX_PHYSICS_HZ:g}, got {physics!r}")
    ratio = physics / rate
    steps = round(ratio)
    if steps < 1 or abs(ratio - steps) > 1e-9 * ratio:
        nearest = sorted({k * rate for k in (math.floor(ratio), math.ceil(ratio)) if k >= 1})
        raise _Invalid(
            "sim.physics_hz",
            f"must be a whole multiple of tracker.rate_hz ({rate!r}), got {physics!r} (nearest valid: "
            f"{' or '.join(f'{v:g}' for v in nearest)}): the physics advances a whole number of steps "
            "per control tick",
        )
    for path, what in _PER_TICK_RATES:
        value = _get(sc, path)
        if value > rate:
            raise _Invalid(
                path,
                f"must be <= tracker.rate_hz ({rate!r}), got {value!r}: the simulation loop ticks at "
                f"tracker.rate_hz, {what}",
            )


# The fields each fault kind needs; any other optional field must stay unset.
_FAULT_NEEDS: dict[FaultKind, tuple[str, ...]] = {
    FaultKind.CAMERA_DROPOUT: ("uav", "from_s", "to_s"),
    FaultKind.COMM_LOSS: ("from_s", "to_s"),
    FaultKind.UAV_FAILURE: ("uav", "at_s"),
    FaultKind.ODOM_NOISE: ("sigma_m",),
}
_FAULT_MAY: dict[FaultKind, tuple[str, ...]] = {
    FaultKind.CAMERA_DROPOUT: (),
    FaultKind.COMM_LOSS: ("uav",),
    FaultKind.UAV_FAILURE: ("mode",),
    FaultKind.ODOM_NOISE: ("uav", "from_s", "to_s"),
}


def _check_faults(sc: Scenario) -> None:
    ids = [u.id for u in sc.uavs]
    mode_default = _fields(config.FaultConfig)["mode"].default
    for i, f in enumerate(sc.faults):
        base = _idx("faults", i)
        for name in _FAULT_NEEDS[f.kind]:
            if getattr(f, name) is None:
                raise _Invalid(f"{base}.{name}", f"required for a {f.kind.value} fault")
        allowed = set(_FAULT_NEEDS[f.kind]) | set(_FAULT_MAY[f.kind]) | {"kind"}
        for name in _fields(config.FaultConfig):
            unset = mode_default if name == "mode" else None
            if name not in allowed and getattr(f, name) != unset:
                article = "an" if f.kind.value[:1] in "aeiou" else "a"
                raise _Invalid(f"{base}.{name}", f"not used by {article} {f.kind.value} fault")
        if f.uav is not None and f.uav not in ids:
            close = difflib.get_close_matches(f.uav, ids, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else f" (UAVs: {', '.join(ids)})"
            raise _Invalid(f"{base}.uav", f"unknown UAV {f.uav!r}{hint}")
        for name in ("from_s", "at_s"):
            v = getattr(f, name)
            if v is not None and v < 0:
                raise _Invalid(f"{base}.{name}", f"must be >= 0, got {v!r}")
        if (f.from_s is None) != (f.to_s is None):
            missing = "to_s" if f.to_s is None else "from_s"
            raise _Invalid(f"{base}.{missing}", "from_s and to_s go together")
        if f.from_s is not None and f.to_s is not None and f.to_s <= f.from_s:
            raise _Invalid(f"{base}.to_s", f"must be greater than from_s ({f.from_s!r})")
        if f.sigma_m is not None and f.sigma_m < 0:
            raise _Invalid(f"{base}.sigma_m", f"must be >= 0, got {f.sigma_m!r}")
        if f.mode not in FAILURE_MODES:
            raise _Invalid(f"{base}.mode", f"{f.mode!r} is not one of: {', '.join(FAILURE_MODES)}")
    _check_shadowed_faults(sc.faults)


def _check_shadowed_faults(faults: Sequence[config.FaultConfig]) -> None:
    """An entry that can never take effect is a mistake, not a no-op: an odom_noise entry whose
    UAVs and window an earlier one covers (the first entry whose window holds the time wins; the
    events would still say the later one started), a second uav_failure of one UAV."""

    def covers(a: config.FaultConfig, b: config.FaultConfig) -> bool:
        lo_a = -math.inf if a.from_s is None else a.from_s
        hi_a = math.inf if a.to_s is None else a.to_s
        lo_b = -math.inf if b.from_s is None else b.from_s
        hi_b = math.inf if b.to_s is None else b.to_s
        return (a.uav is None or a.uav == b.uav) and lo_a <= lo_b and hi_b <= hi_a

    for j, b in enumerate(faults):
        for i, a in enumerate(faults[:j]):
            if a.kind is not b.kind:
                continue
            if b.kind is config.FaultKind.ODOM_NOISE and covers(a, b):
                raise _Invalid(
                    _idx("faults", j),
                    f"never applies: faults[{i}] comes first and covers its UAVs and window (the first "
                    f"odom_noise entry whose window holds the time wins); list faults[{j}] before it",
                )
            if b.kind is config.FaultKind.UAV_FAILURE and a.uav == b.uav:
                raise _Invalid(_idx("faults", j), f"{b.uav} already fails in faults[{i}]")


def _check_expect(sc: Scenario) -> None:
    for key in sc.expect:
        field = f"expect.{key}"
        metric, sep, bound = key.rpartition("_")
        if not sep or bound not in ("min", "max"):
            raise _Invalid(field, "must end in _min or _max (`<metric>_min` / `<metric>_max`)")
        if metric not in METRIC_NAMES:
            close = difflib.get_close_matches(metric, METRIC_NAMES, n=1)
            hint = f" (did you mean '{close[0]}_{bound}'?)" if close else ""
            raise _Invalid(field, f"unknown metric {metric!r}{hint}")
        lo, hi = _METRIC_RANGE[metric]
        value = sc.expect[key]
        if (bound == "max" and value < lo) or (bound == "min" and value > hi):
            side = f"below its least value {lo:g}" if bound == "max" else f"above its largest value {hi:g}"
            raise _Invalid(field, f"{value:g} is {side}: no run can meet it")
        other = f"{metric}_max"
        if bound == "min" and other in sc.expect and value > sc.expect[other]:
            top = sc.expect[other]
            raise _Invalid(field, f"{value:g} is greater than expect.{other} ({top:g}): no run can meet both")


def _validate(sc: Scenario) -> None:
    _check_name("name", sc.name)
    _check_bounds(sc)
    _check_rates(sc)
    _check_extent(sc)
    _check_magnitudes(sc)
    _check_camera_fusion_model(sc)
    _check_world(sc)
    _check_human(sc)
    _check_uavs(sc)
    _check_controller(sc)
    _check_faults(sc)
    _check_expect(sc)


# ---------------------------------------------------------------------------------------------
# Overrides (`--set key.path=value`)
# ---------------------------------------------------------------------------------------------

_PATH_PART_RE = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[[0-9]+\])*)")


def _format_path(tokens: Sequence[str | int]) -> str:
    out = ""
    for t in tokens:
        out = _idx(out, t) if isinstance(t, int) else _key(out, t)
    return out


def override_key(text: str) -> str:
    """The key path of a `key.path=value` override as typed (`uavs[0].start_m`), unparsed."""
    return text.partition("=")[0].strip()


def parse_override(text: str) -> tuple[tuple[str | int, ...], Any]:
    """`"human.path[2].t_s=12"` -> `(("human", "path", 2, "t_s"), 12)`; the value is parsed as YAML."""
    key, sep, value_text = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise _Invalid("", f"--set expects key.path=value, got {text!r}")
    tokens: list[str | int] = []
    for part in key.split("."):
        m = _PATH_PART_RE.fullmatch(part)
        if m is None:
            raise _Invalid(
                key, f"not a key path (expected e.g. controller.lambda1 or uavs[0].start_m){FROM_SET}"
            )
        tokens.append(m.group(1))
        tokens.extend(int(i) for i in re.findall(r"\[([0-9]+)\]", m.group(2)))
    try:
        value = load_yaml(value_text)
    except yaml.YAMLError as err:
        why = yaml_error_text(err, "invalid YAML").removeprefix("invalid YAML")  # ": duplicate key ..."
        shown = value_text if len(value_text) <= 60 else f"{value_text[:57]}..."
        raise _Invalid(_format_path(tokens), f"cannot parse value {shown!r}{why}{FROM_SET}") from err
    return tuple(tokens), value


def _empty_container(tp: Any) -> Any:
    inner = _optional_inner(tp)
    tp = tp if inner is None else inner
    return [] if typing.get_origin(tp) is tuple else {}


def _apply_override(raw: dict[str, Any], tokens: Sequence[str | int], value: Any) -> None:
    """Set `value` at `tokens` in the raw scenario data, walking the schema along the way."""
    tp: Any = Scenario
    node: Any = raw
    path = ""
    for n, tok in enumerate(tokens):
        last = n == len(tokens) - 1
        inner = _optional_inner(tp)
        tp = tp if inner is None else inner
        child_default: Any = dataclasses.MISSING
        if isinstance(tok, str):
            child_path = _key(path, tok)
            if dataclasses.is_dataclass(tp) and isinstance(tp, type):
                flds = _fields(tp)
                if tok not in flds:
                    raise _Invalid(child_path, _unknown_key(tok, list(flds)) + FROM_SET)
                child_tp = _hints(tp)[tok]
                child_default = _field_default(flds[tok])
            elif typing.get_origin(tp) is dict:
                child_tp = typing.get_args(tp)[1]
            else:
                raise _Invalid(child_path, f"{path} is not a mapping, it has no key {tok!r}{FROM_SET}")
            if not isinstance(node, dict):
                raise _Invalid(
                    child_path, f"cannot set it: {path} in the scenario is {_describe(node)}{FROM_SET}"
                )
        else:
            child_path = _idx(path, tok)
            if typing.get_origin(tp) is not tuple:
                raise _Invalid(child_path, f"{path} is not a list, it cannot be indexed{FROM_SET}")
            item = _variable_tuple_item(tp)
            if item is None:
                fixed = typing.get_args(tp)
                if tok >= len(fixed):
                    raise _Invalid(
                        child_path, f"index out of range: {path} has {len(fixed)} values{FROM_SET}"
                    )
                item = fixed[tok]
            child_tp = item
            if not isinstance(node, list):
                raise _Invalid(
                    child_path, f"cannot set it: {path} in the scenario is {_describe(node)}{FROM_SET}"
                )
            if tok > len(node):
                raise _Invalid(
                    child_path,
                    f"index out of range: {path} has {len(node)} entries"
                    f" (use [{len(node)}] to append){FROM_SET}",
                )
            if tok == len(node):
                node.append(None)
        if last:
            node[tok] = value
            return
        present = node[tok] if isinstance(tok, int) else node.get(tok)
        if present is None:
            default_raw = None if child_default is dataclasses.MISSING else _to_raw(child_default)
            node[tok] = default_raw if default_raw is not None else _empty_container(child_tp)
        node = node[tok]
        tp = child_tp
        path = child_path


def _from_set(field: str, overridden: Sequence[str]) -> bool:
    return any(field == p or field.startswith((p + ".", p + "[")) for p in overridden)


def _resolve_profile(profile: str, base_dir: Path) -> str:
    """`detector.profile` with a relative profile file path made absolute against `base_dir`.

    Built-in names, absolute paths and what is neither a YAML file name nor an existing file (an
    unknown name, reported as such by validation) are returned as they are."""
    from dvnfc_cli.core.detector import PROFILES

    if not profile or profile.strip().lower() in PROFILES:
        return profile
    path = Path(profile)
    if path.is_absolute():
        return profile
    candidate = base_dir / path
    looks_like_file = path.suffix.lower() in (".yaml", ".yml") or len(path.parts) > 1
    if not (looks_like_file or candidate.is_file()):
        return profile
    return os.path.abspath(candidate)


def _normalise_uniform(raw: Any) -> None:
    """`human.uniform` in any case, and `grey` for `gray`, as distractor colours are read."""
    human = raw.get("human") if isinstance(raw, dict) else None
    if isinstance(human, dict) and isinstance(human.get("uniform"), str):
        name = human["uniform"].strip().lower()
        human["uniform"] = "gray" if name == "grey" else name


def _profile_given(raw: Any) -> bool:
    """Whether the scenario data names `detector.profile` (else it is the uniform's colour)."""
    detector = raw.get("detector") if isinstance(raw, dict) else None
    return isinstance(detector, dict) and "profile" in detector


def _valid(raw: Any, file: str, base_dir: Path | None) -> bool:
    """Whether the scenario data validates as it is (without overrides)."""
    try:
        _build(raw, file=file, overrides=(), base_dir=base_dir)
    except ScenarioError:
        return False
    return True


def _build(raw: Any, *, file: str, overrides: Sequence[str], base_dir: Path | None = None) -> Scenario:
    """Overrides, structure, then meaning. A relative `detector.profile` from the file is taken
    relative to `base_dir` (the file's directory), one from `--set` (or without `base_dir`)
    relative to the current directory; the Scenario holds it as an absolute path."""
    overridden: list[str] = []
    original = copy.deepcopy(raw) if overrides else None
    try:
        if overrides:
            if not isinstance(raw, dict):
                raise _Invalid("", f"expected a mapping at the top level, got {_describe(raw)}")
            for text in overrides:
                tokens, value = parse_override(text)
                _apply_override(raw, tokens, value)
                overridden.append(_format_path(tokens))
        _normalise_uniform(raw)
        sc = _convert_dataclass(raw, Scenario, "")
        assert isinstance(sc, Scenario)
        if not _profile_given(raw) and sc.human.uniform in UNIFORMS:  # look for what he wears
            sc = dataclasses.replace(sc, detector=dataclasses.replace(sc.detector, profile=sc.human.uniform))
        from_set = _from_set("detector.profile", overridden)
        base = base_dir if base_dir is not None and not from_set else Path.cwd()
        profile = _resolve_profile(sc.detector.profile, base)
        if profile != sc.detector.profile:
            sc = dataclasses.replace(sc, detector=dataclasses.replace(sc.detector, profile=profile))
        _validate(sc)
    except _Invalid as err:
        message = err.message
        if FROM_SET not in message and _from_set(err.field, overridden):
            message += FROM_SET
        elif (
            FROM_SET not in message
            and overridden
            and original is not None
            and _valid(original, file, base_dir)
        ):
            # a field the user did not set, made invalid by one that was set
            message += f"{AFTER_SETTING}{', '.join(overridden)})"
        raise ScenarioError(message, file=file, field=err.field) from None
    return sc


def with_override_origins(
    err: ScenarioError, overrides: Sequence[str], origins: Sequence[str]
) -> ScenarioError | None:
    """`err` naming the options its `overrides` came from (`origins[i]` for `overrides[i]`, e.g.
    `--set camera.vfov_deg`, `--duration`): a field that an option other than --set gave its
    value says `(from --duration)`, not `(from --set)`; an `(after setting ...)` tail names the
    options (repeats once). None if neither applies."""
    if FROM_SET in err.reason:
        last = [i for i, o in enumerate(overrides) if override_key(o) == err.field]
        if not last or origins[last[-1]].startswith("--set "):
            return None
        reason = err.reason.replace(FROM_SET, f" (from {origins[last[-1]]})")
        return ScenarioError(reason, file=err.file, field=err.field)
    head, sep, _ = err.reason.partition(AFTER_SETTING)
    if not sep:
        return None
    after = ", ".join(dict.fromkeys(origins))
    return ScenarioError(f"{head} (after {after})", file=err.file, field=err.field)


def load_scenario(path: Path | str, overrides: Sequence[str] = ()) -> Scenario:
    """Read, override (`key.path=value` strings, applied before validation) and validate a scenario file."""
    file = str(path)
    try:
        text = text_files.read_text(Path(path), max_bytes=text_files.MAX_CONFIG_BYTES)
    except FileNotFoundError:
        raise ScenarioError("no such file", file=file) from None
    except IsADirectoryError:
        raise ScenarioError("is a directory, not a scenario file", file=file) from None
    except UnicodeDecodeError as err:
        raise ScenarioError(text_files.not_text(err), file=file) from err
    except OSError as err:
        raise ScenarioError(f"cannot read: {err.strerror or err}", file=file) from err
    return scenario_from_yaml(text, source=file, overrides=overrides, base_dir=Path(path).parent)


def scenario_from_yaml(
    text: str, *, source: str, overrides: Sequence[str] = (), base_dir: Path | None = None
) -> Scenario:
    """Parse (safely, with the scenario files' loader) and validate scenario YAML: a file's
    text, or the resolved scenario in a log's metadata; `source` names it in errors, `base_dir`
    is where a relative `detector.profile` in it is looked for (see `_build`)."""
    try:
        raw = load_yaml(text)
    except yaml.YAMLError as err:
        raise ScenarioError(yaml_error_text(err), file=source) from err
    if raw is None:
        raise ScenarioError("empty (a scenario needs at least `name` and `uavs`)", file=source)
    return _build(raw, file=source, overrides=overrides, base_dir=base_dir)


def scenario_from_dict(data: Any, *, source: str = "<dict>", overrides: Sequence[str] = ()) -> Scenario:
    """Validate raw scenario data (e.g. the resolved scenario embedded in a log). `data` is not modified."""
    return _build(copy.deepcopy(data), file=source, overrides=overrides)


# ---------------------------------------------------------------------------------------------
# The resolved dump
# ---------------------------------------------------------------------------------------------

_TOP_ORDER = (
    "name",
    "description",
    "duration_s",
    "seed",
    "world",
    "human",
    "uavs",
    "camera",
    "detector",
    "kalman",
    "fusion",
    "controller",
    "tracker",
    "uav_model",
    "sim",
    "faults",
    "expect",
)


def _to_raw(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _to_raw(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, tuple | list):
        return [_to_raw(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _to_raw(v) for k, v in value.items()}
    return value


def scenario_to_dict(sc: Scenario) -> dict[str, Any]:
    """Plain data with every default filled in: enums as strings, tuples as lists, SPEC key order."""
    raw = _to_raw(sc)
    assert isinstance(raw, dict)
    order = {k: i for i, k in enumerate(_TOP_ORDER)}
    return {k: raw[k] for k in sorted(raw, key=lambda k: (order.get(k, len(order)), k))}


def _flowify(value: Any, *, in_list: bool = False) -> Any:
    """Vectors and small list entries in flow style (`[x, y, z]`, `- {t_s: 0.0, ...}`) for readability."""
    scalar = (str, int, float, bool, type(None))
    if isinstance(value, list):
        if all(isinstance(v, scalar) for v in value):
            return _FlowList(value)
        if all(isinstance(v, list) and all(isinstance(x, scalar) for x in v) for v in value):
            return _FlowList([_FlowList(v) for v in value])
        return [_flowify(v, in_list=True) for v in value]
    if isinstance(value, dict):
        simple = all(
            isinstance(v, scalar) or (isinstance(v, list) and all(isinstance(x, scalar) for x in v))
            for v in value.values()
        )
        if in_list and simple:
            return _FlowDict({k: _flowify(v) for k, v in value.items()})
        return {k: _flowify(v) for k, v in value.items()}
    return value


def dump_scenario_yaml(sc: Scenario) -> str:
    """The fully resolved scenario as YAML (what a run directory's scenario.yaml holds)."""
    text: str = yaml.dump(
        _flowify(scenario_to_dict(sc)), Dumper=_Dumper, sort_keys=False, allow_unicode=True, width=110
    )
    return text


# ---------------------------------------------------------------------------------------------
# The corpus
# ---------------------------------------------------------------------------------------------


class ScenarioInfo(NamedTuple):
    name: str
    path: Path
    description: str


def packaged_scenario_dir() -> Path:
    """The directory of the packaged scenario corpus (`scenarios/`, installed as `dvnfc_scenarios`)."""
    return Path(str(resources.files("dvnfc_scenarios")))


def default_scenario_path() -> Path:
    """The paper's tower inspection scenario, packaged so it is found from any directory."""
    return packaged_scenario_dir() / f"{_DEFAULT_SCENARIO}.yaml"


def _corpus_dirs(dirs: Sequence[Path | str] | None) -> list[Path]:
    if dirs is None:
        return [Path("scenarios"), packaged_scenario_dir()]
    return [Path(d) for d in dirs]


def _scenario_files(dirs: Sequence[Path | str] | None) -> Iterator[Path]:
    """YAML files of the corpus directories, first directory first, each file once."""
    seen: set[Path] = set()
    for d in _corpus_dirs(dirs):
        if not d.is_dir():
            continue
        for p in sorted([*d.glob("*.yaml"), *d.glob("*.yml")]):
            key = p.resolve()
            if key not in seen and p.is_file():
                seen.add(key)
                yield p


def _peek_info(path: Path) -> ScenarioInfo:
    """Name and description without full validation (an invalid file still lists)."""
    try:
        raw = load_yaml(text_files.read_text(path, max_bytes=text_files.MAX_CONFIG_BYTES))
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return ScenarioInfo(path.stem, path, "(unreadable)")
    if not isinstance(raw, dict):
        return ScenarioInfo(path.stem, path, "")
    name = raw.get("name")
    desc = raw.get("description")

    def printable(text: str) -> str:  # an invalid file still lists: a lone surrogate as its escape
        return text.encode("utf-8", "backslashreplace").decode("utf-8")

    return ScenarioInfo(
        printable(name) if isinstance(name, str) else path.stem,
        path,
        printable(" ".join(desc.split())) if isinstance(desc, str) else "",
    )


def list_scenarios(dirs: Sequence[Path | str] | None = None) -> list[ScenarioInfo]:
    """`(name, path, description)` of every scenario file in `dirs`.

    Default: ./scenarios, then the packaged corpus; a file reached twice is listed once."""
    return [_peek_info(p) for p in _scenario_files(dirs)]


def names_a_file(arg: str | Path) -> bool:
    """Whether a scenario argument is a file path (a separator, a .yaml/.yml suffix, or something
    there), not a corpus name: `resolve_scenario` takes it as the file, never a corpus scenario."""
    text, path = str(arg), Path(arg)
    return "/" in text or "\\" in text or path.suffix in (".yaml", ".yml") or path.exists()


def resolve_scenario(arg: str | Path | None, *, dirs: Sequence[Path | str] | None = None) -> Path:
    """None -> the default scenario; an existing path -> itself; a bare name -> that file of the corpus."""
    if arg is None:
        return default_scenario_path()
    path = Path(arg)
    if path.is_file():
        return path
    text = str(arg)
    if names_a_file(arg):
        if path.is_dir():
            raise ScenarioError("is a directory, not a scenario file", file=text)
        if path.exists():  # a FIFO, a device such as /dev/null
            raise ScenarioError(
                "is not a regular file (a device or a pipe): a scenario is a YAML file", file=text
            )
        raise ScenarioError("no such file", file=text)
    infos = list_scenarios(dirs)
    for info in infos:
        if info.path.stem == text:
            return info.path
    for info in infos:
        if info.name == text:
            return info.path
    names = sorted({i.path.stem for i in infos})
    close = difflib.get_close_matches(text, names, n=1)
    hint = f"did you mean {close[0]!r}?" if close else f"known: {', '.join(names) or 'none'}"
    raise ScenarioError(f"not a file and not a scenario of the corpus ({hint})", file=text)


# ---------------------------------------------------------------------------------------------
# The key reference (docs/scenarios.md)
# ---------------------------------------------------------------------------------------------


class KeyDoc(NamedTuple):
    path: str
    type: str
    default: str
    doc: str


# Meanings of the keys whose config.py field has no attribute docstring. A docstring in
# config.py wins; prefer adding one there when you add a field.
_KEY_DOCS: dict[str, str] = {
    "name": f"Scenario name, [a-z0-9_]+, at most {MAX_NAME_LEN} characters; used in run directory names "
    "and goldens.",
    "description": "Free text shown by `dvnfc scenarios list`.",
    "duration_s": "Simulated time of a run.",
    "seed": "Seed of the one random generator of a run (overridden by `--seed`).",
    "world": "Static world around the worker.",
    "world.tower": "The power-line tower; null (the default) for open ground.",
    "world.tower.position_m": "Centre of the tower's base (world frame).",
    "world.tower.height_m": "Height of the tower; at least twice the radius of its legs "
    "(`TOWER_LEG_RADIUS_M` of dvnfc_cli/core/obstacles.py, 0.07 m) plus 1 mm.",
    "world.tower.base_half_width_m": "Half width of the square footprint at the ground; at least the "
    "inset of the tower's legs from its faces (`TOWER_LEG_INSET_M` of dvnfc_cli/core/obstacles.py, 0.0717 m) "
    "plus 1 mm.",
    "world.tower.top_half_width_m": "Half width of the square section at the top; at least the inset of "
    "the tower's legs plus 1 mm, at most base_half_width_m.",
    "world.tower.platform_heights_m": "Walkways around the tower at these heights (their top surface).",
    "world.tower.platform_overhang_m": "How far a walkway reaches out of the tower faces.",
    "world.obstacles": "Static boxes the UAVs must keep clear of.",
    "world.obstacles[i].center_m": "Centre of the box.",
    "world.obstacles[i].half_size_m": "Half extents of the box along x, y, z.",
    "world.distractors": "Coloured boxes that are not the worker (cones, tarps): they test the detector.",
    "world.distractors[i].center_m": "Centre of the box.",
    "world.distractors[i].half_size_m": "Half extents of the box along x, y, z.",
    "world.distractors[i].color": "Colour name of the distractor (e.g. orange, the uniform's colour).",
    "human": "The worker: uniform and motion.",
    "human.path": "Piecewise-linear keyframes of the feet position; t_s strictly increasing, first t_s >= 0. "
    "The worker holds the last keyframe after its time. He walks round the obstacles and distractors "
    "or over a flat one (his knees and torso centre, at "
    f"{' and '.join(f'{h:g}' for h in WORKER_BODY_CHECK_HEIGHTS)} torso heights, stay out of every "
    "box); the tower he may climb. Between two keyframes he moves at most "
    f"{MAX_WORKER_SPEED_MPS:g} m/s (a sprint: faster is a typo).",
    "human.path[i].t_s": "Time of the keyframe.",
    "uavs": "The team; at least one UAV.",
    "uavs[i].id": f"UAV id, [a-z0-9_]+, at most {MAX_NAME_LEN} characters, unique; names its topics "
    "(`/uav1/odom`) and files (`trajectories/uav1.tum`). Not one of "
    f"{', '.join(sorted(RESERVED_UAV_IDS))} and not ending in `{EST_TRACK_SUFFIX}` (the worker's "
    "topics and files).",
    "uavs[i].start_m": "Take-off position (world): the UAV's collision sphere "
    "(uav_model.collision_radius_m) there must clear the tower (the stacked boxes of core.obstacles "
    "that hold its lattice), its walkways, the obstacles and the distractors, and stay that far plus "
    f"half his width ({WORKER_HALF_WIDTH:g} torso heights) from the worker's axis where he starts. z >= 0; "
    "a start lower "
    f"than {UAV_REST_HEIGHT_M} m (the body's height standing on its feet) stands the UAV on the "
    "ground there.",
    "camera": "Each UAV's forward RGB-D camera.",
    "camera.width_px": f"Image width ({MIN_IMAGE_SIDE_PX} to {MAX_IMAGE_SIDE_PX}).",
    "camera.height_px": f"Image height ({MIN_IMAGE_SIDE_PX} to {MAX_IMAGE_SIDE_PX}).",
    "camera.vfov_deg": "Vertical field of view.",
    "detector": "The uniform's colour-blob detector.",
    "detector.min_area_px": "Smallest blob area that counts as a detection.",
    "kalman": "Each UAV's local Kalman filter (constant-velocity worker model).",
    "kalman.init_vel_sigma_mps": "Initial velocity standard deviation of a new filter.",
    "fusion": "Multi-UAV fusion of the team's estimates (paper Algorithm 1) and its comms model.",
    "fusion.enabled": "false: each UAV uses only its own filter.",
    "fusion.comm_rate_hz": "Rate at which each UAV publishes its fused estimate to its teammates; at "
    "most tracker.rate_hz (the simulation loop broadcasts at most once per control tick).",
    "fusion.comm_latency_s": "Delay of every message between UAVs.",
    "fusion.comm_drop_prob": "Probability that a message between UAVs is lost, in [0, 1].",
    "fusion.mode": "paper: Algorithm 1 verbatim; aged: teammates' estimates predicted to now by their age.",
    "fusion.process_pos_sigma_m": "Process noise of the fused filter's position per fusion step "
    "(the paper's R).",
    "controller": "The formation controller: cost (paper eq. 5) minimised with iRPROP+.",
    "controller.variant": "dvnfc: the paper's terms plus safety and visibility terms; "
    "paper: the paper's three terms only; rigid: fixed offsets around the estimate.",
    "controller.standoff_m": "Desired distance from each UAV to the worker.",
    "controller.lambda1": "Weight of the distance and smoothness terms (paper Table I).",
    "controller.lambda2": "Weight of the UAV's own state covariance term det(R_h) (paper Table I). "
    "A constant of the cost (R_h does not depend on the position chosen): it changes the cost's "
    "value, never the position.",
    "controller.lambda3": "Weight of the team's observation covariance term det(O_h) (paper Table I). "
    "paper variant only: the dvnfc variant weights its log-det observation term by "
    "`controller.observation_weight`.",
    "controller.imax_moving": "iRPROP+ iterations per control step while the worker moves "
    f"(at most {MAX_IRPROP_ITERATIONS}).",
    "controller.imax_stopped": "iRPROP+ iterations per control step while the worker stands "
    f"(at most {MAX_IRPROP_ITERATIONS}).",
    "controller.eta_plus": "Step growth factor when the gradient keeps its sign (> 1).",
    "controller.eta_minus": "Step shrink factor when the gradient flips its sign (in (0, 1)).",
    "controller.delta_max": "Largest step per coordinate.",
    "controller.delta_min": "Smallest step per coordinate.",
    "controller.delta_init": "Initial step per coordinate.",
    "controller.window": "The controller runs on the mean of the last `window` fused estimates.",
    "controller.keep": "Estimates kept for the next window: the controller runs every window - keep new "
    "estimates (paper: 22 and 12).",
    "controller.optimizer": "Resilient-propagation flavour (for ablations).",
    "controller.min_separation_m": "dvnfc variant: minimum distance between two UAVs' centres.",
    "controller.min_clearance_m": "dvnfc variant: minimum distance from a UAV's centre to the tower, "
    "walkways and obstacles. The metric min_obstacle_clearance_m is measured from the UAV's collision "
    "sphere (uav_model.collision_radius_m, 0.35 m): this less the radius is what it can show at best.",
    "controller.min_altitude_m": "dvnfc variant: minimum flight height of a UAV's centre above the ground.",
    "controller.safety_weight": "dvnfc variant: weight of the separation, clearance and altitude terms.",
    "controller.fov_margin_deg": "dvnfc variant: keep the worker this far inside the camera's "
    "vertical field of view.",
    "controller.line_of_sight": "dvnfc variant: penalise views of the worker blocked by the tower.",
    "controller.height_weight": "dvnfc variant: weight of the preferred-height term.",
    "tracker": "The MPC trajectory tracker (triple integrator per axis, input jerk).",
    "tracker.rate_hz": "Tracker and SO(3) controller rate: the simulation loop's tick. camera.rate_hz, "
    "fusion.comm_rate_hz, sim.clearance_rate_hz and replan_hz are at most this; sim.physics_hz is a "
    "whole multiple of it.",
    "tracker.horizon_s": f"Prediction horizon (at most {MAX_HORIZON_S:g}).",
    "tracker.horizon_steps": f"Steps over the horizon (at most {MAX_HORIZON_STEPS}).",
    "tracker.max_speed_xy_mps": "Horizontal speed limit.",
    "tracker.max_accel_xy_mps2": "Horizontal acceleration limit.",
    "tracker.max_speed_z_mps": "Vertical speed limit.",
    "tracker.max_accel_z_mps2": "Vertical acceleration limit.",
    "tracker.max_jerk_mps3": "Jerk limit (the MPC input).",
    "tracker.max_yaw_rate_radps": "Yaw rate limit.",
    "tracker.max_yaw_accel_radps2": "Yaw acceleration limit.",
    "uav_model": "The simulated quadrotor and its SO(3) controller gains.",
    "uav_model.mass_kg": "Mass.",
    "uav_model.inertia_kgm2": "Principal moments of inertia (body x, y, z).",
    "uav_model.arm_m": "Distance from the centre to each rotor.",
    "uav_model.max_rotor_thrust_n": "Thrust limit of one rotor (4 rotors must lift the mass).",
    "uav_model.motor_time_constant_s": "First-order lag of the rotor thrust.",
    "uav_model.drag_coeff_nspm": "Linear drag force per unit speed.",
    "uav_model.collision_radius_m": "Radius of the UAV's collision sphere (collisions, clearance, "
    "start checks).",
    "uav_model.kx": "SO(3) controller position gain.",
    "uav_model.kv": "SO(3) controller velocity gain.",
    "uav_model.ki": "SO(3) controller integral gain.",
    "uav_model.kr": "SO(3) controller attitude gain.",
    "uav_model.kw": "SO(3) controller angular-rate gain.",
    "sim": "Simulation rates, odometry noise, take-off and scoring settings.",
    "sim.odom_sigma_m": "Position noise of the simulated odometry.",
    "sim.odom_vel_sigma_mps": "Velocity noise of the simulated odometry.",
    "sim.settle_tol_m": "Standoff error below which the formation counts as settled (settling_time_s).",
    "faults": "Injected faults; the fields each kind needs are listed below.",
    "faults[i].kind": "camera_dropout | comm_loss | uav_failure | odom_noise.",
    "faults[i].from_s": "Start of the fault (camera_dropout, comm_loss; odom_noise optional).",
    "faults[i].to_s": "End of the fault, greater than from_s.",
    "faults[i].at_s": "uav_failure: time of the failure.",
    "faults[i].sigma_m": "odom_noise: extra position noise standard deviation, >= 0.",
}


@cache
def _attribute_docstrings() -> dict[tuple[str, str], str]:
    """`(class name, field name) -> docstring` from the string literals after fields in config.py."""
    tree = ast.parse(inspect.getsource(config))
    out: dict[tuple[str, str], str] = {}
    for node in tree.body:
        if not isinstance(node, ast.ClassDef):
            continue
        for stmt, nxt in zip(node.body, node.body[1:], strict=False):
            if (
                isinstance(stmt, ast.AnnAssign)
                and isinstance(stmt.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                out[(node.name, stmt.target.id)] = " ".join(nxt.value.value.split())
    return out


def _type_text(tp: Any) -> str:
    inner = _optional_inner(tp)
    if inner is not None:
        return f"{_type_text(inner)} or null"
    if dataclasses.is_dataclass(tp):
        return "mapping"
    if _is_enum(tp):
        return "enum: " + ", ".join(m.value for m in tp)
    origin = typing.get_origin(tp)
    if origin is tuple:
        item = _variable_tuple_item(tp)
        if item is not None:
            return "list of mappings" if dataclasses.is_dataclass(item) else f"list of {_type_text(item)}"
        args = typing.get_args(tp)
        if len(args) == 3 and all(a is float for a in args):
            return "[x, y, z] float"
        return f"list of {len(args)} {_type_text(args[0])}"
    if origin is dict:
        return f"mapping of {_type_text(typing.get_args(tp)[1])}"
    return str(getattr(tp, "__name__", tp))


def _flow_text(value: Any) -> str:
    """A compact YAML flow rendering of a raw value."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float | int):
        return repr(value)
    if isinstance(value, str):
        return value if value else '""'
    if isinstance(value, list):
        return "[" + ", ".join(_flow_text(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_flow_text(v)}" for k, v in value.items()) + "}"
    return str(value)


def _class_doc(cls: type) -> str:
    doc = cls.__doc__ or ""
    if doc.startswith(f"{cls.__name__}("):  # the dataclass-generated signature is no meaning
        return ""
    return " ".join(doc.split())


def _walk(cls: type, prefix: str, instance: Any) -> Iterator[KeyDoc]:
    hints = _hints(cls)
    docs = _attribute_docstrings()
    flds = list(dataclasses.fields(cls))
    if cls is Scenario:
        order = {k: i for i, k in enumerate(_TOP_ORDER)}
        flds.sort(key=lambda f: order.get(f.name, len(order)))
    for f in flds:
        path = _key(prefix, f.name)
        tp = hints[f.name]
        default = getattr(instance, f.name) if instance is not None else _field_default(f)
        inner = _optional_inner(tp) or tp
        item = _variable_tuple_item(inner)
        is_dc = dataclasses.is_dataclass(inner)
        if default is dataclasses.MISSING:
            default_text = "required"
        elif is_dc and default is not None:
            default_text = "(see keys below)"
        else:
            default_text = _flow_text(_to_raw(default))
        doc = docs.get((cls.__name__, f.name)) or _KEY_DOCS.get(path, "")
        if not doc and isinstance(inner, type) and dataclasses.is_dataclass(inner):
            doc = _class_doc(inner)
        if not doc and isinstance(item, type) and dataclasses.is_dataclass(item):
            doc = _class_doc(item)
        yield KeyDoc(path, _type_text(tp), default_text, doc)
        if is_dc and isinstance(inner, type):
            yield from _walk(inner, path, default if default not in (None, dataclasses.MISSING) else None)
        elif item is not None and dataclasses.is_dataclass(item) and isinstance(item, type):
            yield from _walk(item, f"{path}[i]", None)
        elif typing.get_origin(inner) is dict:
            value_type = _type_text(typing.get_args(inner)[1])
            yield KeyDoc(
                f"{path}.<metric>_min", value_type, "unset", "Lower bound on a metric of summary.json."
            )
            yield KeyDoc(
                f"{path}.<metric>_max", value_type, "unset", "Upper bound on a metric of summary.json."
            )


def scenario_key_table() -> list[KeyDoc]:
    """Every scenario key path with its type, default and meaning, from the dataclasses of config.py."""
    return list(_walk(Scenario, "", None))


_UNITS: tuple[tuple[str, str], ...] = (
    ("_mps3", "m/s^3"),
    ("_mps2", "m/s^2"),
    ("_mps", "m/s"),
    ("_radps", "rad/s"),
    ("_dps", "deg/s"),
    ("_kgm2", "kg m^2"),
    ("_kg", "kg"),
    ("_nspm", "N s/m"),
    ("_per_m", "1/m"),
    ("_hz", "Hz"),
    ("_deg", "deg"),
    ("_px", "px"),
    ("_ms", "ms"),
    ("_s", "s"),
    ("_m", "m"),
    ("_n", "N"),
)


def unit_of(path: str) -> str:
    """The unit a key's name carries (`controller.standoff_m` -> `m`), or "" for unitless keys."""
    last = re.sub(r"\[i\]$", "", path.rsplit(".", 1)[-1])
    if last.startswith("<metric>"):
        return "as the metric"
    for suffix, unit in _UNITS:
        if last.endswith(suffix):
            return unit
    return ""


_BEGIN = "<!-- BEGIN GENERATED KEY REFERENCE: python -m dvnfc_cli.scenario --write-docs -->"
_END = "<!-- END GENERATED KEY REFERENCE -->"
_DOCS_PATH = Path(__file__).resolve().parent.parent / "docs" / "scenarios.md"


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def render_key_reference() -> str:
    """The generated part of docs/scenarios.md: the key table and the metric names of `expect`."""
    lines = [
        _BEGIN,
        "",
        "| key | type | unit | default | meaning |",
        "|---|---|---|---|---|",
    ]
    for row in scenario_key_table():
        cells = (
            f"`{row.path}`",
            _cell(row.type),
            unit_of(row.path),
            f"`{_cell(row.default)}`",
            _cell(row.doc),
        )
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "Metric names an `expect` bound may use (`<metric>_min`, `<metric>_max`):",
        ", ".join(f"`{m}`" for m in METRIC_NAMES) + ".",
        "",
        "Fields of each fault kind (other optional fields must stay unset):",
        "",
    ]
    for kind, needs in _FAULT_NEEDS.items():
        may = _FAULT_MAY[kind]
        extra = f"; optional: {', '.join(f'`{n}`' for n in may)}" if may else ""
        lines.append(f"- `{kind.value}`: {', '.join(f'`{n}`' for n in needs)}{extra}")
    lines += ["", _END]
    return "\n".join(lines)


def render_scenario_docs(text: str | None = None) -> str:
    """docs/scenarios.md (or `text`) with its generated key reference replaced by the current one."""
    if text is None:
        text = _DOCS_PATH.read_text(encoding="utf-8")
    start = text.find(_BEGIN)
    end = text.find(_END)
    if start < 0 or end < start:
        raise ValueError(f"the docs have no generated section ({_BEGIN} ... {_END})")
    return text[:start] + render_key_reference() + text[end + len(_END) :]


def write_scenario_docs(path: Path = _DOCS_PATH) -> bool:
    """Refresh the generated section of `path`; True when the file changed."""
    old = path.read_text(encoding="utf-8")
    new = render_scenario_docs(old)
    if new != old:
        path.write_text(new, encoding="utf-8")
    return new != old


def _main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m dvnfc_cli.scenario", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--write-docs", action="store_true", help="refresh the key table of docs/scenarios.md"
    )
    parser.add_argument("--check-docs", action="store_true", help="exit 1 if docs/scenarios.md is stale")
    parser.add_argument("--docs", type=Path, default=_DOCS_PATH, help="the docs file (default: %(default)s)")
    args = parser.parse_args(argv)
    if args.write_docs:
        changed = write_scenario_docs(args.docs)
        print(f"{args.docs}: {'updated' if changed else 'up to date'}")
        return 0
    if args.check_docs:
        text = args.docs.read_text(encoding="utf-8")
        if render_scenario_docs(text) != text:
            print(f"{args.docs} is stale: run python -m dvnfc_cli.scenario --write-docs", file=sys.stderr)
            return 1
        return 0
    parser.print_help()
    return 2


if __name__ == "__main__":
    raise SystemExit(_main())
