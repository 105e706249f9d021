# Smoke grid for the Monte Carlo tests: 3 x 3 cells around the chosen design, 6 vehicles, 1.5 s, a tight
# failure distance so that the counts are non-trivial.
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
  x: [-0.36, -0.28]
  y: [-0.07, 0.01]
  resolution: 0.04
  chosen: [-0.32, -0.03]
sweep:
  metrics: [saturation, montecarlo]
  chunk_size: 16
  seed: 7
  precision: float64
  hover_continuation: false
montecarlo:
  vehicles: 6
  duration_s: 1.5
  failure_distance: 0.05
  scenario: hover
  perturbation: {inertia: 0.1, mass: 0.1, drag: 0.3}
  chunk_cells: 4
  precision: float64
  record_every: 50
  # the engine: the stored regression numbers (tests/monospinner/data/premove_smoke_mc.nc) are its draws
  implementation: engine
