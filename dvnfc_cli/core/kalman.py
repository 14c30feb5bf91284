"""Local Kalman filter of one UAV (DESIGN 1.2, paper eq. 3).

State `[x y z vx vy vz]` of the worker's torso centre in the world frame (m, m/s), a
constant-velocity model stepped by the measured time `td = t_measured - t_previous`:
`F(td) = [[I, td I], [0, I]]`, `H = [I 0]` and the discrete white-noise-acceleration process
noise `Q(td) = q^2 G G^T` with `G = [td^2/2 I, td I]^T`.

The pure step functions `predict` and `update` (Joseph form; `update` is a compiled kernel, and
the fusion's written-out position correction is tested against it) are the procedure form;
`LocalKF` is the stateful wrapper the onboard stack uses, with filterpy's `KalmanFilter`
underneath (DESIGN 1.2). Both compute the same numbers (tests/test_kalman.py checks it to 1e-12).
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter

from dvnfc_cli.config import KalmanConfig
from dvnfc_cli.core.finite import all_finite
from dvnfc_cli.core.jit import kernel
from dvnfc_cli.errors import InputError
from dvnfc_cli.records import Estimate, FloatArray

NS_PER_S = 1_000_000_000
FQ_CACHE_SIZE = 16
"""Prediction steps whose F and Q a LocalKF keeps."""

I3: FloatArray = np.eye(3)
Z3: FloatArray = np.zeros((3, 3))
H_POS: FloatArray = np.hstack([I3, Z3])
"""Measurement matrix of a position measurement, `[I 0]` (the paper's C)."""


@kernel
def cv_F(dt_s: float) -> FloatArray:
    """Constant-velocity transition over `dt_s`: [[I, dt I], [0, I]] (6x6); a kernel, the fusion's
    prediction calls it for every member."""
    F = np.eye(6)
    F[0:3, 3:6] = dt_s * I3
    return F


def cv_Q(dt_s: float, accel_sigma_mps2: float) -> FloatArray:
    """Discrete white-noise acceleration: q^2 [[dt^4/4 I, dt^3/2 I], [dt^3/2 I, dt^2 I]] (6x6)."""
    q2 = accel_sigma_mps2 * accel_sigma_mps2
    Q = np.empty((6, 6))
    Q[0:3, 0:3] = (q2 * dt_s**4 / 4.0) * I3
    Q[0:3, 3:6] = (q2 * dt_s**3 / 2.0) * I3
    Q[3:6, 0:3] = (q2 * dt_s**3 / 2.0) * I3
    Q[3:6, 3:6] = (q2 * dt_s**2) * I3
    return Q


def predict(x: FloatArray, P: FloatArray, F: FloatArray, Q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Prior: x = F x, P = F P F^T + Q. Inputs are not modified."""
    x_out = F @ x
    P_out = (F @ P) @ F.T + Q
    return x_out, P_out


@kernel
def update(
    x: FloatArray, P: FloatArray, z: FloatArray, R: FloatArray, H: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Posterior with the Joseph form P = (I - K H) P (I - K H)^T + K R K^T.

    Same operation order as filterpy's `KalmanFilter.update`, so the two agree to rounding.
    """
    y = z - H @ x
    PHT = P @ H.T
    S = H @ PHT + R
    K = PHT @ np.linalg.inv(S)
    x_out = x + K @ y
    I_KH = np.eye(P.shape[0]) - K @ H
    P_out = (I_KH @ P) @ I_KH.T + (K @ R) @ K.T
    return x_out, P_out


def innovation_nis(x: FloatArray, P: FloatArray, z: FloatArray, R: FloatArray, H: FloatArray) -> float:
    """Normalised innovation squared y^T S^-1 y of a measurement against a prior (chi2, dim z dof)."""
    y = z - H @ x
    S = H @ P @ H.T + R
    return float(y @ np.linalg.solve(S, y))


class LocalKF:
    """One UAV's filter of its own detections, on a variable time step.

    `step(t_ns, z, R)` predicts from the previous stamp to `t_ns` and, when a measurement is
    given, updates with it (predict-only on a miss). Robustness rules:
    - before the first measurement nothing is estimated: `step` returns None;
    - a stamp not after the previous accepted one is dropped (`dropped_stale`), returns None;
    - a non-finite z or R is a miss (`rejected_nonfinite`);
    - a measurement more than `cfg.max_gap_s` after the previous one re-initialises the
      filter (`reinits`); a miss more than `cfg.max_gap_s` after the last measurement returns
      None and `estimate` becomes None ("lost") until the next measurement.
    Initialisation: x = [z, 0], P = blockdiag(R, init_vel_sigma^2 I).
    """

    def __init__(self, cfg: KalmanConfig, *, uav_id: str) -> None:
        self.cfg = cfg
        self.uav_id = uav_id
        self._kf = KalmanFilter(dim_x=6, dim_z=3)
        self._kf.H = H_POS.copy()
        self._t_last_ns: int | None = None
        """Stamp of the last accepted call (measurement or miss): the staleness reference."""
        self._t_filter_ns: int | None = None
        """Stamp of the filter state."""
        self._t_meas_ns: int | None = None
        """Stamp of the last measurement used."""
        self._estimate: Estimate | None = None
        self._last_nis: float | None = None
        self._nis_args: tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None = None
        """(prior x, prior P, z, R) of the latest update, until last_nis is asked for."""
        self._FQ_of_td: dict[float, tuple[FloatArray, FloatArray]] = {}
        """(F, Q) per step td: the camera's steps repeat (30 Hz on a 100 Hz clock: 0.04, 0.03,
        0.03 s, ...), so do they. Bounded by FQ_CACHE_SIZE."""
        self.updates = 0
        self.misses = 0
        self.dropped_stale = 0
        self.rejected_nonfinite = 0
        self.reinits = 0

    @property
    def estimate(self) -> Estimate | None:
        """The latest estimate, None before initialisation and while lost."""
        return self._estimate

    @property
    def initialised(self) -> bool:
        return self._estimate is not None

    @property
    def last_measurement_ns(self) -> int | None:
        """Stamp of the last measurement the filter used (None before the first)."""
        return self._t_meas_ns

    @property
    def last_nis(self) -> float | None:
        """Normalised innovation squared of the latest update (None if the latest step had none)."""
        if self._nis_args is not None:
            self._last_nis = innovation_nis(*self._nis_args, H_POS)
            self._nis_args = None
        return self._last_nis

    def counters(self) -> dict[str, int]:
        return {
            "updates": self.updates,
            "misses": self.misses,
            "dropped_stale": self.dropped_stale,
            "rejected_nonfinite": self.rejected_nonfinite,
            "reinits": self.reinits,
        }

    def step(self, t_ns: int, z_world_m: FloatArray | None, R_world_m2: FloatArray | None) -> Estimate | None:
        """Advance to `t_ns` and fuse the measurement if there is one. See the class docstring."""
        t_ns = int(t_ns)
        if self._t_last_ns is not None and t_ns <= self._t_last_ns:
            self.dropped_stale += 1
            return None
        self._t_last_ns = t_ns
        self._last_nis = None
        self._nis_args = None
        z, R = self._checked(z_world_m, R_world_m2)
        max_gap_ns = self.cfg.max_gap_s * NS_PER_S
        gap_ns = None if self._t_meas_ns is None else t_ns - self._t_meas_ns

        if z is None or R is None:
            self.misses += 1
            if self._estimate is None or self._t_filter_ns is None:
                return None
            if gap_ns is not None and gap_ns > max_gap_ns:
                self._estimate = None  # lost: re-initialise on the next measurement
                return None
            self._predict_to(t_ns)
            return self._publish(t_ns)

        if self._estimate is None or (gap_ns is not None and gap_ns > max_gap_ns):
            if self._t_meas_ns is not None:
                self.reinits += 1
            self._initialise(t_ns, z, R)
        else:
            self._predict_to(t_ns)
            # last_nis is computed when asked for, from the prior itself: filterpy's update and
            # predict replace x and P with new arrays, never write into them
            self._nis_args = (self._kf.x, self._kf.P, z, R)
            self._kf.update(z, R=R, H=H_POS)
        self.updates += 1
        self._t_meas_ns = t_ns
        return self._publish(t_ns)

    # -- internals ------------------------------------------------------------------------

    def _checked(
        self, z_world_m: FloatArray | None, R_world_m2: FloatArray | None
    ) -> tuple[FloatArray | None, FloatArray | None]:
        if z_world_m is None:
            return None, None
        z = np.asarray(z_world_m, dtype=np.float64)
        if z.shape != (3,):
            raise InputError(f"local KF of {self.uav_id}: measurement must have shape (3,), got {z.shape}")
        if R_world_m2 is None:
            raise InputError(f"local KF of {self.uav_id}: measurement without a covariance")
        R = np.asarray(R_world_m2, dtype=np.float64)
        if R.shape != (3, 3):
            raise InputError(f"local KF of {self.uav_id}: covariance must have shape (3, 3), got {R.shape}")
        if not (all_finite(z) and all_finite(R)):
            self.rejected_nonfinite += 1
            return None, None
        return z, R

    def _initialise(self, t_ns: int, z: FloatArray, R: FloatArray) -> None:
        v2 = self.cfg.init_vel_sigma_mps**2
        P = np.zeros((6, 6))
        P[0:3, 0:3] = R
        P[3:6, 3:6] = v2 * I3
        self._kf.x = np.concatenate([z, np.zeros(3)])
        self._kf.P = P
        self._t_filter_ns = t_ns

    def _predict_to(self, t_ns: int) -> None:
        assert self._t_filter_ns is not None
        td_s = (t_ns - self._t_filter_ns) / NS_PER_S
        cached = self._FQ_of_td.get(td_s)
        if cached is None:
            F, Q = cv_F(td_s), cv_Q(td_s, self.cfg.accel_sigma_mps2)
            F.setflags(write=False)
            Q.setflags(write=False)
            if len(self._FQ_of_td) >= FQ_CACHE_SIZE:  # irregular stamps (a replayed bag)
                self._FQ_of_td.clear()
            cached = self._FQ_of_td[td_s] = (F, Q)
        self._kf.predict(F=cached[0], Q=cached[1])
        self._t_filter_ns = t_ns

    def _x(self) -> FloatArray:
        return np.array(self._kf.x, dtype=np.float64).reshape(6)

    def _P(self) -> FloatArray:
        return np.array(self._kf.P, dtype=np.float64).reshape(6, 6)

    def _publish(self, t_ns: int) -> Estimate:
        self._estimate = Estimate(t_ns=t_ns, uav_id=self.uav_id, x=self._x(), P=self._P())
        return self._estimate
