"""Compiled per-tick kernels of the simulated world: the UAVs' true states and their odometry.

Every control tick reads each UAV's state out of MuJoCo's arrays and turns it into the odometry
its stack sees; written with numpy on 3- and 4-vectors that was ~30 small array operations per
UAV, nearly all per-call overhead. Here each is one call writing into one row of floats, which
the callers view as the record fields.

Bit for bit the numbers of the numpy code they replace (a test checks it): the same IEEE
operations in the same order. numpy's 1-D `dot` and `R.T @ v` on these sizes sum in index order,
as written here; `R @ v` does not, so that one product is left to numpy by the caller.
"""

from __future__ import annotations

import math

import numpy as np

from dvnfc_cli.core.jit import kernel
from dvnfc_cli.records import FloatArray

STATE_FIELDS = 22
"""Row layout of `read_states`: p (0:3), q_xyzw (3:7), v_world (7:10), omega_body (10:13),
R_world_body (13:22, row-major)."""
ODOM_FIELDS = 16
"""Row layout of `odometry_tick`: p (0:3), q_xyzw (3:7), v_world with noise (7:10), the body-frame
twist of the message (10:13), and 13:16 free for the caller's R @ twist."""


@kernel
def quat_to_rot_into(qx: float, qy: float, qz: float, qw: float, out: FloatArray, at: int) -> None:
    """`geometry.quat_to_rot` (normalising) into out[at:at+9], row-major."""
    n = math.sqrt(((qx * qx + qy * qy) + qz * qz) + qw * qw)
    x, y, z, w = qx / n, qy / n, qz / n, qw / n
    out[at + 0] = 1 - 2 * (y * y + z * z)
    out[at + 1] = 2 * (x * y - z * w)
    out[at + 2] = 2 * (x * z + y * w)
    out[at + 3] = 2 * (x * y + z * w)
    out[at + 4] = 1 - 2 * (x * x + z * z)
    out[at + 5] = 2 * (y * z - x * w)
    out[at + 6] = 2 * (x * z - y * w)
    out[at + 7] = 2 * (y * z + x * w)
    out[at + 8] = 1 - 2 * (x * x + y * y)


@kernel
def read_states(
    qpos: FloatArray,
    qvel: FloatArray,
    qpos_adr: np.ndarray,
    qvel_adr: np.ndarray,
    out: FloatArray,
) -> None:
    """Row i of `out` (STATE_FIELDS wide): UAV i's pose, velocities and rotation matrix, from its
    free joint at qpos_adr[i] / qvel_adr[i]. The quaternion is MuJoCo's (w x y z) normalised."""
    for i in range(out.shape[0]):
        a = qpos_adr[i]
        b = qvel_adr[i]
        row = out[i]
        qw, qx, qy, qz = qpos[a + 3], qpos[a + 4], qpos[a + 5], qpos[a + 6]
        n = math.sqrt(((qx * qx + qy * qy) + qz * qz) + qw * qw)
        qx, qy, qz, qw = qx / n, qy / n, qz / n, qw / n
        for k in range(3):
            row[k] = qpos[a + k]
            row[7 + k] = qvel[b + k]
            row[10 + k] = qvel[b + 3 + k]
        row[3], row[4], row[5], row[6] = qx, qy, qz, qw
        quat_to_rot_into(qx, qy, qz, qw, row, 13)


