"""Configuration records with their defaults, stated once.

These frozen dataclasses are the parameters of the onboard stack and of the simulated world.
They are pure data (no YAML, no I/O): `dvnfc_cli.scenario` loads and validates scenario files
into them, and the core modules take them as arguments. Units are in the field names; angles
are degrees only where a name says `_deg`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum


class Variant(StrEnum):
    """Formation controller cost variants (SPEC `controller.variant`)."""

    DVNFC = "dvnfc"
    PAPER = "paper"
    RIGID = "rigid"


class Optimizer(StrEnum):
    """Resilient-propagation flavours behind one function (DESIGN 1.5)."""

    IRPROP_PLUS = "irprop+"
    IRPROP_MINUS = "irprop-"
    RPROP_PLUS = "rprop+"
    RPROP_MINUS = "rprop-"


class FusionMode(StrEnum):
    """`paper`: Algorithm 1 verbatim; `aged`: teammates predicted to now by their age (default)."""

    PAPER = "paper"
    AGED = "aged"


@dataclass(frozen=True)
class HsvRange:
    """One OpenCV HSV box: H in [0, 180), S and V in [0, 255]. h_min > h_max wraps around red."""

    h_min: int
    h_max: int
    s_min: int
    s_max: int
    v_min: int
    v_max: int


@dataclass(frozen=True)
class CameraConfig:
    width_px: int = 320
    height_px: int = 240
    vfov_deg: float = 60.0
    rate_hz: float = 30.0
    """Frame rate (the detector and the fusion run at this rate); at most tracker.rate_hz: the
    simulation loop ticks at the control rate and takes at most one frame per tick."""
    pitch_deg: float = 20.0
    """Downward pitch of the forward camera."""
    max_depth_m: float = 20.0
    """Depth beyond this reads as invalid (0) like a real RGB-D sensor; at most 65.535 (the
    rendered depth is 16-bit millimetres)."""
    depth_step_b_per_m: float = 0.0008
    """Depth resolution of the rendered camera, in the way of a stereo camera's disparity steps:
    readings are quantised in inverse depth, so neighbouring values at depth d are b * d^2
    apart (20 mm at 5 m, 80 mm at 10 m; whole millimetres below 1.1 m). What the stack sees
    and what `/K/camera/depth` (16UC1 mm) holds. Its rounding error (std b d^2 / sqrt(12)) is
    at most 12 % of the default depth noise sigma_d at any range; 0 keeps every millimetre (a
    depth log about twice the size). At most 0.01."""
    pixel_sigma_px: float = 2.0
    """Pixel noise of the blob centroid (detector covariance and geometric camera noise); > 0:
    without it the observation model's covariance would be singular."""
    depth_sigma_a_m: float = 0.02
    """Constant term a of the depth noise sigma_d = a + b * d^2; >= 0, and not 0 together with
    depth_sigma_b_per_m (the observation model's covariance would be singular)."""
    depth_sigma_b_per_m: float = 0.002
    """Depth noise sigma_d = a + b * d^2 (stereo / ToF-like); b >= 0."""


UAV_REST_HEIGHT_M = 0.2
"""Height of a UAV's body origin when it stands on its landing feet on the ground. A start lower
than this (`uavs[i].start_m`, z >= 0) stands the UAV on the ground there."""

MAX_MORPH_PX = 255
"""Largest detector.open_px / close_px (a square kernel's side): larger is only cost (see
core/detector.py) and already exceeds the whole 240-row reference frame."""


