"""A plain rigid-body quadrotor for tests and benchmarks (no MuJoCo).

State: position p and velocity v (world ENU), attitude R (world from body, FLU), body rates W,
and the four rotor thrusts. Rotor thrusts follow their commands (clipped to
[0, max_rotor_thrust_n]) through a first-order lag `motor_time_constant_s`, integrated exactly
over a step with the command held; the forces use the lag's mean thrust over the step. The
rotors act through `so3.allocation_matrix` (the same layout the controller and the MuJoCo world
use); a linear drag -drag_coeff_nspm * v acts at the centre of mass. Integration is semi-implicit:
Euler-Newton for W, the exponential map for R (kept orthonormal by a polar correction each step),
v from the force at the start of the step, p by the trapezoid rule.
"""

from __future__ import annotations

import math

import numpy as np

from dvnfc_cli.config import UavModelConfig
from dvnfc_cli.core.geometry import hat
from dvnfc_cli.core.so3 import GRAVITY_MPS2, allocation_matrix, cross3
from dvnfc_cli.records import FloatArray


def so3_exp(phi: FloatArray) -> FloatArray:
    """Rotation matrix exp(hat(phi)) (Rodrigues)."""
    theta = float(np.linalg.norm(phi))
    K = hat(np.asarray(phi, dtype=float))
    if theta < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + math.sin(theta) / theta * K + (1.0 - math.cos(theta)) / theta**2 * K @ K


class RigidBodyQuad:
    """Rigid-body quadrotor with motor lag and linear drag; `step(rotor_cmd_n, dt)` advances it."""

    def __init__(
        self,
        uav: UavModelConfig,
        *,
        p_world_m: FloatArray | None = None,
        v_world_mps: FloatArray | None = None,
        R_world_body: FloatArray | None = None,
        omega_body_radps: FloatArray | None = None,
        hover_rotors: bool = True,
    ) -> None:
        """Initial state defaults to rest at the origin, level; rotors at hover thrust if `hover_rotors`."""
        self.uav = uav
        self.m = float(uav.mass_kg)
        self.J = np.asarray(uav.inertia_kgm2, dtype=float)
        self.B = allocation_matrix(uav)
        self.p = np.zeros(3) if p_world_m is None else np.asarray(p_world_m, dtype=float).copy()
        self.v = np.zeros(3) if v_world_mps is None else np.asarray(v_world_mps, dtype=float).copy()
        self.R = np.eye(3) if R_world_body is None else np.asarray(R_world_body, dtype=float).copy()
        self.W = np.zeros(3) if omega_body_radps is None else np.asarray(omega_body_radps, dtype=float).copy()
        hover = self.m * GRAVITY_MPS2 / 4.0
        self.rotor_thrust_n = np.full(4, hover if hover_rotors else 0.0)
        self.t_s = 0.0

    def step(self, rotor_cmd_n: FloatArray, dt: float, *, force_world_n: FloatArray | None = None) -> None:
        """Advance by dt with the rotor commands held; `force_world_n` is an extra external force."""
        uav = self.uav
        cmd = np.clip(np.asarray(rotor_cmd_n, dtype=float), 0.0, uav.max_rotor_thrust_n)
        tau = float(uav.motor_time_constant_s)
        if tau > 0.0:
            decay = math.exp(-dt / tau)
            mean = cmd + (self.rotor_thrust_n - cmd) * (tau / dt) * (1.0 - decay)
            self.rotor_thrust_n = cmd + (self.rotor_thrust_n - cmd) * decay
        else:
            mean = cmd
            self.rotor_thrust_n = cmd.copy()
        w = self.B @ mean
        f, M = float(w[0]), w[1:]
        force = (
            f * self.R[:, 2]
            - self.m * GRAVITY_MPS2 * np.array([0.0, 0.0, 1.0])
            - uav.drag_coeff_nspm * self.v
        )
        if force_world_n is not None:
            force = force + np.asarray(force_world_n, dtype=float)
        W0 = self.W
        Wdot = (M - cross3(W0, self.J * W0)) / self.J
        W1 = W0 + dt * Wdot
        R = self.R @ so3_exp(0.5 * (W0 + W1) * dt)
        self.R = 1.5 * R - 0.5 * R @ R.T @ R
        self.W = W1
        v1 = self.v + dt * force / self.m
        self.p = self.p + 0.5 * dt * (self.v + v1)
        self.v = v1
        self.t_s += dt
