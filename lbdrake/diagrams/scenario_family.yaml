# The scenario family (lbdrake/evaluation/family.py writes this file; a test keeps them equal).
# Run one case: lbdrake run diagrams/scenario_family.yaml --scenario NAME
# Run all and check them against physics: lbdrake reproduce family
seed003_onboard:
  world: junction
  junction: {kind: T, hidden_side: left, setback_m: 0.75}
  policy: onboard
  perception_source: sensors
  localization: ekf
  seed: 1000
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -4.454
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
seed003_onboard_cautious:
  world: junction
  junction: {kind: T, hidden_side: left, setback_m: 0.75}
  policy: onboard_cautious
  perception_source: sensors
  localization: ekf
  seed: 1001
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -4.454
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
seed003_connected:
  world: junction
  junction: {kind: T, hidden_side: left, setback_m: 0.75}
  policy: connected
  perception_source: sensors
  localization: ekf
  seed: 1002
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -4.454
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
seed003_connected_cautious:
  world: junction
  junction: {kind: T, hidden_side: left, setback_m: 0.75}
  policy: connected_cautious
  perception_source: sensors
  localization: ekf
  seed: 1003
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -4.454
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
right_arm_onboard:
  world: junction
  junction: {kind: T, hidden_side: right, setback_m: 0.75}
  policy: onboard
  perception_source: sensors
  localization: ekf
  seed: 1004
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -4.454
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
right_arm_connected_cautious:
  world: junction
  junction: {kind: T, hidden_side: right, setback_m: 0.75}
  policy: connected_cautious
  perception_source: sensors
  localization: ekf
  seed: 1005
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -4.454
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
l_junction_connected:
  world: junction
  junction: {kind: L, hidden_side: left, setback_m: 0.75}
  policy: connected
  perception_source: sensors
  localization: ekf
  seed: 1006
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -4.454
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
l_junction_onboard_cautious:
  world: junction
  junction: {kind: L, hidden_side: left, setback_m: 0.75}
  policy: onboard_cautious
  perception_source: sensors
  localization: ekf
  seed: 1007
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -4.454
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
x_junction_connected:
  world: junction
  junction:
    kind: X
    hidden_side: left
    setback_m: 0.75
    far_wall: false
    occluded_corners: &id001 [inside, outside, far_inside, far_outside]
    approach_arms: [hidden, opposite]
  policy: connected
  perception_source: sensors
  localization: ekf
  seed: 1008
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -4.454
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
x_junction_connected_cautious:
  world: junction
  junction:
    kind: X
    hidden_side: left
    setback_m: 0.75
    far_wall: false
    occluded_corners: *id001
    approach_arms: [hidden, opposite]
  policy: connected_cautious
  perception_source: sensors
  localization: ekf
  seed: 1009
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -4.454
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
setback_0p5_onboard:
  world: junction
  junction: {kind: T, hidden_side: left, setback_m: 0.5}
  policy: onboard
  perception_source: sensors
  localization: ekf
  seed: 1010
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -4.704
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
setback_0p5_connected:
  world: junction
  junction: {kind: T, hidden_side: left, setback_m: 0.5}
  policy: connected
  perception_source: sensors
  localization: ekf
  seed: 1011
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -4.704
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
setback_2p0_onboard:
  world: junction
  junction: {kind: T, hidden_side: left, setback_m: 2.0}
  policy: onboard
  perception_source: sensors
  localization: ekf
  seed: 1012
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -3.204
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
setback_2p0_connected:
  world: junction
  junction: {kind: T, hidden_side: left, setback_m: 2.0}
  policy: connected
  perception_source: sensors
  localization: ekf
  seed: 1013
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -3.204
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
pandar40_onboard:
  world: junction
  junction: {kind: T, hidden_side: left, setback_m: 0.75}
  policy: onboard
  perception_source: sensors
  localization: ekf
  seed: 1014
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: Pandar40}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -4.454
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
pandar40_connected:
  world: junction
  junction: {kind: T, hidden_side: left, setback_m: 0.75}
  policy: connected
  perception_source: sensors
  localization: ekf
  seed: 1015
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: Pandar40}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -4.454
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
livox_hap_onboard:
  world: junction
  junction: {kind: T, hidden_side: left, setback_m: 0.75}
  policy: onboard
  perception_source: sensors
  localization: ekf
  seed: 1016
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: Livox-HAP}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -4.454
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
livox_hap_connected_cautious:
  world: junction
  junction: {kind: T, hidden_side: left, setback_m: 0.75}
  policy: connected_cautious
  perception_source: sensors
  localization: ekf
  seed: 1017
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: Livox-HAP}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -4.454
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
foam_block_onboard:
  world: junction
  junction: {kind: T, hidden_side: left, setback_m: 0.75}
  policy: onboard
  perception_source: sensors
  localization: ekf
  seed: 1018
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car_foam
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -4.454
    foam_block: true
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
foam_block_connected:
  world: junction
  junction: {kind: T, hidden_side: left, setback_m: 0.75}
  policy: connected
  perception_source: sensors
  localization: ekf
  seed: 1019
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car_foam
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -4.454
    foam_block: true
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
pedestrian_onboard:
  world: junction
  junction: {kind: T, hidden_side: left, setback_m: 0.75}
  policy: onboard
  perception_source: sensors
  localization: ekf
  seed: 1020
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: pedestrian
    model: package://lbdrake/pedestrian.sdf
    arm: hidden
    speed_mps: 1.4
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 1.5, max_decel_mps2: 2.0}
    start_s_m: -1.655
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
pedestrian_connected:
  world: junction
  junction: {kind: T, hidden_side: left, setback_m: 0.75}
  policy: connected
  perception_source: sensors
  localization: ekf
  seed: 1021
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: pedestrian
    model: package://lbdrake/pedestrian.sdf
    arm: hidden
    speed_mps: 1.4
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 1.5, max_decel_mps2: 2.0}
    start_s_m: -1.655
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
small_car_onboard:
  world: junction
  junction: {kind: T, hidden_side: left, setback_m: 0.75}
  policy: onboard
  perception_source: sensors
  localization: ekf
  seed: 1022
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: small_car
    model: package://lbdrake/small_car.sdf
    arm: hidden
    speed_mps: 4.0
    dynamics: {wheelbase_m: 2.3, cg_to_front_axle_m: 1.15, max_accel_mps2: 2.5, max_decel_mps2: 6.0, dead_time_s: 0.3,
      lag_time_constant_s: 0.1}
    start_s_m: -4.8
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
small_car_connected_cautious:
  world: junction
  junction: {kind: T, hidden_side: left, setback_m: 0.75}
  policy: connected_cautious
  perception_source: sensors
  localization: ekf
  seed: 1023
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: small_car
    model: package://lbdrake/small_car.sdf
    arm: hidden
    speed_mps: 4.0
    dynamics: {wheelbase_m: 2.3, cg_to_front_axle_m: 1.15, max_accel_mps2: 2.5, max_decel_mps2: 6.0, dead_time_s: 0.3,
      lag_time_constant_s: 0.1}
    start_s_m: -4.8
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
two_agents_connected:
  world: junction
  junction:
    kind: T
    hidden_side: left
    setback_m: 0.75
    approach_arms: [hidden, opposite]
  policy: connected
  perception_source: sensors
  localization: ekf
  seed: 1024
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car_1
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -4.454
  - name: pedestrian_2
    model: package://lbdrake/pedestrian.sdf
    speed_mps: 1.4
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 1.5, max_decel_mps2: 2.0}
    path:
    - [4.25, -5.25]
    - [4.25, 12.0]
    start_s_m: -2.172
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
two_agents_connected_cautious:
  world: junction
  junction:
    kind: T
    hidden_side: left
    setback_m: 0.75
    approach_arms: [hidden, opposite]
  policy: connected_cautious
  perception_source: sensors
  localization: ekf
  seed: 1025
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car_1
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -4.454
  - name: pedestrian_2
    model: package://lbdrake/pedestrian.sdf
    speed_mps: 1.4
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 1.5, max_decel_mps2: 2.0}
    path:
    - [4.25, -5.25]
    - [4.25, 12.0]
    start_s_m: -2.172
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
three_agents_connected:
  world: junction
  junction:
    kind: T
    hidden_side: left
    setback_m: 0.75
    approach_arms: [hidden, opposite]
  policy: connected
  perception_source: sensors
  localization: ekf
  seed: 1026
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car_1
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -4.454
  - name: pedestrian_2
    model: package://lbdrake/pedestrian.sdf
    speed_mps: 1.4
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 1.5, max_decel_mps2: 2.0}
    path:
    - [4.25, -5.25]
    - [4.25, 12.0]
    start_s_m: -2.172
  - name: rc_car_3
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -13.379
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
rover_2p0_onboard:
  world: junction
  junction: {kind: T, hidden_side: left, setback_m: 0.75}
  policy: onboard
  perception_source: sensors
  localization: ekf
  seed: 1027
  ego:
    start_s_m: -3.0
    cruise_speed_mps: 2.0
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -5.644
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
rover_2p0_connected:
  world: junction
  junction: {kind: T, hidden_side: left, setback_m: 0.75}
  policy: connected
  perception_source: sensors
  localization: ekf
  seed: 1028
  ego:
    start_s_m: -3.0
    cruise_speed_mps: 2.0
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -5.644
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
rover_3p0_connected:
  world: junction
  junction: {kind: T, hidden_side: left, setback_m: 0.75}
  policy: connected
  perception_source: sensors
  localization: ekf
  seed: 1029
  ego:
    start_s_m: -5.0
    cruise_speed_mps: 3.0
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -5.124
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
rover_3p0_connected_cautious:
  world: junction
  junction: {kind: T, hidden_side: left, setback_m: 0.75}
  policy: connected_cautious
  perception_source: sensors
  localization: ekf
  seed: 1030
  ego:
    start_s_m: -5.0
    cruise_speed_mps: 3.0
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -5.124
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
parked_car_onboard_cautious:
  world: junction
  junction:
    kind: T
    hidden_side: left
    setback_m: 0.75
    parked_cars:
    - [0.95, 3.3, 90.0]
    lane_offset_m: 2.4
  policy: onboard_cautious
  perception_source: sensors
  localization: ekf
  seed: 1031
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -6.066
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
parked_car_connected:
  world: junction
  junction:
    kind: T
    hidden_side: left
    setback_m: 0.75
    parked_cars:
    - [0.95, 3.3, 90.0]
    lane_offset_m: 2.4
  policy: connected
  perception_source: sensors
  localization: ekf
  seed: 1032
  ego:
    start_s_m: -0.5
    cruise_speed_mps: 1.2
    lidars:
    - {preset: VLP-16}
  agents:
  - name: rc_car
    model: package://lbdrake/rc_car.sdf
    arm: hidden
    speed_mps: 2.975
    dynamics: {wheelbase_m: 0.3, cg_to_front_axle_m: 0.15, max_accel_mps2: 4.0, max_decel_mps2: 4.0, dead_time_s: 0.02,
      lag_time_constant_s: 0.05}
    start_s_m: -6.066
  simulation: {duration_s: 10.0, end_when_junction_cleared: true}