@dataclass(frozen=True)
class DetectorConfig:
    profile: str = "orange"
    """orange | blue | gray | red | path to a YAML file with custom HSV ranges (docs/detector.md).
    A scenario without this key takes the profile of `human.uniform`'s colour (orange, blue,
    gray). A relative path in a scenario file is relative to that file's directory; one given
    with --set, to the current directory (as the shell completes it). The resolved scenario (a
    run's scenario.yaml) holds the absolute path."""
    min_area_px: int = 20
    open_px: int = 3
    """Kernel size of the opening that removes speckle (0 disables; at most 255)."""
    close_px: int = 7
    """Kernel size of the closing that bridges the white reflective stripes (0 disables; at most
    255). Opening and closing are true ones for any size: an even kernel does not move the blob
    (cv2.morphologyEx's would, by a pixel)."""
    reference_short_side_px: int | None = 240
    """open_px, close_px and min_area_px are stated for frames whose short side is this long (the
    onboard 320x240 camera). A larger frame (a real camera's bag, a photo) gets them scaled by its
    short side over this, s: the closing by s (to the nearest odd size), so the stripes stay
    bridged at full resolution; the area by s; the opening not at all (speckle is per pixel), so
    a small worker in a large photo keeps his limbs. null: use them as given at any size."""
    body_half_depth_m: float = 0.12
    """Back-projected surface point is moved this far along the ray to the torso centre."""
    max_candidates: int = 3
    """Blobs (largest first) the onboard stack weighs against its prediction (>= 1; 1: the largest
    only)."""
    same_object_m: float = 1.0
    """Blobs whose world points lie within this distance of the one nearest the prediction are
    fragments of the same object: of those, the largest is used."""
    max_area_m2: float = 1.2
    """A blob larger than this in square metres (its pixels times depth^2 / (fx fy), at its median
    depth) is rather a barrier, a tarp or a wall in the uniform's colour than the worker: it is a
    candidate only while nothing smaller is in view.
    The uniform of a worker of torso height 1 m shows at most about 0.55 m^2 from any side,
    walking or climbing."""
    depth_jump_ratio: float | None = 0.15
    """Neighbouring pixels of a blob whose depths differ by more than this fraction of the nearer
    one lie on different objects: the worker in front of an orange wall, tarp or cone merges with
    it into one blob of the colour mask. Such a blob is cut along those edges (the far pixel of
    each leaves it), and if at least two of its pieces hold min_area_px pixels of the uniform's
    colour each and lie a jump apart in depth, the pieces are the blobs (a hole between his legs
    showing the ground far behind is no such piece; an arm cut off at his depth stays his).
    Without a depth image, or null: never cut."""


@dataclass(frozen=True)
class KalmanConfig:
    accel_sigma_mps2: float = 1.5
    """White-noise acceleration of the worker's constant-velocity model."""
    init_vel_sigma_mps: float = 1.0
    max_gap_s: float = 2.0
    """After this long without a detection the local filter re-initialises on the next one."""
    gate_nis: float = 16.27
    """Innovation gate: a detection whose NIS against the UAV's fused estimate (predicted to the
    frame) exceeds this is not used (chi2, 3 dof, p = 0.999); > 0. A scenario cannot hold inf
    (which disables the gate in code): a very large value does the same."""
    gate_floor_sigma_m: float = 0.3
    """Position sigma added to the gate's innovation covariance (odometry error, model mismatch)."""
    gate_timeout_s: float = 1.0
    """After this long of gated-out detections in a row the gate opens: the largest blob re-acquires;
    not while a teammate heard within fusion.max_age_s has him in sight (its fused estimate within
    gate_floor_sigma_m on every axis): what this UAV sees is then something else."""
    odometry_in_measurement: bool = True
    """A detection is placed in the world through the UAV's odometry, so the odometry's reported
    position variances add to the detection's covariance (pixel and depth noise, DESIGN 1.1) in
    the local filter's update and in the gate: its diagonal, each variance at most 1 m^2 (a bag's
    placeholder for an axis it does not estimate), none when one is negative or not finite. A UAV
    with poor odometry then says so in the covariance it broadcasts, and its teammates' fusion
    weighs it less (one UAV with 0.6 m odometry noise took its teammates' error from 0.05 to
    0.25 m without). false: the detection's covariance alone."""


