"""Multi-UAV sensor fusion (DESIGN 1.3, paper Algorithm 1): a modified Kalman filter.

Each UAV i publishes its fused estimate (x_i, O_i). At a fusion step k, on UAV i:

    prediction:  x_hat = A mean_j(x_j^{k-1}),  O_hat = A mean_j(O_j^{k-1}) A^T + R
    correction:  K = O_hat C^T (C O_hat C^T + C Z C^T)^-1
                 x = x_hat + K (z - C x_hat),  O = (I - K C) O_hat (I - K C)^T + K C Z C^T K^T

j runs over this UAV's own previous fused estimate and the latest estimate received from
each teammate; z = C x_local and Z = P_local come from the local KF (`core.kalman.LocalKF`);
C = [I 0]; A = cv_F(Ts) with Ts the measured time since the previous fusion step.

Process noise (our choice; the paper's R = I is far too much in metres): R is a random walk
on position and velocity, `R(dt) = dt / cfg.process_step_s * blockdiag(pos_sigma^2 I,
vel_sigma^2 I)` with the sigmas `cfg.process_pos_sigma_m`, `cfg.process_vel_sigma_mps`.
At the nominal rate (Ts = process_step_s, 30 Hz by default) that is exactly "R per step";
it scales linearly with the measured step, so a late step or an old message gets more.

Modes (`cfg.mode`):
- `paper`: the above verbatim, the teammates' latest estimates averaged as they are,
  whatever their age.
- `aged` (default): every estimate j (own previous one, teammates', and the local one if its
  stamp is behind) is first predicted to t_ns by its own age a_j = t_ns - t_j:
  x_j' = cv_F(a_j) x_j, O_j' = cv_F(a_j) O_j cv_F(a_j)^T + R(a_j); teammates older than
  `cfg.max_age_s` are dropped (counted in `dropped_old`). Then A = I and the process noise is
  the mean of the R(a_j), carried inside the averaged O_j'. When every a_j = Ts this is the
  paper form exactly (mean_j(F O_j F^T + R(Ts)) = A mean_j(O_j) A^T + R).

Rules: with no local estimate the correction is skipped (prediction only). Initialisation is
from the teammates' estimates if there are any (so a UAV that never saw the worker follows its
team), else from the first local estimate (x = x_local, O = P_local). Alone, it is its own
filter. Once the largest position sigma of the output exceeds `cfg.lost_pos_sigma_m` the
estimate is dropped (None, counted in `lost`) until new information arrives. With
`cfg.enabled == False` the output is the local estimate itself.
"""

from __future__ import annotations

import math

import numpy as np

from dvnfc_cli.config import FusionConfig, FusionMode
from dvnfc_cli.core.finite import all_finite
from dvnfc_cli.core.jit import kernel
from dvnfc_cli.core.kalman import H_POS, NS_PER_S
from dvnfc_cli.errors import InputError
from dvnfc_cli.records import Estimate, FloatArray, TeammateMessage

C: FloatArray = H_POS
"""The paper's C = [I 0]."""


def process_noise(dt_s: float, cfg: FusionConfig) -> FloatArray:
    """The fusion's R over dt_s: dt / process_step_s * blockdiag(pos_sigma^2 I, vel_sigma^2 I)."""
    return _process_noise(float(dt_s), *_noise_parameters(cfg))


def _noise_parameters(cfg: FusionConfig) -> tuple[float, float, float]:
    """(process_step_s, position variance, velocity variance) of `process_noise`."""
    return (
        float(cfg.process_step_s),
        float(cfg.process_pos_sigma_m) ** 2,
        float(cfg.process_vel_sigma_mps) ** 2,
    )


@kernel
def _process_noise(dt_s: float, step_s: float, pos_var: float, vel_var: float) -> FloatArray:
    return np.diag((dt_s / step_s) * np.array([pos_var, pos_var, pos_var, vel_var, vel_var, vel_var]))


def _finite_estimate(est: Estimate) -> bool:
    return all_finite(est.x) and all_finite(est.P)


def _check_shape(est: Estimate, what: str) -> None:
    if np.shape(est.x) != (6,) or np.shape(est.P) != (6, 6):
        raise InputError(
            f"fusion: {what} from {est.uav_id} must have x (6,) and P (6, 6), "
            f"got {np.shape(est.x)} and {np.shape(est.P)}"
        )


