"""The simulated world in MuJoCo (DESIGN 2): MJCF from a scenario, quadrotor physics, queries.

`build_mjcf(scenario)` writes the model: a ground plane, a lattice tower inside the conservative
frustum that `core.obstacles` assumes, walkways, obstacle and distractor boxes, the worker as
kinematic (mocap) capsules and one free-flying quadrotor per UAV with four filtered `general`
actuators (a `motor` with a first-order lag) and a forward camera. `World(scenario)` owns the
MjModel/MjData and answers the questions the closed loop asks: UAV state, collisions, clearance,
line of sight and geometric visibility of the worker.

Geom groups (what the renderer and the rays see):
  0 static world (ground, tower, walkways, obstacles, distractors)   rendered, blocks rays
  1 worker (mocap, contype 0: no physics)                            rendered
  2 UAV visuals (no physics)                                         rendered
  3 UAV collision sphere and landing feet                            hidden
  4 sites                                                            hidden
Contact bits: static world contype 1 / conaffinity 2; ground 4 / 4; UAV sphere 2 / 3 (touches
the static world and other UAVs, not the ground); UAV feet 4 / 0 (touch only the ground).
So a UAV hitting the tower, a walkway, an obstacle or another UAV makes a real contact, while
standing on the ground on its feet is not a collision (`on_ground`).

Frames: world ENU, body FLU, camera optical (z forward, x right, y down). A MuJoCo camera looks
along its -z with y up, so the MJCF camera is the optical frame turned by pi about x.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any
from xml.sax.saxutils import quoteattr

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from dvnfc_cli import config
from dvnfc_cli.core.finite import all_finite
from dvnfc_cli.core.geometry import R_body_cam, rot_to_quat, rot_z
from dvnfc_cli.core.obstacles import (
    PLATFORM_THICKNESS_M,
    TOWER_BRACE_RADIUS_M,
    TOWER_LEG_INSET_M,
    TOWER_LEG_RADIUS_M,
)
from dvnfc_cli.errors import InputError, ScenarioError
from dvnfc_cli.records import FloatArray, Intrinsics
from dvnfc_cli.sim.colors import UNIFORM_RGB, color_rgb
from dvnfc_cli.sim.human import HumanMotion, HumanPose
from dvnfc_cli.sim.state_kernels import STATE_FIELDS, contact_free, read_states

# -- appearance -------------------------------------------------------------------------------

_CLEARANCE_FAR_M = 1.0e4
"""The distance cut-off for the first geom asked by `min_clearance_m` (any world is smaller)."""
GROUND_RGB = (0.40, 0.47, 0.33)
STEEL_RGB = (0.55, 0.56, 0.58)
WALKWAY_RGB = (0.36, 0.36, 0.38)
OBSTACLE_RGB = (0.5, 0.42, 0.34)
STRIPE_RGB = (0.95, 0.95, 0.92)
HELMET_RGB = (0.96, 0.96, 0.96)
SKIN_RGB = (0.78, 0.64, 0.55)
DARK_RGB = (0.12, 0.12, 0.12)
UAV_RGB = (0.2, 0.2, 0.22)
SKY_TOP_RGB = (0.62, 0.74, 0.88)
SKY_HORIZON_RGB = (0.9, 0.92, 0.95)

# -- dimensions -------------------------------------------------------------------------------

TOWER_PANEL_M = 3.0
TOWER_MAX_PANELS = 6
"""4 legs + 12 braces per panel: at most 76 lattice geoms."""

ZNEAR_M = 0.05
ZFAR_M = 300.0
STAT_EXTENT_M = 10.0
"""`<statistic extent>`: MuJoCo's znear/zfar are fractions of it."""

CAMERA_MOUNT_M = (0.12, 0.0, -0.05)
"""Camera optical centre in the body frame: at the front, under the rotor plane."""
UAV_FOOT_RADIUS_M = 0.02
UAV_FOOT_Z_M = UAV_FOOT_RADIUS_M - config.UAV_REST_HEIGHT_M
"""Landing feet: a UAV resting on the ground has its body origin config.UAV_REST_HEIGHT_M up."""


_MOCAP_PARTS = ("torso", "leg_l", "leg_r", "arm_l", "arm_r")
"""The worker's mocap bodies (`worker_<part>`), in the order set_human poses them."""


@dataclass(frozen=True)
class WorkerBody:
    """The worker's proportions in metres for a torso height of 1.0 m (scaled with it).

    Heights are above the feet. They are chosen so that the centroid of the uniform-coloured
    silhouette (what the detector measures) lies close to the torso centre (1.0 m) from the
    viewpoints the UAVs have: dark boots, a long jacket, legs close together (two separate thin
    legs would vanish in the detector's opening at a distance), no dark gloves (a dark hand in
    front of the hip would cut the side-view silhouette in two).
    """

    hip_z: float = 0.92
    hip_y: float = 0.075
    leg_r: float = 0.07
    boot_top_z: float = 0.2
    torso_bottom_z: float = 0.90
    torso_top_z: float = 1.52
    torso_half_depth: float = 0.12
    torso_half_width: float = 0.17
    shoulder_z: float = 1.47
    shoulder_y: float = 0.225
    arm_r: float = 0.05
    arm_len: float = 0.55
    head_z: float = 1.64
    head_r: float = 0.1
    stripe_halfheight: float = 0.025
    leg_stripes_z: tuple[float, ...] = (0.45,)
    arm_stripe_from_shoulder: float = 0.14
    chest_stripes_z: tuple[float, ...] = (1.05, 1.33)


WORKER_BODY = WorkerBody()

_TORSO_POINTS_Z = (0.95, 1.2, 1.45)
"""Heights above the feet (unscaled) of the torso points `body_points_m` samples, each to the
left and to the right of the body's axis (`_TORSO_POINTS_Y`): the jacket's area, as many points
as the legs' and arms' together."""
_TORSO_POINTS_Y = 0.1
_LEG_POINTS_M = (0.25, 0.5, 0.68)
"""Distances from the hip down a leg (unscaled) of its sampled points."""
_ARM_POINTS_M = (0.25, 0.5)
"""Distances from the shoulder down an arm (unscaled) of its sampled points."""
BODY_RADIUS = 1.0
"""Every point of `body_points_m` lies within this (unscaled) of the torso centre: the arms
raised to climb reach 0.9."""


# -- small helpers ----------------------------------------------------------------------------


def _f(x: float) -> str:
    return f"{x:.10g}"


def _v(xs: Sequence[float] | FloatArray) -> str:
    return " ".join(_f(float(x)) for x in xs)


