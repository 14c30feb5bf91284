# Four UAVs round one worker: a crowded circle (5 m standoff, 2.5 m minimum separation) next
# to a shed, so separation and clearance constraints bind together.
name: team_of_four
description: >-
  A team of four UAVs follows the worker as he walks 9 m past a shed at 0.5 m/s, turns and
  stops next to it.
duration_s: 40.0
seed: 0

world:
  obstacles:
    - {center_m: [5.0, 4.5, 1.5], half_size_m: [1.5, 1.0, 1.5]}   # the shed

human:
  uniform: orange
  path:
    - {t_s: 0.0, position_m: [0.0, 0.0, 0.0]}
    - {t_s: 10.0, position_m: [0.0, 0.0, 0.0]}
    - {t_s: 28.0, position_m: [9.0, 0.0, 0.0]}
    - {t_s: 32.0, position_m: [9.0, 0.0, 0.0]}
    - {t_s: 36.0, position_m: [9.0, 2.0, 0.0]}
    - {t_s: 40.0, position_m: [9.0, 2.0, 0.0]}

uavs:
  - {id: uav1, start_m: [-4.0, -3.0, 0.2]}
  - {id: uav2, start_m: [-4.0, 3.0, 0.2]}
  - {id: uav3, start_m: [2.0, -5.0, 0.2]}
  - {id: uav4, start_m: [3.0, -2.0, 0.2]}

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