class Fusion:
    """One UAV's multi-UAV fusion filter (see the module docstring for the algorithm)."""

    def __init__(self, uav_id: str, cfg: FusionConfig) -> None:
        self.uav_id = uav_id
        self.cfg = cfg
        self._team: dict[str, TeammateMessage] = {}
        self._own: Estimate | None = None
        self._estimate: Estimate | None = None
        self._t_step_ns: int | None = None
        self._noise = _noise_parameters(cfg)
        # counters (summary / trace)
        self.dropped_stale = 0
        """Teammate messages not newer than the stored one from the same sender."""
        self.dropped_nonfinite = 0
        """Teammate messages with a non-finite state or covariance."""
        self.dropped_old = 0
        """Teammate estimates older than max_age_s at a step (aged mode), removed."""
        self.dropped_old_local = 0
        """Local estimates older than max_age_s at a step (aged mode), ignored."""
        self.rejected_nonfinite = 0
        """Non-finite local estimates, treated as no local estimate."""
        self.stale_steps = 0
        """Step calls whose stamp was not after the previous step's: dropped, returned None."""
        self.used_teammates_last = 0
        """Teammates averaged at the latest step."""
        self.corrections = 0
        self.predictions_only = 0
        self.initialisations = 0
        self.lost = 0

    # -- inputs ---------------------------------------------------------------------------

    def receive(self, msg: TeammateMessage) -> None:
        """Keep the latest estimate of each teammate (own id ignored, older or non-finite dropped)."""
        est = msg.estimate
        if est.uav_id == self.uav_id:
            return
        _check_shape(est, "teammate estimate")
        if not _finite_estimate(est):
            self.dropped_nonfinite += 1
            return
        stored = self._team.get(est.uav_id)
        if stored is not None and est.t_ns <= stored.estimate.t_ns:
            self.dropped_stale += 1
            return
        self._team[est.uav_id] = msg

    def step(self, t_ns: int, local: Estimate | None) -> Estimate | None:
        """One fusion step at t_ns; `local` is the local KF's estimate or None (no detection)."""
        t_ns = int(t_ns)
        if self._t_step_ns is not None and t_ns <= self._t_step_ns:
            self.stale_steps += 1
            return None
        ts_s = 0.0 if self._t_step_ns is None else (t_ns - self._t_step_ns) / NS_PER_S
        self._t_step_ns = t_ns
        if local is not None:
            _check_shape(local, "local estimate")
            if not _finite_estimate(local):
                self.rejected_nonfinite += 1
                local = None

        if not self.cfg.enabled:
            self.used_teammates_last = 0
            self._estimate = local
            return local

        aged = self.cfg.mode == FusionMode.AGED
        members = [] if self._own is None else [self._own]
        teammates = (
            self._fresh_teammates(t_ns) if aged else [self._team[k].estimate for k in sorted(self._team)]
        )
        members.extend(teammates)
        self.used_teammates_last = len(teammates)

        z_x: FloatArray | None = None
        z_P: FloatArray | None = None
        if local is not None:
            if aged:
                age_s = max(0.0, (t_ns - local.t_ns) / NS_PER_S)
                if age_s > self.cfg.max_age_s:
                    self.dropped_old_local += 1
                elif members:  # the common case, in one compiled call
                    return self._fuse(t_ns, members, local, age_s)
                else:
                    z_x, z_P = self._predict_mean([local], [age_s])
            else:
                z_x, z_P = local.x, local.P

        if not members:
            if z_x is None or z_P is None:
                self._estimate = None
                return None
            x, O = np.array(z_x, dtype=np.float64), np.array(z_P, dtype=np.float64)
            self.initialisations += 1
        else:
            if aged:
                x_hat, O_hat = self._predict_aged(t_ns, members)
            else:
                x_hat, O_hat = _predict_mean(
                    np.mean(np.stack([m.x for m in members]), axis=0)[None],
                    np.mean(np.stack([m.P for m in members]), axis=0)[None],
                    np.array([ts_s]),
                    *self._noise,
                )
            if z_x is not None and z_P is not None:
                x, O = _update_position(x_hat, O_hat, C @ z_x, C @ z_P @ C.T)
                self.corrections += 1
            else:
                x, O = x_hat, O_hat
                self.predictions_only += 1

        return self._output(t_ns, x, O, float(_max_pos_var(O)))

    def _output(self, t_ns: int, x: FloatArray, O: FloatArray, max_pos_var: float) -> Estimate | None:
        """The step's estimate, or None (lost) when its largest position variance is too large."""
        if max_pos_var > self.cfg.lost_pos_sigma_m**2:
            self.lost += 1
            self._own = None
            self._estimate = None
            return None
        self._own = Estimate(t_ns=t_ns, uav_id=self.uav_id, x=x, P=O)
        self._estimate = self._own
        return self._own

    def _fuse(
        self, t_ns: int, members: list[Estimate], local: Estimate, local_age_s: float
    ) -> Estimate | None:
        """The aged step with members and a usable local estimate, in one call of `_fuse_aged`."""
        x, O, max_var = _fuse_aged(
            np.array([m.x for m in members]),
            np.array([m.P for m in members]),
            np.array([max(0.0, (t_ns - m.t_ns) / NS_PER_S) for m in members]),
            np.array([local.x]),
            np.array([local.P]),
            np.array([local_age_s]),
            *self._noise,
        )
        self.corrections += 1
        return self._output(t_ns, x, O, max_var)

    # -- outputs --------------------------------------------------------------------------

    @property
    def estimate(self) -> Estimate | None:
        """The latest output of `step` (None before any information, after a loss, or on no local)."""
        return self._estimate

    def teammate_messages(self) -> dict[str, TeammateMessage]:
        """The latest stored message of each teammate (a copy of the mapping)."""
        return dict(self._team)

    def counters(self) -> dict[str, int]:
        return {
            "dropped_stale": self.dropped_stale,
            "dropped_nonfinite": self.dropped_nonfinite,
            "dropped_old": self.dropped_old,
            "dropped_old_local": self.dropped_old_local,
            "rejected_nonfinite": self.rejected_nonfinite,
            "stale_steps": self.stale_steps,
            "used_teammates_last": self.used_teammates_last,
            "corrections": self.corrections,
            "predictions_only": self.predictions_only,
            "initialisations": self.initialisations,
            "lost": self.lost,
        }

    # -- internals ------------------------------------------------------------------------

    def _fresh_teammates(self, t_ns: int) -> list[Estimate]:
        """Teammates' latest estimates not older than max_age_s; older ones are removed and counted."""
        max_age_ns = self.cfg.max_age_s * NS_PER_S
        fresh: list[Estimate] = []
        for sender in sorted(self._team):
            est = self._team[sender].estimate
            if t_ns - est.t_ns > max_age_ns:
                del self._team[sender]
                self.dropped_old += 1
            else:
                fresh.append(est)
        return fresh

    def _predict_aged(self, t_ns: int, members: list[Estimate]) -> tuple[FloatArray, FloatArray]:
        return self._predict_mean(members, [max(0.0, (t_ns - m.t_ns) / NS_PER_S) for m in members])

    def _predict_mean(self, members: list[Estimate], ages_s: list[float]) -> tuple[FloatArray, FloatArray]:
        """Every member predicted by its own age, then averaged (one member: its prediction)."""
        return _predict_mean(
            # np.array of the (checked, same-shape) members: np.stack's values, without its overhead
            np.array([m.x for m in members]),
            np.array([m.P for m in members]),
            np.array(ages_s),
            *self._noise,
        )


