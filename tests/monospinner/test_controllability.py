"""Controllability (Section 3.2, Appendices A-B): the paper vehicle's verdicts, and the three special cases of
Section 3.2.3 with concrete numbers checked against the closed forms of Appendix B.

Case vehicles are near the paper vehicle (m = 0.208 kg, kappa ~ 1.65 cm, K ~ 7e-5, inertias of the order of
1e-3 kg m^2) and have no propeller inertia, as (40) assumes. The closed forms are evaluated from the computed
hover solution only through alpha = p_B / omega, beta = r_B / omega (B.16), omega, f and the vehicle constants.

Findings while checking Appendix B against the numbers (see the individual tests):
* (B.17), (B.18), (B.19), (B.21), (B.28) and (B.31) hold as printed (with R^BC of (B.15), alpha = -sin(mu)).
* (B.25)/(B.26): the OCR's ``r_2`` reads ``alpha`` (``3 D alpha^2``, ``2 D alpha^2``); with that, (B.25) is the
  controllability matrix of (A_S^B, B_S^B) entry by entry.
* (B.45): ``kappa`` must be ``k = K / Theta`` (ERRATA); the numbers give k omega^2 / f, not kappa omega^2 / f.
* (B.42) holds as printed with r_1, r_2, r_3 the first row of R^BC.
"""

from __future__ import annotations

import numpy as np
import pytest

from mcdesign.monospinner.controllability import U_s, controllability_matrix, pbh_test
from mcdesign.monospinner.linear import reduce_yaw
from tests.conftest import hover_chain, make_vehicle

pytestmark = pytest.mark.numerics

M, G, KAPPA = 0.208, 9.81, 0.0165


def _np(st):
    return {k: np.asarray(v) for k, v in st.items()}


def _pbh_sigma(A, B, lam):
    """Smallest singular value of [lam I - A, B] relative to ||[A, B]|| (scipy-free, exact lam)."""
    A = np.asarray(A)
    B = np.asarray(B).reshape(A.shape[0], -1)
    M_ = np.hstack([lam * np.eye(A.shape[0]) - A, B])
    return np.linalg.svd(M_, compute_uv=False)[-1] / np.linalg.norm(np.hstack([A, B]), 2)


# ----------------------------------------------------------------------------------------------------------
# The paper vehicle
# ----------------------------------------------------------------------------------------------------------


def test_full_system_not_stabilizable_zero_columns(paper_design):
    """3.2.1: the s_z and psi columns (3rd and 9th) of A are zero, so [-A, B] has rank <= 11 at lambda = 0."""
    A, B = np.asarray(paper_design.lin.A), np.asarray(paper_design.lin.B)
    assert np.all(A[:, 2] == 0) and np.all(A[:, 8] == 0)
    assert np.linalg.matrix_rank(np.hstack([-A, B[:, None]]), tol=1e-9 * np.linalg.norm(A)) == 11
    res = pbh_test(A, B)
    assert not res.stabilizable and not res.controllable
    # the failing modes are the eigenvalue 0 ones
    assert np.all(np.abs(res.eigenvalues[res.sigma_min < 1e-9]) < 1e-6)


def test_paper_A_c_B_c_controllable_at_exact_eigenvalues(paper_design):
    """PBH at the exact spectrum {0, +-omega i, spec(A_S^C), -1/tau} (known from the block structure), not at
    numerically computed eigenvalues; and the code's own verdicts agree."""
    lin, eq = paper_design.lin, paper_design.eq
    w = float(eq.omega)
    spec = [0.0, 1j * w, -1j * w, -1.0 / 0.075] + list(np.linalg.eigvals(np.asarray(lin.A_S_C)))
    for lam in spec:
        assert _pbh_sigma(lin.A_c, lin.B_c, lam) > 1e-6, lam
    res = pbh_test(lin.A_c, lin.B_c)
    assert res.controllable and res.stabilizable
    assert bool(paper_design.controllable)
    # (A_11, B_1) too (the motor adds a stable, controllable mode only)
    _, _, A11, B1 = reduce_yaw(lin.A, lin.B)
    assert pbh_test(A11, B1).controllable


