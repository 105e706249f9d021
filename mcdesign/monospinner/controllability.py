"""Controllability tests of Section 3.2 and Appendix A: the PBH test (35), the equivalent tests U_0, U_i, U_s
(37)-(39), and the verdicts of the paper.

The PBH test evaluates ``sigma_min([lambda I - A, B]) / ||[A, B]||`` at each eigenvalue. Eigenvalues that are
repeated or nearly repeated (the Monospinner's A has Jordan chains at 0 and +-omega_bar i, whose computed
eigenvalues scatter by ~eps^(1/3)) are first clustered and the test is evaluated at the cluster mean, which is
accurate to rounding; one smallest singular value is reported per mode.

``jnp.linalg.eig`` runs on the CPU only; the structured tests (:func:`structured_tests`) need no eigenvalues and
run anywhere (they are what a GPU sweep uses).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

__all__ = ["PBHResult", "pbh_test", "structured_tests", "controllability_matrix", "RANK_TOL"]

RANK_TOL = {np.dtype("float64"): 1e-9, np.dtype("float32"): 1e-4}


class PBHResult(NamedTuple):
    eigenvalues: np.ndarray  # clustered eigenvalues (one per mode, with multiplicity)
    sigma_min: np.ndarray  # relative smallest singular value of [lambda I - A, B] per mode
    controllable: bool
    stabilizable: bool


def _cluster(ev: np.ndarray, tol: float) -> np.ndarray:
    """Replace each group of eigenvalues closer than ``tol`` by the group's mean."""
    out = ev.copy()
    used = np.zeros(len(ev), bool)
    for i in range(len(ev)):
        if used[i]:
            continue
        group = np.flatnonzero(~used & (np.abs(ev - ev[i]) < tol))
        out[group] = ev[group].mean()
        used[group] = True
    return out


def pbh_test(A, B, *, rank_tol: float | None = None, stability_margin: float = 1e-9) -> PBHResult:
    """PBH test of the pair (A, B) (host computation, float64).

    ``controllable``: every mode passes; ``stabilizable``: every mode with real part >= -stability_margin
    (scaled by ||A||) passes.
    """
    A = np.asarray(A, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64).reshape(A.shape[0], -1)
    tol = RANK_TOL[np.dtype("float64")] if rank_tol is None else rank_tol
    n = A.shape[0]
    scale = max(float(np.linalg.norm(np.hstack([A, B]), 2)), 1e-300)
    ev = _cluster(np.linalg.eigvals(A), 1e-4 * scale)
    sig = np.array([np.linalg.svd(np.hstack([lam * np.eye(n) - A, B]), compute_uv=False)[-1] for lam in ev]) / scale
    passes = sig > tol
    unstable = ev.real >= -stability_margin * scale
    return PBHResult(ev, sig, bool(np.all(passes)), bool(np.all(passes | ~unstable)))


def controllability_matrix(A, B):
    """``[B, AB, ..., A^(n-1) B]`` (single input)."""
    cols = [B]
    for _ in range(A.shape[0] - 1):
        cols.append(A @ cols[-1])
    return jnp.stack(cols, axis=-1)


def _finite_or_zero(M):
    """LAPACK must never see NaN: iterative routines (SVD, eig) on NaN can stall XLA's CPU runtime."""
    return jnp.where(jnp.all(jnp.isfinite(M)), M, jnp.zeros_like(M))


def _sigma_min_rel(M):
    ok = jnp.all(jnp.isfinite(M))
    s = jnp.linalg.svd(_finite_or_zero(M), compute_uv=False)
    return jnp.where(ok, s[-1] / jnp.maximum(s[0], jnp.finfo(s.dtype).tiny), jnp.nan)


def structured_tests(A_S_C, B_S_C, v_bar_y, n_P_z_C, mass, omega_bar) -> dict:
    """(37)-(39): ``U_0``, ``U_i`` and the controllability matrix of ``(A_S^C, B_S^C)``, with determinants and
    relative smallest singular values (JAX; jit/vmap-able; no eigenvalues needed).

    ``(A_11, B_1)`` is controllable iff ``U_0`` and ``U_i`` have full rank and ``(A_S^C, B_S^C)`` is controllable
    (when spec(A_S^C) avoids 0 and +-omega_bar i, Appendix A). Stabilizability needs the last test only for the
    eigenvalues of ``A_S^C`` with non-negative real part (see :func:`pbh_test`).
    """
    dt = A_S_C.dtype
    z = jnp.zeros((), dt)
    V0 = jnp.stack([v_bar_y, z, z])
    U0 = jnp.block([[V0[:, None], -A_S_C.T], [jnp.reshape(n_P_z_C / mass, (1, 1)), B_S_C[None, :]]])
    ct = jnp.complex128 if dt == jnp.float64 else jnp.complex64
    Vi = jnp.array([1.0, -1.0j, 0.0], ct)
    top = jnp.concatenate([Vi[:, None], 1j * omega_bar * jnp.eye(3, dtype=ct) - A_S_C.T.astype(ct)], axis=1)
    bottom = jnp.concatenate([jnp.zeros((1, 1), ct), B_S_C[None, :].astype(ct)], axis=1)
    Ui = jnp.concatenate([top, bottom], axis=0)
    C = controllability_matrix(A_S_C, B_S_C)
    return {
        "U0": U0, "Ui": Ui, "ctrb_S": C,
        "det_U0": jnp.linalg.det(_finite_or_zero(U0)), "det_Ui": jnp.linalg.det(_finite_or_zero(Ui)),
        "det_ctrb_S": jnp.linalg.det(_finite_or_zero(C)),
        "sigma_U0": _sigma_min_rel(U0), "sigma_Ui": _sigma_min_rel(Ui), "sigma_ctrb_S": _sigma_min_rel(C),
    }


def U_s(A_S_C, B_S_C, lam):
    """(39): ``[lambda I - A_S^C, B_S^C]`` (3 x 4, complex)."""
    ct = jnp.complex128 if A_S_C.dtype == jnp.float64 else jnp.complex64
    return jnp.concatenate([lam * jnp.eye(3, dtype=ct) - A_S_C.astype(ct), B_S_C[:, None].astype(ct)], axis=1)
