"""lqr / dlqr / dlqe / kalman_filter_gain against python-control, and discretize_zoh against scipy.

One jitted function computes every gain for a padded batch of systems (one compile for the file). Riccati
solutions and gains are compared within ``c * kappa * eps`` (:mod:`tests.control.conditioning`), kappa the
condition of each system's Riccati equation at its solution, so the bound follows the problem and not one
CPU's rounding. A gain K = M^-1 B^T X (...) inherits X's relative error times ``||M^-1|| ||B|| ||X|| (...) /
||K||``, the norm of the map from dX to dK relative to K.
"""

import numpy as np
import pytest
import scipy.linalg as sl
import scipy.signal as ss

import mcdesign  # noqa: F401
import control
import jax
import jax.numpy as jnp

from mcdesign.control import discretize_zoh, dlqe, dlqr, kalman_filter_gain, lqr

from .conditioning import EPS64, care_condition, dare_condition

pytestmark = pytest.mark.numerics

N, M, P, W = 8, 3, 3, 3  # padded state / input / output / process-noise sizes
BATCH = 40


def _spd(rng, k, floor):
    X = rng.standard_normal((k, k))
    return X @ X.T / k + floor * np.eye(k)


def _system(rng):
    n = int(rng.integers(2, N + 1))
    m, p, w = (int(rng.integers(1, min(n, k) + 1)) for k in (M, P, W))
    Ac = rng.standard_normal((n, n)) / np.sqrt(n) + rng.uniform(-1.0, 0.5) * np.eye(n)
    Ad = rng.standard_normal((n, n))
    Ad *= rng.uniform(0.3, 1.2) / max(abs(np.linalg.eigvals(Ad)))
    return dict(Ac=Ac, Ad=Ad, B=rng.standard_normal((n, m)), C=rng.standard_normal((p, n)),
                G=rng.standard_normal((n, w)), Q=_spd(rng, n, 0.1), R=_spd(rng, m, 0.1),
                N=0.05 * rng.standard_normal((n, m)), QN=_spd(rng, w, 0.1), RN=_spd(rng, p, 0.1))


def _pad(systems):
    """Decoupled padding: stable extra states (A = -I resp. 0) that are weighted, measured and noise-driven."""
    z = lambda *s: np.zeros((BATCH,) + s)  # noqa: E731
    eye = lambda k: np.broadcast_to(np.eye(k), (BATCH, k, k)).copy()  # noqa: E731
    out = dict(Ac=-eye(N), Ad=z(N, N), B=z(N, M), C=z(P, N), G=z(N, W), Q=eye(N), R=eye(M), N=z(N, M),
               QN=eye(W), RN=eye(P))
    for i, s in enumerate(systems):
        for k, v in s.items():
            out[k][i][tuple(slice(0, d) for d in v.shape)] = v
    return out


@jax.jit
def _all_gains(d):
    K_c, S_c, E_c, i_c = lqr(d["Ac"], d["B"], d["Q"], d["R"], d["N"], return_info=True)
    K_d, S_d, E_d, i_d = dlqr(d["Ad"], d["B"], d["Q"], d["R"], d["N"], return_info=True)
    L, Pp, E_e, i_e = dlqe(d["Ad"], d["G"], d["C"], d["QN"], d["RN"], return_info=True)
    Kf, Pf, E_f, i_f = kalman_filter_gain(d["Ad"], d["G"], d["C"], d["QN"], d["RN"], return_info=True)
    return dict(K_c=K_c, S_c=S_c, E_c=E_c, K_d=K_d, S_d=S_d, E_d=E_d, L=L, P=Pp, E_e=E_e, Kf=Kf, Pf=Pf,
                E_f=E_f, conv=i_c.converged & i_d.converged & i_e.converged & i_f.converged)


def _draw(rng, count):
    out = []
    while len(out) < count:
        s = _system(rng)
        try:  # python-control raises for the rare non-stabilizable / ill-posed draw
            control.lqr(s["Ac"], s["B"], s["Q"], s["R"], s["N"])
            control.dlqr(s["Ad"], s["B"], s["Q"], s["R"], s["N"])
            control.dlqe(s["Ad"], s["G"], s["C"], s["QN"], s["RN"])
        except Exception:  # noqa: BLE001
            continue
        out.append(s)
    return out


@pytest.fixture(scope="module")
def gains():
    systems = _draw(np.random.default_rng(42), BATCH)
    out = {k: np.asarray(v) for k, v in _all_gains({k: jnp.asarray(v) for k, v in _pad(systems).items()}).items()}
    return systems, out


