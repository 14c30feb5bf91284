name: fast_walk_turns
description: The worker walks a 9 x 6 m rectangle at 1.5 m/s with four sharp 90-degree turns, then walks back along
  its last side (a 180-degree turn) and stops; open ground.
duration_s: 45.0
seed: 0
world:
  tower: null
  obstacles: []
  distractors: []
human:
  uniform: orange
  path:
  - {t_s: 0.0, position_m: [0.0, 0.0, 0.0]}
  - {t_s: 10.0, position_m: [0.0, 0.0, 0.0]}
  - {t_s: 16.0, position_m: [9.0, 0.0, 0.0]}
  - {t_s: 20.0, position_m: [9.0, 6.0, 0.0]}
  - {t_s: 26.0, position_m: [0.0, 6.0, 0.0]}
  - {t_s: 30.0, position_m: [0.0, 0.0, 0.0]}
  - {t_s: 34.0, position_m: [6.0, 0.0, 0.0]}
  - {t_s: 37.0, position_m: [1.5, 0.0, 0.0]}
  - {t_s: 45.0, position_m: [1.5, 0.0, 0.0]}
  torso_height_m: 1.0
uavs:
- {id: uav1, start_m: [-4.0, -3.0, 0.2], yaw_deg: null}
- {id: uav2, start_m: [-4.0, 3.0, 0.2], yaw_deg: null}
- {id: uav3, start_m: [3.0, -4.0, 0.2], yaw_deg: null}
camera:
  width_px: 320
  height_px: 240
  vfov_deg: 60.0
  rate_hz: 30.0
  pitch_deg: 20.0
  max_depth_m: 20.0
  depth_step_b_per_m: 0.0008
  pixel_sigma_px: 2.0
  depth_sigma_a_m: 0.02
  depth_sigma_b_per_m: 0.002
detector:
  profile: orange
  min_area_px: 20
  open_px: 3
  close_px: 7
  reference_short_side_px: 240
  body_half_depth_m: 0.12
  max_candidates: 3
  same_object_m: 1.0
  max_area_m2: 1.2
  depth_jump_ratio: 0.15
kalman:
  accel_sigma_mps2: 1.5
  init_vel_sigma_mps: 1.0
  max_gap_s: 2.0
  gate_nis: 16.27
  gate_floor_sigma_m: 0.3
  gate_timeout_s: 1.0
  odometry_in_measurement: true
fusion:
  enabled: true
  comm_rate_hz: 30.0
  comm_latency_s: 0.0
  comm_drop_prob: 0.0
  mode: aged
  max_age_s: 0.5
  process_pos_sigma_m: 0.005
  process_vel_sigma_mps: 0.05
  process_step_s: 0.03333333333333333
  lost_pos_sigma_m: 5.0
controller:
  variant: dvnfc
  standoff_m: 5.0
  lambda1: 0.5
  lambda2: 5.0e-16
  lambda3: 5.0e-05
  imax_moving: 200
  imax_stopped: 50
  eta_plus: 1.2
  eta_minus: 0.5
  delta_max: 0.5
  delta_min: 1.0e-06
  delta_init: 0.1
  eps: 0.0
  window: 22
  keep: 12
  optimizer: irprop+
  moving_speed_mps: 0.2
  min_separation_m: 2.5
  min_clearance_m: 1.5
  min_altitude_m: 1.5
  observation_weight: 5.0
  safety_weight: 20.0
  fov_margin_deg: 5.0
  fov_body_below_m: 0.8
  fov_body_above_m: 0.5
  line_of_sight: true
  preferred_height_m: 2.0
  height_weight: 0.05
  rigid_offsets_m: []
  smoothness_scale_m: 5.0
  standoff_smoothing_m: 0.25
  safety_buffer_m: 0.1
  los_margin_m: 0.2
  los_trim_m: 1.0
  lead_s: 0.5
  restart_error_m: 1.0
  viewer_timeout_s: null
  link_loss_s: 1.0
  search_yaw_rate_dps: 30.0
  search_heights_m: [0.0, 3.0, 6.0]
  search_approach_m: 12.0
  avoid_radius_m: 2.0
  avoid_horizon_s: 2.0
  avoid_worker_radius_m: 2.5
  plan_transit: true
tracker:
  rate_hz: 100.0
  horizon_s: 2.0
  horizon_steps: 20
  max_speed_xy_mps: 4.0
  max_accel_xy_mps2: 2.0
  max_speed_z_mps: 2.0
  max_accel_z_mps2: 1.0
  max_jerk_mps3: 20.0
  max_yaw_rate_radps: 1.5
  max_yaw_accel_radps2: 3.0
  replan_hz: 20.0
uav_model:
  mass_kg: 1.6
  inertia_kgm2: [0.02, 0.02, 0.035]
  arm_m: 0.25
  yaw_moment_coeff_m: 0.016
  max_rotor_thrust_n: 12.0
  motor_time_constant_s: 0.03
  drag_coeff_nspm: 0.3
  collision_radius_m: 0.35
  kx: 10.0
  kv: 6.0
  ki: 3.0
  kr: 3.0
  kw: 0.5
  max_tilt_deg: 35.0
  max_int_accel_mps2: 2.0
sim:
  physics_hz: 500.0
  odom_sigma_m: 0.02
  odom_vel_sigma_mps: 0.05
  takeoff_altitude_m: 3.0
  approach_s: 6.0
  clearance_rate_hz: 10.0
  settle_tol_m: 0.5
faults: []
expect:
  visibility_any_min: 0.97
  collisions_max: 0.0
  min_uav_separation_m_min: 1.0
  min_human_distance_m_min: 2.0
  human_rmse_m_max: 0.25
  settling_time_s_max: 30.0