def _quat_wxyz_str(R: FloatArray) -> str:
    q = rot_to_quat(R)
    return _v([q[3], q[0], q[1], q[2]])


def standing_start_m(spec: config.UavSpec) -> FloatArray:
    """Where the UAV starts: `spec.start_m`, raised to stand on its feet when it is lower than
    that (z < config.UAV_REST_HEIGHT_M: on the ground, not in it)."""
    p = np.array(spec.start_m, dtype=np.float64)
    p[2] = max(p[2], config.UAV_REST_HEIGHT_M)
    return p


def _rotor_layout(uav: config.UavModelConfig) -> tuple[FloatArray, FloatArray]:
    from dvnfc_cli.core.so3 import rotor_layout

    pos, spin = rotor_layout(uav)
    return np.asarray(pos, dtype=np.float64).reshape(4, 3), np.asarray(spin, dtype=np.float64).reshape(4)


def initial_yaw_rad(scenario: config.Scenario, spec: config.UavSpec) -> float:
    """`yaw_deg` if given, else facing the worker's first keyframe (0 when right above it)."""
    if spec.yaw_deg is not None:
        return math.radians(spec.yaw_deg)
    target = scenario.human.path[0].position_m
    dx, dy = target[0] - spec.start_m[0], target[1] - spec.start_m[1]
    return math.atan2(dy, dx) if math.hypot(dx, dy) > 1e-9 else 0.0


class _Materials:
    """One specular-free material per colour (MuJoCo's default material is shiny)."""

    def __init__(self) -> None:
        self._names: dict[tuple[float, float, float, float], str] = {}

    def __call__(self, rgb: Sequence[float], alpha: float = 1.0) -> str:
        key = (round(rgb[0], 4), round(rgb[1], 4), round(rgb[2], 4), round(alpha, 4))
        if key not in self._names:
            self._names[key] = f"mat{len(self._names)}"
        return self._names[key]

    def xml(self) -> str:
        return "\n".join(
            f'    <material name="{n}" rgba="{_v(k)}" specular="0" shininess="0" reflectance="0"/>'
            for k, n in self._names.items()
        )


# -- MJCF pieces ------------------------------------------------------------------------------

_STATIC = 'group="0" contype="1" conaffinity="2"'
_WORKER = 'group="1" contype="0" conaffinity="0"'
_UAV_VIS = 'group="2" contype="0" conaffinity="0"'


def _tower_xml(tower: config.TowerConfig, mat: _Materials) -> list[str]:
    """Legs and X braces as capsules inside the frustum, walkways as boxes."""
    px, py, pz = tower.position_m
    h = tower.height_m
    r_leg, r_br = TOWER_LEG_RADIUS_M, TOWER_BRACE_RADIUS_M
    inset = TOWER_LEG_INSET_M
    steel = mat(STEEL_RGB)
    out: list[str] = []

    def half_width(z: float) -> float:
        s = min(max(z / h, 0.0), 1.0)
        return tower.base_half_width_m + (tower.top_half_width_m - tower.base_half_width_m) * s

    def corner(sx: int, sy: int, z: float) -> tuple[float, float, float]:
        w = max(half_width(z) - inset, 0.0)
        return (px + sx * w, py + sy * w, pz + z)

    if h <= 2.0 * r_leg:
        return out
    corners = [(1, 1), (-1, 1), (-1, -1), (1, -1)]
    z_lo, z_hi = r_leg, h - r_leg
    for i, (sx, sy) in enumerate(corners):
        out.append(
            f'    <geom name="tower_leg_{i}" type="capsule" size="{_f(r_leg)}" '
            f'fromto="{_v(corner(sx, sy, z_lo))} {_v(corner(sx, sy, z_hi))}" material="{steel}" {_STATIC}/>'
        )
    n_panels = int(min(max(round(h / TOWER_PANEL_M), 1), TOWER_MAX_PANELS))
    levels = np.linspace(z_lo, z_hi, n_panels + 1)
    k = 0
    for j in range(n_panels):
        z0, z1 = float(levels[j]), float(levels[j + 1])
        for i in range(4):
            a, b = corners[i], corners[(i + 1) % 4]
            segs = [
                (corner(*a, z1), corner(*b, z1)),  # horizontal at the panel top
                (corner(*a, z0), corner(*b, z1)),  # the X
                (corner(*b, z0), corner(*a, z1)),
            ]
            for p0, p1 in segs:
                out.append(
                    f'    <geom name="tower_brace_{k}" type="capsule" size="{_f(r_br)}" '
                    f'fromto="{_v(p0)} {_v(p1)}" material="{steel}" {_STATIC}/>'
                )
                k += 1
    walk = mat(WALKWAY_RGB)
    for i, ph in enumerate(tower.platform_heights_m):
        hw = half_width(ph) + tower.platform_overhang_m
        c = (px, py, pz + ph - 0.5 * PLATFORM_THICKNESS_M)
        out.append(
            f'    <geom name="walkway_{i}" type="box" pos="{_v(c)}" '
            f'size="{_f(hw)} {_f(hw)} {_f(0.5 * PLATFORM_THICKNESS_M)}" material="{walk}" {_STATIC}/>'
        )
    return out


