# CPU-sized variant of hexarotor_tilt.yaml for tests (about a minute on 2 cores, mostly compilation).
model: hexarotor_michieletto
sweep:
  alpha_deg: [0, 30]
  beta_deg: [0, 10]
  vehicles: 3
  seed: 0
  chunk_cells: 2
  duration_s: 6
  steady_window_s: [5, 6]
  initial_position: [0, 0, 1]
  reference_position: [1, 1, 1]
  tilt_roll_deg: 10
  realistic: true
  perturbation: {mass_rel: 0.02, inertia_rel: 0.10, c_f_rel: 0.03, c_tau_rel: 0.10, position_std_m: 0.005,
                 axis_std_deg: 0.5}
  failure: {position_m: 1.0, attitude_deg: 5.0}   # lost: final |e_p| or tilt of R(q) d* from e3 above these
