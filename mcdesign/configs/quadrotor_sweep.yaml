# Design study of the Fritsch thrust-direction tracker (small, ~1 min on 2 CPU cores):
#   mcdesign sweep configs/quadrotor_sweep.yaml --out out/quad_sweep [--resume]
# Grid over c_phi x delta_phi; per cell a Monte Carlo of vehicles with inertia mismatch and a yaw disturbance,
# started from attitudes uniform on SO(3) with random rates, sampled-data controller (ZOH at simulation.dt).
model: quadrotor_fritsch
integral: true
simulation:
  dt: 0.002            # s, control period (500 Hz) of the sampled loop
  substeps: 2          # RK4 steps per period
  record_every: 5      # convergence time resolution: 10 ms
  tol_deg: 1.0
sweep:
  x: {param: c_phi, values: [1.0, 1.7, 2.4, 3.1, 3.8]}       # must stay < tau_xy / sin(phi_l) = 3.86
  y: {param: delta_phi, values: [0.02, 0.04, 0.08, 0.16, 0.32, 0.64]}  # = d_perp (33)
  vehicles: 48           # per cell
  seed: 1                # vehicle keys: (seed, global cell index, vehicle index)
  chunk_cells: 6
  loop: sampled
  horizon: 3.0
  rate_max: 3.0          # rad/s
  inertia_rel: 0.3       # principal moments x (1 + U(-0.3, 0.3)), unknown to the controller
  axis_tilt_deg: 5.0     # principal axes rotated by up to 5 deg
  disturbance_z: 0.04    # tau_hat_z ~ U(-b, b)
  percentiles: [50, 90]
  out_name: quadrotor_sweep
  # record_cell: [3.8, 0.32]  # the (c_phi, delta_phi) cell whose closed loops --record N keeps (default: the first)
