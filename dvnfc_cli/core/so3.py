"""SO(3) geometric controller (Lee, Leok, McClamroch 2010; DESIGN 1.7, paper III) and rotor allocation.

World ENU (z up), body FLU. Translational law, with mass-normalised gains:

    F = m (-kx ex - kv ev - ki int(ex) + g e3 + a_ref) + c_drag v_ref        (world, N)

with ex = p - p_ref, ev = v - v_ref, the integral clamped so that |ki int(ex)| <= max_int_accel_mps2
per axis (anti-windup), and the known linear drag fed forward. F is then limited to a tilt of at
most `max_tilt_deg` from vertical, keeping its vertical part (altitude first) and a vertical
part of at least MIN_VERTICAL_FRACTION m g. Thrust f = F . R e3 (not below 0); desired body
z b3 = F / |F|; b1 from the reference yaw; Rd = [b2 x b3, b2, b3] with b2 = b3 x b1c / |.|.
Attitude law, with gains in N m per unit error:

    eR = 1/2 vee(Rd^T R - R^T Rd),  eW = W - R^T Rd Wd,  M = -kR eR - kW eW + W x J W

with Wd = Rd^T e3 yaw_rate (the reference's yaw rate; no jerk is available for the rest of Wd).
Gain units: kx 1/s^2, kv 1/s, ki 1/s^3 (multiplied by the mass); kr N m/rad, kw N m s/rad (not
multiplied by the inertia). At the defaults (kx 10, kv 6, ki 3; kr 3, kw 0.5 for 1.6 kg and
J = (0.02, 0.02, 0.035) kg m^2) the position loop has real poles at -3, -2.6 and -0.38 1/s, well inside
roll/pitch's natural frequency of 12 rad/s at damping 1.0 (yaw: 9 rad/s, damping 0.8).

Rotors: an X frame, rotor i at angle 45 + 90 i degrees from body x (front-left, back-left,
back-right, front-right), `arm_m` from the centre, thrust along body +z, spins +1, -1, +1, -1;
rotor i adds a yaw torque spin_i * yaw_moment_coeff_m * thrust_i about body +z.
`rotor_layout` is the single source of truth for the simulated world too.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from dvnfc_cli.config import UavModelConfig
from dvnfc_cli.core.jit import kernel
from dvnfc_cli.errors import InputError
from dvnfc_cli.records import FloatArray, TrackerReference

GRAVITY_MPS2 = 9.81
"""Gravity magnitude used by the controller and the rigid-body model (MuJoCo's default too)."""
MIN_VERTICAL_FRACTION = 0.2
"""The commanded force keeps at least this fraction of m g upward (never command a flip)."""


@dataclass(frozen=True, eq=False)
class Wrench:
    """Collective thrust along body +z and moment in the body frame."""

    thrust_n: float
    moment_body_nm: FloatArray


@kernel
def cross3(a: FloatArray, b: FloatArray) -> FloatArray:
    """a x b for 3-vectors (np.cross costs ~10x more on 3-vectors); a kernel, the SO(3) law's."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def rotor_layout(uav: UavModelConfig) -> tuple[FloatArray, FloatArray]:
    """Rotor positions in the body frame (4 x 3, m) and spins (4,) of the X frame."""
    angles = np.deg2rad([45.0, 135.0, -135.0, -45.0])
    positions = np.stack([uav.arm_m * np.cos(angles), uav.arm_m * np.sin(angles), np.zeros(4)], axis=1)
    spins = np.array([1.0, -1.0, 1.0, -1.0])
    return positions, spins


def allocation_matrix(uav: UavModelConfig) -> FloatArray:
    """4 x 4 matrix mapping rotor thrusts (N) to [f, Mx, My, Mz] (N, N m; body frame)."""
    pos, spin = rotor_layout(uav)
    return np.vstack([np.ones(4), pos[:, 1], -pos[:, 0], spin * uav.yaw_moment_coeff_m])


@functools.lru_cache(maxsize=16)
def allocation_inverse(uav: UavModelConfig) -> FloatArray:
    inv = np.asarray(np.linalg.inv(allocation_matrix(uav)), dtype=np.float64)
    inv.setflags(write=False)
    return inv


def allocate(wrench: Wrench, uav: UavModelConfig) -> FloatArray:
    """Rotor thrusts (4,) in [0, max_rotor_thrust_n] realising the wrench, or the best compromise.

    When it cannot be realised, roll/pitch moments come first (scaled down only if they alone
    do not fit), then the collective thrust (moved only as far as needed to make room for
    roll/pitch), then yaw (scaled down to what is left): thrust has priority over yaw.
    """
    m = np.asarray(wrench.moment_body_nm, dtype=float)
    out = np.empty(4)
    allocate_into(
        allocation_inverse(uav),
        float(uav.max_rotor_thrust_n),
        float(wrench.thrust_n),
        float(m[0]),
        float(m[1]),
        float(m[2]),
        out,
    )
    return out


@kernel
def allocate_into(
    Binv: FloatArray, t_max: float, f: float, mx: float, my: float, mz: float, out: FloatArray
) -> None:
    """`allocate` into `out` (4,)."""
    ok = True
    for i in range(4):
        out[i] = Binv[i, 0] * f + Binv[i, 1] * mx + Binv[i, 2] * my + Binv[i, 3] * mz
        ok = ok and 0.0 <= out[i] <= t_max
    if ok:
        return
    t_rp = np.empty(4)
    for i in range(4):  # roll/pitch and yaw parts each sum to zero
        t_rp[i] = Binv[i, 1] * mx + Binv[i, 2] * my
    spread = t_rp.max() - t_rp.min()
    if spread > t_max:
        for i in range(4):
            t_rp[i] *= t_max / spread
    lo_c, hi_c = -t_rp.min(), t_max - t_rp.max()
    c = min(max(f / 4.0, lo_c), hi_c)
    lam = 1.0
    for i in range(4):
        b = c + t_rp[i]
        y = Binv[i, 3] * mz
        if y > 0.0:
            lam = min(lam, (t_max - b) / y)
        elif y < 0.0:
            lam = min(lam, (0.0 - b) / y)
    lam = max(lam, 0.0)
    for i in range(4):
        out[i] = min(max(c + t_rp[i] + lam * (Binv[i, 3] * mz), 0.0), t_max)


@kernel
def attitude_errors(
    R: FloatArray, Rd: FloatArray, W: FloatArray, Wd: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Lee's attitude and angular-velocity errors: eR = 1/2 vee(Rd^T R - R^T Rd), eW = W - R^T Rd Wd."""
    E = Rd.T @ R
    eR = 0.5 * np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
    eW = W - R.T @ (Rd @ Wd)
    return eR, eW


@kernel
def desired_rotation(b3: FloatArray, yaw_rad: float) -> FloatArray:
    """Rd = [b1 b2 b3] with body z along b3 and body x as close as possible to the heading yaw."""
    z = b3 / math.sqrt(b3[0] * b3[0] + b3[1] * b3[1] + b3[2] * b3[2])
    y = cross3(z, np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0]))
    y /= math.sqrt(y[0] * y[0] + y[1] * y[1] + y[2] * y[2])
    Rd = np.empty((3, 3))
    Rd[:, 0] = cross3(y, z)
    Rd[:, 1] = y
    Rd[:, 2] = z
    return Rd


