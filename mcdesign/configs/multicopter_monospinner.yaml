# The Monospinner of Section 6 as a one-rotor multicopter: the paper vehicle of configs/monospinner_paper.yaml with
# the same noise and controller. `mcdesign analyze configs/multicopter_monospinner.yaml --json` gives the
# Monospinner's hover (60)-(61), A_c (56), LQR gain and saturation probability; `mcdesign sweep` its study.
model: multicopter
vehicle:
  mass: 0.208
  inertia_B:
  - [0.001035, 0.00015227, 0.00012794]
  - [0.00015227, 0.00307081, 3.5e-05]
  - [0.00012794, 3.5e-05, 0.00399558]
  drag_coefficients_B: [6.9966e-05, 6.9721e-05, 6.9769e-05]
  gravity: 9.81
  rotors:
  - {propeller_position_B: [0.18296, -0.033886, 0.0], thrust_direction_B: [0.0, 0.0, 1.0], handedness: left,
     thrust_coefficient: 6.0e-06, torque_to_thrust: 0.016471, propeller_inertia: 8.8208e-06,
     motor_time_constant: 0.075, max_thrust: 2.8267}
control:
  rate_hz: 1000
  lqr_costs: {position: 1.0, roll_pitch: 10.0, input: 1.0, others: 0.0}
noise:
  measurement: [0.005, 0.005, 0.005, 0.005, 0.005, 0.05, 0.05, 0.05, 0.05]
  actuator: 0.2
sweep:
  metrics: [saturation, montecarlo]
montecarlo:
  vehicles: 50
  duration_s: 5.0
