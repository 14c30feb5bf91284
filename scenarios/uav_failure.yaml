# One UAV fails mid-run and lands where it is; the other two re-form around the worker and keep
# him in view. The failed UAV stops broadcasting: after controller.viewer_timeout_s (1 s, set
# below) its teammates stop counting its view and re-form as a team of two, and they keep clear
# of its last broadcast intent (they cannot tell a landing from a hovering failure).
# `--set faults[0].mode=hold` makes it hover in place instead.
name: uav_failure
description: >-
  uav3 fails at 18 s and lands in place while the worker walks 9 m towards the tower; uav1 and
  uav2 go on alone, re-form and keep him in view.
duration_s: 45.0
seed: 0

world:
  tower:
    position_m: [14.0, 0.0, 0.0]
    height_m: 12.0
    platform_heights_m: [6.0]

human:
  uniform: orange
  path:
    - {t_s: 0.0, position_m: [0.0, 0.0, 0.0]}
    - {t_s: 10.0, position_m: [0.0, 0.0, 0.0]}     # walks 9 m (0.5 m/s)
    - {t_s: 28.0, position_m: [9.0, 0.0, 0.0]}
    - {t_s: 32.0, position_m: [9.0, 0.0, 0.0]}     # turns along the tower's west side
    - {t_s: 38.0, position_m: [10.5, 3.0, 0.0]}
    - {t_s: 45.0, position_m: [10.5, 3.0, 0.0]}

uavs:
  - {id: uav1, start_m: [-4.0, -3.0, 0.2]}
  - {id: uav2, start_m: [-4.0, 3.0, 0.2]}
  - {id: uav3, start_m: [2.0, -5.0, 0.2]}

faults:
  - {kind: uav_failure, uav: uav3, at_s: 18.0, mode: land}

# Teammates silent for 1 s stop counting as viewers (the default keeps them, right for a lost
# link): uav1 and uav2 then re-form as a team of two instead of leaving uav3's bearing empty.
controller:
  viewer_timeout_s: 1.0

# What the method should achieve here (rendered or geometric camera): the worker in some
# camera's view, no contact, the UAVs apart and clear of structures, the fused estimate
# within 0.15 m RMS, and settled within 3 s of his stop (28 s): while he walks the
# standoff error exceeds sim.settle_tol_m (0.5 m), so the formation settles when he stops.
expect:
  visibility_any_min: 0.95
  collisions_max: 0
  min_uav_separation_m_min: 1.0
  min_obstacle_clearance_m_min: 0.75
  # uav3 lands about 1.8 m beside his path and he walks past it (the metric counts every UAV,
  # failed ones included); the flying UAVs stay over 3 m from him.
  min_human_distance_m_min: 1.5
  human_rmse_m_max: 0.15
  settling_time_s_max: 21.0
