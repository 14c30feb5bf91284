"""The MuJoCo world: worker motion, MJCF geometry, quadrotor physics, rendering, queries."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import itertools
import math

import mujoco
import numpy as np
import pytest

from dvnfc_cli import config
from dvnfc_cli.config import (
    BoxConfig,
    DetectorConfig,
    DistractorConfig,
    HumanConfig,
    Keyframe,
    Scenario,
    TowerConfig,
    UavSpec,
    WorldConfig,
)
from dvnfc_cli.core import obstacles
from dvnfc_cli.core.camera import back_project, project
from dvnfc_cli.core.detector import PROFILES, Detector
from dvnfc_cli.core.geometry import R_body_cam, quat_to_rot, rot_to_quat, rot_x, rot_y, rot_z, yaw_to_quat
from dvnfc_cli.core.obstacles import TOWER_BRACE_RADIUS_M, TOWER_LEG_RADIUS_M
from dvnfc_cli.core.so3 import So3Controller, allocate
from dvnfc_cli.errors import InputError, ScenarioError
from dvnfc_cli.records import TrackerReference
from dvnfc_cli.sim.human import GaitMode, HumanMotion
from dvnfc_cli.sim.render import Renderer
from dvnfc_cli.sim.world import BODY_RADIUS, UNIFORM_RGB, World, build_mjcf

TOWER = TowerConfig(position_m=(10.0, 0.0, 0.0), height_m=12.0, platform_heights_m=(6.0,))
PATH = (
    Keyframe(0.0, (0.0, 0.0, 0.0)),
    Keyframe(5.0, (0.0, 0.0, 0.0)),  # stands
    Keyframe(15.0, (6.0, 0.0, 0.0)),  # walks east
    Keyframe(20.0, (6.0, 4.0, 0.0)),  # corner: walks north
    Keyframe(30.0, (8.0, 0.0, 0.0)),  # corner: walks south-east to the tower foot
    Keyframe(40.0, (8.3, 0.0, 5.0)),  # climbs
    Keyframe(45.0, (8.3, 0.0, 5.0)),  # stands on the climb
)


def make_scenario(
    *,
    uniform: str = "orange",
    path: tuple[Keyframe, ...] = PATH,
    tower: TowerConfig | None = TOWER,
    uavs: tuple[UavSpec, ...] = (
        UavSpec("uav1", (-5.0, 0.0, 0.2)),
        UavSpec("uav2", (0.0, -6.0, 0.2), yaw_deg=90.0),
        UavSpec("uav3", (-4.0, 5.0, 0.2)),
    ),
    **kw: object,
) -> Scenario:
    return Scenario(
        name="test_world",
        uavs=uavs,
        human=HumanConfig(uniform=uniform, path=path),
        world=WorldConfig(
            tower=tower,
            obstacles=(BoxConfig((3.0, -4.0, 1.0), (0.5, 0.5, 1.0)),),
            distractors=(DistractorConfig((-2.0, 6.0, 0.25), (0.25, 0.25, 0.25), "orange"),),
        ),
        **kw,  # type: ignore[arg-type]
    )


@pytest.fixture(scope="module")
def world() -> World:
    return World(make_scenario())


@pytest.fixture(scope="module")
def renderer(world: World) -> Renderer:
    r = Renderer(world, 320, 240)
    yield r  # type: ignore[misc]
    r.close()


def reference_feet(t: float) -> np.ndarray:
    """Independent piecewise-linear interpolation of PATH."""
    ts = [k.t_s for k in PATH]
    ps = [np.array(k.position_m) for k in PATH]
    if t <= ts[0]:
        return ps[0]
    for (t0, p0), (t1, p1) in zip(zip(ts, ps, strict=True), zip(ts[1:], ps[1:], strict=True), strict=False):
        if t0 <= t <= t1:
            return p0 + (t - t0) / (t1 - t0) * (p1 - p0)
    return ps[-1]


def look_at(world: World, uid: str, p_cam_world: np.ndarray, target: np.ndarray) -> None:
    """Pose a UAV so that its camera (optical centre near p_cam_world) looks straight at target."""
    z = target - p_cam_world
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    R_wc = np.column_stack([x, np.cross(z, x), z])
    R_bc, p_bc = world.camera_mount(uid)
    R_wb = R_wc @ R_bc.T
    world.set_uav_state(uid, p_world_m=p_cam_world - R_wb @ p_bc, q_xyzw=rot_to_quat(R_wb))


def place_facing(world: World, uid: str, target: np.ndarray, offset: np.ndarray) -> None:
    """Put a UAV at target + offset, yawed towards the target, level."""
    p = target + offset
    yaw = math.atan2(-offset[1], -offset[0])
    world.set_uav_state(uid, p_world_m=p, q_xyzw=yaw_to_quat(yaw))


# -- worker motion ----------------------------------------------------------------------------


def test_torso_follows_keyframes_in_the_world(world: World) -> None:
    times = np.concatenate(
        [np.linspace(-3.0, 50.0, 397), [k.t_s for k in PATH], [k.t_s + 1e-6 for k in PATH]]
    )
    torso_id = mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_BODY, "worker_torso")
    worst = 0.0
    for t in times:
        world.set_human(float(t))
        world.sync()
        expected = reference_feet(float(t)) + np.array([0.0, 0.0, 1.0])
        worst = max(worst, float(np.linalg.norm(world.data.xpos[torso_id] - expected)))
        assert np.allclose(world.human.torso_center_m(float(t)), expected, atol=1e-9)
    assert worst < 0.01
    # vectorised form agrees with the scalar one
    batch = world.human.torso_center_m(times)
    assert batch.shape == (len(times), 3)
    assert np.allclose(batch[5], world.human.torso_center_m(float(times[5])))


def test_scalar_keyframe_interpolation_is_numpys_bit_for_bit() -> None:
    """The per-tick path interpolates without np.interp: it must give exactly np.interp's floats
    (the vectorised path), at keyframe times, between them, before the first and after the last."""
    h = HumanMotion(HumanConfig(path=PATH), TOWER)
    keys = h.t_key_s
    rng = np.random.default_rng(3)
    times = np.concatenate(
        [keys, np.nextafter(keys, -np.inf), np.nextafter(keys, np.inf), [-5.0, 1e6], rng.uniform(-1, 70, 500)]
    )
    batch = h.feet_m(times)
    for i, t in enumerate(times.tolist()):
        assert h.feet_m(t).tolist() == batch[i].tolist(), t
        s_ref = float(np.interp(t, keys, h._s_key))
        cycle = h.climb_cycle_m if h.mode(t) is GaitMode.CLIMB else h.stride_m
        assert h.gait_phase_rad(t) == float((2.0 * math.pi * s_ref / cycle) % (2.0 * math.pi))


def test_velocity_motion_flags_and_first_motion() -> None:
    h = HumanMotion(HumanConfig(path=PATH), TOWER)
    assert h.first_motion_s() == 5.0
    assert not h.is_moving(2.0) and not h.is_moving(-1.0) and not h.is_moving(60.0)
    assert np.allclose(h.velocity_mps(10.0), [0.6, 0.0, 0.0])
    assert np.allclose(h.velocity_mps(17.0), [0.0, 0.8, 0.0])
    assert np.allclose(h.velocity_mps(35.0), [0.03, 0.0, 0.5])
    assert h.mode(10.0) is GaitMode.WALK and h.mode(35.0) is GaitMode.CLIMB and h.mode(42.0) is GaitMode.STAND
    still = HumanMotion(HumanConfig(path=(Keyframe(0.0, (1.0, 2.0, 0.0)), Keyframe(9.0, (1.0, 2.0, 0.0)))))
    assert still.first_motion_s() is None
    assert np.allclose(still.torso_center_m(100.0), [1.0, 2.0, 1.0])


def test_heading_rules() -> None:
    h = HumanMotion(HumanConfig(path=PATH), TOWER, turn_s=1.0)
    assert h.heading_rad(0.0) == pytest.approx(0.0)  # faces his first move before moving
    assert h.heading_rad(10.0) == pytest.approx(0.0)  # walking east
    assert h.heading_rad(17.5) == pytest.approx(math.pi / 2)  # walking north
    assert h.heading_rad(25.0) == pytest.approx(math.atan2(-4.0, 2.0))  # south-east
    # climbing at x ~ 8.15 faces the tower axis (x = 10, y = 0): east
    assert h.heading_rad(35.0) == pytest.approx(0.0, abs=1e-9)
    # standing keeps the last heading
    assert h.heading_rad(44.0) == pytest.approx(h.heading_rad(39.0))
    # corners: continuous, halfway turned at the keyframe, done within turn_s / 2
    assert h.heading_rad(15.0) == pytest.approx(math.pi / 4)
    assert h.heading_rad(15.5) == pytest.approx(math.pi / 2)
    ts = np.linspace(0.0, 50.0, 20001)
    hs = np.array([h.heading_rad(float(t)) for t in ts])
    jumps = np.abs((np.diff(hs) + math.pi) % (2 * math.pi) - math.pi)
    assert jumps.max() < 0.01  # no jump bigger than the turn rate allows over 2.5 ms
    q = h.orientation_xyzw(17.5)
    assert np.allclose(quat_to_rot(q), rot_z(math.pi / 2))


def test_short_shuffle_keeps_heading_and_gait_poses() -> None:
    path = (
        Keyframe(0.0, (0.0, 0.0, 0.0)),
        Keyframe(10.0, (5.0, 0.0, 0.0)),
        Keyframe(11.0, (4.85, 0.0, 0.0)),  # a 0.15 m step back
    )
    h = HumanMotion(HumanConfig(path=path))
    assert h.heading_rad(10.9) == pytest.approx(0.0)
    walk = h.pose(3.0)
    assert walk.mode is GaitMode.WALK
    assert walk.hip_pitch_rad[0] == pytest.approx(-walk.hip_pitch_rad[1])  # legs swing in antiphase
    stand = HumanMotion(HumanConfig(path=PATH), TOWER).pose(2.0)
    assert stand.hip_pitch_rad == (0.0, 0.0) and stand.shoulder_pitch_rad == (0.0, 0.0)
    climb = HumanMotion(HumanConfig(path=PATH), TOWER).pose(35.0)
    assert min(climb.shoulder_pitch_rad) > math.radians(90.0)  # arms up on the ladder


def test_bad_keyframes_and_uniform_are_scenario_errors() -> None:
    with pytest.raises(ScenarioError, match=r"human\.path\[1\]\.t_s"):
        HumanMotion(HumanConfig(path=(Keyframe(1.0, (0, 0, 0)), Keyframe(1.0, (1, 0, 0)))))
    with pytest.raises(ScenarioError, match=r"human\.uniform"):
        build_mjcf(make_scenario(uniform="purple"))
    bad = Scenario(
        name="bad",
        uavs=(UavSpec("uav1", (0.0, 0.0, 1.0)),),
        world=WorldConfig(distractors=(DistractorConfig((0, 0, 0), (1, 1, 1), "mauve"),)),
    )
    with pytest.raises(ScenarioError, match=r"world\.distractors\[0\]\.color"):
        build_mjcf(bad)


# -- the model --------------------------------------------------------------------------------


def _capsule_surface_points(world: World, gid: int) -> np.ndarray:
    """Points on the axis of a capsule pushed out by its radius in 8 directions."""
    m, d = world.model, world.data
    r, half = float(m.geom_size[gid, 0]), float(m.geom_size[gid, 1])
    c, R = d.geom_xpos[gid], d.geom_xmat[gid].reshape(3, 3)
    pts = []
    for s in np.linspace(-1.0, 1.0, 9):
        a = c + R[:, 2] * half * s
        for ang in np.linspace(0.0, 2 * math.pi, 8, endpoint=False):
            pts.append(a + r * (math.cos(ang) * R[:, 0] + math.sin(ang) * R[:, 1]))
    return np.array(pts)


def test_tower_lattice_lies_inside_the_obstacle_model(world: World) -> None:
    m = world.model
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "" for g in range(m.ngeom)]
    lattice = [g for g, n in enumerate(names) if n.startswith("tower_")]
    assert 40 <= len(lattice) <= 80
    assert sum(n.startswith("tower_leg") for n in names) == 4
    geo = obstacles.world_geometry(world.scenario.world)
    tw = TOWER
    for g in lattice:
        assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
        assert float(m.geom_size[g, 0]) in (TOWER_LEG_RADIUS_M, TOWER_BRACE_RADIUS_M)
        pts = _capsule_surface_points(world, g)
        # inside the frustum of obstacles.py ...
        z = pts[:, 2] - tw.position_m[2]
        hw = np.array([obstacles.tower_half_width_m(tw, float(v)) for v in z])
        assert np.all(np.abs(pts[:, 0] - tw.position_m[0]) <= hw + 1e-9)
        assert np.all(np.abs(pts[:, 1] - tw.position_m[1]) <= hw + 1e-9)
        assert np.all(z <= tw.height_m + 1e-9) and np.all(z >= -1e-9)
        # ... hence inside its conservative boxes
        assert np.all(geo.distances_m(pts) <= 1e-9)
    # walkway: top at the platform height, same extent as obstacles.platform_boxes
    gid = names.index("walkway_0")
    (box,) = obstacles.platform_boxes(tw)
    assert np.allclose(world.data.geom_xpos[gid], box.center_m)
    assert np.allclose(m.geom_size[gid], box.half_size_m)
    assert world.data.geom_xpos[gid][2] + m.geom_size[gid][2] == pytest.approx(6.0)


def test_mjcf_is_deterministic_and_colours_match(world: World) -> None:
    sc = world.scenario
    assert build_mjcf(sc) == build_mjcf(sc)
    m = world.model

    def rgba(geom: str) -> np.ndarray:
        gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, geom)
        return np.array(m.mat_rgba[m.geom_matid[gid]])

    assert np.allclose(rgba("worker_torso")[:3], UNIFORM_RGB["orange"])
    assert np.allclose(rgba("distractor_0")[:3], UNIFORM_RGB["orange"])  # same orange
    ground = rgba("ground")[:3]
    assert ground[1] > ground[0] and ground[1] > ground[2]  # grey-green
    assert np.all(m.mat_specular == 0.0)  # no highlights on the uniform
    blue = World(make_scenario(uniform="blue"))
    gid = mujoco.mj_name2id(blue.model, mujoco.mjtObj.mjOBJ_GEOM, "worker_leg_l")
    assert np.allclose(blue.model.mat_rgba[blue.model.geom_matid[gid]][:3], UNIFORM_RGB["blue"])
    # the worker never takes part in the physics
    for g in range(m.ngeom):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        if name.startswith("worker_"):
            assert m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0


def test_reset_poses_and_default_yaw(world: World) -> None:
    world.reset()
    assert world.time_s == 0.0
    for spec in world.scenario.uavs:
        st = world.uav_state(spec.id)
        assert np.allclose(st.p_world_m, spec.start_m)
        assert np.allclose(st.v_world_mps, 0.0) and np.allclose(st.rotor_thrust_n, 0.0)
    # uav1 at (-5, 0) faces the first keyframe at the origin: yaw 0; uav2 has yaw_deg 90
    assert np.allclose(world.uav_state("uav1").R_world_body, np.eye(3), atol=1e-12)
    assert np.allclose(world.uav_state("uav2").R_world_body, rot_z(math.pi / 2), atol=1e-12)
    yaw3 = math.atan2(-5.0, 4.0)
    assert np.allclose(world.uav_state("uav3").R_world_body, rot_z(yaw3), atol=1e-12)
    assert world.model.opt.timestep == pytest.approx(1.0 / 500.0)


# -- physics ----------------------------------------------------------------------------------


def test_hover_under_the_so3_controller() -> None:
    sc = make_scenario()
    w = World(sc)
    uav = sc.uav_model
    ctrl = So3Controller(uav)
    target = np.array([-5.0, 0.0, 3.0])
    ref = TrackerReference(0, target, np.zeros(3), np.zeros(3), 0.5, 0.0)
    per_ctrl = round(sc.sim.physics_hz / 100.0)
    errs = []
    for _ in range(1200):  # 12 s at 100 Hz
        st = w.uav_state("uav1")
        wrench = ctrl.compute(ref, st.p_world_m, st.v_world_mps, st.R_world_body, st.omega_body_radps, 0.01)
        w.step({"uav1": allocate(wrench, uav)}, n_steps=per_ctrl)
        errs.append(float(np.linalg.norm(w.uav_state("uav1").p_world_m - target)))
    assert w.time_s == pytest.approx(12.0)
    assert max(errs[-200:]) < 0.05  # within 5 cm of the set point over the last 2 s
    st = w.uav_state("uav1")
    assert math.atan2(st.R_world_body[1, 0], st.R_world_body[0, 0]) == pytest.approx(0.5, abs=0.02)
    # hover thrust carries the weight; the idle UAVs rest on their feet on the ground
    assert st.rotor_thrust_n.sum() == pytest.approx(uav.mass_kg * 9.81, rel=0.01)
    assert w.on_ground("uav2") and not w.on_ground("uav1")
    assert w.uav_state("uav2").p_world_m[2] == pytest.approx(0.2, abs=0.01)
    assert w.collisions() == []


def test_motor_lag_and_drag_closed_forms() -> None:
    sc = make_scenario()
    w = World(sc)
    uav = sc.uav_model
    tau, m, c = uav.motor_time_constant_s, uav.mass_kg, uav.drag_coeff_nspm
    hover = np.full(4, m * 9.81 / 4.0)
    v0 = 2.0
    w.set_uav_state("uav1", p_world_m=(-5.0, 0.0, 5.0), v_world_mps=(v0, 0.0, 0.0), rotor_thrust_n=hover)
    # level, at hover thrust: only drag acts horizontally, v = v0 exp(-c t / m)
    for k in range(1, 501):
        w.step({"uav1": hover})
        if k % 100 == 0:
            t = k * w.timestep_s
            assert w.uav_state("uav1").v_world_mps[0] == pytest.approx(v0 * math.exp(-c * t / m), rel=2e-3)
    # a thrust step: each rotor follows 1 - exp(-t / tau) exactly
    f0 = w.uav_state("uav1").rotor_thrust_n
    cmd = f0 + np.array([1.0, 2.0, 3.0, 4.0])
    for k in range(1, 26):
        w.step({"uav1": cmd})
        expected = cmd + (f0 - cmd) * math.exp(-k * w.timestep_s / tau)
        assert np.allclose(w.uav_state("uav1").rotor_thrust_n, expected, atol=1e-9)
    # commands are clipped to [0, max_rotor_thrust_n]
    for _ in range(500):
        w.step({"uav1": np.array([99.0, -5.0, 99.0, -5.0])})
    thrust = w.uav_state("uav1").rotor_thrust_n
    assert np.allclose(thrust, [uav.max_rotor_thrust_n, 0.0, uav.max_rotor_thrust_n, 0.0], atol=1e-6)


def test_rotor_torques_follow_the_allocation() -> None:
    """A pure yaw command from so3's allocation spins the body about +z, nothing else."""
    from dvnfc_cli.core.so3 import allocation_matrix

    sc = make_scenario()
    w = World(sc)
    uav = sc.uav_model
    B = allocation_matrix(uav)
    wrench = np.array([uav.mass_kg * 9.81, 0.02, -0.01, 0.03])
    f = np.linalg.solve(B, wrench)
    w.set_uav_state("uav1", p_world_m=(-5.0, 0.0, 5.0), rotor_thrust_n=f)
    w.step({"uav1": f})
    acc = w.data.qacc[w.uavs["uav1"].qvel_adr : w.uavs["uav1"].qvel_adr + 6]
    J = np.array(uav.inertia_kgm2)
    assert np.allclose(acc[3:], wrench[1:] / J, rtol=1e-8)  # body angular acceleration
    assert np.allclose(acc[:3], 0.0, atol=1e-9)  # thrust = weight, level


