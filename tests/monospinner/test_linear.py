"""The linearization (33)-(34) about hover (by jax.jacfwd in the package), the yaw-reduced system (36) and the
motor-augmented pair (42)-(43), in the state orders (32) and (58).

Checked against the block structure of (34) written out from the equilibrium (27), and the Euler-equation
block A_S^C, B_S^C against central differences of an independent numpy statement of (2).
"""

from __future__ import annotations

import numpy as np
import pytest

from mcdesign.monospinner.linear import REDUCED, YAW, lqr_weights, motor_augment, reduce_yaw

pytestmark = pytest.mark.numerics


def skew(a):
    return np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])


def np_euler_wdot_C(w_C, f, v, R_CB):
    """(2) with the thrust as input (I_P^B = I_P n n^T, n . omega_PE = -sqrt(f / kappa_f), no spin-up torque),
    solved for d/dt omega^B and expressed in C."""
    n, I = v["n_P_B"], v["inertia_B"]
    w = R_CB.T @ w_C
    h = I @ w - v["propeller_inertia"] * np.sqrt(f / v["thrust_coefficient"]) * n
    torque = np.cross(v["r_P_B"], n) * f + v["torque_to_thrust"] * f * n - np.linalg.norm(w) * v["drag_B"] * w
    return R_CB @ np.linalg.solve(I, torque - np.cross(w, h))


@pytest.fixture(scope="module")
def lin_eq(paper_design):
    d = paper_design
    as_np = lambda nt: {k: np.asarray(x) for k, x in nt._asdict().items()}  # noqa: E731
    return as_np(d.lin), as_np(d.eq), {k: np.asarray(x, float) for k, x in d.params._asdict().items()}


def test_A_block_structure_eq34(lin_eq):
    lin, eq, v = lin_eq
    A, B = lin["A"], lin["B"]
    w = float(eq["omega"])
    W = skew([0, 0, w])
    g_E = np.array([0, 0, -v["gravity"]])
    I3, Z = np.eye(3), np.zeros((3, 3))
    A34 = np.block([[-W, I3, Z, skew(eq["s_C"])],
                    [Z, -W, skew(g_E), skew(eq["v_C"])],  # +[g^E x] with z up (ERRATA; (56) shows it)
                    [Z, Z, -W, I3],
                    [Z, Z, Z, lin["A_S_C"]]])
    np.testing.assert_allclose(A, A34, atol=1e-12 * w)
    B34 = np.concatenate([np.zeros(3), eq["n_P_C"] / v["mass"], np.zeros(3), lin["B_S_C"]])
    np.testing.assert_allclose(B, B34, atol=1e-12)
    assert A.shape == (12, 12) and B.shape == (12,)


def test_euler_block_vs_numpy_central_differences(lin_eq):
    lin, eq, v = lin_eq
    R, w0, f0 = eq["R_CB"], eq["x"][9:12], float(eq["f"])
    np.testing.assert_allclose(np_euler_wdot_C(w0, f0, v, R), 0, atol=1e-12)  # hover is an equilibrium of (2)
    h = 1e-6
    A_fd = np.stack([(np_euler_wdot_C(w0 + h * e, f0, v, R) - np_euler_wdot_C(w0 - h * e, f0, v, R)) / (2 * h)
                     for e in np.eye(3)], 1)
    B_fd = (np_euler_wdot_C(w0, f0 + h, v, R) - np_euler_wdot_C(w0, f0 - h, v, R)) / (2 * h)
    np.testing.assert_allclose(lin["A_S_C"], A_fd, rtol=1e-7, atol=1e-7 * np.abs(A_fd).max())
    np.testing.assert_allclose(lin["B_S_C"], B_fd, rtol=1e-7, atol=1e-7 * np.abs(B_fd).max())


def test_A_S_eigenvalues_printed(lin_eq):
    """spec(A_c) = {0, +-omega i} u spec(A_S^C) u {-1/tau} (35); A_S^C gives the printed -0.9 +- 20.0i, -1.6."""
    ev = np.linalg.eigvals(lin_eq[0]["A_S_C"])
    ev = ev[np.argsort(ev.imag)]
    np.testing.assert_allclose(np.round(ev.real, 1), [-0.9, -1.6, -0.9])
    np.testing.assert_allclose(np.round(ev.imag, 1), [-20.0, 0.0, 20.0])


def test_yaw_reduction_eq36(lin_eq):
    lin = lin_eq[0]
    At, Bt, A11, B1 = map(np.asarray, reduce_yaw(lin["A"], lin["B"]))
    order = list(REDUCED) + [YAW]
    np.testing.assert_array_equal(At, lin["A"][np.ix_(order, order)])
    np.testing.assert_array_equal(At[:, 11], 0)  # the yaw does not affect the others (36)
    assert Bt[11] == 0
    np.testing.assert_array_equal(A11, At[:11, :11])
    np.testing.assert_array_equal(B1, Bt[:11])


def test_motor_augmentation_eqs_42_43(lin_eq):
    lin, eq, v = lin_eq
    _, _, A11, B1 = map(np.asarray, reduce_yaw(lin["A"], lin["B"]))
    tau = v["motor_time_constant"]
    A_c = np.block([[A11, B1[:, None]], [np.zeros((1, 11)), -np.ones((1, 1)) / tau]])
    np.testing.assert_array_equal(lin["A_c"], A_c)
    np.testing.assert_array_equal(lin["B_c"], np.r_[np.zeros(11), 1 / tau])
    Ac2, Bc2 = map(np.asarray, motor_augment(A11, B1, tau))
    np.testing.assert_array_equal(Ac2, A_c)
    np.testing.assert_array_equal(Bc2, lin["B_c"])


def test_A_c_in_process_matches_eq56(lin_eq, published):
    np.testing.assert_allclose(lin_eq[0]["A_c"], np.array(published["A_c_eq56"], float), atol=0.01, rtol=0)
    np.testing.assert_allclose(lin_eq[0]["B_c"], published["B_c_eq57"], atol=0.01, rtol=0)


def test_lqr_weights_section4():
    Q, R = map(np.asarray, lqr_weights())
    np.testing.assert_array_equal(np.diag(Q), [1, 1, 1, 0, 0, 0, 10, 10, 0, 0, 0, 0])
    np.testing.assert_array_equal(Q, np.diag(np.diag(Q)))
    np.testing.assert_array_equal(R, [[1.0]])


def test_lqr_closes_the_loop(paper_design):
    """K of (44) makes A_c - B_c K Hurwitz; u = -K x (decoupled from the CLI check against scipy's CARE)."""
    A, B, K = (np.asarray(x) for x in (paper_design.lin.A_c, paper_design.lin.B_c, paper_design.K))
    assert bool(paper_design.lqr_ok)
    assert np.max(np.linalg.eigvals(A - np.outer(B, K)).real) < -1e-3