def test_paper_structured_tests_equivalent_to_pbh(paper_design):
    """Appendix A: rank U_0 <-> rank [-A_11, B_1]; rank U_i <-> rank [i w I - A_11, B_1]; U_s <-> eig A_S^C."""
    lin, eq = paper_design.lin, paper_design.eq
    st = {k: np.asarray(v) for k, v in paper_design.structured.items()}
    w = float(eq.omega)
    _, _, A11, B1 = reduce_yaw(lin.A, lin.B)
    assert st["sigma_U0"] > 1e-4 and _pbh_sigma(A11, B1, 0.0) > 1e-6
    assert st["sigma_Ui"] > 1e-4 and _pbh_sigma(A11, B1, 1j * w) > 1e-6
    assert st["sigma_ctrb_S"] > 1e-5
    for lam in np.linalg.eigvals(np.asarray(lin.A_S_C)):
        assert np.linalg.svd(np.asarray(U_s(lin.A_S_C, lin.B_S_C, lam)), compute_uv=False)[-1] > 1e-3
    # U_0 as defined in (37), built here by hand
    A_S, B_S = np.asarray(lin.A_S_C), np.asarray(lin.B_S_C)
    U0 = np.zeros((4, 4))
    U0[:3, 0] = [float(eq.v_C[1]), 0, 0]
    U0[:3, 1:] = -A_S.T
    U0[3, 0] = float(eq.n_P_C[2]) / M
    U0[3, 1:] = B_S
    assert st["det_U0"] == pytest.approx(np.linalg.det(U0), rel=1e-12)


def test_controllability_matrix(paper_design):
    A_S, B_S = np.asarray(paper_design.lin.A_S_C), np.asarray(paper_design.lin.B_S_C)
    np.testing.assert_allclose(np.asarray(controllability_matrix(A_S, B_S)),
                               np.stack([B_S, A_S @ B_S, A_S @ A_S @ B_S], 1), rtol=1e-12)


def test_pbh_robust_to_jordan_chains():
    """A nilpotent Jordan chain driven at its end is controllable; cut the input and it is not. The computed
    eigenvalues of a 3-chain scatter by ~eps^(1/3); the verdict must not."""
    A = np.diag([1.0, 1.0], 1) * 25.0 + 1e-14 * np.random.default_rng(0).normal(size=(3, 3))
    assert pbh_test(A, np.array([0.0, 0.0, 1.0])).controllable
    assert not pbh_test(A, np.array([1.0, 0.0, 0.0])).stabilizable
    assert len(pbh_test(A, np.array([0.0, 0.0, 1.0])).sigma_min) == 3


# ----------------------------------------------------------------------------------------------------------
# Case 1: planar vehicle, I = diag(Tx, Ty, Tx + Ty), r_P = (l, 0, 0), drag (41) about z only.
# ----------------------------------------------------------------------------------------------------------

CASE1 = dict(Tx=1.0e-3, Ty=3.0e-3, l=0.18, K=7.0e-5)


@pytest.fixture(scope="module", params=[CASE1, dict(Tx=2.0e-3, Ty=2.0e-3, l=0.12, K=9.0e-5),
                                        dict(Tx=3.0e-3, Ty=1.5e-3, l=0.15, K=6.0e-5)],
                ids=["Tx<Ty", "flat_plate", "Tx>Ty"])
def case1(request):
    c = request.param
    p = make_vehicle(inertia=[c["Tx"], c["Ty"], c["Tx"] + c["Ty"]], r_P=[c["l"], 0, 0], drag=[0, 0, c["K"]],
                     kappa=KAPPA, I_P=0.0)
    h, eq, lin, st = hover_chain(p, drag="axis")
    assert bool(h.ok)
    w = float(h.omega)
    pb, qb, rb = np.asarray(h.omega_BE_B)
    Tx, Ty, K = c["Tx"], c["Ty"], c["K"]
    cf = dict(w=w, f=float(h.f), alpha=pb / w, beta=rb / w, D=(Tx - Ty) / (Tx + Ty), k=K / (Tx + Ty), qb=qb, **c)
    return p, h, eq, lin, cf, _np(st)