@dataclass(frozen=True)
class FusionConfig:
    enabled: bool = True
    comm_rate_hz: float = 30.0
    comm_latency_s: float = 0.0
    comm_drop_prob: float = 0.0
    mode: FusionMode = FusionMode.AGED
    max_age_s: float = 0.5
    """Teammates' messages older than this are dropped (aged mode)."""
    # The velocity sigma is what a 1.5 m/s^2 acceleration (the local KF's
    # kalman.accel_sigma_mps2) changes in one 30 Hz step; position noise beyond what the
    # velocity carries is only model mismatch, so it is small. Larger values make each UAV's
    # fused estimate follow its own local one and waste the teammates' views: 0.05 m / 0.2 m/s
    # (until 2026-12-18) gave a ~25% larger human RMSE over the corpus and let a formation that
    # merely stands closer win on it.
    process_pos_sigma_m: float = 0.005
    process_vel_sigma_mps: float = 0.05
    """The paper's R (identity) per step, as standard deviations per fusion step."""
    process_step_s: float = 1.0 / 30.0
    """The step the two sigmas above refer to: R(dt) = dt / process_step_s * R (random walk)."""
    lost_pos_sigma_m: float = 5.0
    """The fused estimate is dropped (None) once its largest position sigma exceeds this; > 0 (inf in
    code, a very large value in a scenario: never)."""


