"""The worker's kinematic motion: piecewise-linear keyframes of the feet, heading and a simple gait.

The scenario gives the feet position at strictly increasing key times; between them the worker
moves at constant velocity, outside them he stands at the first/last keyframe. The tracked
point is the torso centre, `torso_height_m` above the feet.

Heading (yaw of the body x axis, world frame):
- a segment that moves mostly horizontally faces its direction of horizontal travel, unless it
  is a short shuffle (less than `min_turn_step_m`, e.g. stepping off a ladder onto a walkway),
  which keeps the previous heading;
- a segment that moves mostly vertically (climbing) faces the tower axis (no tower: keeps the
  previous heading);
- a standing segment keeps the previous heading; before the first motion the worker already
  faces the way of his first move (0 if he never moves);
- at a keyframe where the heading changes it turns linearly over `turn_s` (centred on the
  keyframe, shortened to half of the adjacent segments), along the shorter way round.

Gait: the phase advances with the distance travelled (one walking cycle per `stride_m`, one
climbing cycle per `climb_cycle_m`); the hip and shoulder pitch angles are sinusoids of it.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import ArrayLike

from dvnfc_cli.config import HumanConfig, TowerConfig
from dvnfc_cli.errors import ScenarioError
from dvnfc_cli.records import FloatArray

_EPS_M = 1e-9


class GaitMode(StrEnum):
    STAND = "stand"
    WALK = "walk"
    CLIMB = "climb"


@dataclass(frozen=True, eq=False)
class HumanPose:
    """Everything the world needs to pose the worker's body at one instant.

    Limb angles are pitch about the body's lateral axis, positive = the limb swings forward
    (0 = hanging straight down). Index 0 is the left limb, 1 the right.
    """

    t_s: float
    feet_m: FloatArray
    torso_center_m: FloatArray
    heading_rad: float
    mode: GaitMode
    phase_rad: float
    hip_pitch_rad: tuple[float, float]
    shoulder_pitch_rad: tuple[float, float]

    def orientation_xyzw(self) -> FloatArray:
        """The worker's orientation (yaw only) as a quaternion [x, y, z, w]."""
        return _yaw_quat(self.heading_rad)


def _yaw_quat(h: float) -> FloatArray:
    return np.array([0.0, 0.0, math.sin(0.5 * h), math.cos(0.5 * h)])


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _interp_in(k: int, t: float, xs: list[float], ys: list[float]) -> float:
    """np.interp(t, xs, ys) for a finite scalar t, given k = bisect_right(xs, t) - 1: the same
    arithmetic as numpy's (slope times the offset from the left knot, plus its value), without
    its call overhead (it runs several times per control tick)."""
    if k < 0:
        return ys[0]
    if k >= len(xs) - 1:
        return ys[-1]
    x0 = xs[k]
    if t == x0:
        return ys[k]
    slope = (ys[k + 1] - ys[k]) / (xs[k + 1] - x0)
    return slope * (t - x0) + ys[k]


