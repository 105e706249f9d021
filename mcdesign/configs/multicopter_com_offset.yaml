# A healthy X quadrotor with its centre of mass moved off the geometric centre (up to 6 cm along x and y): the
# least-squares relaxed hover (a slow spin where the drag torque of the spin relieves the yaw balance), the thrust
# margins, the any-rotor saturation probability and a Monte Carlo, over the offset.
# `mcdesign sweep configs/multicopter_com_offset.yaml --out DIR`
model: multicopter
vehicle:
  mass: 0.5
  inertia_B: [[2.5e-03, 0.0, 0.0], [0.0, 2.5e-03, 0.0], [0.0, 0.0, 4.5e-03]]
  drag_coefficients_B: [7.0e-05, 7.0e-05, 8.0e-05]
  rotors:
  - {propeller_position_B: [0.120208, 0.120208, 0.0], handedness: left, thrust_coefficient: 6.0e-06,
     torque_to_thrust: 0.016, propeller_inertia: 3.0e-06, motor_time_constant: 0.03, max_thrust: 4.0}
  - {propeller_position_B: [-0.120208, 0.120208, 0.0], handedness: right, thrust_coefficient: 6.0e-06,
     torque_to_thrust: 0.016, propeller_inertia: 3.0e-06, motor_time_constant: 0.03, max_thrust: 4.0}
  - {propeller_position_B: [-0.120208, -0.120208, 0.0], handedness: left, thrust_coefficient: 6.0e-06,
     torque_to_thrust: 0.016, propeller_inertia: 3.0e-06, motor_time_constant: 0.03, max_thrust: 4.0}
  - {propeller_position_B: [0.120208, -0.120208, 0.0], handedness: right, thrust_coefficient: 6.0e-06,
     torque_to_thrust: 0.016, propeller_inertia: 3.0e-06, motor_time_constant: 0.03, max_thrust: 4.0}
control:
  rate_hz: 500
noise:
  measurement: [0.002, 0.002, 0.002, 0.005, 0.005, 0.02, 0.02, 0.02, 0.05]
  actuator: 0.2
sweep:
  metrics: [saturation, montecarlo]
montecarlo:
  vehicles: 50
  duration_s: 5.0
grid:
  vehicle.com_offset_B.0: {values: [0.0, 0.03, 0.06]}   # m
  vehicle.com_offset_B.1: {values: [0.0, 0.03, 0.06]}   # m
