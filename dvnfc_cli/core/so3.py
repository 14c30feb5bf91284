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
from dvnfc_cli.core.geometry import norm, vee
from dvnfc_cli.errors import InputError
from dvnfc_cli.records import FloatArray, TrackerReference

GRAVITY_MPS2 = 9.81
"""Gravity magnitude used by the controller and the rigid-body model (MuJoCo's default too)."""
MIN_VERTICAL_FRACTION = 0.2
"""The commanded force keeps at least this fraction of m g upward (never command a flip)."""

_E3 = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True, eq=False)
class Wrench:
    """Collective thrust along body +z and moment in the body frame."""

    thrust_n: float
    moment_body_nm: FloatArray


def cross3(a: FloatArray, b: FloatArray) -> FloatArray:
    """a x b for 3-vectors (np.cross costs ~10x more on 3-vectors)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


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
def _allocation_inverse(uav: UavModelConfig) -> FloatArray:
    inv = np.asarray(np.linalg.inv(allocation_matrix(uav)), dtype=np.float64)
    inv.setflags(write=False)
    return inv


def allocate(wrench: Wrench, uav: UavModelConfig) -> FloatArray:
    """Rotor thrusts (4,) in [0, max_rotor_thrust_n] realising the wrench, or the best compromise.

    When it cannot be realised, roll/pitch moments come first (scaled down only if they alone
    do not fit), then the collective thrust (moved only as far as needed to make room for
    roll/pitch), then yaw (scaled down to what is left): thrust has priority over yaw.
    """
    Binv = _allocation_inverse(uav)
    t_max = float(uav.max_rotor_thrust_n)
    m = np.asarray(wrench.moment_body_nm, dtype=float)
    full = Binv @ np.array([wrench.thrust_n, m[0], m[1], m[2]])
    if np.all(full >= 0.0) and np.all(full <= t_max):
        return np.asarray(full, dtype=float)
    t_rp = Binv @ np.array([0.0, m[0], m[1], 0.0])  # sums to zero
    t_yaw = Binv @ np.array([0.0, 0.0, 0.0, m[2]])  # sums to zero
    spread = float(t_rp.max() - t_rp.min())
    if spread > t_max:
        t_rp = t_rp * (t_max / spread)
    lo_c, hi_c = -float(t_rp.min()), t_max - float(t_rp.max())
    c = min(max(wrench.thrust_n / 4.0, lo_c), hi_c)
    base = c + t_rp
    lam = 1.0
    for b, y in zip(base, t_yaw, strict=True):
        if y > 0.0:
            lam = min(lam, (t_max - b) / y)
        elif y < 0.0:
            lam = min(lam, (0.0 - b) / y)
    lam = max(lam, 0.0)
    out: FloatArray = np.clip(base + lam * t_yaw, 0.0, t_max)
    return out


def attitude_errors(
    R: FloatArray, Rd: FloatArray, W: FloatArray, Wd: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Lee's attitude and angular-velocity errors: eR = 1/2 vee(Rd^T R - R^T Rd), eW = W - R^T Rd Wd."""
    eR = 0.5 * vee(Rd.T @ R - R.T @ Rd)
    eW = np.asarray(W, dtype=float) - R.T @ Rd @ np.asarray(Wd, dtype=float)
    return eR, eW


def desired_rotation(b3: FloatArray, yaw_rad: float) -> FloatArray:
    """Rd = [b1 b2 b3] with body z along b3 and body x as close as possible to the heading yaw."""
    b3 = np.asarray(b3, dtype=float)
    b3 = b3 / norm(b3)
    b1c = np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])
    b2 = cross3(b3, b1c)
    b2 /= norm(b2)
    b1 = cross3(b2, b3)
    return np.stack([b1, b2, b3], axis=1)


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
        self.int_ex = np.zeros(3)
        self.last_Rd: FloatArray = np.eye(3)
        self.last_force_world_n: FloatArray = np.array([0.0, 0.0, uav.mass_kg * GRAVITY_MPS2])
        self._tan_tilt = math.tan(math.radians(uav.max_tilt_deg))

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
        uav = self.uav
        m = uav.mass_kg
        R = np.asarray(R_world_body, dtype=float)
        W = np.asarray(omega_body_radps, dtype=float)
        ex = np.asarray(p_world_m, dtype=float) - ref.p_world_m
        ev = np.asarray(v_world_mps, dtype=float) - ref.v_world_mps
        if uav.ki > 0.0:
            lim = uav.max_int_accel_mps2 / uav.ki
            self.int_ex = np.clip(self.int_ex + ex * dt_s, -lim, lim)
        acc = -uav.kx * ex - uav.kv * ev - uav.ki * self.int_ex + GRAVITY_MPS2 * _E3 + ref.a_world_mps2
        F = m * acc + uav.drag_coeff_nspm * ref.v_world_mps
        fz = max(float(F[2]), MIN_VERTICAL_FRACTION * m * GRAVITY_MPS2)
        fxy = float(np.hypot(F[0], F[1]))
        fxy_max = fz * self._tan_tilt
        scale = fxy_max / fxy if fxy > fxy_max else 1.0
        F = np.array([F[0] * scale, F[1] * scale, fz])
        self.last_force_world_n = F
        Rd = desired_rotation(F, ref.yaw_rad)
        self.last_Rd = Rd
        Wd = Rd.T @ _E3 * ref.yaw_rate_radps
        eR, eW = attitude_errors(R, Rd, W, Wd)
        M = -uav.kr * eR - uav.kw * eW + cross3(W, self.J @ W)
        thrust = max(float(F @ R[:, 2]), 0.0)
        return Wrench(thrust_n=thrust, moment_body_nm=M)
