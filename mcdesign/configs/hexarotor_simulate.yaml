# Section 7 of Michieletto et al. ("Hierarchical nonlinear control for multi-rotor asymptotic stabilization based on zero-moment direction"): the three-phase simulation (Fig. 4) and the nine initial
# attitudes (Fig. 5), each without and with the realistic effects.
#   mcdesign simulate configs/hexarotor_simulate.yaml --out out/hexarotor
# Every key is optional except `model`; defaults come from mcdesign/data/hexarotor_michieletto.yaml.
model: hexarotor_michieletto
vehicle:
  arm_length: 0.5
  alpha_deg: [30, -30, 30, -30, 30, -30]   # (66): z_i = Rz(gamma_i) Ry(beta_i) Rx(alpha_i) e3
  beta_deg: 10
  spin_sign: [1, -1, 1, -1, 1, -1]
  thrust_coefficient: 1.0e-5                # N per (rad/s)^2 (Table 1 prints N/Hz^2, at odds with its 60-110 Hz rates)
  drag_coefficient: 1.0e-7                  # N m per (rad/s)^2
  mass: 1.5
  inertia: [0.075, 0.075, 0.15]
  gravity: 9.81
controller:
  gains: {k_pp: 12, k_pd: 8, k_ap: 5, k_ad: 2.5, k_Delta: 1.3}
  k_q: 1.0                                  # Remark 3 gain, phase 3 only
  omega_dd: exact                           # exact | box1 (Box 1 with its printed errors fixed; unstable)
  remark3: qd                               # q'_Delta = q_r^-1 o q_d (working form); q | printed
effects:
  delay_s: 0.012
  position_attitude_rate_hz: 100
  control_rate_hz: 500
  motor_time_constant_s: 0.005
  quantization_step_hz: 0.12
  quantization_bits: 10                     # levels 0 ... 1023 above rate_min_hz
  rate_min_hz: 0.0
  rate_max_hz: 122.76                       # the top level, 1023 x 0.12 Hz
  sensor_noise_std: {position: 6.4e-4, velocity: 1.4e-3, quaternion: 1.2e-3, angular_velocity: 2.7e-3}
  rotor_rate_noise_rel: 0.005               # choice: Table 2 gives no rotor-rate noise
simulation:
  substeps: 2
  record_every: 10
  seed: 0
  three_phase:
    phase_duration_s: 10
    reference_positions: [[0, 0, 1], [1, 1, 1]]   # phase 1; phases 2-3 (choices)
    tilt_roll_deg: 10                        # d* = (0, sin, cos): hover rolled pi/18 about x_W
    reference_orientation_rpy_deg: [10, 0, 45]
    f0_factor: 0.5                           # f(0) = m g / 2
  fig5:
    duration_s: 15
    initial_position: [0, 0, 1]
    reference_position: [1, 1, 1]
    angles_deg: [-60, 0, 60]
    f0_factor: 1.0
tolerances: {position_m: 0.05, attitude_deg: 2.0}
