# The worker walks round the back of the tower: for some seconds the tower's lattice and
# walkway stand between him and the side the UAVs came from.
name: tower_occlusion
description: >-
  The worker walks from the west side of the tower round its south side to its east side,
  stands behind it for 6 s (hidden from the west by the tower), and walks on round the north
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
  # 3.2 m from the tower axis (the walkway reaches 2.0 m from it at 6 m height).
  path:
    - {t_s: 0.0, position_m: [6.8, 0.0, 0.0]}
    - {t_s: 10.0, position_m: [6.8, 0.0, 0.0]}     # walks round the south side (0.6 m/s)
    - {t_s: 14.0, position_m: [7.7, -2.3, 0.0]}
    - {t_s: 18.0, position_m: [10.0, -3.2, 0.0]}
    - {t_s: 22.0, position_m: [12.3, -2.3, 0.0]}
    - {t_s: 26.0, position_m: [13.2, 0.0, 0.0]}    # behind the tower: stands
    - {t_s: 32.0, position_m: [13.2, 0.0, 0.0]}    # walks on round the north side
    - {t_s: 36.0, position_m: [12.3, 2.3, 0.0]}
    - {t_s: 40.0, position_m: [10.0, 3.2, 0.0]}
    - {t_s: 44.0, position_m: [7.7, 2.3, 0.0]}
    - {t_s: 50.0, position_m: [7.7, 2.3, 0.0]}

uavs:
  - {id: uav1, start_m: [2.0, -3.0, 0.2]}
  - {id: uav2, start_m: [2.0, 3.0, 0.2]}
  - {id: uav3, start_m: [5.0, -5.0, 0.2]}

expect:
  visibility_any_min: 0.97
  collisions_max: 0
  min_uav_separation_m_min: 1.0
  min_obstacle_clearance_m_min: 0.5
  min_human_distance_m_min: 2.0
  human_rmse_m_max: 0.3