@kernel
def so3_law(
    gains: FloatArray,
    inertia: FloatArray,
    p: FloatArray,
    v: FloatArray,
    R: FloatArray,
    W: FloatArray,
    p_ref: FloatArray,
    v_ref: FloatArray,
    a_ref: FloatArray,
    yaw: float,
    yaw_rate: float,
    dt: float,
    int_ex: FloatArray,
    F_out: FloatArray,
    Rd_out: FloatArray,
    M_out: FloatArray,
) -> float:
    """The laws of the module docstring; `int_ex` is updated in place. Returns the thrust.

    gains: mass, kx, kv, ki, kr, kw, max_int_accel, drag, tan(max_tilt) (see So3Controller)."""
    m, kx, kv, ki, kr, kw, max_int, drag, tan_tilt = gains
    ex = p - p_ref
    ev = v - v_ref
    if ki > 0.0:
        lim = max_int / ki
        for i in range(3):
            int_ex[i] = min(max(int_ex[i] + ex[i] * dt, -lim), lim)
    for i in range(3):
        acc = -kx * ex[i] - kv * ev[i] - ki * int_ex[i] + a_ref[i]
        if i == 2:
            acc += GRAVITY_MPS2
        F_out[i] = m * acc + drag * v_ref[i]
    fz = max(F_out[2], MIN_VERTICAL_FRACTION * m * GRAVITY_MPS2)
    fxy = math.hypot(F_out[0], F_out[1])
    fxy_max = fz * tan_tilt
    if fxy > fxy_max:
        F_out[0] *= fxy_max / fxy
        F_out[1] *= fxy_max / fxy
    F_out[2] = fz
    Rd = desired_rotation(F_out, yaw)
    Rd_out[:] = Rd
    Wd = Rd[2, :] * yaw_rate  # Rd^T e3 yaw_rate
    eR, eW = attitude_errors(R, Rd, W, Wd)
    WxJW = cross3(W, inertia * W)
    for i in range(3):
        M_out[i] = -kr * eR[i] - kw * eW[i] + WxJW[i]
    thrust: float = F_out[0] * R[0, 2] + F_out[1] * R[1, 2] + F_out[2] * R[2, 2]
    return max(thrust, 0.0)


