# A poor radio for the whole run: every message between UAVs arrives 100 ms late and one in
# five is lost. The aged fusion predicts teammates' estimates to now by their age.
name: comm_latency_drops
description: >-
  Every inter-UAV message is delayed by 100 ms and 20 % of them are dropped, for the whole run;
  the worker walks to the tower foot at 0.5 m/s and along its west face.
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
    - {t_s: 36.0, position_m: [8.0, 3.0, 0.0]}
    - {t_s: 40.0, position_m: [8.0, 3.0, 0.0]}

uavs:
  - {id: uav1, start_m: [-4.0, -3.0, 0.2]}
  - {id: uav2, start_m: [-4.0, 3.0, 0.2]}
  - {id: uav3, start_m: [2.0, -5.0, 0.2]}

fusion: {comm_latency_s: 0.1, comm_drop_prob: 0.2}

# What the method should achieve here (rendered or geometric camera): the worker in some
# camera's view, no contact, the UAVs apart and clear of structures, the fused estimate
# within 0.15 m RMS, and settled within 3 s of his stop at the tower foot (26 s): while he walks the
# standoff error exceeds sim.settle_tol_m (0.5 m), so the formation settles when he stops.
expect:
  visibility_any_min: 0.98
  collisions_max: 0
  min_uav_separation_m_min: 1.0
  min_obstacle_clearance_m_min: 0.75
  min_human_distance_m_min: 2.0
  human_rmse_m_max: 0.15
  settling_time_s_max: 19.0
