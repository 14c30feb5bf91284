"""The compiled state and odometry kernels give the numpy code's numbers bit for bit."""

from __future__ import annotations

import numpy as np

from dvnfc_cli.core.geometry import norm, quat_to_rot
from dvnfc_cli.io import rosmsg
from dvnfc_cli.records import Odometry
from dvnfc_cli.sim.odometry import NORMALS_BLOCK, OdometryNoise
from dvnfc_cli.sim.state_kernels import STATE_FIELDS, read_states
from dvnfc_cli.sim.world import World
from tests.test_sim_world import make_scenario


def _numpy_state(qpos: np.ndarray, qvel: np.ndarray, a: int, b: int) -> list[np.ndarray]:
    """What World read before the kernel: p, q (normalised), v, omega, R."""
    qw, qx, qy, qz = qpos[a + 3 : a + 7].tolist()
    q = np.array([qx, qy, qz, qw])
    q = q / norm(q)
    return [qpos[a : a + 3].copy(), q, qvel[b : b + 3].copy(), qvel[b + 3 : b + 6].copy(), quat_to_rot(q)]


def test_read_states_is_the_numpy_read_bit_for_bit() -> None:
    rng = np.random.default_rng(7)
    n = 5
    qpos = rng.normal(size=7 * n + 3) * 10.0
    qvel = rng.normal(size=6 * n + 2)
    qadr = np.array([3 + 7 * i for i in range(n)], dtype=np.int64)
    vadr = np.array([2 + 6 * i for i in range(n)], dtype=np.int64)
    out = np.empty((n, STATE_FIELDS))
    read_states(qpos, qvel, qadr, vadr, out)
    for i in range(n):
        ref = _numpy_state(qpos, qvel, int(qadr[i]), int(vadr[i]))
        got = [out[i, 0:3], out[i, 3:7], out[i, 7:10], out[i, 10:13], out[i, 13:22].reshape(3, 3)]
        for r, g in zip(ref, got, strict=True):
            assert np.array_equal(r, g)


def test_world_state_is_its_mujoco_state() -> None:
    world = World(make_scenario())
    world.set_uav_state("uav2", p_world_m=(1.0, 2.0, 3.0), q_xyzw=(0.1, 0.2, 0.3, 0.9), v_world_mps=(1, 0, 2))
    st = world.uav_state("uav2")
    q = np.array([0.1, 0.2, 0.3, 0.9]) / np.linalg.norm([0.1, 0.2, 0.3, 0.9])
    np.testing.assert_allclose(st.p_world_m, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(st.q_xyzw, q, atol=1e-15)
    np.testing.assert_allclose(st.v_world_mps, [1.0, 0.0, 2.0])
    np.testing.assert_allclose(st.R_world_body, quat_to_rot(q), atol=1e-15)
    assert not st.p_world_m.flags.writeable
    world.set_uav_state("uav2", p_world_m=(4.0, 5.0, 6.0))  # a new state is read anew
    np.testing.assert_allclose(world.uav_state("uav2").p_world_m, [4.0, 5.0, 6.0])


def test_odometry_is_truth_plus_noise_through_the_message_bit_for_bit() -> None:
    """OdometryNoise.measure == the numpy error model, then the nav_msgs/Odometry round trip."""
    seed, sigma, vsig, tau, dt = 3, 0.2, 0.05, 2.0, 0.01
    noise = OdometryNoise(sigma_m=sigma, vel_sigma_mps=vsig, tau_s=tau, rng=np.random.default_rng(seed))
    ref_rng = np.random.default_rng(seed)
    bias = ref_rng.normal(0.0, sigma, 3)
    phi = np.exp(-dt / tau)
    root = np.sqrt(1.0 - phi * phi)
    rng = np.random.default_rng(11)
    for k in range(NORMALS_BLOCK + 30):  # across a refill of the drawn block
        qpos = np.concatenate([rng.normal(size=3) * 20.0, rng.normal(size=4)])
        qvel = rng.normal(size=6) * 3.0
        row = np.empty((1, STATE_FIELDS))
        read_states(qpos, qvel, np.array([0]), np.array([0]), row)
        p, q, v, _, _ = _numpy_state(qpos, qvel, 0, 0)
        w = ref_rng.normal(0.0, 1.0, 6)
        bias = phi * bias + sigma * root * w[:3]
        measured = Odometry(k, p + bias, q.copy(), v + vsig * w[3:], noise.cov_p_m2.copy())
        ref, ref_v_body, ref_R = rosmsg.odometry_as_logged(measured)
        R_got = row[0, 13:22].reshape(3, 3)
        got, v_body = noise.measure(k, dt, row[0], R_got)
        for name in ("p_world_m", "q_xyzw", "v_world_mps", "cov_p_m2"):
            assert np.array_equal(getattr(got, name), getattr(ref, name)), (k, name)
        assert np.array_equal(v_body, ref_v_body)
        assert np.array_equal(R_got, ref_R)
