# Poor self-localisation: every UAV's odometry carries a 0.15 m position error (correlated over
# 2 s, GPS-like drift; the default is 0.02 m). Each detection is placed in the world with the
# observer's noisy pose, so the team's estimates disagree by that much and the fusion averages.
name: odom_noise
description: >-
  Every UAV's odometry has a 0.15 m position noise (7.5 times the default) for the whole run
  while the worker walks 8 m to the tower foot and along its face.
duration_s: 40.0
seed: 0

world:
  tower:
    position_m: [10.0, 0.0, 0.0]
    height_m: 12.0
    platform_heights_m: [6.0]

human:
  uniform: orange
  path:
    - {t_s: 0.0, position_m: [0.0, 0.0, 0.0]}
    - {t_s: 10.0, position_m: [0.0, 0.0, 0.0]}
    - {t_s: 26.0, position_m: [8.0, 0.0, 0.0]}
    - {t_s: 30.0, position_m: [8.0, 0.0, 0.0]}
    - {t_s: 36.0, position_m: [8.0, -3.0, 0.0]}
    - {t_s: 40.0, position_m: [8.0, -3.0, 0.0]}

uavs:
  - {id: uav1, start_m: [-4.0, -3.0, 0.2]}
  - {id: uav2, start_m: [-4.0, 3.0, 0.2]}
  - {id: uav3, start_m: [2.0, -5.0, 0.2]}

faults:
  - {kind: odom_noise, sigma_m: 0.15}

# What the method should achieve here (rendered or geometric camera): the worker in some
# camera's view, no contact, the UAVs apart and clear of structures, the fused estimate
# within 0.4 m RMS, and settled within 3 s of his stop at the tower foot (26 s): while he walks the
# standoff error exceeds sim.settle_tol_m (0.5 m), so the formation settles when he stops.
expect:
  visibility_any_min: 0.98
  collisions_max: 0
  min_uav_separation_m_min: 1.0
  min_obstacle_clearance_m_min: 0.75
  min_human_distance_m_min: 2.0
  human_rmse_m_max: 0.4
  settling_time_s_max: 19.0
