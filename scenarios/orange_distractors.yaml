# Orange things that are not the worker: traffic cones along his path and an orange tarp on the
# ground. The detector keeps the largest blob of the uniform's colour, so a cone or the tarp can
# win over the worker in a frame (a false detection); the fused estimate has to survive them.
# Only the rendered camera sees the distractors (`--camera geometric` projects the worker alone).
name: orange_distractors
description: >-
  The worker walks 10 m along a row of four orange traffic cones and past an orange tarp lying
  on the ground, stops by the tarp and walks back; the detector (orange profile) is tempted by
  all of them.
duration_s: 45.0
seed: 0

world:
  distractors:
    # traffic cones (0.25 x 0.25 x 0.5 m) marking the work zone, 4.5 m either side of his path
    - {center_m: [2.0, 4.5, 0.25], half_size_m: [0.125, 0.125, 0.25], color: orange}
    - {center_m: [6.0, 4.5, 0.25], half_size_m: [0.125, 0.125, 0.25], color: orange}
    - {center_m: [10.0, 4.5, 0.25], half_size_m: [0.125, 0.125, 0.25], color: orange}
    - {center_m: [4.0, -4.5, 0.25], half_size_m: [0.125, 0.125, 0.25], color: orange}
    - {center_m: [8.0, -4.5, 0.25], half_size_m: [0.125, 0.125, 0.25], color: orange}
    # a 1.5 x 1 m tarp on the ground 7 m to the right of his path
    - {center_m: [8.0, -7.0, 0.02], half_size_m: [0.75, 0.5, 0.02], color: orange}

human:
  uniform: orange
  path:
    - {t_s: 0.0, position_m: [0.0, 0.0, 0.0]}
    - {t_s: 10.0, position_m: [0.0, 0.0, 0.0]}     # walks along the cones (0.6 m/s)
    - {t_s: 26.0, position_m: [10.0, 0.0, 0.0]}    # stops near the tarp
    - {t_s: 32.0, position_m: [10.0, 0.0, 0.0]}    # walks back
    - {t_s: 42.0, position_m: [4.0, 0.0, 0.0]}
    - {t_s: 45.0, position_m: [4.0, 0.0, 0.0]}

uavs:
  - {id: uav1, start_m: [-4.0, -3.0, 0.2]}
  - {id: uav2, start_m: [-4.0, 3.0, 0.2]}
  - {id: uav3, start_m: [2.0, -5.0, 0.2]}

# What the method should achieve here (rendered or geometric camera): the worker in some
# camera's view, no contact, the UAVs apart and clear of structures, the fused estimate
# within 0.15 m RMS, and settled within 3 s of his stop (26 s): while he walks the
# standoff error exceeds sim.settle_tol_m (0.5 m), so the formation settles when he stops.
expect:
  visibility_any_min: 0.98
  collisions_max: 0
  min_uav_separation_m_min: 1.0
  min_human_distance_m_min: 2.0
  human_rmse_m_max: 0.15
  settling_time_s_max: 19.0
