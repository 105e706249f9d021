# Scenarios of the Fritsch thrust-direction tracker: mcdesign simulate configs/quadrotor_simulate.yaml --out out/quad
# Parameters default to mcdesign/data/quadrotor_fritsch.yaml; override any key under `parameters:`.
model: quadrotor_fritsch
integral: true
simulation:
  loop: continuous        # the paper's setting (law evaluated at every RK4 stage); "sampled" = ZOH at dt
  dt: 0.002               # s
  substeps: 1
  horizon: 4.0            # s
  record_every: 5
  tol_deg: 1.0            # converged: phi < 1 deg
scenarios:
  setpoint:  {reference: {type: setpoint, z: [0, 0, 1]}, phi0_deg: 175, azimuth_deg: 30, wt0: [0, 0, 0]}
  cone:      {reference: {type: cone, half_angle_deg: 30, rate: 3.0}, phi0_deg: 120, azimuth_deg: 0, wt0: [0, 0, 2]}
  lissajous: {reference: {type: lissajous, ax: 0.6, ay: 0.4, wx: 2.0, wy: 3.0, phase: 0.5}, phi0_deg: 90,
              azimuth_deg: 200, wt0: [1, 0, 0]}
  error_identity: {phi0_deg: 120, azimuth_deg: -40, wt0: [1.0, -2.0, 3.0], yaw_deg: 25}
montecarlo:
  vehicles: 500
  seed: 0
  loop: continuous
  rate_max: 3.0           # rad/s, error rates uniform in the ball
  inertia_rel: 0.0        # the paper's claims assume the controller knows J
  disturbance_z: 0.04     # tau_hat_z ~ U(-b, b)
  horizon: 4.0
