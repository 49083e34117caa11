# Localization in an underground car park (seeds 000 and 002): the rover comes from outside,
# where GNSS works, through the entrance at x = 0 into the car park (GNSS outage), drives down
# the aisle, turns and comes back. World: models/parking_garage.sdf.
#
# garage_drive: the rover drives on its EKF estimate (IMU + NDT against the prior map, GNSS
# outside). The garage_ins_* pair replays one and the same drive (ekf_passive: the rover follows
# ground truth) for seed 002 table 4: INS/GNSS against INS/GNSS/NDT through the outage.

garage_drive:
  world: package://lbdrake/parking_garage.sdf
  seed: 11
  localization: ekf
  agents: []
  ego:
    path: [[-22.0, -2.0], [34.0, -2.0], [36.5, -1.0], [36.5, 1.0], [34.0, 2.0], [4.0, 2.0]]
    start_s_m: 0.6
    cruise_speed_mps: 2.0
    imu: {grade: tactical, rate_hz: 200}
  gnss:
    enabled: true
    rate_hz: 5
    sigma_horizontal_m: 0.3
    sigma_vertical_m: 0.5
    zones:
      - {name: car_park, box: [0.0, -12.0, 40.0, 12.0], mode: outage}
      - {name: between_buildings, box: [-25.0, -8.0, -5.0, 8.0], mode: multipath, bias_m: [0.8, -0.5, 0.3], sigma_scale: 3.0}
  scan_matcher: {method: ndt_icp}
  simulation: {duration_s: 60.0}

garage_ins_gnss_ndt:
  world: package://lbdrake/parking_garage.sdf
  seed: 12
  localization: ekf_passive
  agents: []
  ego:
    path: [[-22.0, -2.0], [34.0, -2.0], [36.5, -1.0], [36.5, 1.0], [34.0, 2.0], [4.0, 2.0]]
    start_s_m: 0.6
    cruise_speed_mps: 2.0
    imu: {grade: tactical, rate_hz: 200}
  gnss:
    enabled: true
    zones:
      - {name: car_park, box: [0.0, -12.0, 40.0, 12.0], mode: outage}
      - {name: between_buildings, box: [-25.0, -8.0, -5.0, 8.0], mode: multipath, bias_m: [0.8, -0.5, 0.3], sigma_scale: 3.0}
  scan_matcher: {method: ndt_icp}
  simulation: {duration_s: 60.0}

garage_ins_gnss:
  world: package://lbdrake/parking_garage.sdf
  seed: 12
  localization: ekf_passive
  agents: []
  ego:
    path: [[-22.0, -2.0], [34.0, -2.0], [36.5, -1.0], [36.5, 1.0], [34.0, 2.0], [4.0, 2.0]]
    start_s_m: 0.6
    cruise_speed_mps: 2.0
    imu: {grade: tactical, rate_hz: 200}
  gnss:
    enabled: true
    zones:
      - {name: car_park, box: [0.0, -12.0, 40.0, 12.0], mode: outage}
      - {name: between_buildings, box: [-25.0, -8.0, -5.0, 8.0], mode: multipath, bias_m: [0.8, -0.5, 0.3], sigma_scale: 3.0}
  ekf: {use_scan_matching: false}
  simulation: {duration_s: 60.0}
