# Issue 8: gradient-based optimization of the electronics position (the paper's 2-D design space of Fig. 6)
# on the closed-form saturation probability, with Adam from 8 starts (one vmap). The heatmap is a Fig. 6 map
# at 0.005 m (5,913 cells) computed by the sweep's per-cell function; its best cell is the grid-search baseline.
# `mcdesign optimize configs/optimize_2d.yaml --out runs/opt2d`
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
  resolution: 0.005
  chosen: [-0.32, -0.03]
optimize:
  variables:
  - {name: electronics_x, kind: position, point: electronics, axis: x, bounds: [-0.44, -0.08]}
  - {name: electronics_y, kind: position, point: electronics, axis: y, bounds: [-0.24, 0.16]}
  objective: saturation
  hover_margin: 0.9          # hover thrust at most 90 % of max_thrust (quadratic penalty beyond)
  penalty: 100.0
  learning_rate: 0.03        # in normalized box units, cosine-decayed to 5 %
  iterations: 60
  starts: 8
  initial: [[-0.32, -0.03]]  # the paper's choice is one of the starts; the others are uniform in the box
  seed: 0
  evaluate: {vehicles: 2000, duration_s: 10.0, seed: 20260}   # enough vehicles to separate the designs (Fisher exact test)
  heatmap: {resolution: 0.005}
