# Issue 8: a 5-variable design space (electronics x, y; battery arm angle and length about the hub; motor arm
# length) optimized on a weighted combination of the closed-form log10 P(sat) and a smooth Monte Carlo objective
# (mean log final distance of 16 perturbed vehicles after 3 s, common random numbers, gradients through the
# rollouts), Adam from 6 starts in one vmap. The result is re-checked against the paper's chosen design with a fresh
# 200-vehicle, 10 s Monte Carlo on new seeds. `mcdesign optimize configs/optimize_4d.yaml --out runs/opt4d`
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
  - {name: battery_angle_deg, kind: arm_angle, point: battery, pivot: hub, bounds: [90.0, 150.0]}
  - {name: battery_arm_m, kind: arm_length, point: battery, pivot: hub, bounds: [0.10, 0.20]}
  - {name: motor_arm_m, kind: arm_length, point: motor, pivot: hub, bounds: [0.12, 0.20]}
  objective: combined
  weights: {saturation: 1.0, montecarlo: 1.0}
  hover_margin: 0.9
  penalty: 100.0
  learning_rate: 0.03
  iterations: 40
  starts: 6
  initial: [[-0.32, -0.03, 120.0, 0.15, 0.15]]   # the paper's design (the reference) is one start
  seed: 0
  montecarlo:
    vehicles: 16
    duration_s: 3.0
    measure: log_distance
    seed: 1
  evaluate: {vehicles: 2000, duration_s: 10.0, seed: 20260}   # enough vehicles to separate the designs (Fisher exact test)
  heatmap: {resolution: 0.005, montecarlo_resolution: 0.04, slice: best}
