"""Generic multi-rotor plant against independent computations (per-rotor physics, scipy rotations, RK4 physics)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import mcdesign  # noqa: F401
from mcdesign.hexarotor.plant import (
    HZ,
    FeedbackNoise,
    MultirotorPerturbation,
    MultirotorPlant,
    allocation_matrices,
    nominal_params,
    star_geometry,
)
from mcdesign.integrate import rk4_step
from mcdesign.rotations import quat_from_rpy, quat_multiply, quat_normalize, quat_to_rotmat, rpy_from_quat

ALPHA = np.radians([30, -30, 30, -30, 30, -30])
BETA = np.radians(10.0)
SIGMA = np.array([1, -1, 1, -1, 1, -1.0])


def _hex_params(**kw):
    pos, axes = star_geometry(0.5, ALPHA, BETA)
    return nominal_params(positions=pos, axes=axes, c_f=1e-5, c_tau_plus=1e-7, sigma=SIGMA, mass=1.5,
                          inertia=[0.075, 0.075, 0.15], **kw)


def test_star_geometry_matches_closed_form():
    pos, axes = star_geometry(0.5, ALPHA, BETA)
    for i in range(6):
        g = i * np.pi / 3
        # Rz(g) Ry(b) Rx(a) e3 written out by hand
        a, b = ALPHA[i], BETA
        local = np.array([np.cos(a) * np.sin(b), -np.sin(a), np.cos(a) * np.cos(b)])
        Rz = np.array([[np.cos(g), -np.sin(g), 0], [np.sin(g), np.cos(g), 0], [0, 0, 1]])
        np.testing.assert_allclose(axes[i], Rz @ local, atol=1e-12)
        np.testing.assert_allclose(pos[i], [0.5 * np.cos(g), 0.5 * np.sin(g), 0], atol=1e-12)


def test_allocation_matches_per_rotor_forces_and_moments():
    # (7): f_i = sigma c_f |w| w z_i, tau_i = -c_tau+ |w| w z_i, total moment sum p_i x f_i + tau_i
    rng = np.random.default_rng(0)
    pos, axes = star_geometry(0.5, ALPHA, BETA)
    c_f, c_t = 1e-5 * (1 + 0.1 * rng.random(6)), 1e-7 * (1 + 0.1 * rng.random(6))
    F, M = map(np.asarray, allocation_matrices(pos, axes, c_f, c_t, SIGMA))
    w = SIGMA * rng.uniform(300, 700, 6)  # signed spin rates, each rotor in its own sense
    f = sum(SIGMA[i] * c_f[i] * abs(w[i]) * w[i] * axes[i] for i in range(6))
    tau = sum(np.cross(pos[i], SIGMA[i] * c_f[i] * abs(w[i]) * w[i] * axes[i]) - c_t[i] * abs(w[i]) * w[i] * axes[i]
              for i in range(6))
    u = SIGMA * np.abs(w) * w  # (8)
    np.testing.assert_allclose(F @ u, f, rtol=1e-12)
    np.testing.assert_allclose(M @ u, tau, rtol=1e-10, atol=1e-14)


def quat_to_rot(q):
    """The plant's attitude matrix: the shared rotation of the normalized quaternion."""
    return quat_to_rotmat(quat_normalize(q))


def test_quaternion_helpers_match_scipy():
    rng = np.random.default_rng(1)
    for _ in range(5):
        r, p, y = rng.uniform(-1.2, 1.2, 3)
        q = np.asarray(quat_from_rpy(r, p, y))
        ref = Rotation.from_euler("ZYX", [y, p, r])
        np.testing.assert_allclose(np.asarray(quat_to_rot(jnp.asarray(q))), ref.as_matrix(), atol=1e-12)
        np.testing.assert_allclose(np.asarray(rpy_from_quat(jnp.asarray(q))), [r, p, y], atol=1e-12)
        q2 = np.asarray(quat_from_rpy(*rng.uniform(-1, 1, 3)))
        R12 = np.asarray(quat_to_rot(quat_multiply(jnp.asarray(q), jnp.asarray(q2))))
        np.testing.assert_allclose(R12, ref.as_matrix() @ np.asarray(quat_to_rot(jnp.asarray(q2))), atol=1e-12)