@kernel
def _predict_mean(
    xs: FloatArray, Ps: FloatArray, ages_s: FloatArray, step_s: float, pos_var: float, vel_var: float
) -> tuple[FloatArray, FloatArray]:
    """mean_j cv_F(a_j) x_j and mean_j (cv_F(a_j) P_j cv_F(a_j)^T + R(a_j)) over k members
    (xs k x 6, Ps k x 6 x 6), R(a) = a / step_s * blockdiag(pos_var I, vel_var I).

    Written out for F = [[I, a I], [0, I]] (F P is P with a times the velocity rows added to the
    position rows, (F P) F^T likewise for the columns): no 6x6 products, no allocations per
    member."""
    k = xs.shape[0]
    x_sum = np.zeros(6)
    O_sum = np.zeros((6, 6))
    FP = np.empty((6, 6))
    for j in range(k):
        a = ages_s[j]
        x = xs[j]
        P = Ps[j]
        for i in range(3):
            x_sum[i] += x[i] + a * x[3 + i]
            x_sum[3 + i] += x[3 + i]
        for r in range(6):
            for c in range(6):
                FP[r, c] = P[r, c] + a * P[r + 3, c] if r < 3 else P[r, c]
        for r in range(6):
            for c in range(3):
                O_sum[r, c] += FP[r, c] + FP[r, c + 3] * a
                O_sum[r, c + 3] += FP[r, c + 3]
        scale = a / step_s
        for i in range(3):
            O_sum[i, i] += scale * pos_var
            O_sum[3 + i, 3 + i] += scale * vel_var
    return x_sum / k, O_sum / k


