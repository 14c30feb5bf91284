"""UAV odometry: truth plus a slowly drifting error (first-order Gauss-Markov) and white noise.

The reported covariance is the stationary covariance of the error, as a real estimator would
report it (R_h of the paper's cost).
"""

from __future__ import annotations

import numpy as np

from dvnfc_cli.records import FloatArray, Odometry


class OdometryNoise:
    def __init__(
        self, *, sigma_m: float, vel_sigma_mps: float, tau_s: float, rng: np.random.Generator
    ) -> None:
        self.sigma_m = sigma_m
        self.vel_sigma_mps = vel_sigma_mps
        self.tau_s = tau_s
        self.rng = rng
        self.bias_m = rng.normal(0.0, sigma_m, 3) if sigma_m > 0 else np.zeros(3)
        self.cov_p_m2 = np.eye(3) * max(sigma_m, 1e-3) ** 2
        self._decay_dt_s = float("nan")
        self._decay_terms: tuple[float, float] = (1.0, 0.0)

    def _decay(self, dt_s: float) -> tuple[float, float]:
        """(phi, sqrt(1 - phi^2)) of a step dt_s, computed once per step length."""
        if dt_s != self._decay_dt_s:
            phi = np.exp(-dt_s / self.tau_s)
            self._decay_dt_s, self._decay_terms = dt_s, (phi, np.sqrt(1.0 - phi * phi))
        return self._decay_terms

    def set_sigma(self, sigma_m: float) -> None:
        """Change the error's stationary level (a fault window opens or closes): the reported
        covariance follows at once, the drifting error itself within about `tau_s`."""
        if sigma_m != self.sigma_m:
            self.sigma_m = sigma_m
            self.cov_p_m2 = np.eye(3) * max(sigma_m, 1e-3) ** 2

    def measure(
        self, t_ns: int, dt_s: float, p_world_m: FloatArray, q_xyzw: FloatArray, v_world_mps: FloatArray
    ) -> Odometry:
        phi, root = self._decay(dt_s)
        w = self.rng.normal(0.0, 1.0, 6)
        self.bias_m = phi * self.bias_m + self.sigma_m * root * w[:3]
        v_noise = self.vel_sigma_mps * w[3:]
        return Odometry(
            t_ns=t_ns,
            p_world_m=np.asarray(p_world_m, float) + self.bias_m,
            q_xyzw=np.asarray(q_xyzw, float).copy(),
            v_world_mps=np.asarray(v_world_mps, float) + v_noise,
            cov_p_m2=self.cov_p_m2.copy(),
        )
