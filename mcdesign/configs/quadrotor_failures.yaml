# An X quadrotor (arms 0.17 m, rotors at 45, 135, 225 and 315 degrees, alternating hands) healthy and with each
# failure set of Mueller and D'Andrea (one; two opposing; two adjacent; three propellers lost), over a
# centre-of-mass offset along x. Per cell: the relaxed hover (spinning about the vertical where rotors failed),
# the linear model with the yaw removed where it spins, PBH, LQR, the any-rotor saturation probability and a
# Monte Carlo. `mcdesign sweep configs/quadrotor_failures.yaml --out DIR`
model: multicopter
vehicle:
  mass: 0.5
  inertia_B: [[2.5e-03, 0.0, 0.0], [0.0, 2.5e-03, 0.0], [0.0, 0.0, 4.5e-03]]
  drag_coefficients_B: [7.0e-05, 7.0e-05, 8.0e-05]
  rotors:
  - {propeller_position_B: [0.120208, 0.120208, 0.0], handedness: left, thrust_coefficient: 6.0e-06,
     torque_to_thrust: 0.016, propeller_inertia: 3.0e-06, motor_time_constant: 0.03, max_thrust: 8.0}
  - {propeller_position_B: [-0.120208, 0.120208, 0.0], handedness: right, thrust_coefficient: 6.0e-06,
     torque_to_thrust: 0.016, propeller_inertia: 3.0e-06, motor_time_constant: 0.03, max_thrust: 8.0}
  - {propeller_position_B: [-0.120208, -0.120208, 0.0], handedness: left, thrust_coefficient: 6.0e-06,
     torque_to_thrust: 0.016, propeller_inertia: 3.0e-06, motor_time_constant: 0.03, max_thrust: 8.0}
  - {propeller_position_B: [0.120208, -0.120208, 0.0], handedness: right, thrust_coefficient: 6.0e-06,
     torque_to_thrust: 0.016, propeller_inertia: 3.0e-06, motor_time_constant: 0.03, max_thrust: 8.0}
  failed_rotors: none
control:
  rate_hz: 500
noise:
  measurement: [0.002, 0.002, 0.002, 0.005, 0.005, 0.02, 0.02, 0.02, 0.05]
  actuator: 0.05
sweep:
  metrics: [saturation, montecarlo]
montecarlo:
  vehicles: 50
  duration_s: 5.0
grid:
  vehicle.failed_rotors: {values: [none, "0", "0,2", "0,1", "0,1,2"]}   # the failed set, a categorical axis
  vehicle.com_offset_B.0: {values: [0.0, 0.01, 0.02, 0.03]}              # m