def _worker_xml(human: config.HumanConfig, mat: _Materials) -> list[str]:
    """Five mocap bodies: torso (with head, helmet, chest stripes), two legs, two arms.

    The torso body's origin is the torso centre; a limb body's origin is its hip or shoulder
    joint, and the limb hangs along its -z (World.set_human turns it by the gait angles).
    """
    try:
        uniform = UNIFORM_RGB[human.uniform.strip().lower()]
    except KeyError:
        raise ScenarioError(
            f"unknown uniform {human.uniform!r} (use {', '.join(UNIFORM_RGB)})", field="human.uniform"
        ) from None
    b, s = WORKER_BODY, float(human.torso_height_m)
    uni, stripe, dark = mat(uniform), mat(STRIPE_RGB), mat(DARK_RGB)
    skin, helmet = mat(SKIN_RGB), mat(HELMET_RGB)
    zc = 1.0  # torso centre in the unscaled body

    def z(v: float) -> float:
        return s * (v - zc)

    out = ['    <body name="worker_torso" mocap="true">']
    tz = 0.5 * (b.torso_bottom_z + b.torso_top_z)
    th = 0.5 * (b.torso_top_z - b.torso_bottom_z)
    out.append(
        f'      <geom name="worker_torso" type="box" pos="0 0 {_f(z(tz))}" '
        f'size="{_f(s * b.torso_half_depth)} {_f(s * b.torso_half_width)} {_f(s * th)}" '
        f'material="{uni}" {_WORKER}/>'
    )
    for i, cz in enumerate(b.chest_stripes_z):
        out.append(
            f'      <geom name="worker_chest_stripe_{i}" type="box" pos="0 0 {_f(z(cz))}" '
            f'size="{_f(s * b.torso_half_depth + 0.006)} {_f(s * b.torso_half_width + 0.006)} '
            f'{_f(s * b.stripe_halfheight)}" material="{stripe}" {_WORKER}/>'
        )
    out.append(
        f'      <geom name="worker_head" type="sphere" size="{_f(s * b.head_r)}" '
        f'pos="0 0 {_f(z(b.head_z))}" material="{skin}" {_WORKER}/>'
    )
    out.append(
        f'      <geom name="worker_helmet" type="ellipsoid" '
        f'size="{_f(s * b.head_r * 1.18)} {_f(s * b.head_r * 1.12)} {_f(s * b.head_r * 0.8)}" '
        f'pos="0 0 {_f(z(b.head_z + 0.045))}" material="{helmet}" {_WORKER}/>'
    )
    out.append("    </body>")
    leg_len = s * (b.hip_z - b.leg_r)
    for name in ("l", "r"):
        out.append(f'    <body name="worker_leg_{name}" mocap="true">')
        out.append(
            f'      <geom name="worker_leg_{name}" type="capsule" size="{_f(s * b.leg_r)}" '
            f'fromto="0 0 0 0 0 {_f(-leg_len)}" material="{uni}" {_WORKER}/>'
        )
        boot_from = -s * (b.hip_z - b.boot_top_z)
        out.append(
            f'      <geom name="worker_boot_{name}" type="capsule" size="{_f(s * b.leg_r + 0.008)}" '
            f'fromto="0 0 {_f(boot_from)} 0 0 {_f(-leg_len)}" material="{dark}" {_WORKER}/>'
        )
        for i, zz in enumerate(b.leg_stripes_z):
            out.append(
                f'      <geom name="worker_leg_{name}_stripe_{i}" type="cylinder" '
                f'size="{_f(s * b.leg_r + 0.006)} {_f(s * b.stripe_halfheight)}" '
                f'pos="0 0 {_f(-s * (b.hip_z - zz))}" material="{stripe}" {_WORKER}/>'
            )
        out.append("    </body>")
        out.append(f'    <body name="worker_arm_{name}" mocap="true">')
        out.append(
            f'      <geom name="worker_arm_{name}" type="capsule" size="{_f(s * b.arm_r)}" '
            f'fromto="0 0 0 0 0 {_f(-s * b.arm_len)}" material="{uni}" {_WORKER}/>'
        )
        out.append(
            f'      <geom name="worker_arm_{name}_stripe" type="cylinder" '
            f'size="{_f(s * b.arm_r + 0.006)} {_f(s * b.stripe_halfheight)}" '
            f'pos="0 0 {_f(-s * b.arm_stripe_from_shoulder)}" material="{stripe}" {_WORKER}/>'
        )
        out.append("    </body>")
    return out


def _uav_xml(scenario: config.Scenario, spec: config.UavSpec, mat: _Materials) -> tuple[list[str], list[str]]:
    """The UAV body (free joint) and its four actuators."""
    uav, cam = scenario.uav_model, scenario.camera
    pos, spin = _rotor_layout(uav)
    yaw = initial_yaw_rad(scenario, spec)
    n = spec.id
    frame, dark = mat(UAV_RGB), mat(DARK_RGB)
    R_mj_cam = R_body_cam(math.radians(cam.pitch_deg)) @ np.diag([1.0, -1.0, -1.0])
    body = [
        f"    <body name={quoteattr(n)} pos={quoteattr(_v(standing_start_m(spec)))} "
        f"quat={quoteattr(_quat_wxyz_str(rot_z(yaw)))}>",
        f"      <freejoint name={quoteattr(n + '_joint')}/>",
        f'      <inertial pos="0 0 0" mass="{_f(uav.mass_kg)}" diaginertia="{_v(uav.inertia_kgm2)}"/>',
        f'      <geom name={quoteattr(n + "_frame")} type="box" size="0.08 0.08 0.03" '
        f'material="{frame}" {_UAV_VIS}/>',
        f'      <geom name={quoteattr(n)} type="sphere" size="{_f(uav.collision_radius_m)}" '
        f'rgba="0.8 0.1 0.1 0.25" group="3" contype="2" conaffinity="3"/>',
    ]
    for i in range(4):
        p = pos[i]
        body.append(
            f'      <geom name={quoteattr(f"{n}_arm{i}")} type="capsule" size="0.012" '
            f'fromto="0 0 0 {_v(p)}" material="{frame}" {_UAV_VIS}/>'
        )
        body.append(
            f'      <geom name={quoteattr(f"{n}_prop{i}")} type="cylinder" size="0.1 0.004" '
            f'pos="{_v(p + np.array([0.0, 0.0, 0.035]))}" material="{dark}" {_UAV_VIS}/>'
        )
        body.append(f'      <site name={quoteattr(f"{n}_rotor{i}")} pos="{_v(p)}" size="0.01" group="4"/>')
    for i, (sx, sy) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))):
        body.append(
            f'      <geom name={quoteattr(f"{n}_foot{i}")} type="sphere" size="{_f(UAV_FOOT_RADIUS_M)}" '
            f'pos="{_f(0.12 * sx)} {_f(0.12 * sy)} {_f(UAV_FOOT_Z_M)}" rgba="0.1 0.1 0.1 1" '
            f'group="3" contype="4" conaffinity="0"/>'
        )
    body.append(
        f'      <camera name={quoteattr(n + "_cam")} pos="{_v(CAMERA_MOUNT_M)}" '
        f'quat="{_quat_wxyz_str(R_mj_cam)}" fovy="{_f(cam.vfov_deg)}"/>'
    )
    body.append("    </body>")
    tau = float(uav.motor_time_constant_s)
    dyn = f'dyntype="filterexact" dynprm="{_f(tau)}"' if tau > 0.0 else 'dyntype="none"'
    acts = [
        f"    <general name={quoteattr(f'{n}_motor{i}')} site={quoteattr(f'{n}_rotor{i}')} "
        f'gear="0 0 1 0 0 {_f(float(spin[i]) * uav.yaw_moment_coeff_m)}" ctrllimited="true" '
        f'ctrlrange="0 {_f(uav.max_rotor_thrust_n)}" {dyn} gaintype="fixed" gainprm="1" biastype="none"/>'
        for i in range(4)
    ]
    return body, acts