def test_case1_hover_is_B7_with_K(case1):
    """(B.7) with the K that the print drops (ERRATA): r_B = sqrt(kappa f / K), p_B = (l / Ty) sqrt(K f / kappa);
    q_B = 0; and (11): f = m g omega / r_B."""
    p, h, eq, lin, c, st = case1
    f = c["f"]
    assert c["qb"] == pytest.approx(0.0, abs=1e-12)
    assert c["beta"] * c["w"] == pytest.approx(np.sqrt(KAPPA * f / c["K"]), rel=1e-10)
    assert c["alpha"] * c["w"] == pytest.approx(c["l"] / c["Ty"] * np.sqrt(c["K"] * f / KAPPA), rel=1e-10)
    assert f == pytest.approx(M * G / c["beta"], rel=1e-12)
    assert c["alpha"] > 0 and c["beta"] > 0


def test_case1_c_frame_is_B15(case1):
    """R^BC = R_y(mu) with alpha = -sin mu, beta = cos mu (B.15); n_P^C = (-alpha, 0, beta)."""
    p, h, eq, lin, c, st = case1
    a, b = c["alpha"], c["beta"]
    R_BC = np.array([[b, 0, a], [0, 1, 0], [-a, 0, b]])
    np.testing.assert_allclose(np.asarray(eq.R_CB).T, R_BC, atol=1e-12)
    np.testing.assert_allclose(np.asarray(eq.n_P_C), [-a, 0, b], atol=1e-12)


def test_case1_A_S_B_S_closed_forms_B17_B18(case1):
    p, h, eq, lin, c, st = case1
    a, b, D, k, w, f = c["alpha"], c["beta"], c["D"], c["k"], c["w"], c["f"]
    A_S = w * np.array([[-2 * k * b * a**2, -b**2 - D * a**2, 2 * k * b**2 * a],
                        [b**2 - a**2, 0.0, 2 * b * a],
                        [2 * k * b**2 * a, -b * a + D * b * a, -2 * k * b**3]])
    B_S = w**2 / f * np.array([-k * b**2 * a, -b * a, k * b**3])
    np.testing.assert_allclose(np.asarray(lin.A_S_C), A_S, rtol=1e-9, atol=1e-9 * w)
    np.testing.assert_allclose(np.asarray(lin.B_S_C), B_S, rtol=1e-9, atol=1e-9 * w**2 / f)


def test_case1_determinants_B19_B21_B28(case1):
    p, h, eq, lin, c, st = case1
    a, b, D, k, w, f = c["alpha"], c["beta"], c["D"], c["k"], c["w"], c["f"]
    det_U0 = -2 * k * b**4 * w**3 / M * (b**2 + a**2) ** 2  # (B.19)
    det_Ui = -1j * b * a * w**4 / f * (-(b**2 + D * a**2 - 1))  # (B.21)
    det_C = k * b**5 * a**2 * w**9 / f**3 * (D * a**2 + b**2 + k**2 * b**2)  # (B.28)
    assert st["det_U0"] == pytest.approx(det_U0, rel=1e-8)
    assert abs(st["det_Ui"] - det_Ui) <= 1e-8 * abs(det_Ui)
    assert st["det_ctrb_S"] == pytest.approx(det_C, rel=1e-8)
    # all three non-zero: the reduced pair is controllable here (so stabilizable)
    assert min(st["sigma_U0"], st["sigma_Ui"], st["sigma_ctrb_S"]) > 1e-6