@kernel
def _matmul(A: FloatArray, B: FloatArray) -> FloatArray:
    """A @ B summed in index order (small matrices: no BLAS call)."""
    out = np.empty((A.shape[0], B.shape[1]))
    for r in range(A.shape[0]):
        for c in range(B.shape[1]):
            acc = 0.0
            for m in range(A.shape[1]):
                acc += A[r, m] * B[m, c]
            out[r, c] = acc
    return out


@kernel
def _update_position(
    x: FloatArray, P: FloatArray, z: FloatArray, Z: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """`kalman.update(x, P, z, Z, C)` for the position measurement C = [I 0], written out:
    K = P C^T (C P C^T + Z)^-1, x + K (z - C x), Joseph form (I - K C) P (I - K C)^T + K Z K^T."""
    S = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            S[i, j] = P[i, j] + Z[i, j]
    Si = np.linalg.inv(S).astype(np.float64)  # (typed float64 for mypy; a 3x3 copy)
    K = _matmul(P[:, 0:3], Si)
    x_out = x.copy()
    for r in range(6):
        for m in range(3):
            x_out[r] += K[r, m] * (z[m] - x[m])
    A = np.eye(6)  # I - K C: K in the first three columns
    for r in range(6):
        for c in range(3):
            A[r, c] -= K[r, c]
    AP = _matmul(A, P)
    KZ = _matmul(K, Z)
    P_out = np.empty((6, 6))
    for r in range(6):
        for c in range(6):
            acc = 0.0
            for m in range(6):
                acc += AP[r, m] * A[c, m]
            for m in range(3):
                acc += KZ[r, m] * K[c, m]
            P_out[r, c] = acc
    return x_out, P_out


@kernel
def _max_pos_var(O: FloatArray) -> float:
    """Largest eigenvalue of the position block of O (its lower triangle, as numpy's eigvalsh
    reads it), in closed form (the trigonometric solution for a symmetric 3x3)."""
    a00, a11, a22 = float(O[0, 0]), float(O[1, 1]), float(O[2, 2])
    a01, a02, a12 = float(O[1, 0]), float(O[2, 0]), float(O[2, 1])
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    if p1 == 0.0:
        return max(a00, max(a11, a22))
    q = (a00 + a11 + a22) / 3.0
    p2 = (a00 - q) ** 2 + (a11 - q) ** 2 + (a22 - q) ** 2 + 2.0 * p1
    p = math.sqrt(p2 / 6.0)
    b00, b11, b22 = (a00 - q) / p, (a11 - q) / p, (a22 - q) / p
    b01, b02, b12 = a01 / p, a02 / p, a12 / p
    det = b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02)
    r = min(1.0, max(-1.0, det / 2.0))
    return q + 2.0 * p * math.cos(math.acos(r) / 3.0)


@kernel
def _fuse_aged(
    xs: FloatArray,
    Ps: FloatArray,
    ages_s: FloatArray,
    local_x: FloatArray,
    local_P: FloatArray,
    local_age_s: FloatArray,
    step_s: float,
    pos_var: float,
    vel_var: float,
) -> tuple[FloatArray, FloatArray, float]:
    """The aged-mode step of `Fusion.step` with members and a local estimate, as the Python
    path computes it: the local estimate predicted by its age (z, Z), the members' aged mean
    (x_hat, O_hat), the correction; returns (x, O, largest eigenvalue of O's position block)."""
    z_x, z_P = _predict_mean(local_x, local_P, local_age_s, step_s, pos_var, vel_var)
    x_hat, O_hat = _predict_mean(xs, Ps, ages_s, step_s, pos_var, vel_var)
    x, O = _update_position(x_hat, O_hat, z_x[0:3].copy(), z_P[0:3, 0:3].copy())
    return x, O, _max_pos_var(O)
