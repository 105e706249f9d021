# The X quadrotor of configs/quadrotor_failures.yaml hovering healthy; rotor 0 stops at t = 1 s and the controller
# switches to the relaxed-hover design of the three remaining rotors (spinning about the vertical) after a
# detection delay, a categorical grid axis. The attitude and position LQR weights are raised from the defaults:
# with roll_pitch 10 the spin-up saturates the thrusts and the vehicle tumbles even without noise.
# `mcdesign sweep configs/quadrotor_failure_in_flight.yaml --out DIR`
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
  failed_rotors: "0"            # the rotors that fail at montecarlo.failure.at_s
control:
  rate_hz: 500
  lqr_costs: {position: 10.0, roll_pitch: 100.0}
noise:
  measurement: [0.002, 0.002, 0.002, 0.005, 0.005, 0.02, 0.02, 0.02, 0.05]
  actuator: 0.05
sweep:
  metrics: [saturation, montecarlo]   # saturation: of the failed set's relaxed hover
montecarlo:
  vehicles: 50
  duration_s: 8.0
  failure: {at_s: 1.0, detection_delay_s: 0.05}   # s
grid:
  montecarlo.failure.detection_delay_s: {values: [0.0, 0.02, 0.05, 0.1]}   # s
