# A worker in grey, detected with the `gray` profile (any hue, low saturation, mid brightness).
# Grey steel and concrete match that profile too, so this scenario has no tower and no grey
# obstacle: on open grass the only grey thing in view is the worker (the white stripes, the
# pale sky near the horizon and the dark UAVs fall outside the profile's brightness band).
name: gray_uniform
description: >-
  The worker wears a grey uniform (detector profile gray) and walks an L-shaped path at
  0.7 m/s on open grass, with no tower in sight (grey steel would match the gray profile).
duration_s: 40.0
seed: 0

human:
  uniform: gray
  path:
    - {t_s: 0.0, position_m: [0.0, 0.0, 0.0]}
    - {t_s: 10.0, position_m: [0.0, 0.0, 0.0]}     # walks 7 m east (0.7 m/s)
    - {t_s: 20.0, position_m: [7.0, 0.0, 0.0]}     # turns left, walks 5.6 m north
    - {t_s: 28.0, position_m: [7.0, 5.6, 0.0]}
    - {t_s: 40.0, position_m: [7.0, 5.6, 0.0]}

uavs:
  - {id: uav1, start_m: [-4.0, -3.0, 0.2]}
  - {id: uav2, start_m: [-4.0, 3.0, 0.2]}
  - {id: uav3, start_m: [2.0, -5.0, 0.2]}

detector: {profile: gray}

# What the method should achieve here (rendered or geometric camera): the worker in some
# camera's view, no contact, the UAVs apart and clear of structures, the fused estimate
# within 0.15 m RMS, and settled within 3 s of his stop (28 s): while he walks the
# standoff error exceeds sim.settle_tol_m (0.5 m), so the formation settles when he stops.
expect:
  visibility_any_min: 0.98
  collisions_max: 0
  min_uav_separation_m_min: 1.0
  min_human_distance_m_min: 2.0
  human_rmse_m_max: 0.15
  settling_time_s_max: 21.0
