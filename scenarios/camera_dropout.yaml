# One UAV's camera goes dark for 10 s while the worker walks: that UAV keeps flying on its
# teammates' estimates (fused through comms) and must re-acquire him when its camera is back.
name: camera_dropout
description: >-
  uav1's camera sees nothing from 14 s to 24 s while the worker walks 9 m past a parked
  truck; the other two cameras keep him in view and uav1 flies on the fused estimate.
duration_s: 40.0
seed: 0

world:
  obstacles:
    - {center_m: [5.0, -4.0, 1.2], half_size_m: [2.5, 1.1, 1.2]}   # a parked truck

human:
  uniform: orange
  path:
    - {t_s: 0.0, position_m: [0.0, 0.0, 0.0]}
    - {t_s: 10.0, position_m: [0.0, 0.0, 0.0]}     # walks 9 m (0.5 m/s)
    - {t_s: 28.0, position_m: [9.0, 0.0, 0.0]}
    - {t_s: 40.0, position_m: [9.0, 0.0, 0.0]}

uavs:
  - {id: uav1, start_m: [-4.0, -3.0, 0.2]}
  - {id: uav2, start_m: [-4.0, 3.0, 0.2]}
  - {id: uav3, start_m: [2.0, 5.0, 0.2]}

faults:
  - {kind: camera_dropout, uav: uav1, from_s: 14.0, to_s: 24.0}

# What the method should achieve here (rendered or geometric camera): the worker in some
# camera's view, no contact, the UAVs apart and clear of structures, the fused estimate
# within 0.15 m RMS, and settled within 3 s of his stop (28 s): while he walks the
# standoff error exceeds sim.settle_tol_m (0.5 m), so the formation settles when he stops.
expect:
  visibility_any_min: 0.98
  collisions_max: 0
  min_uav_separation_m_min: 1.0
  min_obstacle_clearance_m_min: 0.75
  min_human_distance_m_min: 2.0
  human_rmse_m_max: 0.15
  settling_time_s_max: 21.0
