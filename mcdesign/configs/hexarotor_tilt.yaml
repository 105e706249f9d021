# Monte Carlo design study of the rotor tilt angles of the star hexarotor (Michieletto et al., zero-moment direction, Section 7):
# perturbed vehicles (mass, inertia, rotor coefficients, rotor positions and axes) with the realistic
# effects, flying the phase-2 manoeuvre (tilted hover, move from (0,0,1) to (1,1,1)).
#   mcdesign sweep configs/hexarotor_tilt.yaml --out out/hexarotor_tilt [--resume]
model: hexarotor_michieletto
sweep:
  alpha_deg: [0, 5, 10, 15, 20, 25, 30, 35, 40, 45]   # |alpha_i|, signs alternate as in vehicle.alpha_deg
  beta_deg: [-20, -15, -10, -5, 0, 5, 10, 15, 20]
  vehicles: 32
  seed: 0
  chunk_cells: 6
  duration_s: 10
  steady_window_s: [7, 10]
  initial_position: [0, 0, 1]
  reference_position: [1, 1, 1]
  tilt_roll_deg: 10
  realistic: true
  perturbation: {mass_rel: 0.02, inertia_rel: 0.10, c_f_rel: 0.03, c_tau_rel: 0.10, position_std_m: 0.005,
                 axis_std_deg: 0.5}
  failure: {position_m: 1.0, attitude_deg: 5.0}   # lost: final |e_p| or tilt of R(q) d* from e3 above these
