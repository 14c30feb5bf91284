# The paper's scenario (DVNFC paper, Results; DESIGN 2): three UAVs keep a power-line worker in
# view while he walks to a lattice tower, climbs its outside face to the first walkway, works
# along it, climbs down and walks back. Only keys that define the scenario are set here; every
# other key keeps its default from dvnfc_cli/config.py (the paper's Table I for the controller).
name: tower_inspection
description: >-
  Paper scenario: the worker stands 10 s, walks to the tower foot, climbs its face at 59 s,
  reaches the 6 m walkway at 79 s, moves sideways until 90 s, comes back, descends from 108 s
  and walks back to the start from 121 s. Three UAVs start on the ground away from him; only
  uav1 faces him.
duration_s: 130.0
seed: 0

world:
  # Geometry stated in full: the worker's keyframes below are computed from it.
  tower:
    position_m: [10.0, 0.0, 0.0]
    height_m: 12.0
    base_half_width_m: 1.5
    top_half_width_m: 0.5
    platform_heights_m: [6.0]
    platform_overhang_m: 1.0

human:
  uniform: orange
  # Feet positions. The tower face at height z is at x = 10 - hw(z), hw(z) = 1.5 - z / 12; he
  # climbs 0.45 m in front of it (x = 10 - hw(z) - 0.45, a keyframe every 2 m of height). The
  # walkway at 6 m spans 1.0 .. 2.0 m from the tower axis; he stands on it 1.6 m from the axis
  # (x = 8.4), and it reaches y = +-2.0 along this face.
  path:
    - {t_s: 0.0, position_m: [0.0, 0.0, 0.0]}      # standing at the start
    - {t_s: 10.0, position_m: [0.0, 0.0, 0.0]}     # starts walking to the tower (0.27 m/s)
    - {t_s: 40.0, position_m: [8.05, 0.0, 0.0]}    # at the tower foot, prepares his gear
    - {t_s: 59.0, position_m: [8.05, 0.0, 0.0]}    # starts climbing the outside of the face
    - {t_s: 65.0, position_m: [8.217, 0.0, 2.0]}
    - {t_s: 71.0, position_m: [8.383, 0.0, 4.0]}
    - {t_s: 73.0, position_m: [7.6, 0.0, 4.6]}     # leans out past the walkway's overhang
    - {t_s: 78.0, position_m: [7.6, 0.0, 5.9]}
    - {t_s: 79.0, position_m: [8.4, 0.0, 6.0]}     # reaches the walkway and steps onto it
    - {t_s: 90.0, position_m: [8.4, 1.8, 6.0]}     # moved sideways along the walkway
    - {t_s: 106.0, position_m: [8.4, 0.0, 6.0]}    # came back
    - {t_s: 108.0, position_m: [8.4, 0.0, 6.0]}    # starts descending
    - {t_s: 109.0, position_m: [7.6, 0.0, 5.9]}    # steps off the walkway's edge
    - {t_s: 111.5, position_m: [7.6, 0.0, 4.6]}
    - {t_s: 113.0, position_m: [8.383, 0.0, 4.0]}
    - {t_s: 116.5, position_m: [8.217, 0.0, 2.0]}
    - {t_s: 120.0, position_m: [8.05, 0.0, 0.0]}   # back on the ground, turns around
    - {t_s: 121.0, position_m: [8.05, 0.0, 0.0]}
    - {t_s: 130.0, position_m: [0.0, 0.0, 0.0]}    # walked back to the start

# On the ground away from the worker; uav1 faces him (atan2(3, 4) = 36.9 deg), the other two
# face away, so only one camera sees him at first.
uavs:
  - {id: uav1, start_m: [-4.0, -3.0, 0.2], yaw_deg: 36.9}
  - {id: uav2, start_m: [-6.0, 4.0, 0.2], yaw_deg: 150.0}
  - {id: uav3, start_m: [3.0, 7.0, 0.2], yaw_deg: 70.0}

# The paper's claims: always in view, no collision, clear of the tower, settled about 6 s
# after he starts moving.
expect:
  visibility_any_min: 0.99
  collisions_max: 0
  min_obstacle_clearance_m_min: 0.5
  min_uav_separation_m_min: 1.0
  min_human_distance_m_min: 2.0
  settling_time_s_max: 6.0
  human_rmse_m_max: 0.35