def test_physics_is_deterministic_and_queries_do_not_perturb_it() -> None:
    """Same commands -> bit-identical states, whatever queries and renders happen in between
    (the closed-loop re-simulation of a log relies on it)."""
    sc = make_scenario()
    a, b = World(sc), World(sc)
    rng = np.random.default_rng(3)
    with Renderer(b, 80, 60) as r:
        for k in range(300):
            cmds = {u: rng.uniform(3.0, 5.0, 4) for u in a.uav_ids}
            a.step(cmds)
            b.step(cmds)
            if k % 10 == 0:
                b.set_human(0.1 * k)
                b.collisions()
                b.min_clearance_m("uav1")
                b.human_visible_geometric("uav2")
                r.render("uav3")
    assert np.array_equal(a.data.qpos, b.data.qpos)
    assert np.array_equal(a.data.qvel, b.data.qvel)
    assert np.array_equal(a.data.act, b.data.act)


def test_skipping_the_contact_pass_while_nothing_can_touch_changes_no_bit() -> None:
    """`step` skips MuJoCo's contact pass only while no UAV can reach anything it could touch: a
    world that always runs it agrees bit for bit through a UAV flying into the tower, two
    UAVs flying into each other, a landing on the ground, an obstacle and a distractor; and the
    pass was skipped for the free flight in between (else the test shows nothing)."""
    sc = make_scenario()
    fast, ref = World(sc), World(sc)
    ref._contact_bounds = None  # the contact pass at every step
    skipped = 0
    for w in (fast, ref):
        w.sync()
    leg = fast.data.geom_xpos[fast.model.geom("tower_leg_2").id].copy()
    box = np.array(sc.world.obstacles[0].center_m)
    prop = np.array(sc.world.distractors[0].center_m)
    hover = 0.25 * sc.uav_model.mass_kg * 9.81
    flights = (  # (uav, start, velocity): each ends in a contact
        ("uav1", leg + np.array((-3.0, 0.0, 0.0)), (4.0, 0.0, 0.0)),
        ("uav2", box + np.array((0.0, -3.0, 0.0)), (0.0, 4.0, 0.0)),
        ("uav3", prop + np.array((0.0, 0.0, 2.5)), (0.0, 0.0, -3.0)),
        ("uav1", (-10.0, 0.0, 3.0), (2.0, 0.0, 0.0)),
        ("uav2", (-6.0, 0.0, 3.0), (-2.0, 0.0, 0.0)),
        ("uav3", (0.0, 8.0, 2.0), (0.0, 0.0, -2.0)),
    )
    seen: set[tuple[str, str]] = set()
    landed = False
    for uid, p0, v0 in flights:
        for w in (fast, ref):
            w.set_uav_state(uid, p_world_m=p0, v_world_mps=v0, rotor_thrust_n=(hover,) * 4)
        for _ in range(150):
            cmds = {u: np.full(4, hover) for u in fast.uav_ids}
            fast.step(cmds, n_steps=5)
            ref.step(cmds, n_steps=5)
            skipped += bool(fast.model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT)
            assert np.array_equal(fast.data.qpos, ref.data.qpos)
            assert np.array_equal(fast.data.qvel, ref.data.qvel)
            assert fast.collisions() == ref.collisions()
            seen.update(fast.collisions())
            grounded = [fast.on_ground(u) for u in fast.uav_ids]
            assert grounded == [ref.on_ground(u) for u in ref.uav_ids]
            landed = landed or grounded[2]
    assert ("uav1", "uav2") in seen
    assert any(u == "uav1" and other.startswith(("tower", "walkway")) for u, other in seen), seen
    assert any(other.startswith("obstacle") for _, other in seen), seen
    assert any(other.startswith("distractor") for _, other in seen), seen
    assert landed
    assert 0 < skipped < 6 * 150


