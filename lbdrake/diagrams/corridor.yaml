# Seed 000 §4.1: a closed rectangular annular corridor with three cubic obstacles and a moving
# obstacle, in three variants (models/corridor_*.sdf): rich line and surface features, sparse
# features, and a stretch where line and surface features are missing. The rover laps the
# corridor on ground truth (ekf_passive) while the EKF localizes it with lidar scan matching and
# a consumer-grade IMU (seed 000's WHEELTEC N300 class); compare matchers with
#   lbdrake eval-localization diagrams/corridor.yaml --scenario corridor_sparse --matchers ndt,icp

corridor_rich: &corridor
  world: package://lbdrake/corridor_rich.sdf
  seed: 21
  localization: ekf_passive
  ego:
    path: [[-13.5, -8.5], [13.5, -8.5], [13.5, 8.5], [-13.5, 8.5], [-13.5, -7.0]]
    start_s_m: 0.6
    cruise_speed_mps: 1.5
    lidars: [{name: top_lidar, preset: Helios-16}]
    imu: {grade: consumer, rate_hz: 200}
  agents:
    - name: moving_obstacle
      model: package://lbdrake/moving_obstacle.sdf
      path: [[12.0, 9.2], [-4.0, 9.2]]
      start_s_m: 0.3
      speed_mps: 0.8
  scan_matcher: {method: ndt}
  simulation: {duration_s: 80.0}

corridor_sparse:
  <<: *corridor
  world: package://lbdrake/corridor_sparse.sdf

corridor_missing:
  <<: *corridor
  world: package://lbdrake/corridor_missing.sdf