@dataclass(frozen=True)
class ControllerConfig:
    variant: Variant = Variant.DVNFC
    standoff_m: float = 5.0
    lambda1: float = 0.5
    lambda2: float = 0.5e-15
    lambda3: float = 0.5e-4
    imax_moving: int = 200
    imax_stopped: int = 50
    eta_plus: float = 1.2
    eta_minus: float = 0.5
    delta_max: float = 0.5
    delta_min: float = 1.0e-6
    delta_init: float = 0.1
    eps: float = 0.0
    """iRPROP+ stops early when J <= eps."""
    window: int = 22
    keep: int = 12
    optimizer: Optimizer = Optimizer.IRPROP_PLUS
    moving_speed_mps: float = 0.2
    """The worker counts as moving above this estimated speed (Imax switch)."""
    # dvnfc variant: safety and visibility terms
    min_separation_m: float = 2.5
    min_clearance_m: float = 1.5
    min_altitude_m: float = 1.5
    observation_weight: float = 5.0
    """Weight of the log-det observation term in the dvnfc variant."""
    safety_weight: float = 20.0
    fov_margin_deg: float = 5.0
    fov_body_below_m: float = 0.8
    """dvnfc variant: the field-of-view term keeps the worker's body down to this far below the
    tracked torso centre inside the image (the uniform's lowest part: the jacket and trousers
    end at the boots, 0.8 m below a torso centre 1 m above the feet)."""
    fov_body_above_m: float = 0.5
    """dvnfc variant: the field-of-view term keeps the worker's body up to this far above the
    tracked torso centre inside the image (the top of the jacket)."""
    line_of_sight: bool = True
    preferred_height_m: float = 2.0
    """dvnfc variant: preferred height of the UAV above the worker's torso."""
    height_weight: float = 0.05
    rigid_offsets_m: tuple[tuple[float, float, float], ...] = ()
    """rigid variant: offsets from the estimate per UAV index; empty = evenly spaced on the circle."""
    smoothness_scale_m: float = 5.0
    """dvnfc variant: the smoothness term l1*||r - r_prev|| becomes the pseudo-Huber
    l1*(sqrt(e^2 + s^2) - s), quadratic within s of r_prev (no dead zone that would freeze the bearings).
    0 gives the paper's plain norm."""
    standoff_smoothing_m: float = 0.25
    """dvnfc variant: the standoff term l1*|d - standoff| becomes l1*(sqrt(dev^2 + s^2) - s): a V-shaped
    kink makes the per-coordinate sign steps of Rprop oscillate across it and stall along the circle.
    0 gives the paper's V."""
    safety_buffer_m: float = 0.1
    """dvnfc variant: separation, clearance and altitude penalties start this far before their limits,
    so a UAV pushed against a limit by the other terms still honours it."""
    los_margin_m: float = 0.2
    """dvnfc variant: boxes grow by this much for the line-of-sight penalty."""
    los_trim_m: float = 1.0
    """dvnfc variant: the last metres of the ray next to the worker are not tested (he may touch
    the tower)."""
    lead_s: float | None = 0.5
    """dvnfc variant: while the worker moves (mean estimated speed above moving_speed_mps), the
    cost is built around where the window's mean estimate puts him at its newest stamp plus this
    much later (mean velocity times the window's mean age plus lead_s), so the formation moves
    with him instead of behind him. 0.5 s, not the tracker's full response time (~1 s): the lead
    multiplies the velocity estimate's error, and with 1 s a 0.15 m odometry noise kept the
    formation from settling (odom_noise, 2 of 3 seeds). None: the paper's plain window mean."""
    restart_error_m: float | None = 1.0
    """dvnfc variant: an optimisation that ends farther than this from the standoff sphere (the
    descent stopped against a box between the UAV and the worker: a bridge, a beam, a wall he
    walked past) is run a second time from the point of the sphere on the same bearing from
    him, as if the previous desired position were there; the second answer wins when staying
    there costs less, the smoothness term left out, by lambda1 times this (a standoff error this
    much smaller). The transit (core.transit) then flies the way round. None: one run, as the
    paper."""
    viewer_timeout_s: float | None = None
    """A teammate's view of the worker enters the observation term while its last message is at
    most this old; older, it stays only a separation obstacle at its last announced position and
    the others re-form as if it were gone (right for a UAV that failed). None: a silent teammate
    keeps counting as a viewer where it last announced itself (right for a lost link: it goes on
    following the worker, and dropping it lets the others bunch up behind him)."""
    link_loss_s: float | None = 1.0
    """When no teammate at all has been heard for this long, a UAV with several teammates takes
    its own link to be down (they did not all fail at once): each teammate's last announced
    position (its intent, else its position) is moved as the worker has since it was heard (this
    UAV's fused estimate now minus the one it had then; the sender's, if it had none), for the
    separation and observation terms. Left where they last spoke, two UAVs re-formed onto the
    same free bearing round a worker who walked away and touched. A lone teammate's silence is as
    likely a failure (it holds or lands): the separation keeps this UAV from both its moved and
    its announced position (moved only, the survivor of a pair flew at its failed teammate).
    While some teammate is still heard, a silent one stays where it last announced itself.
    None: always as announced."""
    search_yaw_rate_dps: float = 30.0
    """While a UAV has no estimate of the worker at all (none of its own, none from a teammate),
    from `sim.approach_s` on it turns in place at this rate to look for him (a turn in 12 s);
    before that, holding at its take-off point, it turns there to face where he should be from
    1 s into the run on. 0 holds still, as the paper's UAVs do (one of them starts with him in
    view). A flight behaviour of the closed loop, like the yaw toward the estimate in transit: the stack's
    outputs, and so a replay, do not change. At most 180."""
    search_heights_m: tuple[float, ...] = (0.0, 3.0, 6.0)
    """Heights above the take-off hold point (sim.takeoff_altitude_m over the start) that a
    searching UAV visits, one full turn at each, in order and round again: turning alone misses
    a worker on a walkway above the view, or beyond the ground a steep camera sees. A height
    whose climb or descent would pass within controller.min_clearance_m of the tower, a walkway
    or an obstacle is skipped. Every search first turns the UAV to face where he should be (his
    last estimate, or his first keyframe), the short way at tracker.max_yaw_rate_radps (its
    default yaw already faces it), then climbs through the heights in order without turning,
    then turns from the last. Empty or one height: turn in place only. Each 0..100."""
    search_approach_m: float | None = 12.0
    """A searching UAV farther than this (horizontally) from where the worker should be, his last
    estimate or before any his first keyframe (the briefed place of the mission), or with the
    world geometry in the way, first flies toward it, facing it, then searches there as
    search_heights_m says; so does one near but so high over that place that it lies below the
    camera's lowest ray (camera.pitch_deg + camera.vfov_deg / 2, less 5 deg), coming down to
    where the camera takes him in. It stops on the bearing nearest its own with a clear view of him,
    at standoff_m from him plus, for the i-th of n UAVs (from 0), i/n of the way out to this
    distance, setting off 3 s after the (i-1)-th, so that those going one way follow one
    another and stop before the one ahead. A UAV still looking has no estimate to broadcast but
    says where it is, so a teammate passing it steers round it (avoid_radius_m). Transit as
    ever. From afar he is
    beyond the camera's range or behind a wall. Off with search_yaw_rate_dps 0 (the paper's
    UAVs hold still). None: search where it is. Twice standoff_m if that is more."""
    avoid_radius_m: float = 2.0
    """Reactive separation in transit (core.avoidance): a UAV whose predicted closest approach to
    a teammate (from its odometry and the positions the teammate broadcast) within
    avoid_horizon_s is under this steers its goal away, as does one whose straight way to its
    goal runs within this of a teammate already this near (never toward the worker); 0 turns it
    off. The formation keeps the goals min_separation_m apart; this keeps the paths to them apart
    where they cross. A flight behaviour of the closed loop: the stack's outputs do not change."""
    avoid_horizon_s: float = 2.0
    """How far ahead the closest approach to a teammate (or the worker) is predicted."""
    avoid_worker_radius_m: float = 2.5
    """Reactive keep-out round the worker in transit (core.avoidance): a UAV whose predicted
    closest approach to its estimate of his torso centre (moving at the estimated velocity)
    within avoid_horizon_s is under this, or under standoff_m if that is smaller, steers its
    goal away as from a teammate; 0 turns it off. The formation's goals keep standoff_m from him;
    this keeps the way to them off him (a UAV crossing to his far side flew over his head,
    1.6 m from his torso). Before sim.approach_s a UAV holding at its take-off point keeps its
    goal this far from where he is and where he will be within avoid_horizon_s (one he walked up
    to held 0.5 m from him). A flight behaviour of the closed loop: the stack's outputs do not
    change."""
    plan_transit: bool = True
    """Transit round the world geometry (core.transit): a UAV whose straight way to its goal
    passes within min_clearance_m of the tower, a walkway or an obstacle flies the shortest way
    round the edges of their boxes instead, and a take-off under a walkway or an obstacle stops
    min_clearance_m below it. False: straight at the goal, as the tracker alone
    flies (it knows no obstacles). A flight behaviour of the closed loop: the stack's outputs do
    not change."""