def test_bad_rotor_commands() -> None:
    w = World(make_scenario())
    with pytest.raises(InputError, match="uav9"):
        w.step({"uav9": np.zeros(4)})
    with pytest.raises(InputError, match="uav1"):
        w.step({"uav1": np.array([1.0, np.nan, 1.0, 1.0])})
    with pytest.raises(InputError, match="uav1"):
        w.step({"uav1": np.zeros(3)})


# -- queries ----------------------------------------------------------------------------------


def test_line_of_sight(world: World) -> None:
    world.reset()
    leg0 = world.model.geom("tower_leg_0").id
    world.sync()
    c = world.data.geom_xpos[leg0]
    axis = world.data.geom_xmat[leg0].reshape(3, 3)[:, 2]
    normal = np.cross(axis, [0.0, 0.0, 1.0])
    normal /= np.linalg.norm(normal)
    assert not world.line_of_sight(c - 3.0 * normal, c + 3.0 * normal)  # through a leg
    assert world.line_of_sight(c + 3.0 * normal, c + 3.0 * normal + np.array([0.0, 0.0, 2.0]))
    assert not world.line_of_sight((9.0, 0.5, 4.0), (9.0, 0.5, 8.0))  # through the walkway
    assert not world.line_of_sight((0.0, 0.0, 1.0), (0.0, 0.0, -1.0))  # into the ground
    assert world.line_of_sight((-3.0, 0.0, 1.0), (3.0, 0.0, 1.0))  # through the worker
    # UAVs block only when asked, and never the observer itself
    p1 = world.uav_state("uav1").p_world_m
    assert world.line_of_sight(p1 - np.array([1.0, 0.0, 0.0]), p1 + np.array([1.0, 0.0, 0.0]))
    assert not world.line_of_sight(
        p1 - np.array([1.0, 0.0, 0.0]), p1 + np.array([1.0, 0.0, 0.0]), include_uavs=True
    )
    assert world.line_of_sight(p1, p1 + np.array([3.0, 0.0, 0.0]), "uav1", include_uavs=True)