def test_hover_equilibrium_and_free_fall():
    params = _hex_params()
    plant = MultirotorPlant(motor_dynamics=False, quantize=False, limit_rates=False)
    F, M = map(np.asarray, allocation_matrices(params.positions, params.axes, 1e-5, 1e-7, SIGMA))
    u = np.linalg.solve(np.vstack([F, M]), np.r_[0, 0, 1.5 * 9.81, 0, 0, 0])  # independent hover input
    assert np.all(u > 0)
    x = plant.hover_state(jnp.zeros(3), jnp.array([1.0, 0, 0, 0]))
    xd = plant.dynamics(params, x, plant.actuate(params, {"u": jnp.asarray(u)}, jax.random.PRNGKey(0)))
    np.testing.assert_allclose(xd["v"], 0, atol=1e-10)
    np.testing.assert_allclose(xd["w"], 0, atol=1e-10)
    xd0 = plant.dynamics(params, x, {"rate": jnp.zeros(6), "noise": jnp.zeros(6)})
    np.testing.assert_allclose(xd0["v"], [0, 0, -9.81], atol=1e-12)


def test_torque_free_rotation_conserves_momentum_and_energy():
    params = _hex_params()
    params = params._replace(J=jnp.diag(jnp.array([0.05, 0.075, 0.15])))
    plant = MultirotorPlant(motor_dynamics=False, quantize=False, limit_rates=False)
    x = plant.hover_state(jnp.zeros(3), jnp.array([1.0, 0, 0, 0]))
    x["w"] = jnp.array([0.3, 2.0, 0.5])  # near the intermediate axis: strongly non-trivial motion
    u0 = {"rate": jnp.zeros(6), "noise": jnp.zeros(6)}
    f = lambda s: plant.dynamics(params, s, u0)  # noqa: E731
    xs = jax.jit(lambda x: jax.lax.fori_loop(0, 2000, lambda _, s: rk4_step(f, s, 1e-3), x))(x)
    J = np.asarray(params.J)

    def world_momentum(s):
        return np.asarray(quat_to_rot(s["q"])) @ (J @ np.asarray(s["w"]))

    np.testing.assert_allclose(world_momentum(xs), world_momentum(x), atol=1e-8)
    e = lambda s: 0.5 * np.asarray(s["w"]) @ J @ np.asarray(s["w"])  # noqa: E731
    assert abs(e(xs) - e(x)) < 1e-9
    assert abs(np.linalg.norm(xs["q"]) - 1) < 1e-9
    assert np.linalg.norm(np.asarray(xs["w"]) - np.asarray(x["w"])) > 0.1  # it did tumble


def test_first_order_motor_step_response():
    params = _hex_params(rate_max_hz=200.0)
    plant = MultirotorPlant(motor_dynamics=True, quantize=False, limit_rates=True)
    x = plant.hover_state(jnp.zeros(3), jnp.array([1.0, 0, 0, 0]))
    cmd = plant.actuate(params, {"u": jnp.full(6, 500.0**2)}, jax.random.PRNGKey(0))
    f = lambda s: plant.dynamics(params, s, cmd)  # noqa: E731
    xs = jax.jit(lambda x: jax.lax.fori_loop(0, 10, lambda _, s: rk4_step(f, s, 1e-3), x))(x)
    np.testing.assert_allclose(xs["rotor"], 500.0 * (1 - np.exp(-0.010 / 0.005)), rtol=1e-4)


def test_rate_limits_and_quantization():
    params = _hex_params(rate_min_hz=10.0, rate_max_hz=122.88, quant_step_hz=0.12)
    plant = MultirotorPlant(motor_dynamics=True, quantize=True, limit_rates=True)
    rng = np.random.default_rng(2)
    rates_hz = rng.uniform(-20, 150, 600)
    u = np.sign(rates_hz) * (rates_hz * HZ) ** 2
    out = np.asarray(jax.vmap(lambda uu: plant.command_to_rate(params, uu))(jnp.asarray(u.reshape(100, 6))))
    out = out.ravel() / HZ
    assert out.min() >= 10.0 - 1e-9 and out.max() <= 122.88 + 1e-9
    k = (out - 10.0) / 0.12
    np.testing.assert_allclose(k, np.round(k), atol=1e-6)
    inside = (rates_hz > 10.06) & (rates_hz < 122.82)
    assert np.max(np.abs(out[inside] - rates_hz[inside])) <= 0.06 + 1e-9
    np.testing.assert_allclose(out[rates_hz < 10.0], 10.0)
    top = 10.0 + np.floor((122.88 - 10.0) / 0.12) * 0.12  # highest quantization level within the limit
    np.testing.assert_allclose(out[rates_hz > 122.88], top, atol=1e-9)


