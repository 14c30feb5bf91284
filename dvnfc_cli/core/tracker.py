"""MPC tracker (DESIGN 1.7, paper III): piecewise-constant goals -> a smooth, limited reference.

Per axis the reference is a triple integrator, state (position error e, velocity v,
acceleration a), input jerk j. Every control tick (`TrackerConfig.rate_hz`) a linear MPC over
`horizon_steps` steps spanning `horizon_s` (jerk held over each step) minimises

    sum_k  Q_POS e_k^2 + Q_VEL v_k^2 + Q_ACC a_k^2 + R_JERK j_k^2   (+ the LQR cost-to-go of the last state)

subject to |j_k| <= J (hard) and |v_k| <= V, |a_k| <= A (soft: an exact L1 penalty, so a start
outside the limits still has a plan) at every step of the horizon. The position error fed to it
is capped per axis at V horizon_s + V^2/A + V A/J (beyond that the plan is "full speed ahead"
anyway), which keeps the multipliers bounded. The condensed QP (decision: the N jerks) has one
Hessian for every axis; it is factorised once and the three axes are solved together by a fixed
number of warm-started ADMM iterations (OSQP's splitting with over-relaxation, written in
constraint space: an iteration is one 3N x 3N product and two clips; a compiled kernel,
`core.jit`). A fixed iteration count keeps `step` deterministic, which open-loop replay relies
on. The iterate matches the optimum closely in the final approach; while the limits saturate
it is coarser, which only matters through the first jerk, and that goes through the filter below.

The first jerk of the plan is applied for one control period through a *safety filter* that makes
the output limits hold strictly, whatever the QP iterate: the next acceleration is clipped so that
|a| <= A, |j| <= J and the velocity can still be brought to rest within V by braking at the jerk
limit, `v + max(a, 0)^2 / (2 J) <= V` and its mirror. That set is invariant (braking at -J keeps
it), so every output sample satisfies |v| <= V, |a| <= A and |j| <= J. (Between samples the
velocity can exceed V by at most J dt^2 / 8 = 0.25 mm/s at the defaults.)

Horizontal limits apply to the horizontal *norm*. x and y get per-axis limits V s_i, A s_i, J
s_i with s_x^2 + s_y^2 <= 1, so |v_xy| <= max_speed_xy_mps, |a_xy| <= max_accel_xy_mps2 and
|j_xy| <= max_jerk_mps3. The filter uses a *budget* s = the direction to the goal, except that
an axis whose current motion needs more (a goal change in flight: the smallest s whose braking
set holds its state) keeps what it needs and the other axis gets the rest. The plan uses
min(budget, direction), so an axis moving the wrong way plans to brake and hands its budget over
as it slows. Such an axis asks for `BRAKE_GAIN` times the least it needs, and plans with its
whole budget: with only the least, a UAV flying at 3.8 m/s whose goal moved to its side braked
its 1.1 m/s sideways over 2.75 m (into a wall, past a corner), now over 1.25 m; the axis at
speed keeps what its own speed needs, so the sideways braking is bounded by that. Because the QP
is positively homogeneous in (state, goal, limits), a move from rest flies a straight line. z
has its own speed and acceleration limits and the same jerk limit.

Yaw is a separate rate- and acceleration-limited profile (`max_yaw_rate_radps`,
`max_yaw_accel_radps2`) toward the goal yaw, the short way round, braking so that it lands on the
goal without overshoot. `step` returns the state *after* advancing one control period: the
reference leads the vehicle by one tick, which offsets the one-tick delay of a sampled controller.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from dvnfc_cli.config import TrackerConfig
from dvnfc_cli.core.geometry import wrap_angle
from dvnfc_cli.core.jit import kernel
from dvnfc_cli.errors import InputError
from dvnfc_cli.records import FloatArray, TrackerReference

# MPC weights (per axis, SI units), tuned for a final approach without overshoot, with margin:
# at the default limits Q_VEL = 0.4 overshoots a 20 m step by 1.4 cm and 0.3 by 8 cm.
Q_POS = 1.0
Q_VEL = 0.6
Q_ACC = 0.05
R_JERK = 0.002
ADMM_RHO = 50.0
ADMM_ALPHA = 1.6
ADMM_ITERATIONS = 25
SOFT_PENALTY = 1000.0
"""Weight of the L1 penalty on velocity/acceleration violations in the plan; larger than the
multipliers seen in feasible plans (~220 at the defaults, bounded by the capped position error),
so the penalty is exact for them."""
_MARGIN = 1.0 - 1.0e-9
"""The safety filter keeps the state a relative 1e-9 inside the limits (floating-point slack)."""
BRAKE_GAIN = 2.0
"""An axis moving away from its goal gets this many times the budget its motion needs (see the
module docstring), as far as the other axis leaves."""

PlanInputs = tuple[
    FloatArray,
    FloatArray,
    FloatArray,
    FloatArray,
    FloatArray,
    FloatArray,
    bool,
    FloatArray,
    FloatArray,
    float,
    float,
    bool,
    float,
    float,
    float,
]
"""The arguments of `plan_and_advance`, as `MpcTracker.plan_inputs` makes them."""
PlanResult = tuple[float, float, float, float, bool]
"""What `plan_and_advance` returns: (yaw, yaw rate, want x, want y, replanned)."""


def _triple_integrator(h: float) -> tuple[FloatArray, FloatArray]:
    A = np.array([[1.0, h, h * h / 2.0], [0.0, 1.0, h], [0.0, 0.0, 1.0]])
    B = np.array([h**3 / 6.0, h * h / 2.0, h])
    return A, B


class CondensedMpc:
    """The condensed per-axis QP, shared by the axes, solved by warm-started ADMM.

    `solve` takes the initial states of k axes as a 3 x k array (rows: position error, velocity,
    acceleration) and per-axis limits, and returns the planned jerks (N x k).
    """

    def __init__(self, horizon_steps: int, horizon_s: float, *, v_ref: float, a_ref: float, j_ref: float):
        n = int(horizon_steps)
        h = float(horizon_s) / n
        self.n = n
        self.h = h
        A, B = _triple_integrator(h)
        # States x_1..x_N = T x0 + S u.
        T = np.zeros((3 * n, 3))
        S = np.zeros((3 * n, n))
        Ak = np.eye(3)
        for k in range(n):
            Ak = A @ Ak
            T[3 * k : 3 * k + 3] = Ak
            for i in range(k + 1):
                S[3 * k : 3 * k + 3, i] = np.linalg.matrix_power(A, k - i) @ B
        Q = np.diag([Q_POS, Q_VEL, Q_ACC])
        P_term = scipy.linalg.solve_discrete_are(A, B[:, None], Q, np.array([[R_JERK]]))
        Qbar = np.kron(np.eye(n), Q)
        Qbar[-3:, -3:] += P_term
        H = S.T @ Qbar @ S + R_JERK * np.eye(n)
        F = S.T @ Qbar @ T  # gradient q = F x0
        self.Tv = np.ascontiguousarray(T[1::3])
        self.Ta = np.ascontiguousarray(T[2::3])
        Sv = S[1::3]
        Sa = S[2::3]
        # Constraint rows scaled to O(1): jerk, velocity, acceleration.
        self.scale = np.concatenate(
            [np.full(n, 1.0 / j_ref), np.full(n, 1.0 / v_ref), np.full(n, 1.0 / a_ref)]
        )
        C = self.scale[:, None] * np.vstack([np.eye(n), Sv, Sa])
        M = np.linalg.inv(H + ADMM_RHO * C.T @ C)
        Lu = -M @ F  # unconstrained-part of u per x0
        Ku = ADMM_RHO * M @ C.T  # u = Lu x0 + Ku (z - w)
        self.Lu = np.ascontiguousarray(Lu)
        self.Ku = np.ascontiguousarray(Ku)
        self.Lc = np.ascontiguousarray(C @ Lu)
        # the ADMM kernel runs through columns of C Ku: stored transposed, each one contiguous
        self.Gc_T = np.ascontiguousarray((C @ Ku).T)
        # Velocity and acceleration rows are soft (exact L1 penalty, so a start outside the limits
        # still has a solution and the dual stays bounded); jerk rows are hard.
        give = np.full(3 * n, SOFT_PENALTY / ADMM_RHO)
        give[:n] = np.inf
        self._z = np.zeros((0, 3 * n))
        self._w = np.zeros((0, 3 * n))
        self.flat = np.concatenate(
            [
                a.reshape(-1)
                for a in (self.Tv, self.Ta, self.scale, self.Lc, self.Gc_T, self.Lu, self.Ku, give)
            ]
        )
        """The constants of `_admm_solve` in one array (`_solve_flat` unpacks them)."""
        self.flat.setflags(write=False)

    def warm_start(self, k: int) -> tuple[FloatArray, FloatArray, bool]:
        """(z, w, warm) for a solve of k axes: the stored iterates if they fit, else fresh zeros."""
        warm = self._z.shape[0] == k
        if not warm:
            self._z = np.zeros((k, 3 * self.n))
            self._w = np.zeros((k, 3 * self.n))
        return self._z, self._w, warm

    def reset(self) -> None:
        self._z = np.zeros((0, 3 * self.n))
        self._w = np.zeros((0, 3 * self.n))

    def solve(
        self,
        x0: FloatArray,
        v_lim: FloatArray,
        a_lim: FloatArray,
        j_lim: FloatArray,
        *,
        iterations: int = ADMM_ITERATIONS,
    ) -> FloatArray:
        x0 = np.ascontiguousarray(x0, dtype=np.float64)
        k = x0.shape[1]
        z, w, warm = self.warm_start(k)
        u = np.empty((self.n, k))
        _solve_flat(
            self.flat,
            self.n,
            x0,
            np.ascontiguousarray(v_lim, dtype=np.float64),
            np.ascontiguousarray(a_lim, dtype=np.float64),
            np.ascontiguousarray(j_lim, dtype=np.float64),
            z,
            w,
            warm,
            int(iterations),
            u,
        )
        return u


@kernel
def _admm_solve(
    Tv: FloatArray,
    Ta: FloatArray,
    scale: FloatArray,
    Lc: FloatArray,
    Gc_T: FloatArray,
    Lu: FloatArray,
    Ku: FloatArray,
    give: FloatArray,
    x0: FloatArray,
    v_lim: FloatArray,
    a_lim: FloatArray,
    j_lim: FloatArray,
    z: FloatArray,
    w: FloatArray,
    warm: bool,
    iterations: int,
    alpha: float,
    u_out: FloatArray,
) -> None:
    """The ADMM iterations of `CondensedMpc.solve`, one axis (column of x0) at a time.

    z, w (k x 3N) are the warm start, updated in place; u_out (N x k) receives the jerks.
    Per iteration, in constraint space (C the scaled constraint rows, c = C u):
        zh = alpha (c0 + C Ku (z - w)) + (1 - alpha) z;  y = zh + w
        prox of the box indicator (jerk rows) or of SOFT_PENALTY * distance to the box (v, a rows):
        d = y - clip(y, lo, hi);  z' = y - clip(d, -give, give);  w' = y - z'
    """
    n = Tv.shape[0]
    m = 3 * n
    lo = np.empty(m)
    hi = np.empty(m)
    c0 = np.empty(m)
    t = np.empty(m)
    y = np.empty(m)
    beta = 1.0 - alpha
    for c in range(x0.shape[1]):
        e, v, a = x0[0, c], x0[1, c], x0[2, c]
        for r in range(n):
            tv = Tv[r, 0] * e + Tv[r, 1] * v + Tv[r, 2] * a
            ta = Ta[r, 0] * e + Ta[r, 1] * v + Ta[r, 2] * a
            lo[r] = -j_lim[c] * scale[r]
            hi[r] = j_lim[c] * scale[r]
            lo[n + r] = (-v_lim[c] - tv) * scale[n + r]
            hi[n + r] = (v_lim[c] - tv) * scale[n + r]
            lo[2 * n + r] = (-a_lim[c] - ta) * scale[2 * n + r]
            hi[2 * n + r] = (a_lim[c] - ta) * scale[2 * n + r]
        for i in range(m):
            c0[i] = Lc[i, 0] * e + Lc[i, 1] * v + Lc[i, 2] * a
            if not warm:
                z[c, i] = min(max(c0[i], lo[i]), hi[i])
                w[c, i] = 0.0
        for _ in range(iterations):
            for j in range(m):
                t[j] = z[c, j] - w[c, j]
                y[j] = c0[j]
            for j in range(m):
                tj = t[j]
                col = Gc_T[j]
                for i in range(m):
                    y[i] += col[i] * tj
            for i in range(m):
                yi = alpha * y[i] + beta * z[c, i] + w[c, i]
                d = yi - min(max(yi, lo[i]), hi[i])
                d = min(max(d, -give[i]), give[i])
                zi = yi - d
                z[c, i] = zi
                w[c, i] = yi - zi
        for j in range(m):
            t[j] = z[c, j] - w[c, j]
        for r in range(n):
            s = Lu[r, 0] * e + Lu[r, 1] * v + Lu[r, 2] * a
            for j in range(m):
                s += Ku[r, j] * t[j]
            u_out[r, c] = s


@kernel
def _solve_flat(
    flat: FloatArray,
    n: int,
    x0: FloatArray,
    v_lim: FloatArray,
    a_lim: FloatArray,
    j_lim: FloatArray,
    z: FloatArray,
    w: FloatArray,
    warm: bool,
    iterations: int,
    u_out: FloatArray,
) -> None:
    """`_admm_solve` with its constants unpacked from `CondensedMpc.flat` (horizon n)."""
    m = 3 * n
    o = 0
    Tv = flat[o : o + 3 * n].reshape((n, 3))
    o += 3 * n
    Ta = flat[o : o + 3 * n].reshape((n, 3))
    o += 3 * n
    scale = flat[o : o + m]
    o += m
    Lc = flat[o : o + 3 * m].reshape((m, 3))
    o += 3 * m
    Gc_T = flat[o : o + m * m].reshape((m, m))
    o += m * m
    Lu = flat[o : o + 3 * n].reshape((n, 3))
    o += 3 * n
    Ku = flat[o : o + n * m].reshape((n, m))
    o += n * m
    give = flat[o : o + m]
    _admm_solve(
        Tv,
        Ta,
        scale,
        Lc,
        Gc_T,
        Lu,
        Ku,
        give,
        x0,
        v_lim,
        a_lim,
        j_lim,
        z,
        w,
        warm,
        iterations,
        ADMM_ALPHA,
        u_out,
    )


@kernel
def plan_and_advance(
    pva: FloatArray,
    goals: FloatArray,
    tcfg: FloatArray,
    flat: FloatArray,
    z: FloatArray,
    w: FloatArray,
    warm: bool,
    jerk_prev: FloatArray,
    u_out: FloatArray,
    want_x: float,
    want_y: float,
    due: bool,
    yaw: float,
    yaw_rate: float,
    goal_yaw: float,
) -> tuple[float, float, float, float, bool]:
    """The tracker's control period: the budget and plan scales (`_xy_scales`), a new plan when
    one is due or the goal moved (the capped error, the limits scaled, the ADMM solve), then
    `advance` on the plan's first jerk. (p, v, a) = pva advances in place.

    goals: the goal (0:3) and the goal of the last plan (3:6); `due`: a periodic replan is due
    or there is no plan yet. tcfg: lim (0:5), nominal speeds (5:8) and accelerations (8:11),
    jerk, horizon_s, dt, max yaw rate, max yaw acceleration (11:16). A new plan (when due or
    the goal moved) goes into u_out (N x 3). Returns (yaw, yaw rate, want x, want y, replanned)."""
    p, v, a = pva[0:3], pva[3:6], pva[6:9]
    goal = goals[0:3]
    lim = tcfg[0:5]
    J, horizon_s, dt = tcfg[11], tcfg[12], tcfg[13]
    bx, by, mx, my, wx, wy = _xy_scales(v, a, goal, p, (want_x, want_y), lim)
    replan = due or goals[0] != goals[3] or goals[1] != goals[4] or goals[2] != goals[5]
    jerk = jerk_prev
    if replan:
        x0 = np.empty((3, 3))
        v_lim = np.empty(3)
        a_lim = np.empty(3)
        j_lim = np.empty(3)
        for i in range(3):
            plan = mx if i == 0 else (my if i == 1 else 1.0)
            vn, an = tcfg[5 + i], tcfg[8 + i]
            carrot = plan * (vn * horizon_s + vn**2 / an + vn * an / J)
            x0[0, i] = min(max(p[i] - goal[i], -carrot), carrot)
            x0[1, i] = v[i]
            x0[2, i] = a[i]
            v_lim[i] = vn * plan
            a_lim[i] = an * plan
            j_lim[i] = J * plan
        _solve_flat(flat, u_out.shape[0], x0, v_lim, a_lim, j_lim, z, w, warm, ADMM_ITERATIONS, u_out)
        jerk = u_out[0]
    yaw, yaw_rate = advance(p, v, a, jerk, bx, by, lim, dt, yaw, yaw_rate, goal_yaw, tcfg[14], tcfg[15])
    return yaw, yaw_rate, wx, wy, replan


@kernel
def safe_next_accel(v: float, a: float, j_cmd: float, V: float, A: float, J: float, dt: float) -> float:
    """The acceleration after one period, as close to `a + j_cmd dt` as the limits allow.

    Keeps |j| <= J, |a'| <= A and v' + max(a', 0)^2 / (2 J) <= V (and the mirror image), with
    v' = v + (a + a') dt / 2. If the limits cannot all hold (an infeasible start), the jerk
    limit wins, then the acceleration limit, then the velocity limit.
    """
    lo = a - J * dt
    hi = a + J * dt
    lo_acc = max(lo, -A)
    hi_acc = min(hi, A)
    if lo_acc <= hi_acc:
        lo, hi = lo_acc, hi_acc
    hi_v = _max_accel_for_speed(v, a, V, J, dt)
    lo_v = -_max_accel_for_speed(-v, -a, V, J, dt)
    if max(lo, lo_v) <= min(hi, hi_v):
        lo, hi = max(lo, lo_v), min(hi, hi_v)
    elif hi_v < lo:
        hi = lo  # brake as hard as the jerk/acceleration limits let
    elif lo_v > hi:
        lo = hi
    return min(max(a + j_cmd * dt, lo), hi)


@kernel
def _max_accel_for_speed(v: float, a: float, V: float, J: float, dt: float) -> float:
    """Largest a' with v' + max(a', 0)^2 / (2 J) <= V, v' = v + (a + a') dt / 2."""
    c = v + a * dt / 2.0 - V  # value at a' = 0, minus V
    if c > 0.0:
        return 2.0 * (V - v) / dt - a  # needs a' < 0: linear part
    if J <= 0.0:
        return 0.0
    # a'^2 + J dt a' + 2 J c <= 0  -> positive root
    disc = J * J * dt * dt - 8.0 * J * c
    return 0.5 * (-J * dt + math.sqrt(disc))


@kernel
def _scale_needed(v: float, a: float, V: float, A: float, J: float) -> float:
    """Smallest s such that (v, a) is inside the braking set of the limits (V s, A s, J s)."""
    s = abs(a) / A if A > 0 else 0.0
    if J > 0:
        ap, an = max(a, 0.0), max(-a, 0.0)
        s = max(s, (v + math.sqrt(v * v + 2.0 * V * ap * ap / J)) / (2.0 * V))
        s = max(s, (-v + math.sqrt(v * v + 2.0 * V * an * an / J)) / (2.0 * V))
    return s


def _check_config(cfg: TrackerConfig) -> None:
    for name in (
        "rate_hz",
        "horizon_s",
        "max_speed_xy_mps",
        "max_accel_xy_mps2",
        "max_speed_z_mps",
        "max_accel_z_mps2",
        "max_jerk_mps3",
        "max_yaw_rate_radps",
        "max_yaw_accel_radps2",
    ):
        value = float(getattr(cfg, name))
        if not (math.isfinite(value) and value > 0.0):
            raise InputError(f"tracker.{name}: must be a positive number, got {value}")
    if int(cfg.horizon_steps) < 1:
        raise InputError(f"tracker.horizon_steps: must be at least 1, got {cfg.horizon_steps}")


@kernel
def _brake_rate(e: float, acc: float, dt: float) -> float:
    """The rate w >= 0 for this period from which braking by acc*dt per period stops exactly e ahead.

    With m full braking periods after this one, w dt + sum_{k=1..m} (w - k acc dt) dt = e, and
    m acc dt <= w < (m + 1) acc dt; the distance is continuous and increasing in w.
    """
    q = acc * dt
    w = acc * (-dt / 2.0 + math.sqrt(dt * dt / 4.0 + 2.0 * e / acc))  # continuous-time estimate
    m0 = int(w // q)
    for off in (0, -1, 1, -2, 2):
        m = m0 + off
        if m < 0:
            continue
        wm = e / (dt * (m + 1)) + q * m / 2.0
        if m * q <= wm <= (m + 1) * q:
            return wm
    return w


class MpcTracker:
    """Receding-horizon MPC tracker; see the module docstring for the method and the limits."""

    def __init__(self, cfg: TrackerConfig, p0_world_m: FloatArray, yaw0_rad: float) -> None:
        _check_config(cfg)
        self.cfg = cfg
        self.dt_s = 1.0 / float(cfg.rate_hz)
        self._mpc = CondensedMpc(
            cfg.horizon_steps,
            cfg.horizon_s,
            v_ref=cfg.max_speed_xy_mps,
            a_ref=cfg.max_accel_xy_mps2,
            j_ref=cfg.max_jerk_mps3,
        )
        self.lim = np.array(
            [
                cfg.max_speed_xy_mps,
                cfg.max_accel_xy_mps2,
                cfg.max_speed_z_mps,
                cfg.max_accel_z_mps2,
                cfg.max_jerk_mps3,
            ],
            dtype=float,
        )
        self._v_nom = np.array([cfg.max_speed_xy_mps, cfg.max_speed_xy_mps, cfg.max_speed_z_mps])
        self._a_nom = np.array([cfg.max_accel_xy_mps2, cfg.max_accel_xy_mps2, cfg.max_accel_z_mps2])
        self._tcfg = np.concatenate(
            (
                self.lim,
                self._v_nom,
                self._a_nom,
                [
                    cfg.max_jerk_mps3,
                    cfg.horizon_s,
                    self.dt_s,
                    cfg.max_yaw_rate_radps,
                    cfg.max_yaw_accel_radps2,
                ],
            )
        ).astype(np.float64)
        """The constants of `plan_and_advance` (see there)."""
        self.p_world_m = np.zeros(3)
        self.v_world_mps = np.zeros(3)
        self.a_world_mps2 = np.zeros(3)
        self.yaw_rad = 0.0
        self.yaw_rate_radps = 0.0
        self.goal_p_world_m = np.zeros(3)
        self.goal_yaw_rad = 0.0
        self._want_xy = (math.sqrt(0.5), math.sqrt(0.5))
        self.last_plan_jerk: FloatArray = np.zeros((cfg.horizon_steps, 3))
        self._plan_origin: tuple[FloatArray, FloatArray, FloatArray] = (np.zeros(3), np.zeros(3), np.zeros(3))
        self._replan_ticks = max(1, round(float(cfg.rate_hz) / float(cfg.replan_hz)))
        self._ticks_since_plan = self._replan_ticks
        self._planned_goal: FloatArray | None = None
        self.reset(np.asarray(p0_world_m, dtype=float), np.zeros(3), yaw0_rad)

    def reset(self, p_world_m: FloatArray, v_world_mps: FloatArray, yaw_rad: float) -> None:
        """Restart from (p, v, yaw) at zero acceleration and hold there (goal = p, yaw).

        A velocity beyond the limits is scaled down to them (horizontal norm, and z).
        """
        cfg = self.cfg
        p = np.asarray(p_world_m, dtype=float).reshape(3)
        v = np.asarray(v_world_mps, dtype=float).reshape(3).copy()
        vxy = float(np.hypot(v[0], v[1]))
        vmax_xy = cfg.max_speed_xy_mps * _MARGIN
        if vxy > vmax_xy:
            v[:2] *= vmax_xy / vxy
        v[2] = min(max(v[2], -cfg.max_speed_z_mps * _MARGIN), cfg.max_speed_z_mps * _MARGIN)
        self.p_world_m = p.copy()
        self.v_world_mps = v
        self.a_world_mps2 = np.zeros(3)
        self.yaw_rad = wrap_angle(float(yaw_rad))
        self.yaw_rate_radps = 0.0
        self.goal_p_world_m = p.copy()
        self.goal_yaw_rad = self.yaw_rad
        self._want_xy = (math.sqrt(0.5), math.sqrt(0.5)) if vxy == 0.0 else (abs(v[0]) / vxy, abs(v[1]) / vxy)
        self._mpc.reset()
        self._planned_goal = None

    def set_goal(self, p_world_m: FloatArray, yaw_rad: float) -> None:
        self.goal_p_world_m = np.asarray(p_world_m, dtype=float).reshape(3).copy()
        self.goal_yaw_rad = wrap_angle(float(yaw_rad))

    def set_goal_yaw(self, yaw_rad: float) -> None:
        """A new goal yaw, the goal position kept."""
        self.goal_yaw_rad = wrap_angle(float(yaw_rad))

    def step(self, t_ns: int) -> TrackerReference:
        """Advance one control period (1 / rate_hz) and return the reference at its end: a new
        plan when one is due (every 1 / replan_hz, and whenever the goal moved), then one period
        of its first jerk through the safety filter (`plan_and_advance`)."""
        inputs = self.plan_inputs()
        self.take_period(inputs, plan_and_advance(*inputs))
        return self.reference(t_ns)

    def plan_inputs(self) -> PlanInputs:
        """The arguments of a `plan_and_advance` call for this period: a copy of the state (which
        the call advances in place), a fresh buffer for a new plan, and what decides a replan."""
        planned = self._planned_goal if self._planned_goal is not None else self.goal_p_world_m
        z, w, warm = self._mpc.warm_start(3)
        due = self._ticks_since_plan >= self._replan_ticks or self._planned_goal is None
        return (
            np.concatenate((self.p_world_m, self.v_world_mps, self.a_world_mps2)),
            np.concatenate((self.goal_p_world_m, planned)),
            self._tcfg,
            self._mpc.flat,
            z,
            w,
            warm,
            self.last_plan_jerk[0],
            np.empty((self.cfg.horizon_steps, 3)),
            self._want_xy[0],
            self._want_xy[1],
            due,
            self.yaw_rad,
            self.yaw_rate_radps,
            self.goal_yaw_rad,
        )

    def take_period(self, inputs: PlanInputs, result: PlanResult) -> None:
        """Take what `plan_and_advance(*inputs)` returned (or a kernel calling it): the advanced
        state, the new plan if there is one, the replan clock."""
        pva, u = inputs[0], inputs[8]
        yaw, rate, wx, wy, replanned = result
        self._want_xy = (wx, wy)
        if replanned:
            self.last_plan_jerk = u
            self._plan_origin = (self.p_world_m, self.v_world_mps, self.a_world_mps2)
            self._planned_goal = self.goal_p_world_m.copy()
            self._ticks_since_plan = 0
        self._ticks_since_plan += 1
        self.p_world_m, self.v_world_mps, self.a_world_mps2 = pva[0:3], pva[3:6], pva[6:9]
        self.yaw_rad, self.yaw_rate_radps = yaw, rate

    def reference(self, t_ns: int) -> TrackerReference:
        """The current state as the reference at `t_ns` (with copies of its arrays)."""
        return TrackerReference(
            t_ns=int(t_ns),
            p_world_m=self.p_world_m.copy(),
            v_world_mps=self.v_world_mps.copy(),
            a_world_mps2=self.a_world_mps2.copy(),
            yaw_rad=self.yaw_rad,
            yaw_rate_radps=self.yaw_rate_radps,
        )

    def predicted_p_world_m(self) -> FloatArray:
        """The last plan's positions at its N steps (N x 3), before the safety filter; for visualisation."""
        h = self._mpc.h
        p, v, a = (x.copy() for x in self._plan_origin)
        out = np.empty((self._mpc.n, 3))
        for k in range(self._mpc.n):
            j = self.last_plan_jerk[k]
            p = p + v * h + a * h * h / 2.0 + j * h**3 / 6.0
            v = v + a * h + j * h * h / 2.0
            a = a + j * h
            out[k] = p
        return out


@kernel
def _xy_scales(
    v: FloatArray,
    a: FloatArray,
    goal: FloatArray,
    p: FloatArray,
    want_prev: tuple[float, float],
    lim: FloatArray,
) -> tuple[float, float, float, float, float, float]:
    """(budget x, budget y, plan x, plan y, want x, want y) scales of the x and y limits; see the
    module docstring. `lim` is (V_xy, A_xy, V_z, A_z, J)."""
    V, A, J = lim[0], lim[1], lim[4]
    need_x = _scale_needed(v[0], a[0], V, A, J)
    need_y = _scale_needed(v[1], a[1], V, A, J)
    dx, dy = goal[0] - p[0], goal[1] - p[1]
    dn = math.hypot(dx, dy)
    wx, wy = (abs(dx) / dn, abs(dy) / dn) if dn > 1e-9 else want_prev
    least_x, least_y = need_x, need_y
    # an axis moving away from the goal brakes with BRAKE_GAIN times the least it needs
    brake_x = v[0] * dx < 0.0 and need_x > wx
    brake_y = v[1] * dy < 0.0 and need_y > wy
    if brake_x:
        need_x = min(1.0, BRAKE_GAIN * need_x)
    if brake_y:
        need_y = min(1.0, BRAKE_GAIN * need_y)
    if need_x * need_x + need_y * need_y > 1.0:  # both cannot: the braking one yields
        if brake_x and brake_y:  # both braking: each the least it needs, as without the gain
            need_x, need_y = least_x, least_y
        elif brake_y:
            need_y = max(least_y, math.sqrt(max(0.0, 1.0 - need_x * need_x)))
        else:
            need_x = max(least_x, math.sqrt(max(0.0, 1.0 - need_y * need_y)))
    if wx >= need_x and wy >= need_y:
        sx, sy = wx, wy
    elif wx < need_x:
        sx, sy = need_x, math.sqrt(max(0.0, 1.0 - need_x**2))
    else:
        sx, sy = math.sqrt(max(0.0, 1.0 - need_y**2)), need_y
    sx, sy = max(sx, need_x), max(sy, need_y)
    n = math.hypot(sx, sy)
    if n > 1.0:  # only by rounding: the filter keeps the state inside the previous scales
        sx, sy = sx / n, sy / n
    return sx, sy, sx if brake_x else min(sx, wx), sy if brake_y else min(sy, wy), wx, wy


@kernel
def _filter_step(
    p: FloatArray,
    v: FloatArray,
    a: FloatArray,
    jerk: FloatArray,
    bx: float,
    by: float,
    lim: FloatArray,
    dt: float,
) -> None:
    """Advance (p, v, a) in place by one period of the planned jerk through the safety filter,
    with the budget scales (bx, by, 1) on the limits `lim` = (V_xy, A_xy, V_z, A_z, J)."""
    for i in range(3):
        b = bx if i == 0 else (by if i == 1 else 1.0)
        V = (lim[2] if i == 2 else lim[0]) * b * _MARGIN
        A = (lim[3] if i == 2 else lim[1]) * b * _MARGIN
        J = lim[4] * b * _MARGIN
        vi, ai = v[i], a[i]
        a_next = safe_next_accel(vi, ai, jerk[i], V, A, J, dt)
        j = (a_next - ai) / dt
        p[i] = p[i] + vi * dt + ai * dt * dt / 2.0 + j * dt**3 / 6.0
        v[i] = vi + (ai + a_next) * dt / 2.0
        a[i] = a_next


@kernel
def advance(
    p: FloatArray,
    v: FloatArray,
    a: FloatArray,
    jerk: FloatArray,
    bx: float,
    by: float,
    lim: FloatArray,
    dt: float,
    yaw: float,
    yaw_rate: float,
    goal_yaw: float,
    w_max: float,
    yaw_acc: float,
) -> tuple[float, float]:
    """One period of the reference: (p, v, a) through the safety filter in place, and the yaw
    profile; returns the new (yaw, yaw rate)."""
    _filter_step(p, v, a, jerk, bx, by, lim, dt)
    return _yaw_step(yaw, yaw_rate, goal_yaw, w_max, yaw_acc, dt)


@kernel
def _wrap(x: float) -> float:
    return (x + math.pi) % (2.0 * math.pi) - math.pi


@kernel
def _yaw_step(
    yaw: float, rate: float, goal: float, w_max: float, acc: float, dt: float
) -> tuple[float, float]:
    """One period of the yaw profile: the new (yaw, rate)."""
    err = _wrap(goal - yaw)
    mag = min(w_max, _brake_rate(abs(err), acc, dt))
    want = math.copysign(mag, err)
    rate = min(max(want, rate - acc * dt), rate + acc * dt)
    rate = min(max(rate, -w_max), w_max)
    return _wrap(yaw + rate * dt), rate
