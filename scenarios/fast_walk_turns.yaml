# A fast walk (1.5 m/s) with sharp 90-degree turns and a reversal: the constant-velocity model
# overshoots at every corner and the formation has to swing round quickly.
name: fast_walk_turns
description: >-
  The worker walks a 9 x 6 m rectangle at 1.5 m/s with four sharp 90-degree turns, then walks
  back along its last side (a 180-degree turn) and stops; open ground.
duration_s: 45.0
seed: 0

human:
  uniform: orange
  path:
    - {t_s: 0.0, position_m: [0.0, 0.0, 0.0]}
    - {t_s: 10.0, position_m: [0.0, 0.0, 0.0]}     # 1.5 m/s on every leg
    - {t_s: 16.0, position_m: [9.0, 0.0, 0.0]}     # sharp left turn
    - {t_s: 20.0, position_m: [9.0, 6.0, 0.0]}     # sharp left turn
    - {t_s: 26.0, position_m: [0.0, 6.0, 0.0]}     # sharp left turn
    - {t_s: 30.0, position_m: [0.0, 0.0, 0.0]}     # sharp left turn
    - {t_s: 34.0, position_m: [6.0, 0.0, 0.0]}     # turns back on himself
    - {t_s: 37.0, position_m: [1.5, 0.0, 0.0]}     # stops
    - {t_s: 45.0, position_m: [1.5, 0.0, 0.0]}

uavs:
  - {id: uav1, start_m: [-4.0, -3.0, 0.2]}
  - {id: uav2, start_m: [-4.0, 3.0, 0.2]}
  - {id: uav3, start_m: [3.0, -4.0, 0.2]}

# What the method should achieve here (rendered or geometric camera): the worker in some
# camera's view, no contact, the UAVs apart and clear of structures, the fused estimate
# within 0.25 m RMS, and settled within 3 s of his final stop (37 s): while he walks the
# standoff error exceeds sim.settle_tol_m (0.5 m), so the formation settles when he stops.
expect:
  visibility_any_min: 0.97
  collisions_max: 0
  min_uav_separation_m_min: 1.0
  min_human_distance_m_min: 2.0
  human_rmse_m_max: 0.25
  settling_time_s_max: 30.0