@dataclass(frozen=True)
class TrackerConfig:
    rate_hz: float = 100.0
    horizon_s: float = 2.0
    horizon_steps: int = 20
    max_speed_xy_mps: float = 4.0
    max_accel_xy_mps2: float = 2.0
    max_speed_z_mps: float = 2.0
    max_accel_z_mps2: float = 1.0
    max_jerk_mps3: float = 20.0
    max_yaw_rate_radps: float = 1.5
    max_yaw_accel_radps2: float = 3.0
    replan_hz: float = 20.0
    """The MPC is re-solved at this rate (and whenever the goal moves); in between, the planned
    jerk is applied through the limit filter at the control rate. At most rate_hz."""


@dataclass(frozen=True)
class UavModelConfig:
    """Physical quadrotor (X frame) used by the SO(3) controller and the MuJoCo world."""

    mass_kg: float = 1.6
    inertia_kgm2: tuple[float, float, float] = (0.02, 0.02, 0.035)
    arm_m: float = 0.25
    yaw_moment_coeff_m: float = 0.016
    """Rotor yaw torque per newton of thrust."""
    max_rotor_thrust_n: float = 12.0
    motor_time_constant_s: float = 0.03
    drag_coeff_nspm: float = 0.3
    collision_radius_m: float = 0.35
    kx: float = 10.0
    kv: float = 6.0
    ki: float = 3.0
    kr: float = 3.0
    kw: float = 0.5
    max_tilt_deg: float = 35.0
    """Largest tilt of the thrust axis the SO(3) controller commands, in (0, 90)."""
    max_int_accel_mps2: float = 2.0
    """Anti-windup: |ki * integral of the position error| per axis (mass-normalised, m/s^2)."""


