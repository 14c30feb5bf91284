# Stop-and-go walking past a shed: the worker walks a few metres, stops, walks on, several times.
# Each stop switches the controller between its moving and standing iteration budgets
# (imax_moving / imax_stopped) and the filter's velocity must come back to zero.
name: stop_and_go
description: >-
  The worker walks past a shed in five short legs (0.8 m/s) with stops of 4-5 s between them;
  three UAVs follow; the shed (a 3 x 2 x 3 m box) stands next to his path.
duration_s: 50.0
seed: 0

world:
  obstacles:
    - {center_m: [5.0, 4.5, 1.5], half_size_m: [1.5, 1.0, 1.5]}   # the shed, 3.5 m beside his path

human:
  uniform: orange
  path:
    - {t_s: 0.0, position_m: [0.0, 0.0, 0.0]}      # stands while the UAVs take off and form up
    - {t_s: 10.0, position_m: [0.0, 0.0, 0.0]}     # walks 4 m (0.8 m/s)
    - {t_s: 15.0, position_m: [4.0, 0.0, 0.0]}     # stops
    - {t_s: 19.0, position_m: [4.0, 0.0, 0.0]}     # walks on
    - {t_s: 24.0, position_m: [8.0, 0.0, 0.0]}     # stops
    - {t_s: 29.0, position_m: [8.0, 0.0, 0.0]}     # turns and walks 3 m
    - {t_s: 32.75, position_m: [8.0, 3.0, 0.0]}    # stops next to the shed's far corner
    - {t_s: 37.0, position_m: [8.0, 3.0, 0.0]}     # walks back along the shed
    - {t_s: 42.0, position_m: [4.0, 3.0, 0.0]}     # stops at the shed's door, 0.5 m from its wall
    - {t_s: 50.0, position_m: [4.0, 3.0, 0.0]}

uavs:
  - {id: uav1, start_m: [-4.0, -3.0, 0.2]}
  - {id: uav2, start_m: [-4.0, 3.0, 0.2]}
  - {id: uav3, start_m: [2.0, -5.0, 0.2]}

# What the method should achieve here (rendered or geometric camera): the worker in some
# camera's view, no contact, the UAVs apart and clear of structures, the fused estimate
# within 0.15 m RMS, and settled within 3 s of his first stop (15 s): while he walks the
# standoff error exceeds sim.settle_tol_m (0.5 m), so the formation settles when he stops.
expect:
  visibility_any_min: 0.98
  collisions_max: 0
  min_uav_separation_m_min: 1.0
  min_obstacle_clearance_m_min: 0.75
  min_human_distance_m_min: 2.0
  human_rmse_m_max: 0.15
  settling_time_s_max: 8.0
