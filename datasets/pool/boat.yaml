# berth default boat: the thesis's ZHM T088 (Table 2; drag from its identification).
# drag: D1..D5 of D = [[D1|u|,0,0],[0,D2|v|,D3|v|],[0,D4|r|,D5|r|]] in the thesis's cg_ned frame.
# motor: throttle -> thrust; no thrust below dead_zone; right motor weaker below low_throttle; thrust ~ (V/V0)^2.
name: ZHM T088 (thesis boat)
mass: 2.2
izz: 0.0978
length: 0.48
beam: 0.26
draft: 0.065
thruster_separation: 0.165
drag: [4.17, 15.0, 1.0, -0.5, 0.12]
cg_offset: [-0.03, 0.0, -0.02]
motor: {max_thrust: 1.5, dead_zone: 0.25, left_gain: 1.0, right_gain: 0.92, right_gain_low: 0.75,
  low_throttle: 0.5, nominal_voltage: 8.4, sag_v_per_min: 0.04, reverse_fraction: 0.6}
T_base_cam:
  translation: [0.2, 0.0, 0.1]
  rotation_xyzw: [-0.5, 0.5, -0.5, 0.5]
T_base_imu:
  translation: [0.0, 0.0, 0.0]
  rotation_xyzw: [0.0, 0.0, 0.0, 1.0]
imu: {gyro_noise_density: 0.005, accel_noise_density: 0.05, gyro_random_walk: 0.0001,
  accel_random_walk: 0.001}
# overhead drone video (berth groundtruth): colour markers on the deck, base_link x, y (m);
# the values `berth sim --overhead` paints (a 3 cm pink dot, a green stripe across the bow).
overhead_markers:
  stern: {colour: pink, position: [-0.18, 0.0], radius: 0.03}
  bow: {colour: green, position: [0.15, 0.0], size: [0.036, 0.208]}