@dataclass(frozen=True)
class StackConfig:
    """Everything one UAV's onboard stack needs."""

    camera: CameraConfig = field(default_factory=CameraConfig)
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    kalman: KalmanConfig = field(default_factory=KalmanConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    uav: UavModelConfig = field(default_factory=UavModelConfig)


# ---------------------------------------------------------------------------------------------
# The scenario: world, worker, team, faults, expectations (SPEC "Scenario files").
# dvnfc_cli.scenario loads YAML into these records and validates them field by field.
# ---------------------------------------------------------------------------------------------

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class TowerConfig:
    """A tapering square lattice tower; `position_m` is the centre of its base."""

    position_m: Vec3 = (10.0, 0.0, 0.0)
    height_m: float = 12.0
    base_half_width_m: float = 1.5
    top_half_width_m: float = 0.5
    platform_heights_m: tuple[float, ...] = (6.0,)
    platform_overhang_m: float = 1.0


@dataclass(frozen=True)
class BoxConfig:
    center_m: Vec3
    half_size_m: Vec3


@dataclass(frozen=True)
class DistractorConfig:
    center_m: Vec3
    half_size_m: Vec3
    color: str = "orange"


@dataclass(frozen=True)
class WorldConfig:
    tower: TowerConfig | None = None
    obstacles: tuple[BoxConfig, ...] = ()
    distractors: tuple[DistractorConfig, ...] = ()


@dataclass(frozen=True)
class Keyframe:
    t_s: float
    position_m: Vec3
    """Feet position of the worker (world)."""


@dataclass(frozen=True)
class HumanConfig:
    uniform: str = "orange"
    """orange | blue | gray (any case; grey is gray). Also the detector's profile when the
    scenario names none."""
    path: tuple[Keyframe, ...] = (Keyframe(0.0, (0.0, 0.0, 0.0)),)
    torso_height_m: float = 1.0
    """Torso centre above the feet."""


@dataclass(frozen=True)
class UavSpec:
    id: str
    start_m: Vec3
    yaw_deg: float | None = None
    """Default: face the worker's first keyframe."""


class FaultKind(StrEnum):
    CAMERA_DROPOUT = "camera_dropout"
    COMM_LOSS = "comm_loss"
    UAV_FAILURE = "uav_failure"
    ODOM_NOISE = "odom_noise"


@dataclass(frozen=True)
class FaultConfig:
    kind: FaultKind
    uav: str | None = None
    """None: every UAV."""
    from_s: float | None = None
    to_s: float | None = None
    at_s: float | None = None
    sigma_m: float | None = None
    mode: str = "hold"
    """uav_failure: hold (hover in place) | land."""


@dataclass(frozen=True)
class SimConfig:
    physics_hz: float = 500.0
    """Physics step rate: a whole multiple of tracker.rate_hz (the physics advances a whole number
    of steps per control tick), at most 100000."""
    odom_sigma_m: float = 0.02
    odom_vel_sigma_mps: float = 0.05
    takeoff_altitude_m: float = 3.0
    """UAVs first climb to this height above their start and hold until `approach_s`."""
    approach_s: float = 6.0
    """The formation controller takes over at this time (paper: after 6 s of take-off)."""
    clearance_rate_hz: float = 10.0
    """Rate at which the clearance and separation metrics are sampled; at most tracker.rate_hz."""
    settle_tol_m: float = 0.5


@dataclass(frozen=True)
class Scenario:
    name: str
    uavs: tuple[UavSpec, ...]
    human: HumanConfig = field(default_factory=HumanConfig)
    description: str = ""
    duration_s: float = 130.0
    seed: int = 0
    world: WorldConfig = field(default_factory=WorldConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    kalman: KalmanConfig = field(default_factory=KalmanConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    uav_model: UavModelConfig = field(default_factory=UavModelConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    faults: tuple[FaultConfig, ...] = ()
    expect: dict[str, float] = field(default_factory=dict)
    """`<metric>_min` / `<metric>_max` bounds checked into summary.json."""

    def stack_config(self) -> StackConfig:
        return StackConfig(
            camera=self.camera,
            detector=self.detector,
            kalman=self.kalman,
            fusion=self.fusion,
            controller=self.controller,
            tracker=self.tracker,
            uav=self.uav_model,
        )