#: c of ``c * kappa * eps``: both solvers' rounding and the estimate of ||Omega^-1|| from below (as in
#: test_riccati.py). A wrong gain is off by 1e-3 and more; the bound is capped at 1e-7, far below that.
C_TOL, TOL_CAP = 30.0, 1e-7


def _close(a, b, rtol):
    assert np.linalg.norm(a - b) <= rtol * max(np.linalg.norm(b), 1e-300), (np.linalg.norm(a - b) / np.linalg.norm(b), rtol)


def _tol(kappa, gain_factor=1.0):
    return min(C_TOL * kappa * max(gain_factor, 1.0) * EPS64, TOL_CAP)


def _n(X):
    return np.linalg.norm(X)


def lqr_tols(A, B, Q, R, N, K, S):
    """(tolerance of S, tolerance of K) of the continuous LQR: X = S solves the CARE, K = R^-1 (B^T S + N^T)."""
    kappa = care_condition(A, B, Q, R, S, N)
    return _tol(kappa), _tol(kappa, _n(np.linalg.inv(R)) * _n(B) * _n(S) / _n(K))


def dlqr_tols(A, B, Q, R, N, K, S):
    """Discrete LQR: K = (R + B^T S B)^-1 (B^T S A + N^T)."""
    kappa = dare_condition(A, B, Q, R, S, N)
    Mi = np.linalg.inv(R + B.T @ S @ B)
    return _tol(kappa), _tol(kappa, _n(Mi) * _n(B) * _n(S) * (_n(A) + _n(B) * _n(K)) / _n(K))


def dlqe_tols(A, G, C, QN, RN, L, P):
    """Predictor Kalman gain: P solves the dual DARE (A^T, C^T, G QN G^T, RN), L = A P C^T (C P C^T + RN)^-1."""
    kappa = dare_condition(A.T, C.T, G @ QN @ G.T, RN, P)
    Mi = np.linalg.inv(C @ P @ C.T + RN)
    return _tol(kappa), _tol(kappa, _n(A) * _n(P) * _n(C) * _n(Mi) * (1 + _n(C) * _n(P) * _n(C) * _n(Mi)) / _n(L))


def _eig_close(E, Eref):
    """Every reference eigenvalue appears in E (E also holds the padding's eigenvalues)."""
    # eigenvalues of a non-normal closed loop are more sensitive than the gain itself: 1e-6
    assert np.all(np.min(np.abs(Eref[:, None] - E[None, :]), axis=1) <= 1e-6 * (1 + np.abs(Eref)))


def test_lqr_dlqr_match_python_control(gains):
    systems, out = gains
    assert out["conv"].all()
    for i, s in enumerate(systems):
        n, m = s["B"].shape
        K, S, E = control.lqr(s["Ac"], s["B"], s["Q"], s["R"], s["N"])
        tol_s, tol_k = lqr_tols(s["Ac"], s["B"], s["Q"], s["R"], s["N"], K, S)
        _close(out["K_c"][i, :m, :n], K, tol_k)
        _close(out["S_c"][i, :n, :n], S, tol_s)
        _eig_close(out["E_c"][i], E)
        K, S, E = control.dlqr(s["Ad"], s["B"], s["Q"], s["R"], s["N"])
        tol_s, tol_k = dlqr_tols(s["Ad"], s["B"], s["Q"], s["R"], s["N"], K, S)
        _close(out["K_d"][i, :m, :n], K, tol_k)
        _close(out["S_d"][i, :n, :n], S, tol_s)
        _eig_close(out["E_d"][i], E)


def test_dlqe_matches_python_control(gains):
    systems, out = gains
    for i, s in enumerate(systems):
        n, p = s["C"].shape[1], s["C"].shape[0]
        L, Pr, E = control.dlqe(s["Ad"], s["G"], s["C"], s["QN"], s["RN"])
        tol_p, tol_l = dlqe_tols(s["Ad"], s["G"], s["C"], s["QN"], s["RN"], L, Pr)
        _close(out["L"][i, :n, :p], L, tol_l)
        _close(out["P"][i, :n, :n], Pr, tol_p)
        _eig_close(out["E_e"][i], E)


