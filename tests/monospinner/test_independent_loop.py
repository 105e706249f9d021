"""INDEPENDENT IMPLEMENTATION: a numpy (float64) closed loop of the Monospinner, written from the paper's equations
and checked against the package's JAX Monte Carlo engine (:func:`mcdesign.engine.monte_carlo`).

What is shared with the package, on purpose, and what is not:

* shared (inputs, not what is checked): the nominal design's numbers (``PlantParams``, ``ControllerParams``:
  equilibrium, C frame, K_d, K_f; A_d, B_d, C_d of (46)-(48) from the design's discrete controller), the perturbed vehicles (``plant.perturb`` with the engine's
  perturbation keys) and the noise draws (``jax.random`` from the engine's keys, reproduced here step by step);
* written here in numpy, calling no package dynamics, measurement, controller, integrator or scenario code: the
  rigid-body + propeller + motor dynamics (1)-(8), (42) (norm drag (7), gyroscopic and spin-up torque of the
  propeller), the initial hover state, classical RK4, the measurement map to the nominal C frame (17)-(20),
  (47)-(48), the Kalman filter (49), the LQR (50), the actuator noise and clipping, the freeze-on-divergence rule
  and the failure test.

Claim checked: given the same vehicles and the same noise, the engine's failed set equals the numpy loop's, and
the final positions agree to 1e-6 m.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mcdesign  # noqa: F401  (float64)
from mcdesign.engine import monte_carlo, vehicle_keys
from mcdesign.monospinner.saturation import discrete_controller
from mcdesign.monospinner.scenarios import build
from tests.conftest import parse_montecarlo

N_VEHICLES = 6
SEED = 3
DURATION_S = 1.5  # 1500 control steps at the paper's 1000 Hz
FAILURE_DISTANCE = 0.3  # m: tight, so that 3 of the 6 vehicles fail (final distances 0.16 to 1.4 m)
ACT_STD_FACTOR = 5.0  # actuator noise 5x the paper's 0.2 N
PERTURBATION = {"inertia": 0.1, "inertia_axes_deg": 5.0, "mass": 0.1, "drag": 0.5}  # off-diagonal I_B too
DIVERGED = 1e4  # |s^E| or |omega_B| above this freezes a lane (the engine's rule)


# ------------------------------------------------------------------------------------------------------------
# the independent numpy closed loop (vectorized over vehicles: leading axis N)
# ------------------------------------------------------------------------------------------------------------

def _cross(a, b):
    return np.cross(a, b)


def _rotmat_EB(q):
    """R^{EB} of unit quaternions q = (w, x, y, z) (N, 4): active rotation body -> inertial."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    R = np.empty(q.shape[:1] + (3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - w * z)
    R[:, 0, 2] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * y + w * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - w * x)
    R[:, 2, 0] = 2 * (x * z - w * y)
    R[:, 2, 1] = 2 * (y * z + w * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def _quat_of(R):
    """A unit quaternion of the rotation matrix R (3, 3) (Shepperd: largest of 4 q_i^2)."""
    t = np.trace(R)
    c = np.argmax([t, R[0, 0], R[1, 1], R[2, 2]])
    if c == 0:
        q = np.array([1 + t, R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    elif c == 1:
        q = np.array([R[2, 1] - R[1, 2], 1 + 2 * R[0, 0] - t, R[0, 1] + R[1, 0], R[0, 2] + R[2, 0]])
    elif c == 2:
        q = np.array([R[0, 2] - R[2, 0], R[0, 1] + R[1, 0], 1 + 2 * R[1, 1] - t, R[1, 2] + R[2, 1]])
    else:
        q = np.array([R[1, 0] - R[0, 1], R[0, 2] + R[2, 0], R[1, 2] + R[2, 1], 1 + 2 * R[2, 2] - t])
    return q / np.linalg.norm(q)


def _xdot(V, x, f_com):
    """(1)-(8) + (42) for the inertial state (N, 14) = (s^E, v^E, q_EB, omega_BE^B, f_P), thrust command (N,)."""
    v, q, w, f = x[:, 3:6], x[:, 6:10], x[:, 10:13], x[:, 13]
    n = V["n_P"]  # (3,) thrust direction in B
    R = _rotmat_EB(q)
    # (42): first-order motor
    f_dot = (f_com - f) / V["tau"]
    # (1): translational dynamics, E frame with z up
    acc = np.einsum("nij,j->ni", R, n) * (f / V["m"])[:, None]
    acc[:, 2] -= V["g"]
    # (2)-(8): Euler equation of the body with the propeller. Propeller spin relative to E along n_P is
    # n_P . omega_PE = -sqrt(f / kappa_f) (left-handed propeller, f = kappa_f (Omega - n_P . omega)^2).
    spin = np.sqrt(np.maximum(f, 0.0) / V["kf"])
    h = np.einsum("nij,nj->ni", V["I"], w) - V["I_P"] * spin[:, None] * n  # I_B w + I_P omega_PE (along n_P)
    tau_thrust = _cross(V["r_P"], n)[None, :] * f[:, None]  # (4): r_P x f n_P
    tau_react = n[None, :] * (V["kappa"] * f)[:, None]  # (6): reaction torque along +n_P
    tau_drag = -np.linalg.norm(w, axis=1)[:, None] * V["drag"] * w  # (7): -|w| K_d w
    # spin-up: -I_P n_P d/dt(n_P . omega_PE) = +I_P n_P f_dot / (2 sqrt(kappa_f f))
    spinup = V["I_P"] * n[None, :] * (f_dot / (2.0 * np.sqrt(V["kf"] * f)))[:, None]
    rhs = tau_thrust + tau_react + tau_drag - _cross(w, h) + spinup
    w_dot = np.linalg.solve(V["I"], rhs[..., None])[..., 0]
    # quaternion kinematics q_dot = 1/2 q (x) (0, w), with the drift correction 1/2 (1 - |q|^2) q
    qw, qv = q[:, :1], q[:, 1:]
    q_dot = 0.5 * np.concatenate([-np.sum(qv * w, axis=1, keepdims=True), qw * w + _cross(qv, w)], axis=1)
    q_dot += 0.5 * (1.0 - np.sum(q * q, axis=1, keepdims=True)) * q
    return np.concatenate([v, acc, q_dot, w_dot, f_dot[:, None]], axis=1)


def _rk4(V, x, u, h, substeps):
    for _ in range(substeps):
        k1 = _xdot(V, x, u)
        k2 = _xdot(V, x + 0.5 * h * k1, u)
        k3 = _xdot(V, x + 0.5 * h * k2, u)
        k4 = _xdot(V, x + h * k3, u)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def _measure(x, R_CB, x_bar, s_bar_C, meas_std, noise):
    """(47)-(48): deviations z (N, 9) = (s^C - s_bar^C, phi, theta, p, q, r, f) - equilibrium + noise.

    R^{CE} = R^{CB} R^{BE}; with R^{CL} = R_x(phi) R_y(theta) R_z(psi) (passive, (17)-(20)) the third column is
    (-sin theta, sin phi cos theta, cos phi cos theta), which gives phi and theta (psi is not measured; at the
    reference s_ref = 0 of hover s^C = R^{CE} s^E)."""
    q = x[:, 6:10] / np.linalg.norm(x[:, 6:10], axis=1, keepdims=True)
    R_CE = np.einsum("ij,nkj->nik", R_CB, _rotmat_EB(q))
    s_C = np.einsum("nij,nj->ni", R_CE, x[:, 0:3])
    theta = -np.arcsin(np.clip(R_CE[:, 0, 2], -1.0, 1.0))
    phi = np.arctan2(R_CE[:, 1, 2], R_CE[:, 2, 2])
    w_C = x[:, 10:13] @ R_CB.T
    z = np.concatenate([s_C - s_bar_C, phi[:, None] - x_bar[6], theta[:, None] - x_bar[7], w_C - x_bar[8:11],
                        x[:, 13:14] - x_bar[11]], axis=1)
    return z + meas_std * noise


def numpy_closed_loop(V, nominal, ctrl, meas_noise, act_noise, dt, substeps, failure_distance):
    """The hover Monte Carlo of the vehicles ``V`` (dict of (N, ...) arrays) with the given noise draws:
    ``meas_noise`` (N, K, 9), ``act_noise`` (N, K) standard normal. Returns (final states (N, 14), failed (N,))."""
    N, K = act_noise.shape
    R_CB, x_bar = nominal["R_CB"], nominal["x_bar"]
    A, B, C, Kd, Kf = ctrl["A_d"], ctrl["B_d"], ctrl["C_d"], ctrl["K_d"], ctrl["K_f"]
    f_bar, f_max_ctrl, s_bar_C = ctrl["f_bar"], ctrl["max_thrust"], ctrl["s_bar_C"]
    # initial state: the nominal hover equilibrium with the C frame aligned with E (roll = pitch = yaw = 0):
    # s^E = s_bar^C, v^E = v_bar^C, R^{EB} = R^{EC} R^{CB} = R^{CB}, omega_B = R^{BC} omega_bar^C, f = f_bar
    x0 = np.concatenate([x_bar[0:3], x_bar[3:6], _quat_of(R_CB), R_CB.T @ x_bar[8:11], x_bar[11:12]])
    x = np.tile(x0, (N, 1))
    # (49) initialisation: x_hat = C^T z_0 with the measurement of step 0, u_prev = 0
    x_hat = _measure(x, R_CB, x_bar, s_bar_C, nominal["meas_std"], meas_noise[:, 0]) @ C
    u_prev = np.zeros(N)
    alive = np.ones(N, bool)
    h = dt / substeps
    for k in range(K):
        z = _measure(x, R_CB, x_bar, s_bar_C, nominal["meas_std"], meas_noise[:, k])
        pred = x_hat @ A.T + np.outer(u_prev, B)
        xh_new = pred + (z - pred @ C.T) @ Kf.T  # (49)
        du = -xh_new @ Kd  # (50), K_d (12,)
        command = f_bar + du
        up_new = np.clip(command, 0.0, f_max_ctrl) - f_bar  # what the estimator believes was applied
        u = np.clip(command + nominal["act_std"] * act_noise[:, k], 0.0, V["max_thrust"])  # the actuator
        x_new = _rk4(V, x, u, h, substeps)
        ok = (alive & np.all(np.isfinite(x_new), axis=1) & np.all(np.isfinite(xh_new), axis=1)
              & np.isfinite(up_new) & ~(np.linalg.norm(x_new[:, 0:3], axis=1) > DIVERGED)
              & ~(np.linalg.norm(x_new[:, 10:13], axis=1) > DIVERGED))
        x = np.where(ok[:, None], x_new, x)
        x_hat = np.where(ok[:, None], xh_new, x_hat)
        u_prev = np.where(ok, up_new, u_prev)
        alive = ok
    dist = np.linalg.norm(x[:, 0:3], axis=1)
    return x, ~alive | ~(dist <= failure_distance)


# ------------------------------------------------------------------------------------------------------------
# the engine run and the shared inputs
# ------------------------------------------------------------------------------------------------------------

def _engine_noise(keys, n_steps):
    """The engine's per-step draws, reproduced from its keys: per vehicle ``kr = split(key)[1]``,
    ``noise_key = split(kr)[1]``, per step ``km, ka = split(fold_in(noise_key, k))``, ``normal(km, (9,))`` and
    ``normal(ka, ())``."""
    def lane(key):
        _, kr = jax.random.split(key)
        _, noise_key = jax.random.split(kr)

        def step(k):
            km, ka = jax.random.split(jax.random.fold_in(noise_key, k))
            return jax.random.normal(km, (9,), jnp.float64), jax.random.normal(ka, (), jnp.float64)

        return jax.vmap(step)(jnp.arange(n_steps))

    m, a = jax.jit(jax.vmap(lane))(keys)
    return np.asarray(m, np.float64), np.asarray(a, np.float64)


@pytest.fixture(scope="module")
def case(paper_loop):
    s, d, pp, cp = paper_loop
    mc = parse_montecarlo({"vehicles": N_VEHICLES, "duration_s": DURATION_S, "substeps": 1, "record_every": 1,
                           "failure_distance": FAILURE_DISTANCE, "perturbation": PERTURBATION, "noise": True,
                           "implementation": "engine"})
    plant, ctrl, scen = build(mc, s.control, s.opts)
    assert s.opts.drag == "norm" and s.opts.spinup_torque  # the model written above
    assert scen.kind == "hover" and scen.substeps == 1 and scen.n_steps == 1500
    pp = pp._replace(act_std=pp.act_std * ACT_STD_FACTOR)
    keys = vehicle_keys(SEED, jnp.arange(1), N_VEHICLES)[0]
    res = jax.jit(lambda pp, cp, k: monte_carlo(plant, ctrl, scen, pp, cp, k))(pp, cp, keys)
    vehicles = jax.vmap(lambda k: plant.perturb(pp, jax.random.split(k)[0]).vehicle)(keys)
    a = lambda t: np.asarray(t, np.float64)  # noqa: E731
    V = {"m": a(vehicles.mass), "I": a(vehicles.inertia_B), "drag": a(vehicles.drag_B),
         "max_thrust": a(vehicles.max_thrust), "r_P": a(pp.vehicle.r_P_B), "n_P": a(pp.vehicle.n_P_B),
         "kf": a(pp.vehicle.thrust_coefficient), "kappa": a(pp.vehicle.torque_to_thrust),
         "I_P": a(pp.vehicle.propeller_inertia), "tau": a(pp.vehicle.motor_time_constant),
         "g": a(pp.vehicle.gravity)}
    # the fields the perturbation leaves alone are the same in every vehicle
    for name, field in (("r_P", "r_P_B"), ("n_P", "n_P_B"), ("kf", "thrust_coefficient"), ("I_P", "propeller_inertia")):
        assert np.all(a(getattr(vehicles, field)) == V[name])
    nominal = {"R_CB": a(pp.R_CB), "x_bar": a(pp.x_bar), "meas_std": a(pp.meas_std), "act_std": a(pp.act_std)}
    dc = discrete_controller(d.lin.A_c, d.lin.B_c, s.control.period_s, s.control.lqr_costs.weights(),
                             jnp.asarray(s.noise.measurement), jnp.asarray(s.noise.actuator),
                             s.noise.extra_rate_process_noise)  # the discrete model (46)-(48) as printed
    ctrl_np = {k: a(getattr(dc, k)) for k in ("A_d", "B_d", "C_d")}
    ctrl_np.update({k: a(getattr(cp, k)) for k in ("K_d", "K_f", "f_bar", "max_thrust", "s_bar_C")})
    np.testing.assert_array_equal(ctrl_np["K_f"], a(dc.K_f))  # the engine's gains are the ones of this model
    meas_noise, act_noise = _engine_noise(keys, scen.n_steps)
    x_np, failed_np = numpy_closed_loop(V, nominal, ctrl_np, meas_noise, act_noise, scen.dt, scen.substeps,
                                        scen.failure_distance)
    return res, x_np, failed_np, V


def test_independent_numpy_loop_gives_the_engines_failed_set(case):
    """INDEPENDENT IMPLEMENTATION check: the numpy closed loop above (same perturbed vehicles, same noise draws)
    fails exactly the vehicles the JAX engine fails, and the failed set is neither empty nor everything."""
    res, x_np, failed_np, _ = case
    failed = np.asarray(res.failed)
    assert 0 < failed_np.sum() < N_VEHICLES, (failed_np, np.linalg.norm(x_np[:, :3], axis=1))
    np.testing.assert_array_equal(failed, failed_np)


def test_independent_numpy_loop_final_positions_agree(case):
    """INDEPENDENT IMPLEMENTATION check: final CoM positions s^E of the numpy loop and of the engine agree to
    1e-6 m (float64 both), and their distances straddle the failure distance by more than that."""
    res, x_np, _, _ = case
    x_eng = np.asarray(res.final_state)
    assert np.all(np.asarray(res.finite))
    err = np.max(np.abs(x_eng[:, 0:3] - x_np[:, 0:3]))
    assert err < 1e-6, err
    # the failed set is not decided by a hair: every distance is further than 1e-2 m from the threshold
    dist = np.linalg.norm(x_np[:, 0:3], axis=1)
    assert np.min(np.abs(dist - FAILURE_DISTANCE)) > 1e-2, dist
