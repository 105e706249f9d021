# Full design study (several minutes on a laptop CPU): mcdesign sweep configs/quadrotor_sweep_full.yaml --out out/quad_full
model: quadrotor_fritsch
integral: true
simulation: {dt: 0.002, substeps: 2, record_every: 5, tol_deg: 1.0}
sweep:
  x: {param: c_phi, values: [1.0, 1.4, 1.8, 2.2, 2.6, 3.0, 3.4, 3.8]}
  y: {param: delta_phi, values: [0.02, 0.03, 0.04, 0.06, 0.08, 0.12, 0.16, 0.24, 0.32, 0.48, 0.64]}
  vehicles: 256
  seed: 1
  chunk_cells: 8
  loop: sampled
  horizon: 3.0
  rate_max: 3.0
  inertia_rel: 0.3
  axis_tilt_deg: 5.0
  disturbance_z: 0.04
  percentiles: [50, 90, 99]
  out_name: quadrotor_sweep_full