def _reference_clearance(world: World, p: np.ndarray, r: float) -> float:
    """Sphere-to-static-world distance from the geoms' own shapes (capsules and boxes)."""
    m, d = world.model, world.data
    best = math.inf
    for g in world.obstacle_geom_ids:
        c, R, size = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3), m.geom_size[g]
        q = R.T @ (p - c)
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
            z = min(max(q[2], -size[1]), size[1])
            dist = float(np.linalg.norm(q - [0.0, 0.0, z])) - size[0]
        else:
            assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
            e = np.abs(q) - size
            dist = float(np.linalg.norm(np.maximum(e, 0.0)) + min(e.max(), 0.0))
        best = min(best, dist - r)
    return best


def test_min_clearance_decreases_toward_a_leg_and_matches_the_geometry(world: World) -> None:
    world.reset()
    world.sync()
    leg0 = world.model.geom("tower_leg_0").id
    c = world.data.geom_xpos[leg0].copy()
    axis = world.data.geom_xmat[leg0].reshape(3, 3)[:, 2]
    at = c + axis * (2.0 - c[2]) / axis[2]  # the leg at 2 m, mid-panel between braces
    out = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)  # leg 0 is the (+x, +y) corner
    r_uav = world.scenario.uav_model.collision_radius_m
    prev = math.inf
    for dist in (4.0, 3.0, 2.0, 1.5, 1.0, 0.7, 0.5):
        p = at + out * dist
        world.set_uav_state("uav1", p_world_m=p)
        got = world.min_clearance_m("uav1")
        world.sync()
        assert got == pytest.approx(_reference_clearance(world, p, r_uav), abs=1e-6)
        assert got < prev
        prev = got
    # right next to the leg, the leg is the nearest geom
    v = p - at
    assert got == pytest.approx(
        float(np.linalg.norm(v - (v @ axis) * axis)) - TOWER_LEG_RADIUS_M - r_uav, abs=1e-3
    )
    # far away it is the true distance too (SPEC: the smallest distance over the run), not a cap
    for far in ((-30.0, -30.0, 3.0), (60.0, 5.0, 20.0), (10.0, 0.0, 40.0)):
        world.set_uav_state("uav1", p_world_m=far)
        got = world.min_clearance_m("uav1")
        world.sync()
        assert got > 5.0
        assert got == pytest.approx(_reference_clearance(world, np.array(far), r_uav), abs=1e-6)
    # distractors are props, not obstacles (as in core.obstacles); the obstacle box is one
    world.set_uav_state("uav1", p_world_m=(-2.0, 6.0, 1.5))  # 1 m above the distractor
    assert world.min_clearance_m("uav1") > 3.0
    world.set_uav_state("uav1", p_world_m=(3.0, -4.0, 3.0))  # 1 m above the obstacle box
    assert world.min_clearance_m("uav1") == pytest.approx(1.0 - r_uav, abs=1e-6)
    # the walkway counts: 0.6 m under its bottom face, 0.9 m outside the tower face
    world.set_uav_state("uav1", p_world_m=(10.0 - 1.95, 0.0, 6.0 - 0.1 - 0.6))
    assert world.min_clearance_m("uav1") == pytest.approx(0.6 - r_uav, abs=1e-6)


