# Seed 003 table 8: the connected system's braking tests (static, slow and fast objects, low
# light, wet floor; rover 2.0-2.5 m/s), in the blind-corner world (models/blind_corner.sdf).
#
# The paper gives each case's scenario name, rover speed and results, not its geometry: the
# placements here are ours. The rover starts 3 m before the blind corner on its usual path
# (+x along y = 0); the object is the RC car, at rest on or beside that path at x = 2.2-2.5 m,
# or crossing it at x = 2.5 m down the hidden arm (+y to -y), timed to meet the rover.
# Run all ten cases, ten trials each, with `lbdrake reproduce seed003 --only table8`.

case: &case
  policy: connected
  perception_source: sensors
  localization: ekf
  seed: 800
  ego:
    start_s_m: -3.0
    cruise_speed_mps: 2.0
  simulation:
    duration_s: 6.0
  occlusion_approaches:
    - name: cross_road
      lane: [[1.75, 0.0], [1.75, 12.0]]

# 1: static object in front (the RC car at rest across the path).
case_1_static_front:
  <<: *case
  ego: {start_s_m: -3.0, cruise_speed_mps: 2.0}
  agents:
    - {name: rc_car, path: [[2.5, 1.0], [2.5, -12.0]], start_s_m: 1.225, speed_mps: 0.0}

# 2: static object at the side (parked along the path, its inner edge 0.25 m off the centre line).
case_2_static_side:
  <<: *case
  ego: {start_s_m: -3.0, cruise_speed_mps: 2.5}
  agents:
    - {name: rc_car, path: [[1.0, 0.35], [12.0, 0.35]], start_s_m: 1.725, speed_mps: 0.0}

# 3, 4, 6, 7, 10: slowly moving objects crossing at constant speed.
case_3_slow_crossing:
  <<: *case
  ego: {start_s_m: -3.0, cruise_speed_mps: 2.3}
  agents:
    - {name: rc_car, path: [[2.5, 0.75], [2.5, -12.0]], start_s_m: -2.0, speed_mps: 1.0}

case_4_slow_crossing:
  <<: *case
  ego: {start_s_m: -3.0, cruise_speed_mps: 2.0}
  agents:
    - {name: rc_car, path: [[2.5, 0.75], [2.5, -12.0]], start_s_m: -1.5, speed_mps: 0.8}

# 5: static object in low light (the pole camera's image at 35 % brightness).
case_5_static_low_light:
  <<: *case
  ego: {start_s_m: -3.0, cruise_speed_mps: 2.1}
  infrastructure_camera: {brightness: 0.35}
  agents:
    - {name: rc_car, path: [[2.2, 1.0], [2.2, -12.0]], start_s_m: 1.225, speed_mps: 0.0}

case_6_slow_crossing:
  <<: *case
  ego: {start_s_m: -3.0, cruise_speed_mps: 2.2}
  agents:
    - {name: rc_car, path: [[2.5, 0.75], [2.5, -12.0]], start_s_m: -2.5, speed_mps: 1.2}

case_7_slow_crossing:
  <<: *case
  ego: {start_s_m: -3.0, cruise_speed_mps: 2.3}
  agents:
    - {name: rc_car, path: [[2.5, 0.75], [2.5, -12.0]], start_s_m: -1.8, speed_mps: 1.0}

# 8: fast moving object (the RC car at the seed's 2.975 m/s) crossing.
case_8_fast_crossing:
  <<: *case
  ego: {start_s_m: -3.0, cruise_speed_mps: 2.1}
  agents:
    - {name: rc_car, path: [[2.5, 0.75], [2.5, -12.0]], start_s_m: -4.5, speed_mps: 2.975}

# 9: static object in front on a wet floor (mu 0.5).
case_9_wet_static_front:
  <<: *case
  friction_mu: 0.5
  ego: {start_s_m: -3.0, cruise_speed_mps: 2.2}
  agents:
    - {name: rc_car, path: [[2.5, 1.0], [2.5, -12.0]], start_s_m: 1.225, speed_mps: 0.0}

case_10_slow_crossing:
  <<: *case
  ego: {start_s_m: -3.0, cruise_speed_mps: 2.3}
  agents:
    - {name: rc_car, path: [[2.5, 0.75], [2.5, -12.0]], start_s_m: -2.2, speed_mps: 1.1}
