# Section 5 design study: the simplified mechanical model of 5.1 (data/monospinner.yaml, design_study:
# inferred frame, component masses, rods) with the electronics position gridded over the design frame.
# The CPU-sized default (the README's first command): both metrics on a coarse 0.04 m grid, 24 perturbed vehicles
# per cell for 10 s. About a minute on 2 CPU cores, 20-30 s once the compilation cache holds its programs.
# configs/fig6_saturation.yaml and configs/fig7_montecarlo.yaml are the paper-resolution versions.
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
  x: [-0.44, -0.08]
  y: [-0.24, 0.16]
  resolution: 0.04
  chosen: [-0.32, -0.03]
sweep:
  metrics: [saturation, montecarlo]
  chunk_size: 4096
  seed: 0
  precision: float64
montecarlo:
  vehicles: 24
  duration_s: 10.0
  substeps: 1
  failure_distance: 5.0
  scenario: hover
  perturbation: {inertia: 0.03, inertia_axes_deg: 0.0, mass: 0.05, drag: 0.2}
  chunk_cells: 80  # the 73 hover cells in one chunk of 1752 lanes: the Monte Carlo stage 10.0-10.7 s warm vs 13.8-14.2 s in chunks of 25 (2 cores)
  precision: float32
