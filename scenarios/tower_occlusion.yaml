# The worker walks round the back of the tower, 1 m outside its base faces: for some seconds
# the tower's legs and braces stand between him and a camera (with the rigid formation, which
# does not look for a clear line of sight, each UAV's view of his torso is blocked for 2-3.5 s
# in total; the dvnfc cost's line-of-sight term steers the views past the tower).
name: tower_occlusion
description: >-
  The worker walks from the west side of the tower round its south side to its east side,
  stands right behind it for 8 s (hidden from the west by the tower), and walks on round the north
  side; the UAVs start west of the tower.
duration_s: 50.0
seed: 0

world:
  tower:
    position_m: [10.0, 0.0, 0.0]
    height_m: 12.0
    platform_heights_m: [6.0]

human:
  uniform: orange
  # 2.5 m from the tower axis, 1 m outside the base faces (the walkway above reaches 2.0 m).
  path:
    - {t_s: 0.0, position_m: [7.5, 0.0, 0.0]}
    - {t_s: 10.0, position_m: [7.5, 0.0, 0.0]}     # walks round the south side (0.5 m/s)
    - {t_s: 13.8, position_m: [8.23, -1.77, 0.0]}
    - {t_s: 17.6, position_m: [10.0, -2.5, 0.0]}
    - {t_s: 21.4, position_m: [11.77, -1.77, 0.0]}
    - {t_s: 25.2, position_m: [12.5, 0.0, 0.0]}    # right behind the tower: stands 8 s
    - {t_s: 33.2, position_m: [12.5, 0.0, 0.0]}    # walks on round the north side
    - {t_s: 37.0, position_m: [11.77, 1.77, 0.0]}
    - {t_s: 40.8, position_m: [10.0, 2.5, 0.0]}
    - {t_s: 44.6, position_m: [8.23, 1.77, 0.0]}
    - {t_s: 50.0, position_m: [8.23, 1.77, 0.0]}

uavs:
  - {id: uav1, start_m: [2.0, -3.0, 0.2]}
  - {id: uav2, start_m: [2.0, 3.0, 0.2]}
  - {id: uav3, start_m: [5.0, -5.0, 0.2]}

# What the method should achieve here (rendered or geometric camera): the worker in some
# camera's view, no contact, the UAVs apart and clear of structures, the fused estimate
# within 0.15 m RMS, and settled within 5 s of his stop behind the tower (25.2 s): while he walks the
# standoff error exceeds sim.settle_tol_m (0.5 m), so the formation settles when he stops.
expect:
  visibility_any_min: 0.97
  collisions_max: 0
  min_uav_separation_m_min: 1.0
  min_obstacle_clearance_m_min: 0.75
  min_human_distance_m_min: 2.0
  human_rmse_m_max: 0.15
  settling_time_s_max: 20.0