def build_mjcf(scenario: config.Scenario) -> str:
    """The MJCF text of a scenario's world (deterministic: same scenario, same text)."""
    mat = _Materials()
    world = scenario.world
    geoms: list[str] = []
    ground = mat(GROUND_RGB)
    geoms.append(
        f'    <geom name="ground" type="plane" size="200 200 25" material="{ground}" '
        'group="0" contype="4" conaffinity="4"/>'
    )
    if world.tower is not None:
        geoms.extend(_tower_xml(world.tower, mat))
    obst = mat(OBSTACLE_RGB)
    for i, o in enumerate(world.obstacles):
        geoms.append(
            f'    <geom name="obstacle_{i}" type="box" pos="{_v(o.center_m)}" size="{_v(o.half_size_m)}" '
            f'material="{obst}" {_STATIC}/>'
        )
    for i, dcfg in enumerate(world.distractors):
        rgb = color_rgb(dcfg.color, field=f"world.distractors[{i}].color")
        geoms.append(
            f'    <geom name="distractor_{i}" type="box" pos="{_v(dcfg.center_m)}" '
            f'size="{_v(dcfg.half_size_m)}" material="{mat(rgb)}" {_STATIC}/>'
        )
    worker = _worker_xml(scenario.human, mat)
    bodies: list[str] = []
    actuators: list[str] = []
    for spec in scenario.uavs:
        b, a = _uav_xml(scenario, spec, mat)
        bodies.extend(b)
        actuators.extend(a)
    cam = scenario.camera
    dt = 1.0 / float(scenario.sim.physics_hz)
    parts = [
        f"<mujoco model={quoteattr('dvnfc_' + scenario.name)}>",
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{_f(dt)}" gravity="0 0 -9.81"/>',
        f'  <statistic extent="{_f(STAT_EXTENT_M)}" center="0 0 2" meansize="0.1"/>',
        "  <visual>",
        f'    <global offwidth="{cam.width_px}" offheight="{cam.height_px}" fovy="{_f(cam.vfov_deg)}"/>',
        '    <quality shadowsize="0" offsamples="0" numslices="8" numstacks="4" numquads="1"/>',
        f'    <map znear="{_f(ZNEAR_M / STAT_EXTENT_M)}" zfar="{_f(ZFAR_M / STAT_EXTENT_M)}" haze="0"/>',
        '    <headlight ambient="0.38 0.38 0.38" diffuse="0.32 0.32 0.32" specular="0 0 0"/>',
        "  </visual>",
        "  <asset>",
        f'    <texture name="sky" type="skybox" builtin="gradient" rgb1="{_v(SKY_TOP_RGB)}" '
        f'rgb2="{_v(SKY_HORIZON_RGB)}" width="16" height="16"/>',
        mat.xml(),
        "  </asset>",
        "  <worldbody>",
        '    <light name="sun" directional="true" castshadow="false" pos="0 0 50" dir="0.3 0.2 -1" '
        'diffuse="0.35 0.35 0.35" specular="0 0 0"/>',
        *geoms,
        *worker,
        *bodies,
        "  </worldbody>",
        "  <actuator>",
        *actuators,
        "  </actuator>",
        "</mujoco>",
        "",
    ]
    return "\n".join(parts)


# -- the world --------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class UavState:
    """True state of one UAV. Quaternion [x, y, z, w]; omega in the body frame."""

    p_world_m: FloatArray
    q_xyzw: FloatArray
    v_world_mps: FloatArray
    omega_body_radps: FloatArray
    R_world_body: FloatArray
    rotor_thrust_n: FloatArray
    """Current (lagged) thrust of the four rotors."""


def _selector(ids: tuple[int, ...]) -> slice | list[int]:
    if ids and ids[0] >= 0 and ids == tuple(range(ids[0], ids[0] + len(ids))):
        return slice(ids[0], ids[0] + len(ids))
    return list(ids)


@dataclass(frozen=True, eq=False)
class UavHandle:
    """Indices of one UAV in the MuJoCo model and its camera mount."""

    id: str
    body_id: int
    qpos_adr: int
    qvel_adr: int
    actuator_ids: tuple[int, ...]
    act_adr: tuple[int, ...]
    ctrl_sel: slice | list[int]
    """`actuator_ids` as an index of data.ctrl (a slice where they are consecutive: cheaper)."""
    act_sel: slice | list[int]
    """`act_adr` as an index of data.act (likewise)."""
    camera_id: int
    collision_geom_id: int
    foot_geom_ids: tuple[int, ...]
    R_body_cam: FloatArray
    p_body_cam_m: FloatArray
    start_m: FloatArray
    yaw0_rad: float


CONTACT_SLACK_M = 0.05
"""Added to how far a UAV can move within a step when `step` decides nothing can touch (the
velocity changes by well under 1 m/s within a 10 ms control period)."""


@dataclass(frozen=True, eq=False)
class _ContactBounds:
    """`state_kernels.contact_free`'s description of the world (`World._make_contact_bounds`)."""

    reach_m: FloatArray
    box_lo: FloatArray
    box_hi: FloatArray
    planes: FloatArray
    uavs_touch: bool
    slack_m: float


