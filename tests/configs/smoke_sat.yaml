# Smoke grid for the multi-process sweep test: 5 x 5 cells, saturation only, 5-cell chunks.
model: monospinner
vehicle:
  components:
    points:
      motor:
        position: [0.0, 0.0, 0.0]
        mass: 0.04
      hub:
        position: [-0.15, 0.0, 0.0]
        mass: 0.0
      battery:
        position: [-0.225, 0.12990381, 0.0]
        mass: 0.06
      electronics:
        position: [-0.32, -0.03, 0.0]
        mass: 0.045
    rods:
    - [hub, motor]
    - [hub, battery]
    - [hub, electronics]
    rod_density: 0.06
    propeller_at: motor
    thrust_direction: [0.0, 0.0, 1.0]
  thrust_coefficient: 6.0e-06
  torque_to_thrust: 0.016471
  propeller_inertia: 8.8208e-06
  motor_time_constant: 0.075
  gravity: 9.81
  max_thrust: 2.8267
  drag_coefficients_B: [7.0e-05, 7.0e-05, 7.0e-05]
control:
  rate_hz: 1000
  lqr_costs: {position: 1.0, roll_pitch: 10.0, input: 1.0, others: 0.0}
noise:
  measurement: [0.005, 0.005, 0.005, 0.005, 0.005, 0.05, 0.05, 0.05, 0.05]
  actuator: 0.2
design:
  vary: electronics
  x: [-0.4, -0.24]
  y: [-0.11, 0.05]
  resolution: 0.04
  chosen: [-0.32, -0.03]
sweep:
  metrics: [saturation]
  chunk_size: 5
  seed: 3
  precision: float64
  hover_continuation: true
