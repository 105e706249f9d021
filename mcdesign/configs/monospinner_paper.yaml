# The Monospinner of Section 6 (paper_vehicle of data/monospinner.yaml: eq. (55) inside its print rounding
# plus the calibrated unprinted parameters). `mcdesign analyze configs/monospinner_paper.yaml --json`; `mcdesign sweep
# configs/monospinner_paper.yaml --out DIR`: its saturation probability and Monte Carlo (results.nc without dims)
model: monospinner
vehicle:
  mass: 0.208
  inertia_B:
  - [0.001035, 0.00015227, 0.00012794]
  - [0.00015227, 0.00307081, 3.5e-05]
  - [0.00012794, 3.5e-05, 0.00399558]
  propeller_position_B: [0.18296, -0.033886, 0.0]
  thrust_direction_B: [0.0, 0.0, 1.0]
  torque_to_thrust: 0.016471
  drag_coefficients_B: [6.9966e-05, 6.9721e-05, 6.9769e-05]
  propeller_inertia: 8.8208e-06
  thrust_coefficient: 6.0e-06
  motor_time_constant: 0.075
  gravity: 9.81
  max_thrust: 2.8267
control:
  rate_hz: 1000
  lqr_costs: {position: 1.0, roll_pitch: 10.0, input: 1.0, others: 0.0}
noise:
  measurement: [0.005, 0.005, 0.005, 0.005, 0.005, 0.05, 0.05, 0.05, 0.05]
  actuator: 0.2
sweep:
  metrics: [saturation, montecarlo]   # `mcdesign sweep`: the closed form and the Monte Carlo of this one design