def _check_model(uav: UavModelConfig) -> None:
    positive = {
        "mass_kg": uav.mass_kg,
        "arm_m": uav.arm_m,
        "max_rotor_thrust_n": uav.max_rotor_thrust_n,
        "yaw_moment_coeff_m": uav.yaw_moment_coeff_m,
        "inertia_kgm2": min(uav.inertia_kgm2),
    }
    for name, value in positive.items():
        if not (math.isfinite(float(value)) and float(value) > 0.0):
            raise InputError(f"uav_model.{name}: must be positive, got {value}")
    if not 0.0 < uav.max_tilt_deg < 90.0:
        raise InputError(f"uav_model.max_tilt_deg: must be in (0, 90), got {uav.max_tilt_deg}")
    for name in ("kx", "kv", "ki", "kr", "kw", "max_int_accel_mps2"):
        if not float(getattr(uav, name)) >= 0.0:
            raise InputError(f"uav_model.{name}: must be >= 0, got {getattr(uav, name)}")


class So3Controller:
    """Position and attitude control on SO(3); see the module docstring for the laws and units."""

    def __init__(self, uav: UavModelConfig) -> None:
        _check_model(uav)
        self.uav = uav
        self.J = np.diag(np.asarray(uav.inertia_kgm2, dtype=float))
        self.inertia = np.asarray(uav.inertia_kgm2, dtype=float).copy()
        self.gains = np.array(
            [
                uav.mass_kg,
                uav.kx,
                uav.kv,
                uav.ki,
                uav.kr,
                uav.kw,
                uav.max_int_accel_mps2,
                uav.drag_coeff_nspm,
                math.tan(math.radians(uav.max_tilt_deg)),
            ],
            dtype=float,
        )
        self.int_ex = np.zeros(3)
        self.last_Rd: FloatArray = np.eye(3)
        self.last_force_world_n: FloatArray = np.array([0.0, 0.0, uav.mass_kg * GRAVITY_MPS2])

    def reset(self) -> None:
        self.int_ex = np.zeros(3)

    def compute(
        self,
        ref: TrackerReference,
        p_world_m: FloatArray,
        v_world_mps: FloatArray,
        R_world_body: FloatArray,
        omega_body_radps: FloatArray,
        dt_s: float,
    ) -> Wrench:
        F = np.empty(3)
        Rd = np.empty((3, 3))
        M = np.empty(3)
        thrust = so3_law(
            self.gains,
            self.inertia,
            vec3_copy(p_world_m),
            vec3_copy(v_world_mps),
            np.array(R_world_body, dtype=np.float64).reshape(3, 3),  # a writable copy, as vec3_copy
            vec3_copy(omega_body_radps),
            vec3_copy(ref.p_world_m),
            vec3_copy(ref.v_world_mps),
            vec3_copy(ref.a_world_mps2),
            float(ref.yaw_rad),
            float(ref.yaw_rate_radps),
            float(dt_s),
            self.int_ex,
            F,
            Rd,
            M,
        )
        self.last_force_world_n = F
        self.last_Rd = Rd
        return Wrench(thrust_n=float(thrust), moment_body_nm=M)


def vec3_copy(x: FloatArray) -> FloatArray:
    return np.array(x, dtype=np.float64).reshape(3)  # a writable copy: one compiled signature