def test_collision_reported_in_a_tower_leg_not_on_the_ground(world: World) -> None:
    world.reset()
    for _ in range(50):  # the UAVs settle on their feet
        world.step({})
    assert world.collisions() == []
    assert all(world.on_ground(u) for u in world.uav_ids)
    world.sync()
    c = world.data.geom_xpos[world.model.geom("tower_leg_2").id].copy()
    world.set_uav_state("uav2", p_world_m=c)
    assert ("uav2", "tower_leg_2") in world.collisions()
    assert world.min_clearance_m("uav2") < 0.0
    # two UAVs in contact report each other
    world.set_uav_state("uav1", p_world_m=(-10.0, 0.0, 3.0))
    world.set_uav_state("uav3", p_world_m=(-10.3, 0.0, 3.0))
    cols = world.collisions()
    assert ("uav1", "uav3") in cols and ("uav3", "uav1") in cols
    world.reset()


def test_geometric_visibility(world: World) -> None:
    world.reset()
    world.set_human(0.0)
    torso = world.human_pose.torso_center_m
    place_facing(world, "uav1", torso, np.array([-5.0, 0.0, 1.0]))
    assert world.human_visible_geometric("uav1")
    world.set_uav_state("uav1", p_world_m=torso + np.array([-5.0, 0.0, 1.0]), q_xyzw=yaw_to_quat(math.pi))
    assert not world.human_visible_geometric("uav1")  # looking away
    place_facing(world, "uav1", torso, np.array([-40.0, 0.0, 1.0]))
    assert not world.human_visible_geometric("uav1")  # beyond max_depth_m
    # standing on the walkway, seen from under it: occluded
    sc = make_scenario(path=(Keyframe(0.0, (8.4, 0.0, 6.0)),))
    w2 = World(sc)
    torso2 = w2.human_pose.torso_center_m
    # looking straight at him from under the walkway's edge: in the frustum, hidden by the walkway
    look_at(w2, "uav1", torso2 + np.array([-0.8, 0.0, -4.0]), torso2)
    _, uv = w2.project_to_camera("uav1", torso2)
    assert np.allclose(uv, [159.5, 119.5], atol=1e-6)
    assert not w2.human_visible_geometric("uav1")
    w2.set_uav_state("uav1", p_world_m=torso2 + np.array([-5.0, 0.0, 1.0]), q_xyzw=yaw_to_quat(0.0))
    assert w2.human_visible_geometric("uav1")
    world.reset()