def test_case1_controllability_matrix_B25_with_r2_read_as_alpha(case1):
    """(B.25) in the B frame, with the OCR's ``r_2`` read as alpha; det C is frame-independent (= (B.28))."""
    p, h, eq, lin, c, st = case1
    a, b, D, k, w, f = c["alpha"], c["beta"], c["D"], c["k"], c["w"], c["f"]
    pb, rb = a * w, b * w
    A_SB = np.array([[0, -rb, 0], [rb, 0, pb], [0, D * pb, -2 * k * rb]])  # (B.8)
    B_SB = np.array([0, -c["l"] / c["Ty"], KAPPA / (c["Tx"] + c["Ty"])])
    C = np.stack([B_SB, A_SB @ B_SB, A_SB @ A_SB @ B_SB], 1)
    B25 = b * w**2 / f * np.array([
        [0, b * a * w, -k * b**2 * a * w**2],
        [-a, k * b * a * w, a * w**2 * (b**2 - D * a**2 - 2 * k**2 * b**2)],
        [k * b, -(D * a**2 + 2 * k**2 * b**2) * w, k * b * w**2 * (3 * D * a**2 + 4 * k**2 * b**2)]])
    np.testing.assert_allclose(C, B25, rtol=1e-9, atol=1e-9 * np.abs(B25).max())
    # (B.10): B_S^B = (0, -p r / f, k r^2 / f), by (B.5)-(B.6)
    np.testing.assert_allclose(B_SB, [0, -pb * rb / f, k * rb**2 / f], rtol=1e-9)
    R_CB = np.asarray(eq.R_CB)
    np.testing.assert_allclose(R_CB @ A_SB @ R_CB.T, np.asarray(lin.A_S_C), atol=1e-9 * w)


def test_case1_characteristic_polynomial_B31_and_stabilizable(case1):
    p, h, eq, lin, c, st = case1
    a, b, D, k, w = c["alpha"], c["beta"], c["D"], c["k"], c["w"]
    poly = np.poly(np.asarray(lin.A_S_C))
    np.testing.assert_allclose(poly, [1, 2 * k * b * w, (b**2 - a**2 * D) * w**2, 2 * k * b**3 * w**3], rtol=1e-9)
    _, _, A11, B1 = reduce_yaw(lin.A, lin.B)
    assert pbh_test(A11, B1).stabilizable
    assert pbh_test(lin.A_c, lin.B_c).stabilizable
    assert not pbh_test(lin.A, lin.B).stabilizable  # the full system never is (3.2.1)


# ----------------------------------------------------------------------------------------------------------
# Case 2: cylinder-like, I = diag(Phi, Theta, Theta), K_d = diag(J, K, K), r_P = (l, 0, 0), drag (7).
# ----------------------------------------------------------------------------------------------------------

CASE2 = dict(Phi=1.2e-3, Theta=3.0e-3, J=6.0e-5, K=7.0e-5, l=0.03)


@pytest.fixture(scope="module", params=[CASE2, dict(Phi=2.0e-3, Theta=2.0e-3, J=7e-5, K=7e-5, l=0.02)],
                ids=["cylinder", "sphere"])
def case2(request):
    c = request.param
    p = make_vehicle(inertia=[c["Phi"], c["Theta"], c["Theta"]], r_P=[c["l"], 0, 0], drag=[c["J"], c["K"], c["K"]],
                     kappa=KAPPA, I_P=0.0, max_thrust=10.0)
    h, eq, lin, st = hover_chain(p)
    assert bool(h.ok)
    return p, h, eq, lin, c, _np(st)


def test_case2_hover_closed_form(case2):
    """From (B.32)-(B.34) with p_B = 0: q = -l f / (K w), r = kappa f / (K w), so w^2 = f sqrt(l^2 + kappa^2) / K
    and with (11) f = m g sqrt(l^2 + kappa^2) / kappa (derived here; the paper gives no closed form)."""
    p, h, eq, lin, c, st = case2
    pb, qb, rb = np.asarray(h.omega_BE_B)
    f, w = float(h.f), float(h.omega)
    assert pb == pytest.approx(0.0, abs=1e-10)
    assert f == pytest.approx(M * G * np.hypot(c["l"], KAPPA) / KAPPA, rel=1e-10)
    assert qb == pytest.approx(-c["l"] * f / (c["K"] * w), rel=1e-10)
    assert rb == pytest.approx(KAPPA * f / (c["K"] * w), rel=1e-10)


