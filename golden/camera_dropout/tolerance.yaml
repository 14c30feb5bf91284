# Tolerances of this golden, applied by `dvnfc golden check` and `dvnfc score --golden`.
# Edit them on purpose; `dvnfc golden update` keeps this file.
#
# trajectories: deviation |p_new(t) - p_golden(t)| over the golden's 10 Hz clock samples, in
#   metres: rmse_m (RMS over the samples), max_m (largest), missing_max (golden samples the
#   new run may lack, e.g. an estimate that starts a camera tick later).
# metrics: allowed |new - golden| = max(abs, rel * |golden|); `skip` to not compare a metric.
#   `default:` under either section applies to names not listed.
trajectories:
  human_gt: {rmse_m: 0.01, max_m: 0.02, missing_max: 0}
  uav1: {rmse_m: 0.1, max_m: 0.3, missing_max: 0}
  uav2: {rmse_m: 0.1, max_m: 0.3, missing_max: 0}
  uav3: {rmse_m: 0.1, max_m: 0.3, missing_max: 0}
  uav1_human_est: {rmse_m: 0.1, max_m: 0.3, missing_max: 3}
  uav2_human_est: {rmse_m: 0.1, max_m: 0.3, missing_max: 3}
  uav3_human_est: {rmse_m: 0.1, max_m: 0.3, missing_max: 3}
metrics:
  collisions: {abs: 0}
  detections: {rel: 0.02}
  false_detections: {abs: 2}
  gt_visibility_any: {abs: 0.02}
  human_error_max_m: {abs: 0.05, rel: 0.2}
  human_rmse_m: {abs: 0.02, rel: 0.1}
  min_human_distance_m: {abs: 0.2}
  min_obstacle_clearance_m: {abs: 0.2}
  min_uav_separation_m: {abs: 0.2}
  path_length_m: {rel: 0.05}
  rms_jerk_mps3: {rel: 0.2}
  settling_time_s: {abs: 1}
  standoff_error_rmse_m: {abs: 0.05, rel: 0.1}
  visibility_all: {abs: 0.05}
  visibility_any: {abs: 0.02}