class World:
    """MuJoCo model and data of one scenario, with the queries the closed loop needs.

    The worker moves only when `set_human(t)` is called; `step` advances the UAV physics by one
    physics step (`1 / sim.physics_hz`). Queries see the state as of the last call.
    """

    def __init__(self, scenario: config.Scenario) -> None:
        self.scenario = scenario
        self.mjcf = build_mjcf(scenario)
        try:
            self.model = mujoco.MjModel.from_xml_string(self.mjcf)
        except ValueError as err:
            msg = " ".join(str(err).split())
            # the file is not known here (a Scenario does not carry it): name the scenario
            raise ScenarioError(
                f"the MuJoCo world could not be built: {msg}", file=f"<{scenario.name}>", field="world"
            ) from err
        self.data = mujoco.MjData(self.model)
        self.human = HumanMotion(scenario.human, scenario.world.tower)
        self.intrinsics = Intrinsics.from_vfov(
            scenario.camera.width_px, scenario.camera.height_px, scenario.camera.vfov_deg
        )
        m = self.model
        self.uav_ids: tuple[str, ...] = tuple(u.id for u in scenario.uavs)
        R_bc = R_body_cam(math.radians(scenario.camera.pitch_deg))
        self.uavs: dict[str, UavHandle] = {}
        for spec in scenario.uavs:
            n = spec.id
            jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n + "_joint")
            acts = tuple(
                mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{n}_motor{i}") for i in range(4)
            )
            self.uavs[n] = UavHandle(
                id=n,
                body_id=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n),
                qpos_adr=int(m.jnt_qposadr[jid]),
                qvel_adr=int(m.jnt_dofadr[jid]),
                actuator_ids=acts,
                act_adr=tuple(int(m.actuator_actadr[a]) for a in acts),
                ctrl_sel=_selector(acts),
                act_sel=_selector(tuple(int(m.actuator_actadr[a]) for a in acts)),
                camera_id=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, n + "_cam"),
                collision_geom_id=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n),
                foot_geom_ids=tuple(
                    mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{n}_foot{i}") for i in range(4)
                ),
                R_body_cam=R_bc.copy(),
                p_body_cam_m=np.array(CAMERA_MOUNT_M, dtype=np.float64),
                start_m=standing_start_m(spec),
                yaw0_rad=initial_yaw_rad(scenario, spec),
            )
        self._geom_uav = {h.collision_geom_id: h.id for h in self.uavs.values()}
        self._foot_uav = {g: h.id for h in self.uavs.values() for g in h.foot_geom_ids}
        self.ground_geom_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "ground")
        self._geom_names = [
            mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}" for g in range(m.ngeom)
        ]
        # clearance is measured to the tower, walkways and obstacles (SPEC), as in
        # core.obstacles: not to the ground nor to the distractor props
        self.obstacle_geom_ids = np.array(
            [
                g
                for g in range(m.ngeom)
                if m.geom_group[g] == 0
                and g != self.ground_geom_id
                and not self._geom_names[g].startswith("distractor_")
            ],
            dtype=np.int64,
        )
        self._mocap_ids = np.array(
            [
                int(m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"worker_{name}")])
                for name in _MOCAP_PARTS
            ],
            dtype=np.int64,
        )
        """The worker's mocap body indices, in _MOCAP_PARTS order."""
        self._body_scale = float(scenario.human.torso_height_m)
        self._body_points: tuple[HumanPose, FloatArray] | None = None
        """`body_points_m` of the pose it was made for."""
        self._static_group = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)
        self._static_uav_group = np.array([1, 0, 1, 0, 0, 0], dtype=np.uint8)
        self._geomid = np.zeros(1, dtype=np.int32)
        self._dirty = True
        self._contacts_on = True
        """Does MuJoCo run its contact pass (`_contacts`)?"""
        self._timestep_s = float(m.opt.timestep)
        self._states: dict[str, UavState] = {}
        """uav_state cache, cleared whenever the physics state changes."""
        self._state_row = {uid: i for i, uid in enumerate(self.uavs)}
        self._qpos_adr = np.array([h.qpos_adr for h in self.uavs.values()], dtype=np.int64)
        self._qvel_adr = np.array([h.qvel_adr for h in self.uavs.values()], dtype=np.int64)
        self._state_rows: FloatArray | None = None
        """Every UAV's state as of the last change (`state_kernels.read_states`), read at once."""
        # Linear drag -c v at the centre of mass (the body origin): damping of the free joints'
        # translational dofs (world-frame velocity), which MuJoCo applies inside its step
        # (implicitly, with the Euler integrator) instead of a force set before every step.
        for h in self.uavs.values():
            self.model.dof_damping[h.qvel_adr : h.qvel_adr + 3] = float(scenario.uav_model.drag_coeff_nspm)
        self.human_pose: HumanPose = self.human.pose(0.0)
        self.reset()
        # static world AABBs (the static geoms never move)
        self._obst_lo, self._obst_hi = self._world_aabbs(self.obstacle_geom_ids)
        self._contact_bounds = self._make_contact_bounds()

    def _make_contact_bounds(self) -> _ContactBounds | None:
        """What `step` needs to skip MuJoCo's contact pass while nothing can touch: each UAV's
        reach (a sphere about its body origin holding its collidable geoms), the world AABBs of
        the static geoms and the planes a UAV geom can collide with, whether UAVs can touch each
        other. None (never skip) where a UAV could meet a geom that moves otherwise (a mocap
        body's) or the model pairs geoms explicitly."""
        m, d = self.model, self.data
        if m.npair:
            return None
        uav_body = {h.body_id: i for i, h in enumerate(self.uavs.values())}

        def touches(a: int, b: int) -> bool:
            return bool(
                m.geom_contype[a] & m.geom_conaffinity[b] or m.geom_contype[b] & m.geom_conaffinity[a]
            )

        own: list[list[int]] = [[] for _ in self.uavs]
        for g in range(m.ngeom):
            i = uav_body.get(int(m.geom_bodyid[g]))
            if i is not None and (m.geom_contype[g] or m.geom_conaffinity[g]):
                own[i].append(g)
        mine = [g for gs in own for g in gs]
        reach = np.array(
            [
                max((float(np.linalg.norm(m.geom_pos[g])) + float(m.geom_rbound[g]) for g in gs), default=0.0)
                for gs in own
            ]
        )
        boxes: list[int] = []
        planes: list[FloatArray] = []
        margin = max((float(m.geom_margin[g]) for g in mine), default=0.0)
        for g in range(m.ngeom):
            if int(m.geom_bodyid[g]) in uav_body or not any(touches(g, u) for u in mine):
                continue
            if int(m.geom_bodyid[g]) != 0:  # a partner that moves (the worker's are contype 0)
                return None
            margin = max(margin, float(m.geom_margin[g]))
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE:  # infinite: its half-space
                normal = d.geom_xmat[g].reshape(3, 3)[:, 2]
                planes.append(np.append(normal, normal @ d.geom_xpos[g]))
            else:
                boxes.append(g)
        lo, hi = self._world_aabbs(np.array(boxes, dtype=np.int64))
        uavs_touch = any(
            touches(a, b) for i, ga in enumerate(own) for gb in own[i + 1 :] for a in ga for b in gb
        )
        return _ContactBounds(
            reach,
            np.ascontiguousarray(lo),
            np.ascontiguousarray(hi),
            np.array(planes).reshape(-1, 4),
            uavs_touch,
            CONTACT_SLACK_M + 2.0 * margin,
        )

    def _contacts(self, on: bool) -> None:
        """MuJoCo's contact pass on, or off (`step`, while nothing can touch)."""
        if on == self._contacts_on:
            return
        opt, bit = self.model.opt, int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        opt.disableflags = (opt.disableflags & ~bit) if on else (opt.disableflags | bit)
        self._contacts_on = on

    # -- set-up and stepping -----------------------------------------------------------------

    def reset(self) -> None:
        """UAVs at rest at their start with their initial yaw, rotors off, worker at t = 0."""
        m, d = self.model, self.data
        self._contacts(True)
        mujoco.mj_resetData(m, d)
        self._states.clear()
        self._state_rows = None
        for h in self.uavs.values():
            q = rot_to_quat(rot_z(h.yaw0_rad))
            d.qpos[h.qpos_adr : h.qpos_adr + 3] = h.start_m
            d.qpos[h.qpos_adr + 3 : h.qpos_adr + 7] = [q[3], q[0], q[1], q[2]]
        self.set_human(0.0)
        self._sync()

    @property
    def time_s(self) -> float:
        return float(self.data.time)

    @property
    def timestep_s(self) -> float:
        return float(self.model.opt.timestep)

    def step(self, rotor_cmd_n: Mapping[str, ArrayLike], *, n_steps: int = 1) -> None:
        """Hold the rotor thrust commands (N, clipped to [0, max]) for `n_steps` physics steps.

        UAVs missing from `rotor_cmd_n` keep their previous command. Linear drag -c v acts at
        the centre of mass (joint damping, see __init__); the rotors follow their commands with
        the first-order lag.
        """
        m, d = self.model, self.data
        for uid, cmd in rotor_cmd_n.items():
            h = self.uavs.get(uid)
            if h is None:
                raise InputError(f"rotor command for unknown UAV {uid!r} (known: {', '.join(self.uav_ids)})")
            c = cmd if type(cmd) is np.ndarray and cmd.dtype == np.float64 else np.asarray(cmd, np.float64)
            c = c.reshape(-1)
            if c.shape != (4,) or not all_finite(c):
                raise InputError(f"rotor command for {uid}: expected 4 finite thrusts in N, got {cmd!r}")
            d.ctrl[h.ctrl_sel] = c
        # the contact pass (about a third of a step) is skipped while no UAV can come near
        # anything it could touch before the step ends, nor in the forward pass after it: it
        # would find no contact, so the state is the same bit for bit
        b = self._contact_bounds
        self._contacts(
            b is None
            or not contact_free(
                self.state_rows(),
                b.reach_m,
                b.box_lo,
                b.box_hi,
                b.planes,
                b.uavs_touch,
                n_steps * self._timestep_s,
                b.slack_m,
            )
        )
        mujoco.mj_step(m, d, int(n_steps))
        self._dirty = True
        self._states.clear()
        self._state_rows = None

    def set_uav_state(
        self,
        uav_id: str,
        *,
        p_world_m: ArrayLike,
        q_xyzw: ArrayLike = (0.0, 0.0, 0.0, 1.0),
        v_world_mps: ArrayLike = (0.0, 0.0, 0.0),
        omega_body_radps: ArrayLike = (0.0, 0.0, 0.0),
        rotor_thrust_n: ArrayLike | None = None,
    ) -> None:
        """Teleport a UAV (tests, scripted starts). `rotor_thrust_n` sets the lagged rotor state."""
        h = self._handle(uav_id)
        self._contacts(True)
        d = self.data
        q = np.asarray(q_xyzw, dtype=np.float64)
        q = q / np.linalg.norm(q)
        d.qpos[h.qpos_adr : h.qpos_adr + 3] = np.asarray(p_world_m, dtype=np.float64)
        d.qpos[h.qpos_adr + 3 : h.qpos_adr + 7] = [q[3], q[0], q[1], q[2]]
        d.qvel[h.qvel_adr : h.qvel_adr + 3] = np.asarray(v_world_mps, dtype=np.float64)
        d.qvel[h.qvel_adr + 3 : h.qvel_adr + 6] = np.asarray(omega_body_radps, dtype=np.float64)
        if rotor_thrust_n is not None:
            f = np.asarray(rotor_thrust_n, dtype=np.float64).reshape(4)
            if h.act_adr[0] >= 0:  # no actuator state without a motor lag
                d.act[h.act_sel] = f
            d.ctrl[h.ctrl_sel] = f
        self._dirty = True
        self._states.clear()
        self._state_rows = None

    def set_human(self, t_s: float) -> HumanPose:
        """Pose the worker's mocap bodies for time t (keyframes, heading, gait)."""
        pose = self.human.pose(t_s)
        b, s = WORKER_BODY, self._body_scale
        d = self.data
        # the torso turns by the heading about z; a limb (along -z) then swings forward, towards
        # +x, by -pitch about its own y: q = q_z(heading) q_y(-pitch), in closed form (w x y z)
        ch, sh = math.cos(pose.heading_rad / 2.0), math.sin(pose.heading_rad / 2.0)
        cos_h, sin_h = math.cos(pose.heading_rad), math.sin(pose.heading_rad)
        c = pose.torso_center_m
        pos = [(c[0], c[1], c[2])]
        quat = [(ch, 0.0, 0.0, sh)]
        limbs = (  # in _MOCAP_PARTS order after the torso
            (b.hip_y, b.hip_z, pose.hip_pitch_rad[0]),
            (-b.hip_y, b.hip_z, pose.hip_pitch_rad[1]),
            (b.shoulder_y, b.shoulder_z, pose.shoulder_pitch_rad[0]),
            (-b.shoulder_y, b.shoulder_z, pose.shoulder_pitch_rad[1]),
        )
        for y, zz, pitch in limbs:
            cp, sp = math.cos(-pitch / 2.0), math.sin(-pitch / 2.0)
            pos.append((c[0] - sin_h * s * y, c[1] + cos_h * s * y, c[2] + s * (zz - 1.0)))
            quat.append((ch * cp, -sh * sp, ch * sp, sh * cp))
        d.mocap_pos[self._mocap_ids] = pos  # one assignment each: five cost ~10 us a tick
        d.mocap_quat[self._mocap_ids] = quat
        self.human_pose = pose
        self._dirty = True
        return pose

    def sync(self) -> None:
        """Bring derived quantities (geom poses, cameras, contacts) up to date with the state."""
        self._sync()

    def _sync(self) -> None:
        if self._dirty:
            mujoco.mj_forward(self.model, self.data)
            self._dirty = False

    def _handle(self, uav_id: str) -> UavHandle:
        h = self.uavs.get(uav_id)
        if h is None:
            raise InputError(f"unknown UAV {uav_id!r} (known: {', '.join(self.uav_ids)})")
        return h

    # -- state -------------------------------------------------------------------------------

    def uav_state(self, uav_id: str) -> UavState:
        """The UAV's true state (read-only arrays; the same object until the state changes)."""
        st = self._states.get(uav_id)
        if st is None:
            st = self._states[uav_id] = self._read_uav_state(uav_id)
        return st

    def state_rows(self) -> FloatArray:
        """Every UAV's true state (rows in `uav_ids` order, `state_kernels.STATE_FIELDS` floats
        each), read-only: the same array until the state changes."""
        rows = self._state_rows
        if rows is None:
            rows = np.empty((len(self._state_row), STATE_FIELDS))
            read_states(self.data.qpos, self.data.qvel, self._qpos_adr, self._qvel_adr, rows)
            rows.setflags(write=False)  # shared by every caller until the state changes
            self._state_rows = rows
        return rows

    def state_row(self, uav_id: str) -> FloatArray:
        """The UAV's row of `state_rows`."""
        row: FloatArray = self.state_rows()[self._state_row[self._handle(uav_id).id]]
        return row

    def _read_uav_state(self, uav_id: str) -> UavState:
        h = self._handle(uav_id)
        d = self.data
        row = self.state_row(uav_id)
        thrust = (
            np.array(d.act[h.act_sel], dtype=np.float64)
            if h.act_adr[0] >= 0
            else np.clip(d.ctrl[h.ctrl_sel], 0.0, self.scenario.uav_model.max_rotor_thrust_n)
        )
        thrust.setflags(write=False)
        return UavState(row[0:3], row[3:7], row[7:10], row[10:13], row[13:22].reshape(3, 3), thrust)

    def camera_mount(self, uav_id: str) -> tuple[FloatArray, FloatArray]:
        """(R_body_cam, p_body_cam_m): the optical frame of the UAV's camera in its body frame."""
        h = self._handle(uav_id)
        return h.R_body_cam.copy(), h.p_body_cam_m.copy()

    def camera_pose(self, uav_id: str) -> tuple[FloatArray, FloatArray]:
        """(R_world_cam, p_world_cam_m) of the optical frame from the true UAV pose."""
        st = self.uav_state(uav_id)
        h = self.uavs[uav_id]
        return st.R_world_body @ h.R_body_cam, st.p_world_m + st.R_world_body @ h.p_body_cam_m

    def camera_name(self, uav_id: str) -> str:
        return f"{self._handle(uav_id).id}_cam"

    # -- contacts and distances ---------------------------------------------------------------

    def collisions(self) -> list[tuple[str, str]]:
        """(uav_id, other) for every UAV collision-sphere contact (tower, walkways, obstacles,
        distractors, other UAVs; names of the MJCF geoms, other UAVs by their id). Sorted, unique."""
        self._sync()
        d = self.data
        out: set[tuple[str, str]] = set()
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            for a, b in ((g1, g2), (g2, g1)):
                uid = self._geom_uav.get(a)
                if uid is not None:
                    other = self._geom_uav.get(b, self._geom_names[b])
                    out.add((uid, other))
        return sorted(out)

    def on_ground(self, uav_id: str) -> bool:
        """Does the UAV stand on the ground (a landing foot touches the ground plane)?"""
        self._sync()
        d = self.data
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if self.ground_geom_id in (g1, g2) and (
                self._foot_uav.get(g1) == uav_id or self._foot_uav.get(g2) == uav_id
            ):
                return True
        return False

    def _world_aabbs(self, geom_ids: NDArray[np.int64]) -> tuple[FloatArray, FloatArray]:
        m, d = self.model, self.data
        if len(geom_ids) == 0:
            return np.zeros((0, 3)), np.zeros((0, 3))
        aabb = m.geom_aabb[geom_ids]  # local centre (3) and half sizes (3)
        R = d.geom_xmat[geom_ids].reshape(-1, 3, 3)
        c = d.geom_xpos[geom_ids] + np.einsum("nij,nj->ni", R, aabb[:, :3])
        half = np.einsum("nij,nj->ni", np.abs(R), aabb[:, 3:])
        return c - half, c + half

    def min_clearance_m(self, uav_id: str) -> float:
        """Smallest signed distance between the UAV's collision sphere and the tower, walkways
        and obstacle boxes (not the ground, not the distractor props); inf in a world without
        any. Negative when penetrating.

        Geoms are asked in the order of their world AABB's distance, a lower bound of theirs,
        until that bound is no nearer than the best distance found (usually one or two asked).
        """
        self._sync()
        h = self._handle(uav_id)
        d = self.data
        g = h.collision_geom_id
        p = d.geom_xpos[g]
        r = float(self.model.geom_size[g, 0])
        if len(self.obstacle_geom_ids) == 0:
            return math.inf
        gap = np.maximum(np.maximum(self._obst_lo - p, p - self._obst_hi), 0.0)
        lower = np.linalg.norm(gap, axis=1) - r
        best = math.inf
        for k in np.argsort(lower, kind="stable"):
            if lower[k] >= best:
                break
            distmax = best if best < _CLEARANCE_FAR_M else _CLEARANCE_FAR_M
            dist = mujoco.mj_geomDistance(self.model, d, g, int(self.obstacle_geom_ids[k]), distmax, None)
            best = min(best, float(dist))
        return best

    def line_of_sight(
        self,
        p_from_m: ArrayLike,
        p_to_m: ArrayLike,
        exclude_uav: str | None = None,
        *,
        include_uavs: bool = False,
    ) -> bool:
        """Is the segment from -> to free of static world geoms (ground, tower, walkways,
        obstacles, distractors)? The worker never blocks. With `include_uavs`, the UAVs' visual
        geoms block too, except those of `exclude_uav` (the observer)."""
        if include_uavs:  # the static geoms stay where reset()'s forward pass placed them
            self._sync()
        a = np.asarray(p_from_m, dtype=np.float64).reshape(3)
        b = np.asarray(p_to_m, dtype=np.float64).reshape(3)
        v = b - a
        length = float(np.linalg.norm(v))
        if length < 1e-9:
            return True
        group = self._static_uav_group if include_uavs else self._static_group
        exclude = self._handle(exclude_uav).body_id if exclude_uav is not None else -1
        dist = mujoco.mj_ray(self.model, self.data, a, v / length, group, 1, exclude, self._geomid)
        return not (0.0 <= dist < length - 1e-6)

    def project_to_camera(self, uav_id: str, p_world_m: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """(p_cam_m, uv_px) of a world point in the UAV's optical frame and image (NaN if behind)."""
        R_wc, p_wc = self.camera_pose(uav_id)
        p_cam = R_wc.T @ (np.asarray(p_world_m, dtype=np.float64).reshape(3) - p_wc)
        K = self.intrinsics
        if p_cam[2] <= 0.0:
            return p_cam, np.array([np.nan, np.nan])
        uv = np.array([K.fx_px * p_cam[0] / p_cam[2] + K.cx_px, K.fy_px * p_cam[1] / p_cam[2] + K.cy_px])
        return p_cam, uv

    def body_points_m(self) -> FloatArray:
        """(n, 3) points on the worker's uniform as last posed, world frame: the jacket, and each
        leg and arm at a few places along it (limbs swung by the gait angles, as drawn).
        Read-only, made once per pose."""
        cached = self._body_points
        if cached is not None and cached[0] is self.human_pose:
            return cached[1]
        pose, b, s = self.human_pose, WORKER_BODY, self._body_scale
        c = pose.torso_center_m
        fx, fy = math.cos(pose.heading_rad), math.sin(pose.heading_rad)  # forward
        lx, ly = -fy, fx  # left
        pts = [
            (c[0] + s * y * lx, c[1] + s * y * ly, c[2] + s * (z - 1.0))
            for z in _TORSO_POINTS_Z
            for y in (_TORSO_POINTS_Y, -_TORSO_POINTS_Y)
        ]
        limbs = (
            (b.hip_y, b.hip_z, pose.hip_pitch_rad[0], _LEG_POINTS_M),
            (-b.hip_y, b.hip_z, pose.hip_pitch_rad[1], _LEG_POINTS_M),
            (b.shoulder_y, b.shoulder_z, pose.shoulder_pitch_rad[0], _ARM_POINTS_M),
            (-b.shoulder_y, b.shoulder_z, pose.shoulder_pitch_rad[1], _ARM_POINTS_M),
        )
        for y, z, pitch, along in limbs:
            jx, jy, jz = c[0] + s * y * lx, c[1] + s * y * ly, c[2] + s * (z - 1.0)
            fwd, down = math.sin(pitch), math.cos(pitch)  # a limb swings forward by its pitch
            for r in along:
                pts.append((jx + s * r * fwd * fx, jy + s * r * fwd * fy, jz - s * r * down))
        out = np.array(pts)
        out.setflags(write=False)
        self._body_points = (pose, out)
        return out

    def body_in_view(
        self, uav_id: str, *, torso_seen: bool, torso_cam_m: FloatArray | None = None
    ) -> tuple[FloatArray | None, float]:
        """What the UAV's camera sees of the worker's body (`body_points_m`), when that is not
        simply all of him: (where the detector would place his torso centre, in the optical
        frame; the fraction of the points seen), or (None, fraction) when all are seen with the
        torso centre (`torso_seen`: use it as is) or none is (fraction 0).

        A point is seen inside the image and the depth range; with the torso centre hidden or out
        of view also only with a free line of sight past the static world (with it in view, the
        rays of the other points are taken to be free too: one ray per tick, not sixteen). The
        placed point is the torso centre moved by how the seen points' mean differs from all
        the points' mean: all of him, his torso centre; as his legs leave the image, it rises
        point by point, as the centroid of the rendered camera's blob does.

        `torso_cam_m` (the torso centre in the optical frame, with `torso_seen`) lets most calls
        end at once: a body within BODY_RADIUS of its torso centre whose bounding sphere is in
        view is all seen."""
        K = self.intrinsics
        if torso_seen and torso_cam_m is not None and self._sphere_in_view(torso_cam_m):
            return None, 1.0
        R_wc, p_wc = self.camera_pose(uav_id)
        pts = self.body_points_m()
        p_cam = (pts - p_wc[None, :]) @ R_wc
        z = p_cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = K.fx_px * p_cam[:, 0] / z + K.cx_px
            v = K.fy_px * p_cam[:, 1] / z + K.cy_px
        seen = self._in_depth(z, z) & self._in_image(u, u, v, v)
        if not torso_seen:
            for i in np.flatnonzero(seen):
                seen[i] = self.line_of_sight(p_wc, pts[i])
        n_seen = int(seen.sum())
        if n_seen == 0 or (torso_seen and n_seen == len(pts)):
            return None, n_seen / len(pts)
        torso_cam = R_wc.T @ (np.asarray(self.human_pose.torso_center_m, dtype=np.float64) - p_wc)
        placed: FloatArray = torso_cam + p_cam[seen].mean(axis=0) - p_cam.mean(axis=0)
        return placed, n_seen / len(pts)

    def _sphere_in_view(self, c_cam_m: FloatArray) -> bool:
        """Is the worker's bounding sphere (BODY_RADIUS, scaled, about his torso centre at
        `c_cam_m` in the optical frame) inside the image and the depth range? (Plain floats.)"""
        K, r = self.intrinsics, BODY_RADIUS * self._body_scale
        x, y, z = float(c_cam_m[0]), float(c_cam_m[1]), float(c_cam_m[2])
        if not self._in_depth(z - r, z + r):
            return False
        # the sphere's image lies within its projected centre +- f r / (z - r) on each axis
        du, dv = K.fx_px * r / (z - r), K.fy_px * r / (z - r)
        u, v = K.fx_px * x / z + K.cx_px, K.fy_px * y / z + K.cy_px
        return bool(self._in_image(u - du, u + du, v - dv, v + dv))

    def _in_depth(self, z_near: Any, z_far: Any) -> Any:
        """Do depths from z_near to z_far (floats, or arrays elementwise) lie in the camera's
        range (ZNEAR_M, max_depth_m]?"""
        return (z_near > ZNEAR_M) & (z_far <= self.scenario.camera.max_depth_m)

    def _in_image(self, u_lo: Any, u_hi: Any, v_lo: Any, v_hi: Any) -> Any:
        """Do pixels from (u_lo, v_lo) to (u_hi, v_hi) (floats, or arrays elementwise) lie on
        the image (pixel centres at whole numbers, its edges half a pixel out)?"""
        K = self.intrinsics
        return (u_lo >= -0.5) & (u_hi <= K.width_px - 0.5) & (v_lo >= -0.5) & (v_hi <= K.height_px - 0.5)

    def human_visible_geometric(self, uav_id: str) -> bool:
        """Worker's torso centre (as last posed) inside the camera frustum (image bounds, depth
        in (znear, max_depth]) with a free line of sight past the static world."""
        return self.torso_in_view(uav_id)[0]

    def torso_in_view(self, uav_id: str) -> tuple[bool, FloatArray]:
        """(`human_visible_geometric`, the torso centre in the camera's optical frame): what the
        geometric camera needs, from one camera pose."""
        torso = self.human_pose.torso_center_m
        R_wc, p_wc = self.camera_pose(uav_id)
        p_cam: FloatArray = R_wc.T @ (np.asarray(torso, dtype=np.float64).reshape(3) - p_wc)
        K = self.intrinsics
        z = float(p_cam[2])
        if not self._in_depth(z, z):
            return False, p_cam
        u = K.fx_px * float(p_cam[0]) / z + K.cx_px
        v = K.fy_px * float(p_cam[1]) / z + K.cy_px
        if not self._in_image(u, u, v, v):
            return False, p_cam
        return self.line_of_sight(p_wc, torso), p_cam