def test_camera_matches_the_optical_model(world: World) -> None:
    """MuJoCo's camera pose equals R_body_cam / p_body_cam_m composed with the body pose."""
    world.reset()
    q = rot_to_quat(rot_z(0.7) @ rot_y(0.1) @ rot_x(-0.15))
    world.set_uav_state("uav3", p_world_m=(-4.0, 5.0, 4.0), q_xyzw=q)
    world.sync()
    R_wc, p_wc = world.camera_pose("uav3")
    cid = world.uavs["uav3"].camera_id
    assert np.allclose(world.data.cam_xpos[cid], p_wc, atol=1e-12)
    # MuJoCo camera: x right, y up, looking along -z = optical frame turned by pi about x
    assert np.allclose(world.data.cam_xmat[cid].reshape(3, 3), R_wc @ np.diag([1.0, -1.0, -1.0]), atol=1e-12)
    R_bc, p_bc = world.camera_mount("uav3")
    assert np.allclose(R_bc, R_body_cam(math.radians(world.scenario.camera.pitch_deg)))
    assert p_bc[0] >= 0.1
    assert world.model.cam_fovy[cid] == pytest.approx(world.scenario.camera.vfov_deg)


# -- rendering --------------------------------------------------------------------------------


def test_render_depth_back_projects_onto_the_ground(world: World, renderer: Renderer) -> None:
    """Every ground pixel, back-projected with the optical model and its depth, lands on z = 0."""
    world.reset()
    q = rot_to_quat(rot_z(-2.0) @ rot_y(0.12) @ rot_x(0.08))
    world.set_uav_state("uav3", p_world_m=(-10.0, 10.0, 4.0), q_xyzw=q)
    rgb, depth = renderer.render("uav3")
    assert rgb.shape == (240, 320, 3) and rgb.dtype == np.uint8
    assert depth.shape == (240, 320) and depth.dtype == np.float32
    R_wc, p_wc = world.camera_pose("uav3")
    K = renderer.intrinsics
    vs, us = np.nonzero(depth > 0.0)
    assert len(vs) > 0.5 * depth.size
    pts = np.array(
        [back_project(float(u), float(v), float(depth[v, u]), K) for u, v in zip(us, vs, strict=True)]
    )
    world_pts = pts @ R_wc.T + p_wc
    # depth error grows with distance (float depth buffer); 1 cm + 0.1 % of the range
    rng = np.linalg.norm(pts, axis=1)
    assert np.all(np.abs(world_pts[:, 2]) < 0.01 + 1e-3 * rng)
    assert depth.max() <= world.scenario.camera.max_depth_m
    # level, the top rows look over the horizon: sky, invalid depth, bluish (not orange)
    world.set_uav_state("uav3", p_world_m=(-10.0, 10.0, 2.0), q_xyzw=yaw_to_quat(2.5))
    rgb, depth = renderer.render("uav3")
    assert np.all(depth[:10] == 0.0)
    top = rgb[:10].reshape(-1, 3).astype(int)
    assert np.all(top[:, 2] > top[:, 0] + 10)
    assert Detector(PROFILES["orange"], DetectorConfig()).find_blob(rgb[:40]) is None