@pytest.mark.parametrize("rate_max_hz", [122.88, np.inf])
def test_10_bit_quantization_has_levels_0_to_1023(rate_max_hz):
    """10 bits of 0.12 Hz: the levels 0 ... 1023, so the top applied rate is 1023 x 0.12 = 122.76 Hz, whatever the
    rate limit above it (level 1024 = 122.88 Hz does not exist)."""
    params = _hex_params(rate_min_hz=0.0, rate_max_hz=rate_max_hz, quant_step_hz=0.12, quant_bits=10)
    plant = MultirotorPlant(motor_dynamics=True, quantize=True, limit_rates=True)
    rates_hz = np.array([122.66, 122.75, 122.80, 122.83, 122.86, 122.88, 130.0, 141.0, 1e4])
    out = np.asarray(plant.command_to_rate(params, jnp.asarray((rates_hz * HZ) ** 2))) / HZ
    levels = out / 0.12
    np.testing.assert_allclose(levels, np.round(levels), atol=1e-6)
    assert np.round(levels).max() == 1023
    np.testing.assert_allclose(out[rates_hz >= 122.82], 122.76, atol=1e-9)
    np.testing.assert_allclose(out[:2], [122.64, 122.76], atol=1e-9)  # below the top: rounded to a level


def test_measurement_noise_has_table2_std():
    noise = FeedbackNoise(p=6.4e-4, v=1.4e-3, q=1.2e-3, w=2.7e-3, rotor_rel=0.0)
    params = _hex_params(noise=noise)
    plant = MultirotorPlant()
    x = plant.hover_state(jnp.array([1.0, 2, 3]), jnp.array([1.0, 0, 0, 0]))
    ys = jax.jit(jax.vmap(lambda k: plant.measure(params, x, k)))(jax.random.split(jax.random.PRNGKey(3), 4000))
    np.testing.assert_allclose(np.std(np.asarray(ys["p"]), 0), noise.p, rtol=0.06)
    np.testing.assert_allclose(np.std(np.asarray(ys["v"]), 0), noise.v, rtol=0.06)
    np.testing.assert_allclose(np.std(np.asarray(ys["w"]), 0), noise.w, rtol=0.06)
    np.testing.assert_allclose(np.std(np.asarray(ys["q"])[:, 1:], 0), noise.q, rtol=0.06)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(ys["q"]), axis=1), 1.0, atol=1e-12)


def test_perturbation_statistics():
    pt = MultirotorPerturbation(mass_rel=0.05, inertia_rel=0.1, c_f_rel=0.03, c_tau_rel=0.1, position_std_m=0.005,
                      axis_std_rad=0.01)
    plant = MultirotorPlant(perturbation=pt)
    params = _hex_params()
    ps = jax.jit(jax.vmap(lambda k: plant.perturb(params, k)))(jax.random.split(jax.random.PRNGKey(4), 3000))
    m = np.asarray(ps.m)
    assert abs(m.mean() - 1.5) < 0.01 and abs(m.std() / 1.5 - 0.05) < 0.005
    cf = np.asarray(ps.c_f) / 1e-5 - 1
    assert abs(cf.std() - 0.03) < 0.003 and abs(np.corrcoef(cf[:, 0], cf[:, 1])[0, 1]) < 0.06
    J = np.asarray(ps.J)
    np.testing.assert_allclose(J[:, 0, 1], 0.0)  # stays diagonal
    assert abs((J[:, 2, 2] / 0.15 - 1).std() - 0.1) < 0.01
    dp = np.asarray(ps.positions) - np.asarray(params.positions)
    assert abs(dp.std() - 0.005) < 0.0005
    ax = np.asarray(ps.axes)
    np.testing.assert_allclose(np.linalg.norm(ax, axis=-1), 1.0, atol=1e-12)
    ang = np.arccos(np.clip(np.sum(ax * np.asarray(params.axes), -1), -1, 1))
    # a rotation vector with 2 components perpendicular to the axis: rms angle ~ sqrt(2) sigma
    assert 0.012 < np.sqrt(np.mean(ang**2)) < 0.016
    assert np.all(np.asarray(ps.m) > 0)


@pytest.mark.parametrize("limit", [True, False])
def test_rotor_rate_noise_scales_with_rate(limit):
    params = _hex_params(noise=FeedbackNoise(p=0.0, v=0.0, q=0.0, w=0.0, rotor_rel=0.01), rate_max_hz=200.0)
    plant = MultirotorPlant(limit_rates=limit, quantize=False)
    act = jax.jit(jax.vmap(lambda k: plant.actuate(params, {"u": jnp.full(6, 400.0**2)}, k)))(
        jax.random.split(jax.random.PRNGKey(5), 2000))
    np.testing.assert_allclose(np.asarray(act["rate"]), 400.0)
    assert abs(np.std(np.asarray(act["noise"])) - 0.01) < 0.001
