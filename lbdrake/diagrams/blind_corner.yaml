# Blind-corner braking after seed 003 (Technologies 2026, 14, 338), tables 1, 2 and 8.
#
# World: models/blind_corner.sdf. Origin where the rover's path meets the blind-corner line;
# the rover drives +x along y = 0, 0.75 m from the inside-corner wall; the RC car comes down
# the hidden arm of the cross road (-y) at x = 1.75 m. Paths start at the blind corner, so
# start_s_m is minus the distance of the vehicle's front from it (seed 003 table 2).
#
# Policies: onboard (the rover's lidar + stereo camera), onboard_cautious (+ occlusion-aware
# caution at the hidden approach), connected (+ the pole camera's tracks over the V2I link),
# connected_cautious (connected, with caution whenever the V2I data is stale or missing).
# perception_source: sensors (default here) — every obstacle comes from a simulated sensor:
# lidar + stereo detection on the rover, OpenCV detection + homography + MLR + tracking on the
# pole camera's rendered images. oracle is ground truth filtered by what those sensors could see
# (line of sight, range, the lidar's beams): a labelled reference, not the realistic stack.
# localization: ekf — the controller drives on the EKF estimate (IMU + lidar scan matching
# against the prior map, seed 003 §2.3); ground truth only enters the metrics.

# What every scenario here shares (merged into each with '<<: *junction').
junction: &junction
  policy: onboard
  perception_source: sensors
  localization: ekf
  seed: 0
  # The cross road's near lane, from where it meets the rover's path out into the hidden arm:
  # the rover's map knows it, so caution can ask how much of it the rover sees.
  occlusion_approaches:
    - name: cross_road
      lane: [[1.75, 0.0], [1.75, 12.0]]

# Condition 1: robot 1.0 m / RC car 4.5 m from the blind corner (both vehicles far).
condition_1:
  <<: *junction
  seed: 1
  ego:
    start_s_m: -1.0
    cruise_speed_mps: 1.2
  agents:
    - name: rc_car
      start_s_m: -4.5
      speed_mps: 2.975

# Condition 2: robot 1.0 m / RC car 3.0 m (RC car near the corner).
condition_2:
  <<: *junction
  seed: 2
  ego:
    start_s_m: -1.0
    cruise_speed_mps: 1.2
  agents:
    - name: rc_car
      start_s_m: -3.0
      speed_mps: 2.975

# Condition 3: robot 0.5 m / RC car 4.5 m (robot near the corner): seed 003 collides 10/10.
condition_3:
  <<: *junction
  seed: 3
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
  agents:
    - name: rc_car
      start_s_m: -4.5
      speed_mps: 2.975

# Seed 003 §2.1.2 in line of sight and table 8 case 9: the RC car with its foam block at rest
# across the rover's path, 3.2 m ahead, on a wet floor (mu 0.5); the rover's lidar sees it.
foam_block_wet:
  <<: *junction
  friction_mu: 0.5
  seed: 4
  ego:
    start_s_m: -3.0
    cruise_speed_mps: 1.2
  agents:
    - name: rc_car
      path: [[0.3, 1.0], [0.3, -12.0]]
      start_s_m: 1.225
      speed_mps: 0.0
      foam_block: true

# A parked car as an extra occluder (seed 003 figure 3 places a small car this way): it stands
# in the hidden arm along the inside corner, and the RC car passes beside it at x = 2.4 m.
parked_car_occluder:
  <<: *junction
  seed: 5
  ego:
    start_s_m: -0.5
  agents:
    - name: rc_car
      path: [[2.4, 0.75], [2.4, -12.0]]
      start_s_m: -4.5
  static_objects:
    - name: parked_car
      model: package://lbdrake/parked_car.sdf
      pose: [0.95, 3.3, 90.0]