def test_rendered_worker_centroid_and_depth(world: World, renderer: Renderer) -> None:
    world.reset()
    world.set_human(0.0)
    torso = world.human_pose.torso_center_m
    heading = world.human_pose.heading_rad
    # facing him from 6 m in front, 1.5 m above his torso (the UAVs' usual view)
    offset = np.array([6.0 * math.cos(heading), 6.0 * math.sin(heading), 1.5])
    place_facing(world, "uav1", torso, offset)
    rgb, depth = renderer.render("uav1")
    blob = Detector(PROFILES["orange"], DetectorConfig()).find_blob(rgb, "rgb8", depth)
    assert blob is not None
    p_cam, uv = world.project_to_camera("uav1", torso)
    assert np.allclose(uv, project(p_cam, renderer.intrinsics))
    assert math.hypot(blob.centroid_px[0] - uv[0], blob.centroid_px[1] - uv[1]) < 2.0
    # depth at the centroid pixel is the optical z of his chest: a vertical plane
    # body_half_depth_m in front of the torso centre, facing the camera
    u, v = round(blob.centroid_px[0]), round(blob.centroid_px[1])
    R_wc, p_wc = world.camera_pose("uav1")
    ray_cam = back_project(float(u), float(v), 1.0, renderer.intrinsics)  # optical z = 1
    ray_world = R_wc @ ray_cam
    facing = np.array([math.cos(heading), math.sin(heading), 0.0])
    chest = torso + DetectorConfig().body_half_depth_m * facing
    z_expected = float((chest - p_wc) @ facing / (ray_world @ facing))
    assert float(depth[v, u]) == pytest.approx(z_expected, abs=0.05)
    # the orange distractor is a separate, smaller blob: it does not win
    assert blob.area_px > 100


def test_render_routes_agree(world: World) -> None:
    world.reset()
    world.set_human(12.0)
    place_facing(world, "uav2", world.human_pose.torso_center_m, np.array([-3.0, -5.0, 2.0]))
    with Renderer(world, 160, 120) as a, Renderer(world, 160, 120, route="renderer") as b:
        rgb_a, depth_a = a.render("uav2")
        rgb_b, depth_b = b.render("uav2")
    assert np.array_equal(rgb_a, rgb_b)
    valid = (depth_a > 0) & (depth_b > 0)
    assert np.array_equal(depth_a > 0, depth_b > 0) or np.mean(valid) > 0.99
    assert np.max(np.abs(depth_a[valid] - depth_b[valid])) < 0.005
    with pytest.raises(RuntimeError):
        a.render("uav2")
    with pytest.raises(InputError):
        Renderer(world, 32, 32, route="vulkan")


@pytest.mark.parametrize("uniform", ["orange", "blue", "gray"])
@pytest.mark.parametrize("azimuth_deg", [0.0, 45.0, 90.0, 180.0])
def test_rendered_centroid_across_views_and_uniforms(uniform: str, azimuth_deg: float) -> None:
    """The uniform's blob centroid stays within 6 cm of the torso centre from the UAVs' typical
    views (measured worst: 3.8 cm); 15 cm for gray, whose profile also takes in the shaded white
    helmet and stripes (measured worst: 10.8 cm, side view at 4 m)."""
    sc = Scenario(
        name="views",
        uavs=(UavSpec("uav1", (-5.0, 0.0, 0.2)),),
        human=HumanConfig(uniform=uniform, path=(Keyframe(0.0, (0.0, 0.0, 0.0)),)),
    )
    w = World(sc)
    torso = w.human_pose.torso_center_m
    a = math.radians(azimuth_deg)
    with Renderer(w, 320, 240) as r:
        for dist, height in ((4.0, 1.0), (6.0, 2.5), (9.0, 2.5)):
            place_facing(w, "uav1", torso, np.array([dist * math.cos(a), dist * math.sin(a), height]))
            rgb, depth = r.render("uav1")
            blob = Detector(PROFILES[uniform], DetectorConfig()).find_blob(rgb, "rgb8", depth)
            assert blob is not None
            p_cam, uv = w.project_to_camera("uav1", torso)
            err_m = (
                math.hypot(blob.centroid_px[0] - uv[0], blob.centroid_px[1] - uv[1])
                * p_cam[2]
                / r.intrinsics.fx_px
            )
            assert err_m < (0.15 if uniform == "gray" else 0.06)
            assert blob.depth_m is not None and abs(blob.depth_m - (p_cam[2] - 0.12)) < 0.15


