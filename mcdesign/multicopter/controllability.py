"""The PBH controllability test (35) of a multi-input pair, as a pure JAX function (jit, vmap; the eigenvalues
need ``jnp.linalg.eig``, which runs on the CPU).

``sigma_min([lambda I - A, B]) / ||[A, B]||`` at each eigenvalue of ``A``. Repeated or nearly repeated
eigenvalues (the Jordan chains at 0 and +-omega_bar i of (35), whose computed eigenvalues scatter by about
eps^(1/3)) are first replaced by the mean of their cluster (every eigenvalue within ``1e-4 ||[A, B]||``), as
:func:`mcdesign.monospinner.controllability.pbh_test` does on the host.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Complex, Float

__all__ = ["PBH", "pbh"]


class PBH(NamedTuple):
    eigenvalues: Complex[Array, " n"]  # clustered eigenvalues of A
    sigma_min: Float[Array, " n"]  # relative smallest singular value of [lambda I - A, B] per eigenvalue
    controllable: Bool[Array, ""]  # every mode passes
    stabilizable: Bool[Array, ""]  # every mode with real part >= -1e-9 ||[A, B]|| passes


def pbh(A: Float[Array, "n n"], B: Float[Array, "n m"], rank_tol: float | None = None) -> PBH:
    """The PBH test of ``(A, B)``; ``rank_tol`` defaults to 1e-9 (float64) or 1e-4 (float32)."""
    dt = A.dtype
    tol = (1e-9 if dt == jnp.float64 else 1e-4) if rank_tol is None else rank_tol
    ok = jnp.all(jnp.isfinite(A)) & jnp.all(jnp.isfinite(B))
    A = jnp.where(ok, A, jnp.zeros_like(A))
    B = jnp.where(ok, B, jnp.zeros_like(B))
    n = A.shape[0]
    scale = jnp.maximum(jnp.linalg.norm(jnp.concatenate([A, B], axis=1), 2), jnp.finfo(dt).tiny)
    ev = jnp.linalg.eigvals(A)
    near = jnp.abs(ev[:, None] - ev[None, :]) < 1e-4 * scale
    ev = jnp.sum(near * ev[None, :], axis=1) / jnp.sum(near, axis=1)
    ct = ev.dtype
    eye = jnp.eye(n, dtype=ct)

    def sigma(lam):
        M = jnp.concatenate([lam * eye - A.astype(ct), B.astype(ct)], axis=1)
        return jnp.linalg.svd(M, compute_uv=False)[-1]

    sig = jax.vmap(sigma)(ev) / scale
    passes = sig > tol
    unstable = ev.real >= -1e-9 * scale
    return PBH(ev, sig, ok & jnp.all(passes), ok & jnp.all(passes | ~unstable))