@kernel
def odometry_tick(
    state: FloatArray,
    bias_m: FloatArray,
    w: FloatArray,
    phi: float,
    root: float,
    sigma_m: float,
    vel_sigma_mps: float,
    out: FloatArray,
) -> bool:
    """One odometry measurement of a UAV in true state `state` (a `read_states` row): the drifting
    error `bias_m` advances in place with the unit normals w[0:3], the velocity gets w[3:6]
    (`OdometryNoise.measure`); then the message's body-frame twist R^T v (`odometry_as_logged`).
    False if the orientation is unusable (not finite, or zero)."""
    s = sigma_m * root
    for k in range(3):
        bias_m[k] = phi * bias_m[k] + s * w[k]
        out[k] = state[k] + bias_m[k]
        out[7 + k] = state[7 + k] + vel_sigma_mps * w[3 + k]
    qx, qy, qz, qw = state[3], state[4], state[5], state[6]
    out[3], out[4], out[5], out[6] = qx, qy, qz, qw
    nn = ((qx * qx + qy * qy) + qz * qz) + qw * qw
    if not (math.isfinite(qx) and math.isfinite(qy) and math.isfinite(qz) and math.isfinite(qw)):
        return False
    if math.sqrt(nn) < 1e-9:
        return False
    # the rotation of the logged orientation: the state's own (the same quaternion)
    for k in range(3):
        out[10 + k] = state[13 + k] * out[7] + state[16 + k] * out[8] + state[19 + k] * out[9]
    return True


@kernel
def contact_free(
    rows: FloatArray,
    reach_m: FloatArray,
    box_lo: FloatArray,
    box_hi: FloatArray,
    planes: FloatArray,
    uavs_touch: bool,
    horizon_s: float,
    slack_m: float,
) -> bool:
    """Can no contact arise within `horizon_s` from the states `rows` (`read_states`)? Each UAV
    is a sphere of radius reach_m[i] about its body origin holding all its collidable geoms,
    moving at most |v| horizon_s + slack_m: False if any comes that near a static partner's world
    AABB (box_lo, box_hi rows), a plane (rows n_x n_y n_z offset: the points with n.p < offset
    are behind it) or, with `uavs_touch`, another UAV's sphere. A conservative test: True means
    the contact pass would find nothing."""
    n = rows.shape[0]
    for i in range(n):
        px, py, pz = rows[i, 0], rows[i, 1], rows[i, 2]
        vi = math.sqrt(rows[i, 7] * rows[i, 7] + rows[i, 8] * rows[i, 8] + rows[i, 9] * rows[i, 9])
        near = reach_m[i] + vi * horizon_s + slack_m
        if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz) and math.isfinite(near)):
            return False
        for k in range(planes.shape[0]):
            if planes[k, 0] * px + planes[k, 1] * py + planes[k, 2] * pz - planes[k, 3] <= near:
                return False
        for k in range(box_lo.shape[0]):
            gx = max(box_lo[k, 0] - px, px - box_hi[k, 0], 0.0)
            gy = max(box_lo[k, 1] - py, py - box_hi[k, 1], 0.0)
            gz = max(box_lo[k, 2] - pz, pz - box_hi[k, 2], 0.0)
            if gx * gx + gy * gy + gz * gz <= near * near:
                return False
        if uavs_touch:
            for j in range(i + 1, n):
                vj = math.sqrt(rows[j, 7] * rows[j, 7] + rows[j, 8] * rows[j, 8] + rows[j, 9] * rows[j, 9])
                dx, dy, dz = rows[j, 0] - px, rows[j, 1] - py, rows[j, 2] - pz
                both = near + reach_m[j] + vj * horizon_s + slack_m
                if dx * dx + dy * dy + dz * dz <= both * both:
                    return False
    return True


_loaded = False


def load_kernels() -> None:
    """Call the kernels once on the argument types the loop passes (a read-only state row), so
    that a machine's first run compiles them here rather than in its timed loop. Idempotent."""
    global _loaded
    if _loaded:
        return
    rows = np.zeros((1, STATE_FIELDS))
    read_states(
        np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]),
        np.zeros(6),
        np.zeros(1, np.int64),
        np.zeros(1, np.int64),
        rows,
    )
    rows.setflags(write=False)
    odometry_tick(rows[0], np.zeros(3), np.zeros((1, 6))[0], 1.0, 0.0, 0.0, 0.0, np.empty(ODOM_FIELDS))
    contact_free(rows, np.zeros(1), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4)), True, 0.0, 0.0)
    _loaded = True