def test_config_defaults_used(world: World) -> None:
    """The world takes its numbers from the scenario (not constants of its own)."""
    sc = make_scenario(
        uav_model=config.UavModelConfig(mass_kg=2.0, collision_radius_m=0.4, max_rotor_thrust_n=15.0),
        sim=config.SimConfig(physics_hz=250.0),
    )
    w = World(sc)
    bid = w.uavs["uav1"].body_id
    assert w.model.body_mass[bid] == pytest.approx(2.0)
    assert w.model.geom_size[w.uavs["uav1"].collision_geom_id, 0] == pytest.approx(0.4)
    assert w.model.opt.timestep == pytest.approx(1.0 / 250.0)
    assert np.allclose(w.model.actuator_ctrlrange[list(w.uavs["uav1"].actuator_ids)], [0.0, 15.0])


def test_body_points_follow_the_pose(world: World) -> None:
    """Upper torso above the torso centre; the legs' points under the hips down to just above
    the feet, ahead of the hips by the gait's swing; the arms' under the shoulders."""
    world.reset()
    world.set_human(0.0)
    pose = world.human_pose
    pts = world.body_points_m()
    c, feet = pose.torso_center_m, pose.feet_m
    assert pts.shape[1] == 3 and len(pts) >= 10
    assert np.all(pts[2:6, 2] > c[2])  # the upper torso
    assert np.all(pts[:, 2] > feet[2] + 0.1)  # nothing at the boots
    ahead = np.array([math.cos(pose.heading_rad), math.sin(pose.heading_rad), 0.0])
    assert np.all(np.abs((pts - c) @ ahead) < 0.5)  # within the swing of a limb
    assert np.all(np.linalg.norm((pts - c)[:, :2], axis=1) < 0.6)


def test_every_body_point_lies_within_the_body_radius_walking_standing_and_climbing(world: World) -> None:
    """The geometric camera's shortcut (a bounding sphere of BODY_RADIUS in view: all of him is)
    holds for every gait phase of the path: standing, walking, turning, climbing."""
    world.reset()
    worst = 0.0
    for t in np.linspace(0.0, 45.0, 901):
        world.set_human(float(t))
        pts = world.body_points_m()
        worst = max(worst, float(np.linalg.norm(pts - world.human_pose.torso_center_m, axis=1).max()))
    assert 0.8 < worst <= BODY_RADIUS * world.scenario.human.torso_height_m
    world.reset()


def test_a_view_of_his_legs_alone_is_detected_where_the_rendered_camera_sees_them(
    world: World, renderer: Renderer
) -> None:
    """2.5 m in front, looking at the ground before him: the torso centre is above the image, and what the
    geometric camera sees of him (`body_in_view`) projects near the centroid of the orange the
    rendered camera's detector finds."""
    world.reset()
    world.set_human(0.0)
    pose = world.human_pose
    ahead = np.array([math.cos(pose.heading_rad), math.sin(pose.heading_rad), 0.0])
    look_at(world, "uav1", pose.feet_m + 2.5 * ahead + np.array([0.0, 0.0, 0.6]), pose.feet_m + 1.0 * ahead)
    in_view, _p = world.torso_in_view("uav1")
    assert not in_view
    placed, fraction = world.body_in_view("uav1", torso_seen=False)
    assert placed is not None and 0.15 < fraction < 0.75  # legs, and the lower arms
    K = renderer.intrinsics
    uv = np.array([K.fx_px * placed[0] / placed[2] + K.cx_px, K.fy_px * placed[1] / placed[2] + K.cy_px])
    rgb, depth = renderer.render("uav1")
    blob = Detector(PROFILES["orange"], DetectorConfig()).find_blob(rgb, "rgb8", depth)
    assert blob is not None
    assert float(np.hypot(*(np.array(blob.centroid_px) - uv))) < 0.08 * K.height_px
    world.reset()


def test_all_of_him_in_view_is_his_torso_centre_and_a_cut_view_moves_it_smoothly(world: World) -> None:
    """Facing him from 6 m: every body point seen, nothing to move. Tilting the camera up so
    his legs leave the bottom of the image point by point, the placed point rises in steps
    under 0.2 m (a left and a right point at one height leave together)."""
    world.reset()
    world.set_human(0.0)
    pose = world.human_pose
    torso = pose.torso_center_m
    ahead = np.array([math.cos(pose.heading_rad), math.sin(pose.heading_rad), 0.0])
    eye = torso + 6.0 * ahead + np.array([0.0, 0.0, 1.0])
    look_at(world, "uav1", eye, torso)
    assert world.body_in_view("uav1", torso_seen=True) == (None, 1.0)
    heights = []
    for up_m in np.linspace(0.0, 5.0, 101):  # looking ever higher above him: his feet leave first
        look_at(world, "uav1", eye, torso + np.array([0.0, 0.0, up_m]))
        in_view, _p = world.torso_in_view("uav1")
        placed, _fraction = world.body_in_view("uav1", torso_seen=in_view)
        if placed is None:
            continue
        R_wc, p_wc = world.camera_pose("uav1")
        heights.append(float((R_wc @ placed + p_wc)[2] - torso[2]))
    assert len(heights) > 5 and heights[-1] > 0.2  # with only his upper body left, it is above
    assert max(abs(b - a) for a, b in itertools.pairwise(heights)) < 0.2
    world.reset()
