# docs/sensitivity.md: failure fraction against the axis error of the inertia (inertia_model: rotated, the nominal principal
# moments turned by exactly inertia_axes_deg about a random axis), on the paper's chosen design (electronics at design.chosen of
# configs/fig7_montecarlo.yaml, a 1-cell design block). CPU-sized: 100 vehicles x 10 s per cell
# (7 cells). The GPU-sized version: configs/sensitivity_axes_full.yaml.
model: monospinner
grid:
  montecarlo.perturbation.inertia_axes_deg: {values: [0.0, 1.0, 2.0, 5.0, 10.0, 30.0, 90.0]}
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
  x: [-0.32, -0.32]
  y: [-0.03, -0.03]
  resolution: 0.04
  chosen: [-0.32, -0.03]
sweep:
  metrics: [montecarlo]
  chunk_size: 4096
  seed: 0
  precision: float64
montecarlo:
  vehicles: 100
  duration_s: 10.0
  substeps: 1
  failure_distance: 5.0
  scenario: hover
  perturbation: {inertia: 0.0, inertia_axes_deg: 0.0, mass: 0.05, drag: 0.2, inertia_model: rotated}
  chunk_cells: 16
  precision: float32
  implementation: engine