class HumanMotion:
    """Keyframe motion of the worker (see the module docstring for the rules)."""

    def __init__(
        self,
        human: HumanConfig,
        tower: TowerConfig | None = None,
        *,
        turn_s: float = 1.0,
        stride_m: float = 1.4,
        climb_cycle_m: float = 0.8,
        min_turn_step_m: float = 0.3,
    ) -> None:
        if not human.path:
            raise ScenarioError("at least one keyframe is needed", field="human.path")
        t = np.array([k.t_s for k in human.path], dtype=np.float64)
        p = np.array([k.position_m for k in human.path], dtype=np.float64).reshape(-1, 3)
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
            raise ScenarioError("keyframes must be finite", field="human.path")
        bad = np.nonzero(np.diff(t) <= 0.0)[0]
        if bad.size:
            i = int(bad[0]) + 1
            raise ScenarioError(f"must be greater than {t[i - 1]}", field=f"human.path[{i}].t_s")
        self.human = human
        self.tower = tower
        self.turn_s = float(turn_s)
        self.stride_m = float(stride_m)
        self.climb_cycle_m = float(climb_cycle_m)
        self.min_turn_step_m = float(min_turn_step_m)
        self.t_key_s = t
        self.p_key_m = p
        self._p_cols = [np.ascontiguousarray(p[:, i]) for i in range(3)]
        self._t_list: list[float] = t.tolist()
        self._p_lists: list[list[float]] = [c.tolist() for c in self._p_cols]
        self.torso_offset_m = np.array([0.0, 0.0, float(human.torso_height_m)])
        n_seg = len(t) - 1
        d = np.diff(p, axis=0) if n_seg else np.zeros((0, 3))
        dt = np.diff(t)
        self._seg_vel = d / dt[:, None] if n_seg else np.zeros((0, 3))
        horiz = np.linalg.norm(d[:, :2], axis=1) if n_seg else np.zeros(0)
        vert = np.abs(d[:, 2]) if n_seg else np.zeros(0)
        modes: list[GaitMode] = []
        for h, v in zip(horiz, vert, strict=True):
            if h + v <= _EPS_M:
                modes.append(GaitMode.STAND)
            elif v > h:
                modes.append(GaitMode.CLIMB)
            else:
                modes.append(GaitMode.WALK)
        self._seg_mode = modes
        # distance travelled at each keyframe (drives the gait phase)
        seg_len = np.linalg.norm(d, axis=1) if n_seg else np.zeros(0)
        self._s_key = np.concatenate([[0.0], np.cumsum(seg_len)])
        self._s_list: list[float] = self._s_key.tolist()
        self._seg_heading = self._segment_headings(d)
        # half-width of the turn at each interior keyframe k (between segments k-1 and k)
        self._turn_half = np.zeros(len(t))
        for k in range(1, n_seg):
            self._turn_half[k] = min(0.5 * self.turn_s, 0.5 * dt[k - 1], 0.5 * dt[k])
        self._turn_half_list: list[float] = self._turn_half.tolist()

    # -- set-up -----------------------------------------------------------------------------

    def _segment_headings(self, d: FloatArray) -> list[float]:
        raw: list[float | None] = []
        for k, mode in enumerate(self._seg_mode):
            if mode is GaitMode.WALK and float(np.linalg.norm(d[k, :2])) >= self.min_turn_step_m:
                raw.append(math.atan2(float(d[k, 1]), float(d[k, 0])))
            elif mode is GaitMode.CLIMB and self.tower is not None:
                mid = 0.5 * (self.p_key_m[k] + self.p_key_m[k + 1])
                to_axis = np.asarray(self.tower.position_m[:2], dtype=np.float64) - mid[:2]
                if float(np.linalg.norm(to_axis)) > 1e-6:
                    raw.append(math.atan2(float(to_axis[1]), float(to_axis[0])))
                else:
                    raw.append(None)
            else:
                raw.append(None)
        first = next((h for h in raw if h is not None), 0.0)
        out: list[float] = []
        last = first
        for h in raw:
            if h is not None:
                last = h
            out.append(last)
        return out

    # -- queries ----------------------------------------------------------------------------

    def _segment(self, t_s: float) -> int:
        """Index k of the segment with t_k <= t < t_{k+1}; -1 before the first, n_seg after the last."""
        return min(bisect.bisect_right(self._t_list, t_s) - 1, len(self._t_list) - 1)

    def feet_m(self, t_s: float | ArrayLike) -> FloatArray:
        """Feet position (world): (3,) for a scalar time, (N, 3) for N times."""
        if isinstance(t_s, float | int):  # the per-tick case, without np.interp's overhead
            t0 = float(t_s)
            return self._feet_in(self._segment(t0), t0)
        t = np.asarray(t_s, dtype=np.float64)
        out = np.stack([np.interp(t, self.t_key_s, c) for c in self._p_cols], axis=-1)
        return np.asarray(out, dtype=np.float64)

    def _feet_in(self, k: int, t: float) -> FloatArray:
        return np.array([_interp_in(k, t, self._t_list, c) for c in self._p_lists])

    def torso_center_m(self, t_s: float | ArrayLike) -> FloatArray:
        """The tracked point: feet + (0, 0, torso_height_m); (3,) or (N, 3)."""
        out: FloatArray = self.feet_m(t_s) + self.torso_offset_m
        return out

    def velocity_mps(self, t_s: float) -> FloatArray:
        """Velocity of the segment containing t (right-continuous at keyframes); 0 outside the path."""
        k = self._segment(float(t_s))
        if k < 0 or k >= len(self._seg_vel):
            return np.zeros(3)
        return np.array(self._seg_vel[k], dtype=np.float64)

    def is_moving(self, t_s: float) -> bool:
        return bool(np.linalg.norm(self.velocity_mps(t_s)) > _EPS_M)

    def first_motion_s(self) -> float | None:
        """Start time of the first keyframe segment with a displacement; None if he never moves."""
        for k, mode in enumerate(self._seg_mode):
            if mode is not GaitMode.STAND:
                return float(self.t_key_s[k])
        return None

    def mode(self, t_s: float) -> GaitMode:
        return self._mode_in(self._segment(float(t_s)))

    def _mode_in(self, k: int) -> GaitMode:
        if k < 0 or k >= len(self._seg_mode):
            return GaitMode.STAND
        return self._seg_mode[k]

    def heading_rad(self, t_s: float) -> float:
        """Yaw of the worker's forward axis, in (-pi, pi]."""
        t = float(t_s)
        return self._heading_in(self._segment(t), t)

    def _heading_in(self, k: int, t: float) -> float:
        hs = self._seg_heading
        if not hs:
            return 0.0
        n_seg = len(hs)
        if k < 0:
            return _wrap(hs[0])
        if k >= n_seg:
            return _wrap(hs[-1])
        h = hs[k]
        t0, t1 = self._t_list[k], self._t_list[k + 1]
        w0 = self._turn_half_list[k]
        w1 = self._turn_half_list[k + 1] if k + 1 < n_seg else 0.0
        if w0 > 0.0 and t - t0 < w0:
            # second half of the turn from segment k-1 into k
            a = 0.5 + 0.5 * (t - t0) / w0
            prev = hs[k - 1]
            return _wrap(prev + a * _wrap(h - prev))
        if w1 > 0.0 and t1 - t < w1:
            # first half of the turn from segment k into k+1
            a = 0.5 - 0.5 * (t1 - t) / w1
            return _wrap(h + a * _wrap(hs[k + 1] - h))
        return _wrap(h)

    def orientation_xyzw(self, t_s: float) -> FloatArray:
        """The worker's orientation (yaw only) as a quaternion [x, y, z, w]."""
        return _yaw_quat(self.heading_rad(t_s))

    def gait_phase_rad(self, t_s: float) -> float:
        """Gait phase in [0, 2 pi): advances with the distance travelled in the current mode."""
        t = float(t_s)
        k = self._segment(t)
        return self._gait_in(k, t, self._mode_in(k))

    def _gait_in(self, k: int, t: float, mode: GaitMode) -> float:
        s = _interp_in(k, t, self._t_list, self._s_list)
        cycle = self.climb_cycle_m if mode is GaitMode.CLIMB else self.stride_m
        return float((2.0 * math.pi * s / cycle) % (2.0 * math.pi))

    def pose(self, t_s: float) -> HumanPose:
        """Feet, torso centre, heading and limb angles at time t."""
        t = float(t_s)
        k = self._segment(t)
        mode = self._mode_in(k)
        phase = self._gait_in(k, t, mode)
        s = math.sin(phase)
        if mode is GaitMode.WALK:
            hip = (math.radians(25.0) * s, -math.radians(25.0) * s)
            shoulder = (-math.radians(20.0) * s, math.radians(20.0) * s)
        elif mode is GaitMode.CLIMB:
            hip = (math.radians(30.0 + 20.0 * s), math.radians(30.0 - 20.0 * s))
            shoulder = (math.radians(130.0 - 20.0 * s), math.radians(130.0 + 20.0 * s))
        else:
            hip = (0.0, 0.0)
            shoulder = (0.0, 0.0)
        feet = self._feet_in(k, t)
        return HumanPose(
            t_s=t,
            feet_m=feet,
            torso_center_m=feet + self.torso_offset_m,
            heading_rad=self._heading_in(k, t),
            mode=mode,
            phase_rad=phase,
            hip_pitch_rad=hip,
            shoulder_pitch_rad=shoulder,
        )
