"""Hover solution (11)-(12), the C frame (13)-(14) and the equilibrium (27).

The unknowns of (11)-(12) are ``omega_bar_BE^B`` and ``Omega_bar``; eliminating the thrust with (11),
``f_bar = m g |w| / (n_P . w)``, and ``n_P . omega_PE = -sqrt(f_bar / kappa_f)`` (the sign convention of
:mod:`mcdesign.monospinner.dynamics`) leaves the three torque equations (12) in the three body rates. They are solved by a
damped Newton method with a fixed iteration count (so that it vmaps without lanes waiting for each other),
from the planar closed form (B.7) (with the K that the printed (B.7) drops) generalized to any propeller
offset, plus two scaled restarts.

Several solutions may exist (the paper vehicle has a second, unstable one needing about 15.5 N); among the
converged, physical candidates the *lowest-thrust* one is returned. A design has a hover solution
(``ok``) only if Newton converged, the thrust is positive and at most ``max_thrust``, and the propeller turns
the thrust-producing way.

Derivatives: the returned rates are differentiable by the implicit function theorem (one Newton correction
with a stopped Jacobian at the converged root), never by unrolling the iterations.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .dynamics import (
    DEFAULT_OPTIONS,
    ModelOptions,
    body_terms,
    euler_torque,
    propeller_speed,
    rotor_terms,
    spin_of_thrust,
    tiny,
)
from .vehicle import VehicleParams

__all__ = ["HoverSolution", "Equilibrium", "hover_residual", "planar_initial_guess", "solve_hover",
           "c_frame", "equilibrium", "HOVER_REASONS"]

HOVER_REASONS = {
    0: "",
    1: "Newton iteration did not converge: no hover solution near the initial guesses",
    2: "hover needs non-positive thrust (n_P . omega_bar <= 0): the propeller cannot hold this design up",
    3: "hover thrust exceeds max_thrust",
    4: "non-finite vehicle parameters",
}


class HoverSolution(NamedTuple):
    """The hover solution of (11)-(12) (overbar quantities of the paper)."""

    omega_BE_B: Float[Array, "3"]  # omega_bar_BE^B [rad/s]
    Omega: Float[Array, ""]  # propeller speed relative to the body [rad/s]
    f: Float[Array, ""]  # hover thrust f_bar_P [N]
    omega: Float[Array, ""]  # |omega_bar| [rad/s]
    n_a_B: Float[Array, "3"]  # (9) averaged thrust direction
    ok: Bool[Array, ""]
    code: Int[Array, ""]  # key of HOVER_REASONS
    residual: Float[Array, ""]  # relative torque residual of (12)


class Equilibrium(NamedTuple):
    """The C frame (13)-(14) and the twelve-state equilibrium (27)."""

    R_CB: Float[Array, "3 3"]
    n_P_C: Float[Array, "3"]
    s_C: Float[Array, "3"]
    v_C: Float[Array, "3"]
    x: Float[Array, "12"]  # state (32) at equilibrium: (s, v, phi, theta, psi, p, q, r)
    f: Float[Array, ""]
    omega: Float[Array, ""]


def _thrust(p: VehicleParams, w):
    nw = p.n_P_B @ w
    safe = jnp.where(nw > 0, nw, 1.0)
    return p.mass * p.gravity * jnp.linalg.norm(w) / safe  # (11)


def hover_residual(w, p: VehicleParams, opts: ModelOptions = DEFAULT_OPTIONS):
    """(12) with (11) substituted at the body rate ``w`` [rad/s] in B: ``omega x h - r_P x n_P f - kappa f n_P -
    tau_d``, divided by the torque scale ``m g (|r_P| + kappa)`` (dimensionless). It is the right-hand side of
    Euler's equation (2) at ``omega_dot = 0`` with the sign reversed (:func:`mcdesign.monospinner.dynamics.euler_torque`
    in its array form, of the rotor's :func:`~mcdesign.monospinner.dynamics.rotor_terms` with the spin of
    :func:`~mcdesign.monospinner.dynamics.spin_of_thrust`), the equation of the multicopter's
    :func:`mcdesign.multicopter.hover.torque_balance`."""
    f = _thrust(p, w)
    rotors = rotor_terms(body_terms(p), f, spin_of_thrust(p.thrust_coefficient, f))
    rhs = euler_torque(p.inertia_B, p.drag_B, w, rotors, opts, tiny(w.dtype))
    scale = p.mass * p.gravity * (jnp.linalg.norm(p.r_P_B) + p.torque_to_thrust)
    return -rhs / scale


def planar_initial_guess(p: VehicleParams):
    """(B.7) generalized: ``r = sqrt(kappa f / K)`` about n_P, ``p = (l / Theta_y) sqrt(K f / kappa)`` along the
    horizontal propeller offset, with ``f = m g``, ``K = n_P^T K_d n_P`` and ``Theta_y`` the inertia about
    ``n_P x e_l``."""
    n = p.n_P_B
    r_perp = p.r_P_B - (p.r_P_B @ n) * n
    l = jnp.linalg.norm(r_perp)
    # a perpendicular fallback when the propeller sits on the CoM axis (special case 3)
    alt = jnp.cross(n, jnp.where(jnp.abs(n[0]) < 0.9, jnp.array([1.0, 0, 0]), jnp.array([0, 1.0, 0])).astype(n.dtype))
    e_x = jnp.where(l > 1e-12, r_perp / jnp.where(l > 1e-12, l, 1.0), jnp.cross(alt, n))
    e_y = jnp.cross(n, e_x)
    theta_y = e_y @ p.inertia_B @ e_y
    K = n @ (p.drag_B * n)
    f0 = p.mass * p.gravity
    kap = jnp.maximum(p.torque_to_thrust, 1e-6)
    r0 = jnp.sqrt(kap * f0 / jnp.maximum(K, 1e-12))
    p0 = (l / theta_y) * jnp.sqrt(K * f0 / kap)
    return p0 * e_x + r0 * n


def _newton(p, w0, opts, iterations):
    F = lambda w: hover_residual(w, p, opts)  # noqa: E731

    def body(_, w):
        r = F(w)
        J = jax.jacfwd(F)(w)
        dw = -jnp.linalg.solve(J, r)
        dw = jnp.where(jnp.all(jnp.isfinite(dw)), dw, jnp.zeros_like(dw))
        limit = 0.3 * jnp.linalg.norm(w)
        nrm = jnp.linalg.norm(dw)
        dw = dw * jnp.minimum(1.0, limit / jnp.maximum(nrm, 1e-300))
        w_new = w + dw
        # keep n_P . w > 0 (positive thrust branch of (11))
        return jnp.where(p.n_P_B @ w_new > 0, w_new, w + 0.25 * dw)

    return jax.lax.fori_loop(0, iterations, body, w0)


def _classify(p, w, opts, tol):
    res = jnp.linalg.norm(hover_residual(w, p, opts))
    nw = p.n_P_B @ w
    f = _thrust(p, w)
    finite = jnp.all(jnp.isfinite(w)) & jnp.isfinite(res)
    converged = finite & (res < tol)
    code = jnp.where(~converged, 1, jnp.where(nw <= 0, 2, jnp.where(f > p.max_thrust, 3, 0)))
    return code, res, f


def solve_hover(p: VehicleParams, opts: ModelOptions = DEFAULT_OPTIONS, *, omega_guess=None,
                iterations: int = 40) -> HoverSolution:
    """Solve (11)-(12) for one vehicle (vmap for a batch).

    ``omega_guess`` (optional, rad/s in B, shape ``(3,)`` or ``(k, 3)``) adds starts, e.g. the solutions of
    neighbouring designs for continuation over a grid; NaN rows are ignored. Returns the lowest-thrust physical solution among the starts.
    """
    dtype = p.inertia_B.dtype
    tol = 1e-9 if dtype == jnp.float64 else 2e-4
    params_finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(a)) for a in jax.tree.leaves(p)]))
    g0 = planar_initial_guess(p)
    starts = jnp.stack([g0, 0.8 * g0, 1.25 * g0])
    if omega_guess is not None:
        extra = jnp.asarray(omega_guess, dtype).reshape(-1, 3)
        # NaN rows mean "no guess": replace them by the closed-form guess (LAPACK must never see NaN: batched
        # factorizations of NaN matrices can stall the CPU runtime).
        extra = jnp.where(jnp.all(jnp.isfinite(extra), axis=1, keepdims=True), extra, g0)
        starts = jnp.concatenate([starts, extra], axis=0)
    p_sg = jax.lax.stop_gradient(p)
    ws = jax.vmap(lambda w0: _newton(p_sg, w0, opts, iterations))(starts)
    codes, resids, fs = jax.vmap(lambda w: _classify(p_sg, w, opts, tol))(ws)
    # Lowest thrust among the physical solutions (code 0); else the best-converged candidate for reporting.
    score = jnp.where(codes == 0, fs, jnp.inf)
    best_ok = jnp.argmin(score)
    best_any = jnp.argmin(jnp.where(jnp.isfinite(resids), resids, jnp.inf) + 10.0 * (codes == 1))
    i = jnp.where(jnp.any(codes == 0), best_ok, best_any)
    w_star = ws[i]
    code = jnp.where(params_finite, codes[i], 4)
    ok = code == 0
    # Implicit-function-theorem correction: value unchanged at a root, derivative -J^{-1} dF/dp.
    w_fixed = jax.lax.stop_gradient(w_star)
    J = jax.lax.stop_gradient(jax.jacfwd(lambda w: hover_residual(w, p_sg, opts))(w_fixed))
    J = jnp.where(ok, J, jnp.eye(3, dtype=dtype))
    w_corr = w_fixed - jnp.linalg.solve(J, hover_residual(w_fixed, p, opts))
    w = jnp.where(ok, w_corr, w_fixed)
    f = _thrust(p, w)
    omega = jnp.linalg.norm(w)
    Omega = propeller_speed(p, f, w)
    return HoverSolution(w, Omega, f, omega, w / omega, ok, code, resids[i])


def c_frame(p: VehicleParams, n_a_B) -> Float[Array, "3 3"]:
    """``R^{CB}`` of (13)-(14): rows are the C axes in B; ``n_a^C = e_z``, ``n_P^C = (*, 0, *)`` with
    ``n_P,x^C < 0``. If ``n_P`` is parallel to ``n_a`` (no offset), the C x axis is the projection of B's x."""
    c_z = n_a_B
    cross = jnp.cross(c_z, p.n_P_B)
    nc = jnp.linalg.norm(cross)
    c_y_a = cross / jnp.where(nc > 1e-12, nc, 1.0)
    c_x_a = jnp.cross(c_y_a, c_z)
    flip = c_x_a @ p.n_P_B > 0
    c_x_a = jnp.where(flip, -c_x_a, c_x_a)
    c_y_a = jnp.where(flip, -c_y_a, c_y_a)
    ex = jnp.array([1.0, 0.0, 0.0], dtype=c_z.dtype)
    c_x_b = ex - (ex @ c_z) * c_z
    c_x_b = c_x_b / jnp.linalg.norm(c_x_b)
    c_y_b = jnp.cross(c_z, c_x_b)
    degenerate = nc <= 1e-12
    c_x = jnp.where(degenerate, c_x_b, c_x_a)
    c_y = jnp.where(degenerate, c_y_b, c_y_a)
    return jnp.stack([c_x, c_y, c_z])


def equilibrium(p: VehicleParams, h: HoverSolution) -> Equilibrium:
    """(13)-(15), (25)-(27)."""
    R_CB = c_frame(p, h.n_a_B)
    n_C = R_CB @ p.n_P_B
    w = h.omega
    z = jnp.zeros_like(w)
    vy = -h.f * n_C[0] / (w * p.mass)
    sx = vy / w
    s_C = jnp.stack([sx, z, z])
    v_C = jnp.stack([z, vy, z])
    x = jnp.concatenate([s_C, v_C, jnp.zeros(3, w.dtype), jnp.stack([z, z, w])])
    return Equilibrium(R_CB, n_C, s_C, v_C, x, h.f, w)
