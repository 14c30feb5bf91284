# Vertical tracking at height: the worker starts at the tower foot, climbs the outside of the
# face to 8 m, works there, and climbs back down to 4 m. No walking at all.
name: climb_only
description: >-
  The worker climbs the outside of a tower face from the ground to 8 m (0.33 m/s), works at 8 m
  for 5 s, then climbs down to 4 m; the UAVs must track him vertically and keep clear of the tower.
duration_s: 46.0
seed: 0

world:
  # No walkway: the face is climbable from the ground to the top.
  tower:
    position_m: [10.0, 0.0, 0.0]
    height_m: 12.0
    base_half_width_m: 1.5
    top_half_width_m: 0.5
    platform_heights_m: []

human:
  uniform: orange
  # Feet 0.45 m in front of the west face: x = 10 - hw(z) - 0.45 with hw(z) = 1.5 - z / 12.
  path:
    - {t_s: 0.0, position_m: [8.05, 0.0, 0.0]}
    - {t_s: 10.0, position_m: [8.05, 0.0, 0.0]}    # starts climbing (2 m every 6 s)
    - {t_s: 16.0, position_m: [8.217, 0.0, 2.0]}
    - {t_s: 22.0, position_m: [8.383, 0.0, 4.0]}
    - {t_s: 28.0, position_m: [8.55, 0.0, 6.0]}
    - {t_s: 34.0, position_m: [8.717, 0.0, 8.0]}   # at 8 m: works
    - {t_s: 39.0, position_m: [8.717, 0.0, 8.0]}   # climbs down (0.57 m/s)
    - {t_s: 42.5, position_m: [8.55, 0.0, 6.0]}
    - {t_s: 46.0, position_m: [8.383, 0.0, 4.0]}

uavs:
  - {id: uav1, start_m: [3.0, -3.0, 0.2]}
  - {id: uav2, start_m: [3.0, 3.0, 0.2]}
  - {id: uav3, start_m: [6.0, -5.0, 0.2]}

# What the method should achieve here (rendered or geometric camera): the worker in some
# camera's view, no contact, the UAVs apart and clear of the tower, the fused estimate within
# 0.3 m RMS (the silhouette against the tower biases the blob centroid more than on open
# ground), and settled within 6 s of his first move (the paper's claim): climbing at 0.33 m/s
# keeps the standoff error inside sim.settle_tol_m.
expect:
  visibility_any_min: 0.98
  collisions_max: 0
  min_uav_separation_m_min: 1.0
  min_obstacle_clearance_m_min: 0.75
  min_human_distance_m_min: 2.0
  human_rmse_m_max: 0.3
  settling_time_s_max: 6.0