def test_case2_A_S_B42_and_B_S_B45_with_k(case2):
    p, h, eq, lin, c, st = case2
    w, f = float(h.omega), float(h.f)
    r1, r2, r3 = np.asarray(eq.R_CB).T[0]  # first row of R^BC (B.35)
    k, j, cc = c["K"] / c["Theta"], c["J"] / c["Phi"], (c["Phi"] - c["Theta"]) / c["Theta"]
    B42 = w * np.array([
        [-k + cc * r1 * r2 + r1**2 * (k - j), r2**2 * cc + r1 * r2 * (k - j), r2 * r3 * cc],
        [-r1**2 * cc + r1 * r2 * (k - j), -k - cc * r1 * r2 + r2**2 * (k - j), r1 * r3 * cc],
        [0.0, 0.0, -2 * k]])
    np.testing.assert_allclose(np.asarray(lin.A_S_C), B42, atol=1e-9 * w)
    # (B.45) with kappa -> k = K / Theta (ERRATA)
    np.testing.assert_allclose(np.asarray(lin.B_S_C), [0, 0, k * w**2 / f], atol=1e-9 * w**2 / f)
    assert abs(KAPPA - k) > 0.1 * k  # the two readings are distinguishable with these numbers


def test_case2_not_stabilizable(case2):
    p, h, eq, lin, c, st = case2
    w = float(h.omega)
    assert st["sigma_Ui"] < 1e-12  # det U_i = 0 (B.46)
    assert abs(st["det_Ui"]) < 1e-10 * np.prod(np.linalg.norm(st["Ui"], axis=0))
    _, _, A11, B1 = reduce_yaw(lin.A, lin.B)
    assert _pbh_sigma(A11, B1, 1j * w) < 1e-12  # PBH fails at +-omega i
    assert _pbh_sigma(A11, B1, -1j * w) < 1e-12
    assert not pbh_test(A11, B1).stabilizable
    assert not pbh_test(lin.A_c, lin.B_c).stabilizable


# ----------------------------------------------------------------------------------------------------------
# Case 3: r_P = 0, I = diag(Tx, Ty, Tz), drag (7).
# ----------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def case3():
    K = np.array([6.5e-5, 7.0e-5, 7.5e-5])
    p = make_vehicle(inertia=[1.0e-3, 3.0e-3, 3.5e-3], r_P=[0, 0, 0], drag=K, kappa=KAPPA, I_P=0.0)
    h, eq, lin, st = hover_chain(p)
    assert bool(h.ok)
    return p, h, eq, lin, K, _np(st)


def test_case3_hover_and_frames(case3):
    """(p, q, r) = (0, 0, sqrt(kappa f / K_zz)), f = m g; R^BC = I (B.3)."""
    p, h, eq, lin, K, st = case3
    f = float(h.f)
    assert f == pytest.approx(M * G, rel=1e-12)
    np.testing.assert_allclose(np.asarray(h.omega_BE_B), [0, 0, np.sqrt(KAPPA * f / K[2])], atol=1e-10)
    np.testing.assert_allclose(np.asarray(eq.R_CB), np.eye(3), atol=1e-12)


def test_case3_A_S_B50_and_not_stabilizable(case3):
    p, h, eq, lin, K, st = case3
    T = np.array([1.0e-3, 3.0e-3, 3.5e-3])
    w, rb = float(h.omega), float(h.omega_BE_B[2])
    kx, ky, kz = K / T
    a, b = (T[1] - T[2]) / T[0], (T[2] - T[0]) / T[1]
    # (B.50); the z-entry of d(-|w| K w)/dw at (0, 0, r) is -2 K_zz r, i.e. -2 k_z w (the print's -k_z w drops
    # the factor 2 from differentiating |w| w_z; the x and y entries are -k w as printed).
    A_S = np.array([[-kx * w, a * rb, 0], [b * rb, -ky * w, 0], [0, 0, -2 * kz * w]])
    np.testing.assert_allclose(np.asarray(lin.A_S_C), A_S, atol=1e-10 * w)
    np.testing.assert_allclose(np.asarray(lin.B_S_C), [0, 0, KAPPA / T[2]], atol=1e-12)
    assert st["det_Ui"] == 0 and st["sigma_Ui"] < 1e-14
    _, _, A11, B1 = reduce_yaw(lin.A, lin.B)
    assert _pbh_sigma(A11, B1, 1j * w) < 1e-12
    assert not pbh_test(A11, B1).stabilizable
    assert not pbh_test(lin.A_c, lin.B_c).stabilizable
