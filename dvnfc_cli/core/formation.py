"""The windowed formation controller of one UAV (paper IV.D-E, DESIGN 1.6).

Fused estimates are buffered; once `cfg.window` have accumulated, their mean (position,
velocity, covariance) is the worker state of one optimisation, and the last `cfg.keep`
estimates stay in the buffer for the next one. So the controller runs once every
`window - keep` new estimates on the mean of the last `window` (22/12: on estimates 22, 32,
42, ...); `window=1, keep=0` runs it on every estimate.

DVNFC builds its cost around the worker where he is now and a little later while he moves
(mean speed above `moving_speed_mps`): the window's mean position is moved by the mean velocity
over the window's mean age (the mean sits at the mean stamp, about half a window back) plus
`lead_s`, part of the time the tracker needs to follow a new desired position. A standing
worker, PAPER and RIGID: the plain mean.

Each run minimises the variant's cost (core.cost) with the configured Rprop flavour, warm-started
from (and smoothed towards) the previous desired position, or the UAV's current position the
first time, with Imax = `imax_moving` when the speed of the mean estimated velocity exceeds
`moving_speed_mps`, else `imax_stopped` (Table I). RIGID places the UAV at a fixed offset from
the mean estimate without optimising. The desired yaw faces the mean estimate.

DVNFC restarts a run that ends more than `restart_error_m` off the standoff sphere: the descent
from the previous desired position stops against the clearance penalty of a box between the UAV
and the worker (a bridge, a beam, a wall he walked past), and every later run starts from there.
A second run starts from the sphere's point on the same bearing from him, with the previous
desired position taken to be there, and its answer wins when staying at it (the cost without
the smoothness term) costs less by lambda1 * restart_error_m, a standoff error that much
smaller. The transit (core.transit) flies the way round to it. A formation on its sphere never
runs twice.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from collections.abc import Set as AbstractSet

import numpy as np
from numpy.typing import ArrayLike

from dvnfc_cli import config, records
from dvnfc_cli.core.cost import FormationProblem, cost, eval_dvnfc, rigid_offset_m
from dvnfc_cli.core.finite import all_finite
from dvnfc_cli.core.irprop import OptimResult, minimize_from_config, rprop_step, rule_flags, step_parameters
from dvnfc_cli.core.jit import kernel
from dvnfc_cli.core.obstacles import WorldGeometry
from dvnfc_cli.errors import InputError
from dvnfc_cli.records import FloatArray


class _Objective:
    """Cost and gradient of one problem, sharing one evaluation per point (the optimiser asks for
    the cost and then the gradient at the same iterate)."""

    def __init__(self, problem: FormationProblem) -> None:
        self._pre = problem._pre
        self._key: tuple[float, float, float] | None = None
        self._grad = np.zeros(3)

    def cost(self, r: FloatArray) -> float:
        r0, r1, r2 = r.tolist()
        J, g0, g1, g2 = self._pre.evaluate(r0, r1, r2, True)
        self._key = (r0, r1, r2)
        self._grad = np.array([g0, g1, g2])
        return J

    def gradient(self, r: FloatArray) -> FloatArray:
        r0, r1, r2 = r.tolist()
        if self._key != (r0, r1, r2):
            self.cost(r)
        return self._grad


def solve(problem: FormationProblem, x0: ArrayLike, max_iter: int) -> OptimResult:
    """Minimise the problem's cost from `x0` with the optimiser of `problem.cfg`.

    DVNFC runs `irprop.minimize`'s loop compiled (the same iterates, bit for bit); PAPER goes
    through `minimize` itself."""
    cfg = problem.cfg
    if cfg.variant != config.Variant.DVNFC:
        obj = _Objective(problem)
        return minimize_from_config(obj.cost, obj.gradient, x0, cfg, max_iter)
    step0, steps = step_parameters(cfg.eta_plus, cfg.eta_minus, cfg.delta_init, cfg.delta_min, cfg.delta_max)
    w, f, i = _minimize_dvnfc(
        *problem._pre.kernel_args,
        np.array(np.asarray(x0, dtype=float).reshape(3)),
        rule_flags(config.Optimizer(cfg.optimizer)),
        step0,
        steps,
        int(max_iter),
        float(cfg.eps),
    )
    return OptimResult(x=w, cost=float(f), iterations=int(i), converged=bool(f <= cfg.eps))


@kernel
def _minimize_dvnfc(
    c: tuple[float, ...],
    mates: FloatArray,
    boxes: FloatArray,
    los_boxes: FloatArray,
    x0: FloatArray,
    rule: tuple[bool, bool, bool],
    step0: float,
    steps: tuple[float, float, float, float],
    max_iter: int,
    eps: float,
) -> tuple[FloatArray, float, int]:
    """`irprop.minimize` of the DVNFC cost (`cost.eval_dvnfc` on `kernel_args`): (x, J, iterations)."""
    w = x0.copy()
    delta = np.full(3, step0)
    g_prev = np.zeros(3)
    dw_prev = np.zeros(3)
    g = np.empty(3)
    f, g[0], g[1], g[2] = eval_dvnfc(c, mates, boxes, los_boxes, w[0], w[1], w[2], True)
    f_prev = math.inf
    i = 0
    while i < max_iter and f > eps:
        rprop_step(w, g, g_prev, delta, dw_prev, f > f_prev, rule, *steps)
        f_prev = f
        f, g[0], g[1], g[2] = eval_dvnfc(c, mates, boxes, los_boxes, w[0], w[1], w[2], True)
        i += 1
    return w, f, i


def _resting_cost(problem: FormationProblem, r: FloatArray) -> float:
    """The cost at `r` without its smoothness term: what staying at `r` costs once the previous
    desired position is `r` itself (the pseudo-Huber term is 0 there)."""
    J = cost(r, problem)
    e0, e1, e2 = (float(a - b) for a, b in zip(r, problem.r_prev_world_m, strict=True))
    s = float(problem.cfg.smoothness_scale_m)
    return J - float(problem.cfg.lambda1) * (math.sqrt(e0 * e0 + e1 * e1 + e2 * e2 + s * s) - s)


def facing_yaw_rad(p_from_m: FloatArray, p_to_m: FloatArray) -> float:
    """Yaw (ENU, from +x) that points the body x axis from one point to another in the xy plane."""
    return float(math.atan2(float(p_to_m[1] - p_from_m[1]), float(p_to_m[0] - p_from_m[0])))


class FormationController:
    """Formation controller of the UAV `uav_id` (team member `index` of `n_uavs`)."""

    def __init__(
        self,
        uav_id: str,
        index: int,
        n_uavs: int,
        cfg: config.ControllerConfig,
        camera: config.CameraConfig,
        geometry: WorldGeometry,
    ) -> None:
        if cfg.window < 1:
            raise InputError(f"controller.window: must be at least 1, got {cfg.window}")
        if not 0 <= cfg.keep < cfg.window:
            raise InputError(f"controller.keep: must be in [0, window={cfg.window}), got {cfg.keep}")
        if cfg.imax_moving < 0 or cfg.imax_stopped < 0:
            raise InputError("controller.imax_moving/imax_stopped: must not be negative")
        self.uav_id = uav_id
        self.index = index
        self.n_uavs = n_uavs
        self.cfg = cfg
        self.camera = camera
        self.geometry = geometry
        self._buffer: list[records.Estimate] = []
        self._prev_desired: FloatArray | None = None
        self.last_result: OptimResult | None = None
        """Optimiser result of the last run (None before the first or for RIGID)."""
        self.last_worker_m: FloatArray | None = None
        """The worker position the last run placed the formation around (window mean, led)."""
        stride = cfg.window - cfg.keep
        self._first_fill = cfg.window + (index * stride) // max(n_uavs, 1)
        """The team's windows are staggered by index: UAV i first fires after window + i*stride/n
        estimates, so teammates update one after another (best responses in turn converge where
        simultaneous ones chase each other round the worker)."""
        self._fired = False
        self.restarts = 0
        """Second runs from the standoff sphere (`controller.restart_error_m`), and how many won."""
        self.restarts_taken = 0

    def _restarted(
        self, problem: FormationProblem, result: OptimResult, x_h: FloatArray, imax: int, error_m: float
    ) -> OptimResult:
        """`result`, or the answer of a second run from the standoff sphere when the first ended
        more than `error_m` off it and staying at the second costs less by lambda1 * error_m
        (module docstring)."""
        if not all_finite(result.x):
            return result
        v = result.x - x_h
        d = float(np.linalg.norm(v))
        standoff = float(self.cfg.standoff_m)
        if d <= 0.0 or abs(d - standoff) <= error_m:
            return result
        anchor = x_h + v * (standoff / d)
        again = dataclasses.replace(problem, r_prev_world_m=anchor)
        second = solve(again, anchor, imax)
        self.restarts += 1
        if not all_finite(second.x) or _resting_cost(again, second.x) > (
            _resting_cost(problem, result.x) - float(self.cfg.lambda1) * error_m
        ):
            return result
        self.restarts_taken += 1
        return OptimResult(
            x=second.x,
            cost=second.cost,
            iterations=result.iterations + second.iterations,
            converged=second.converged,
        )

    @property
    def previous_desired_m(self) -> FloatArray | None:
        return None if self._prev_desired is None else self._prev_desired.copy()

    def reset(self) -> None:
        self._buffer.clear()
        self._prev_desired = None
        self.last_result = None
        self.last_worker_m = None
        self._fired = False

    def on_estimate(
        self,
        est: records.Estimate,
        odom: records.Odometry,
        teammates_p_world_m: Mapping[str, ArrayLike],
        viewers: AbstractSet[str] | None = None,
    ) -> records.DesiredPose | None:
        """Buffer one fused estimate; return a desired pose when a window is complete, else None.

        `teammates_p_world_m`: every known teammate's position or intent (separation);
        `viewers`: the ids among them whose views of the worker count (observation term), None
        for all of them."""
        self._buffer.append(est)
        if len(self._buffer) < (self.cfg.window if self._fired else self._first_fill):
            return None
        self._fired = True
        window = self._buffer[-self.cfg.window :]
        self._buffer = window[len(window) - self.cfg.keep :] if self.cfg.keep > 0 else []
        xs = np.array([np.asarray(e.x, dtype=float)[:6] for e in window])
        Ps = np.array([np.asarray(e.P, dtype=float)[:3, :3] for e in window])
        x_h = xs[:, :3].mean(axis=0)
        v_h = xs[:, 3:6].mean(axis=0)
        P_h = Ps.mean(axis=0)
        moving = float(np.linalg.norm(v_h)) > self.cfg.moving_speed_mps  # Imax switch, and the lead
        if self.cfg.variant == config.Variant.DVNFC and self.cfg.lead_s is not None and moving:
            # the window's mean lies at its mean stamp: bring it to the newest one, then lead_s on
            t_last = window[-1].t_ns
            age_s = sum(t_last - e.t_ns for e in window) / len(window) * 1e-9
            x_h = x_h + v_h * (age_s + self.cfg.lead_s)
        self.last_worker_m = x_h
        return self._run(window[-1].t_ns, x_h, moving, P_h, odom, teammates_p_world_m, viewers)

    def _run(
        self,
        t_ns: int,
        x_h: FloatArray,
        moving: bool,
        P_h: FloatArray,
        odom: records.Odometry,
        teammates_p_world_m: Mapping[str, ArrayLike],
        viewers: AbstractSet[str] | None = None,
    ) -> records.DesiredPose:
        cfg = self.cfg
        if cfg.variant == config.Variant.RIGID:
            desired = x_h + rigid_offset_m(cfg, self.index, self.n_uavs)
            self._prev_desired = desired
            self.last_result = None
            return records.DesiredPose(
                t_ns=t_ns,
                uav_id=self.uav_id,
                p_world_m=desired.copy(),
                yaw_rad=facing_yaw_rad(desired, x_h),
                cost=0.0,
                iterations=0,
            )
        p_now = np.asarray(odom.p_world_m, dtype=float).reshape(3)
        start = p_now if self._prev_desired is None else self._prev_desired
        known = [
            (k, np.asarray(p, dtype=float).reshape(3))
            for k, p in sorted(teammates_p_world_m.items(), key=lambda kv: kv[0])
        ]
        mates = [p for k, p in known if k != self.uav_id]
        seeing = None if viewers is None else [p for k, p in known if k != self.uav_id and k in viewers]
        problem = FormationProblem(
            x_h_world_m=x_h,
            cov_h_m2=P_h,
            r_prev_world_m=start,
            cov_r_m2=np.asarray(odom.cov_p_m2, dtype=float).reshape(3, 3),
            teammates_p_world_m=np.array(mates).reshape(-1, 3),
            viewers_p_world_m=None if seeing is None else np.array(seeing).reshape(-1, 3),
            geometry=self.geometry,
            camera=self.camera,
            cfg=cfg,
            index=self.index,
            n_uavs=self.n_uavs,
        )
        imax = cfg.imax_moving if moving else cfg.imax_stopped
        result = solve(problem, start, imax)
        if cfg.variant == config.Variant.DVNFC and cfg.restart_error_m is not None:
            result = self._restarted(problem, result, x_h, imax, float(cfg.restart_error_m))
        desired = result.x if all_finite(result.x) else start.copy()
        self._prev_desired = desired
        self.last_result = result
        return records.DesiredPose(
            t_ns=t_ns,
            uav_id=self.uav_id,
            p_world_m=desired.copy(),
            yaw_rad=facing_yaw_rad(desired, x_h),
            cost=float(result.cost),
            iterations=result.iterations,
        )