def test_kalman_filter_gain_form(gains):
    """Filter form of eq. 49: Kf = P C^T (C P C^T + RN)^-1 with P a priori; A Kf is dlqe's predictor gain,
    eig((I - Kf C) A) = eig(A - L C); and P is the fixed point of the predict/update covariance recursion."""
    systems, out = gains
    for i, s in enumerate(systems):
        A, C, G, QN, RN = s["Ad"], s["C"], s["G"], s["QN"], s["RN"]
        n, p = C.shape[1], C.shape[0]
        L, Pr, E = control.dlqe(A, G, C, QN, RN)
        tol_p, tol_l = dlqe_tols(A, G, C, QN, RN, L, Pr)
        Kf = out["Kf"][i, :n, :p]
        _close(Kf, Pr @ C.T @ np.linalg.inv(C @ Pr @ C.T + RN), tol_l)
        _close(A @ Kf, L, tol_l)
        _eig_close(out["E_f"][i], np.linalg.eigvals((np.eye(n) - Kf @ C) @ A))
        _eig_close(out["E_f"][i], E)
        Ppost = (np.eye(n) - Kf @ C) @ Pr
        _close(A @ Ppost @ A.T + G @ QN @ G.T, Pr, tol_p)


def test_monospinner_lqr_and_zoh():
    """The 7-state reduced Monospinner A_c (eigenvalues +-25.65i, 0: imaginary axis) at 1 kHz."""
    A = np.array([[0, 0, 0, -0.11, 0, 0, 4.63], [0, 0, 25.65, 1, 0, 0, 0], [0, -25.65, 0, 0, 1, 0, 0],
                  [0, 0, 0, -3.41, -16.64, 1.48, -8.95], [0, 0, 0, 19.89, 0.64, 10.94, -66.19],
                  [0, 0, 0, 0.04, -6.78, -0.53, 3.22], [0, 0, 0, 0, 0, 0, -13.33]])
    B = np.zeros((7, 1))
    B[6, 0] = 13.33
    Q, R = np.diag([1, 10, 10, 1, 1, 1, 0.1]), np.eye(1)
    Ad, Bd = discretize_zoh(A, B, 1e-3)
    ref = ss.cont2discrete((A, B, np.eye(7), np.zeros((7, 1))), 1e-3, method="zoh")
    np.testing.assert_allclose(Ad, ref[0], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(Bd, ref[1], rtol=1e-12, atol=1e-14)
    f = jax.jit(lambda A, B, Ad, Bd: (lqr(A, B, Q, R), dlqr(Ad, Bd, Q, R)))
    (Kc, Sc, Ec), (Kd, Sd, Ed) = f(A, B, Ad, Bd)
    Kc_ref, Sc_ref, _ = control.lqr(A, B, Q, R)
    Kd_ref, Sd_ref, _ = control.dlqr(ref[0], ref[1], Q, R)
    tol_s, tol_k = lqr_tols(A, B, Q, R, np.zeros((7, 1)), Kc_ref, Sc_ref)
    _close(np.asarray(Kc), Kc_ref, tol_k)
    _close(np.asarray(Sc), Sc_ref, tol_s)
    tol_s, tol_k = dlqr_tols(ref[0], ref[1], Q, R, np.zeros((7, 1)), Kd_ref, Sd_ref)
    _close(np.asarray(Kd), Kd_ref, tol_k)
    _close(np.asarray(Sd), Sd_ref, tol_s)
    assert (np.asarray(Ec).real < 0).all() and (np.abs(np.asarray(Ed)) < 1).all()


def test_discretize_zoh_matches_scipy_batched():
    rng = np.random.default_rng(3)
    A = rng.standard_normal((6, 5, 5))
    B = rng.standard_normal((6, 5, 2))
    dts = np.array([1e-3, 1e-2, 0.05, 0.1, 0.5, 1.0])
    Ad, Bd = jax.jit(discretize_zoh)(A, B, dts)
    for i in range(6):
        ref = ss.cont2discrete((A[i], B[i], np.eye(5), np.zeros((5, 2))), dts[i], method="zoh")
        np.testing.assert_allclose(Ad[i], ref[0], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(Bd[i], ref[1], rtol=1e-10, atol=1e-12)
    # gradient w.r.t. dt: d/dt expm(A dt) = A expm(A dt)
    g = jax.grad(lambda dt: jnp.sum(discretize_zoh(A[0], B[0], dt)[0]))(0.1)
    np.testing.assert_allclose(g, np.sum(A[0] @ sl.expm(A[0] * 0.1)), rtol=1e-8)
