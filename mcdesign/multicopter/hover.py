"""Relaxed hover of a multicopter (Mueller and D'Andrea, IJRR 2016), which generalises the Monospinner's (9)-(12),
the C frame (13)-(14) and the equilibrium (25)-(27).

A relaxed hover is constant in the body frame with the vehicle staying in one place: the body rate
``omega_bar_BE^B = omega n_a`` is parallel to a body-fixed unit vector ``n_a`` that points up (against gravity),
``omega`` [rad/s] the signed spin rate about it (``omega = 0``: the ordinary hover). The unknowns are ``n_a`` (2
degrees of freedom), ``omega`` and the N thrusts; the equations are

* the vertical force balance (10): ``sum_active f_i n_i . n_a = m g``;
* the torque balance (12): ``omega_bar x h(omega_bar, f) = sum_active (r_i x n_i f_i + sigma_i kappa_i f_i n_i)
  + tau_d(omega_bar)``, the right-hand side of Euler's equation (2) at ``omega_dot = 0``
  (:func:`torque_balance`: :func:`mcdesign.monospinner.dynamics.euler_torque` of the rotor sums
  :func:`mcdesign.multicopter.dynamics.rotor_sums`, the equation of the Monospinner's
  :func:`mcdesign.monospinner.hover.hover_residual`).

With N_active working rotors the solutions form an (N_active - 1)-dimensional family. The member is chosen

* by default as the least sum of squared thrusts with ``0 <= f_i <= f_max,i``: Newton's method on the
  Karush-Kuhn-Tucker system of ``min 1/2 sum (f_i / f_s)^2`` subject to the four equations (exact second
  derivatives, a small regularisation of the ``(n_a, omega)`` block so that a flat direction of the family does
  not make the system singular), followed by up to ``rounds - 1`` active-set rounds that pin a thrust that left
  its bounds to the bound it crossed and solve again (a primal active-set heuristic: a pinned thrust is never
  released; a design whose member needs a released bound is reported with the pinned one);
* or, with ``thrust_ratios`` (one positive number per rotor), by ``f_i = rho_i t``: four equations in the four
  unknowns ``(n_a, omega, t)``, solved by Newton's method, as the IJRR paper does. With one rotor both are the
  Monospinner's (11)-(12).

Each solve runs Newton's method from two starts: the non-spinning hover about the working rotors' mean thrust
direction where its linear force and torque balance has a solution (else the pure spin of the Monospinner's planar
closed form (B.7) generalised to the mean offset of the working rotors), and that closed form itself; ``n_a`` is
parametrised by two coordinates of the tangent plane at each start's direction. A start stops once its system is
solved (a ``while_loop`` whose lanes keep their own state under vmap, so a design's answer does not depend on the
other designs of a batch), after at most ``rounds x iterations`` steps. Among the converged physical candidates the
smallest sum of squared thrusts wins (ties within 1e-10 relative go to the earlier start, the non-spinning one
first).
Derivatives follow by the implicit function theorem (one Newton correction with a stopped Jacobian at the
converged root), never by unrolling the iterations.

A design has a hover (``ok``) only if a rotor works, the working rotors' largest thrusts can carry the weight,
the iteration converged, every thrust lies in ``[0, f_max]``, and a hover that does not spin needs no
horizontal force.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from ..monospinner.dynamics import RotorSums, euler_torque, tiny
from .dynamics import (
    DEFAULT_OPTIONS,
    ModelOptions,
    propeller_speed,
    rotor_spin,
    rotor_sums,
    rotor_torque_B,
    thrust_force_B,
)
from .vehicle import MulticopterParams, effective_inertia, n_rotors

__all__ = ["HoverSolution", "Equilibrium", "HOVER_REASONS", "torque_balance", "hover_equations", "solve_hover",
           "c_frame", "equilibrium"]

HOVER_REASONS = {
    0: "",
    1: "Newton iteration did not converge: no relaxed hover near the initial guesses",
    2: "the hover needs a negative thrust",
    3: "the hover needs more than max_thrust from a rotor",
    4: "non-finite vehicle parameters",
    5: "every rotor has failed",
    6: "the working rotors' largest thrusts sum to less than the weight",
    7: "the hover does not spin and needs a horizontal force (the vehicle would drift away)",
}


class HoverSolution(NamedTuple):
    """A relaxed hover (overbar quantities of the paper)."""

    omega_BE_B: Float[Array, "3"]  # omega_bar_BE^B = omega n_a [rad/s]
    omega: Float[Array, ""]  # signed spin rate about n_a [rad/s]
    n_a_B: Float[Array, "3"]  # the vertical (up) in B, (9)
    f: Float[Array, " N"]  # thrusts f_bar_i [N], 0 for failed rotors
    Omega: Float[Array, " N"]  # propeller speeds relative to the body [rad/s], 0 for failed rotors
    ok: Bool[Array, ""]
    code: Int[Array, ""]  # key of HOVER_REASONS
    residual: Float[Array, ""]  # largest dimensionless residual of the four equations
    optimality: Float[Array, ""]  # largest residual of the KKT stationarity (0 in the thrust-ratio mode)


class Equilibrium(NamedTuple):
    """The C frame (13)-(14) (with the total thrust in the role of ``n_P``) and the twelve-state equilibrium (27)."""

    R_CB: Float[Array, "3 3"]
    F_C: Float[Array, "3"]  # total thrust force sum f_i n_i in C [N] (the Monospinner's f_bar n_P^C)
    s_C: Float[Array, "3"]
    v_C: Float[Array, "3"]
    x: Float[Array, "12"]  # state (32) at equilibrium: (s, v, phi, theta, psi, p, q, r)
    f: Float[Array, " N"]
    omega: Float[Array, ""]


def _weight(p):
    return p.mass * p.gravity


def _torque_scale(p):
    return _weight(p) * (jnp.max(jnp.linalg.norm(p.r_P_B, axis=-1)) + jnp.max(p.torque_to_thrust))


def _hover_torque(p, w, rotors: RotorSums, opts):
    """``-I_eff omega_dot`` [N m] at the body rate ``w`` [rad/s] and no spin-up: ``omega x h - torques``, minus the
    right-hand side of (2) (:func:`mcdesign.monospinner.dynamics.euler_torque` in its array form)."""
    return -euler_torque(effective_inertia(p), p.drag_B, w, rotors, opts, tiny(w.dtype))


def torque_balance(p: MulticopterParams, omega_B, f, opts: ModelOptions = DEFAULT_OPTIONS) -> Float[Array, "3"]:
    """The torque balance (12) at the body rate ``omega_B`` [rad/s] and the thrusts ``f`` [N], ``omega x h -
    sum_active (r_i x n_i f_i + sigma_i kappa_i f_i n_i) - tau_d``, over ``m g (max |r_i| + max kappa_i)``
    (dimensionless): the right-hand side of Euler's equation (2) at ``omega_dot = 0`` with the sign reversed, with
    the spins of :func:`mcdesign.multicopter.dynamics.rotor_spin`. For one left-handed rotor at the thrust (11) it is
    the arithmetic of the Monospinner's :func:`mcdesign.monospinner.hover.hover_residual` (the same bits, evaluated op
    by op)."""
    return _hover_torque(p, omega_B, rotor_sums(p, f, rotor_spin(p, f)), opts) / _torque_scale(p)


def hover_equations(p: MulticopterParams, n_a, omega, f, opts: ModelOptions = DEFAULT_OPTIONS) -> Float[Array, "4"]:
    """The vertical force balance (10) over ``m g`` and the torque balance (12) (:func:`torque_balance`) at
    ``omega_bar = omega n_a``: zero at a relaxed hover (dimensionless)."""
    force = thrust_force_B(p, f) @ n_a / _weight(p) - 1.0
    return jnp.concatenate([force[None], torque_balance(p, omega * n_a, f, opts)])


# ------------------------------------------------------------------------------------------------------------
# scales, starts, tangent coordinates
# ------------------------------------------------------------------------------------------------------------

class _Frame(NamedTuple):
    """Tangent coordinates of one start: ``n_a = normalize(c + a t1 + b t2)``; ``omega = w_s * omega_hat``;
    ``f = f_s * f_hat``."""

    c: jax.Array
    t1: jax.Array
    t2: jax.Array
    w_s: jax.Array
    f_s: jax.Array


def _perpendicular(n):
    alt = jnp.where(jnp.abs(n[0]) < 0.9, jnp.array([1.0, 0, 0], n.dtype), jnp.array([0, 1.0, 0], n.dtype))
    t = jnp.cross(n, alt)
    return t / jnp.linalg.norm(t)


def _frame(c, w_s, f_s) -> _Frame:
    t1 = _perpendicular(c)
    return _Frame(c, t1, jnp.cross(c, t1), w_s, f_s)


def _direction(fr: _Frame, a, b):
    n = fr.c + a * fr.t1 + b * fr.t2
    return n / jnp.linalg.norm(n)


def _mean_direction(p):
    d = (p.active * p.max_thrust) @ p.n_P_B
    nd = jnp.linalg.norm(d)
    ez = jnp.array([0.0, 0.0, 1.0], d.dtype)
    return jnp.where(nd > 1e-12, d / jnp.where(nd > 1e-12, nd, 1.0), ez)


def _spin_scale(p, n):
    """The Monospinner's ``r_B = sqrt(kappa f / K)`` of (B.7) with ``f = m g``, the working rotors' mean kappa and
    ``K = n^T K_d n`` [rad/s]."""
    na = jnp.maximum(jnp.sum(p.active), 1.0)
    kap = jnp.maximum(jnp.sum(p.active * p.torque_to_thrust) / na, 1e-6)
    K = jnp.maximum(n @ (p.drag_B * n), 1e-12)
    return jnp.sqrt(kap * _weight(p) / K), kap, K


def planar_guesses(p: MulticopterParams) -> Float[Array, "3 3"]:
    """Body-rate guesses [rad/s] from the Monospinner's planar closed form (B.7) (with its K), generalised: ``r``
    about the working rotors' mean thrust direction ``n`` with the sign of their net reaction torque, ``p`` along
    their mean offset from the CoM (``l`` its length, ``Theta_y`` the inertia about ``n x e_l``). Rows: the guess,
    the guess with ``p`` mirrored, and the pure spin ``r n``. With one rotor the first is the closed-form start of
    :func:`mcdesign.monospinner.hover.solve_hover`."""
    n = _mean_direction(p)
    r0, kap, K = _spin_scale(p, n)
    na = jnp.maximum(jnp.sum(p.active), 1.0)
    net = jnp.sum(p.active * p.handedness * p.torque_to_thrust)
    s = jnp.where(net < 0, -1.0, 1.0)
    r_mean = (p.active @ p.r_P_B) / na
    r_perp = r_mean - (r_mean @ n) * n
    l = jnp.linalg.norm(r_perp)
    e_x = jnp.where(l > 1e-12, r_perp / jnp.where(l > 1e-12, l, 1.0), jnp.cross(_perpendicular(n), n))
    e_y = jnp.cross(n, e_x)
    theta_y = e_y @ effective_inertia(p) @ e_y
    p0 = (l / theta_y) * jnp.sqrt(K * _weight(p) / kap)
    g0 = p0 * e_x + s * r0 * n
    return jnp.stack([g0, -p0 * e_x + s * r0 * n, s * r0 * n])


def _start_of(p, w_vec, n_mean):
    """``(c, omega)`` of a body-rate guess: ``c`` its direction turned up (towards ``n_mean``)."""
    nw = jnp.linalg.norm(w_vec)
    up = jnp.where(w_vec @ n_mean < 0, -1.0, 1.0)
    spinning = nw > 1e-12
    c = jnp.where(spinning, up * w_vec / jnp.where(spinning, nw, 1.0), n_mean)
    return c, up * nw


def _ridge(dtype):
    """Relative Tikhonov weight of the small least-squares problems of the starts (their rank may be short)."""
    return 1e-10 if dtype == jnp.float64 else 1e-5


def _lstsq(M, b):
    """The least-norm least-squares solution of ``M x = b`` up to a relative ridge :func:`_ridge`:
    ``(M^T M + eps I)^-1 M^T b = M^T (M M^T + eps I)^-1 b``, by one solve of the smaller of the two sizes."""
    k, n = M.shape
    small = M @ M.T if k <= n else M.T @ M
    eps = _ridge(M.dtype) * (jnp.trace(small) + jnp.finfo(M.dtype).tiny)
    reg = small + eps * jnp.eye(small.shape[0], dtype=M.dtype)
    x = M.T @ jnp.linalg.solve(reg, b) if k <= n else jnp.linalg.solve(reg, M.T @ b)
    return jnp.where(jnp.all(jnp.isfinite(x)), x, jnp.zeros_like(x))


def _initial_thrusts(p, c, omega, opts):
    """Least-norm thrusts of the four equations at ``(c, omega)`` with the propeller momentum neglected (linear in
    ``f``), clipped to ``[0, f_max]`` [N], and the relative residual of that linear least-squares problem before
    clipping (0 where the four equations have a solution at ``(c, omega)``)."""
    N = n_rotors(p)
    eye = jnp.eye(N, dtype=c.dtype)
    w = omega * c
    zero = jnp.zeros(3, c.dtype)
    rhs_t = _hover_torque(p, w, RotorSums(zero, zero, None), opts)
    cols = jax.vmap(lambda e: jnp.concatenate([(thrust_force_B(p, e) @ c)[None] / _weight(p),
                                               rotor_torque_B(p, e) / _torque_scale(p)]))(eye).T  # (4, N)
    b = jnp.concatenate([jnp.ones(1, c.dtype), rhs_t / _torque_scale(p)])
    f = _lstsq(cols, b)
    residual = jnp.linalg.norm(cols @ f - b) / jnp.linalg.norm(b)
    return p.active * jnp.clip(f, 0.0, p.max_thrust), residual


def _starts(p, opts):
    """The two starts ``(c (2, 3), omega (2,))``: first the ordinary hover (``omega = 0`` about the mean thrust
    direction) where its linear force and torque balance has a solution (relative residual below 1e-3), else the
    pure spin of :func:`planar_guesses`; second the planar guess (B.7)."""
    n_mean = _mean_direction(p)
    guesses = planar_guesses(p)
    c_spin, om_spin = _start_of(p, guesses[2], n_mean)
    c_planar, om_planar = _start_of(p, guesses[0], n_mean)
    _, static_residual = _initial_thrusts(p, n_mean, jnp.zeros((), n_mean.dtype), opts)
    still = static_residual < 1e-3
    c0 = jnp.where(still, n_mean, c_spin)
    om0 = jnp.where(still, jnp.zeros_like(om_spin), om_spin)
    return jnp.stack([c0, c_planar]), jnp.stack([om0, om_planar]), n_mean


# ------------------------------------------------------------------------------------------------------------
# Newton iterations
# ------------------------------------------------------------------------------------------------------------

def _limited(d, z, n_head):
    """Scale a Newton step so that the tangent coordinates move at most 0.3 and the scaled spin rate and thrusts
    at most half their size (at least 0.5): the damping of :func:`mcdesign.monospinner.hover.solve_hover`."""
    d = jnp.where(jnp.all(jnp.isfinite(d)), d, jnp.zeros_like(d))
    dab = jnp.linalg.norm(d[0:2])
    lim_ab = 0.3 / jnp.maximum(dab, 1e-300)
    rest = jnp.abs(d[2:n_head]) / (0.5 * jnp.maximum(jnp.abs(z[2:n_head]), 0.5))
    alpha = jnp.minimum(1.0, jnp.minimum(lim_ab, 1.0 / jnp.maximum(jnp.max(rest), 1e-300)))
    return alpha * d


def _unpack(p, fr: _Frame, z):
    N = n_rotors(p)
    return _direction(fr, z[0], z[1]), fr.w_s * z[2], fr.f_s * z[3:3 + N]


def _kkt_residual(p, fr, y, free, pin, opts):
    """The KKT system of ``min 1/2 sum_free f_hat^2`` subject to :func:`hover_equations`: ``y = (z, lambda)``
    with ``z = (a, b, omega_hat, f_hat (N))``; the rows of pinned thrusts say ``f_hat = pin``. Rows: the
    stationarity in ``(a, b, omega_hat)`` (3), the thrust rows (N), the four equations."""
    N = n_rotors(p)
    z, lam = y[:3 + N], y[3 + N:]
    n_a, om, f = _unpack(p, fr, z)
    eqs, vjp = jax.vjp(lambda z: hover_equations(p, *_unpack(p, fr, z), opts), z)
    grad = vjp(lam)[0] + jnp.concatenate([jnp.zeros(3, z.dtype), free * z[3:]])
    f_rows = jnp.where(free > 0, grad[3:], z[3:] - pin)
    return jnp.concatenate([grad[:3], f_rows, eqs])


def _ratio_unpack(p, fr, rho, z):
    return _direction(fr, z[0], z[1]), fr.w_s * z[2], fr.f_s * z[3] * rho


def _ratio_residual(p, fr, rho, z, opts):
    n_a, om, f = _ratio_unpack(p, fr, rho, z)
    return hover_equations(p, n_a, om, f, opts)


def _safe_solve(J, r):
    """``J^-1 r`` with a non-finite ``J`` replaced by the identity (LAPACK never sees NaN)."""
    J = jnp.where(jnp.all(jnp.isfinite(J)), J, jnp.eye(J.shape[0], dtype=J.dtype))
    return jnp.linalg.solve(J, r)


# ------------------------------------------------------------------------------------------------------------
# the solver
# ------------------------------------------------------------------------------------------------------------

class _Candidate(NamedTuple):
    y: jax.Array  # KKT unknowns (z, lambda), or the ratio mode's z
    frame: _Frame
    free: jax.Array
    pin: jax.Array
    residual: jax.Array  # the Newton system's residual at y
    jacobian: jax.Array  # its Jacobian at y (regularised as in the iteration)


def _tolerances(dtype):
    return (1e-10, 1e-7) if dtype == jnp.float64 else (2e-4, 2e-3)


def _stop_tolerances(dtype):
    """A lane stops when its equations are below these (ten times below :func:`_tolerances`: the Newton
    correction of the implicit function theorem then brings them to rounding)."""
    tol_eq, tol_opt = _tolerances(dtype)
    return 0.1 * tol_eq, 0.1 * tol_opt


def _kkt_candidate(p, c, omega, opts, iterations, rounds, reg) -> _Candidate:
    """Newton's method on the KKT system from ``(c, omega)``: at most ``rounds`` rounds of at most ``iterations``
    steps; a round ends when the system is solved to :func:`_stop_tolerances` or its steps are spent; at the end
    of a round (but the last) the thrusts outside their bounds are pinned to the bound they crossed (while more
    than one is free) and the next round starts. The iteration stops when a round ends with nothing to pin, or
    after ``rounds * iterations`` steps. A ``while_loop``: under vmap each lane keeps its own state once it
    stops, so a lane's answer does not depend on the other lanes."""
    N = n_rotors(p)
    dtype = c.dtype
    stop_eq, stop_opt = _stop_tolerances(dtype)
    na = jnp.maximum(jnp.sum(p.active), 1.0)
    w_s, _, _ = _spin_scale(p, c)
    fr = _frame(c, w_s, _weight(p) / na)
    f0 = _initial_thrusts(p, c, omega, opts)[0] / fr.f_s
    z0 = jnp.concatenate([jnp.zeros(2, dtype), (omega / w_s)[None], f0])
    free0 = p.active
    pin0 = jnp.zeros(N, dtype)
    # multipliers: least squares of the stationarity rows at the start
    def balance(z):
        n_a, omega, f = _unpack(p, fr, z)
        return hover_equations(p, n_a, omega, f, opts)

    G = jax.jacfwd(balance)(z0)  # (4, 3 + N)
    rows = jnp.concatenate([jnp.ones(3, dtype), free0])
    grad_obj = jnp.concatenate([jnp.zeros(3, dtype), free0 * z0[3:]])
    lam0 = -_lstsq(G.T * rows[:, None], grad_obj)
    y0 = jnp.concatenate([z0, lam0])
    fmax_hat = p.max_thrust / fr.f_s
    F = lambda y, free, pin: _kkt_residual(p, fr, y, free, pin, opts)  # noqa: E731
    bump = jnp.diag(jnp.zeros(y0.shape[0], dtype).at[:3].set(reg))
    budget = rounds * iterations

    def body(carry):
        k, k_round, r, y, free, pin, _, _, _ = carry
        res = F(y, free, pin)
        J = jax.jacfwd(F)(y, free, pin) + bump
        converged = (jnp.max(jnp.abs(res[3 + N:])) < stop_eq) & (jnp.max(jnp.abs(res[:3 + N])) < stop_opt)
        last = k >= budget
        stepping = ~converged & ~last
        d = -_safe_solve(J, res)
        step = jnp.concatenate([_limited(d[:3 + N], y[:3 + N], 3 + N),
                                jnp.where(jnp.all(jnp.isfinite(d)), d[3 + N:], 0.0)])
        y = jnp.where(stepping, y + step, y)
        k_round = k_round + stepping
        round_over = converged | (k_round >= iterations)
        # pin the thrusts that left their bounds (not in the last round; while more than one thrust is free)
        f_hat = y[3:3 + N]
        may_pin = round_over & ~last & (r + 1 < rounds) & (jnp.sum(free) > 1)
        low = may_pin & (free > 0) & (f_hat < 0)
        high = may_pin & (free > 0) & (f_hat > fmax_hat)
        pinned = jnp.any(low | high)
        pin = jnp.where(low, 0.0, jnp.where(high, fmax_hat, pin))
        free = jnp.where(low | high, 0.0, free)
        y = y.at[3:3 + N].set(jnp.where(low | high, pin, f_hat))
        next_round = round_over & ~converged | pinned
        r = jnp.where(next_round, r + 1, r)
        k_round = jnp.where(next_round, 0, k_round)
        done = (converged & ~pinned) | last
        return k + stepping, k_round, r, y, free, pin, done, res, J

    n = y0.shape[0]
    zero = jnp.zeros((), jnp.int32)
    init = (zero, zero, zero, y0, free0, pin0, jnp.zeros((), bool), jnp.zeros(n, dtype), jnp.eye(n, dtype=dtype))
    _, _, _, y, free, pin, _, res, J = jax.lax.while_loop(lambda c: ~c[6], body, init)
    return _Candidate(y, fr, free, pin, res, J)


def _ratio_candidate(p, c, omega, rho, opts, iterations) -> _Candidate:
    """Newton's method on the four equations in ``(a, b, omega_hat, t)`` from ``(c, omega)``: at most
    ``iterations`` steps, stopping once the equations are below :func:`_stop_tolerances`."""
    N = n_rotors(p)
    dtype = c.dtype
    stop_eq, _ = _stop_tolerances(dtype)
    w_s, _, _ = _spin_scale(p, c)
    fr = _frame(c, w_s, _weight(p))
    f0 = _initial_thrusts(p, c, omega, opts)[0]
    t0 = jnp.maximum(jnp.sum(f0), 0.5 * _weight(p)) / fr.f_s
    z0 = jnp.stack([jnp.zeros((), dtype), jnp.zeros((), dtype), omega / w_s, t0])
    F = lambda z: _ratio_residual(p, fr, rho, z, opts)  # noqa: E731

    def body(carry):
        k, z, _, _, _ = carry
        res = F(z)
        J = jax.jacfwd(F)(z)
        converged = jnp.max(jnp.abs(res)) < stop_eq
        stepping = ~converged & (k < iterations)
        z = jnp.where(stepping, z + _limited(-_safe_solve(J, res), z, 4), z)
        return k + stepping, z, ~stepping, res, J

    init = (jnp.zeros((), jnp.int32), z0, jnp.zeros((), bool), jnp.zeros(4, dtype), jnp.eye(4, dtype=dtype))
    _, z, _, res, J = jax.lax.while_loop(lambda c: ~c[2], body, init)
    return _Candidate(z, fr, p.active, jnp.zeros(N, dtype), res, J)


def _evaluate(p, cand: _Candidate, rho):
    """``(n_a, omega, f, residual, optimality)`` of a candidate."""
    N = n_rotors(p)
    if rho is None:
        n_a, om, f = _unpack(p, cand.frame, cand.y[:3 + N])
        opt = jnp.max(jnp.abs(cand.residual[:3 + N]))
        res = jnp.max(jnp.abs(cand.residual[3 + N:]))
    else:
        n_a, om, f = _ratio_unpack(p, cand.frame, rho, cand.y)
        opt = jnp.zeros((), n_a.dtype)
        res = jnp.max(jnp.abs(cand.residual))
    return n_a, om, p.active * f, res, opt


def _classify(p, n_a, om, f, res, opt, free, pin, tol_eq, tol_opt):
    finite = jnp.isfinite(res) & jnp.isfinite(opt) & jnp.all(jnp.isfinite(f)) & jnp.isfinite(om)
    converged = finite & (res < tol_eq) & (opt < tol_opt)
    scale = jnp.max(p.max_thrust)
    negative = jnp.any(f < -1e-9 * scale)
    above = jnp.any(f > p.max_thrust * (1 + 1e-9))
    F = thrust_force_B(p, f)
    horizontal = jnp.linalg.norm(F - (F @ n_a) * n_a)
    w_s, _, _ = _spin_scale(p, n_a)
    drifting = (jnp.abs(om) < 1e-7 * w_s) & (horizontal > 1e-7 * _weight(p))
    # a bound pinned in an active-set round whose solve then failed: the hover needs that rotor beyond its range
    pinned = (p.active > 0) & (free == 0)
    failed = jnp.where(jnp.any(pinned & (pin > 0)), 3, jnp.where(jnp.any(pinned), 2, 1))
    return jnp.where(~converged, failed, jnp.where(negative, 2, jnp.where(above, 3, jnp.where(drifting, 7, 0))))


def solve_hover(p: MulticopterParams, opts: ModelOptions = DEFAULT_OPTIONS, *, thrust_ratios=None, omega_guess=None,
                iterations: int = 15, rounds: int = 2) -> HoverSolution:
    """The relaxed hover of one vehicle (vmap for a batch): the least-squares member, or with ``thrust_ratios``
    (N positive numbers, failed rotors' entries ignored) the member with those ratios.

    ``omega_guess`` (optional, rad/s in B, ``(3,)`` or ``(k, 3)``) adds starts, e.g. neighbouring designs'
    solutions for continuation over a grid; NaN rows are ignored. At most ``iterations`` Newton steps per round
    and ``rounds`` active-set rounds (least-squares mode), at most ``2 * iterations`` steps in the thrust-ratio
    mode; each start stops once converged."""
    dtype = p.inertia_B.dtype
    N = n_rotors(p)
    tol_eq, tol_opt = _tolerances(dtype)
    reg = 1e-9 if dtype == jnp.float64 else 1e-5
    params_finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(a)) for a in jax.tree.leaves(p)]))
    p_sg = jax.lax.stop_gradient(p)
    p_sg = jax.tree.map(lambda a: jnp.where(params_finite, a, jnp.ones_like(a)), p_sg)  # LAPACK never sees NaN
    cs, oms, n_mean = _starts(p_sg, opts)
    if omega_guess is not None:
        guesses = planar_guesses(p_sg)
        extra = jnp.asarray(omega_guess, dtype).reshape(-1, 3)
        extra = jnp.where(jnp.all(jnp.isfinite(extra), axis=1, keepdims=True), extra, guesses[0])
        c_extra, om_extra = jax.vmap(lambda w: _start_of(p_sg, w, n_mean))(extra)
        cs = jnp.concatenate([cs, c_extra])
        oms = jnp.concatenate([oms, om_extra])
    if thrust_ratios is None:
        rho = None
        cands = jax.vmap(lambda c, o: _kkt_candidate(p_sg, c, o, opts, iterations, rounds, reg))(cs, oms)
    else:
        r = p_sg.active * jnp.asarray(thrust_ratios, dtype)
        rho = r / jnp.maximum(jnp.sum(r), jnp.finfo(dtype).tiny)
        cands = jax.vmap(lambda c, o: _ratio_candidate(p_sg, c, o, rho, opts, 2 * iterations))(cs, oms)
    n_as, omegas, fs, res, opt = jax.vmap(lambda c: _evaluate(p_sg, c, rho))(cands)
    codes = jax.vmap(lambda n_a, om, f, r, o, free, pin: _classify(p_sg, n_a, om, f, r, o, free, pin, tol_eq, tol_opt))(
        n_as, omegas, fs, res, opt, cands.free, cands.pin)
    objective = jnp.sum(fs ** 2, axis=1)
    # the smallest sum of squared thrusts; candidates within 1e-10 of it are ties, won by the earlier start (the
    # non-spinning one first: a flat direction of the family must not turn rounding into a slow spin)
    least = jnp.min(jnp.where(codes == 0, objective, jnp.inf))
    best_ok = jnp.argmax((codes == 0) & (objective <= least * (1 + 1e-10)))
    best_any = jnp.argmin(jnp.where(jnp.isfinite(res), res, jnp.inf) + 10.0 * (codes == 1) + 5.0 * (codes == 0))
    i = jnp.where(jnp.any(codes == 0), best_ok, best_any)
    cand = jax.tree.map(lambda a: a[i], cands)
    code = codes[i]
    n_active = jnp.sum(p_sg.active)
    code = jnp.where(jnp.sum(p_sg.active * p_sg.max_thrust) < _weight(p_sg), 6, code)
    code = jnp.where(n_active < 0.5, 5, code)
    code = jnp.where(params_finite, code, 4)
    ok = code == 0
    # implicit-function-theorem correction with the Jacobian of the last iterate: the value is a Newton step at
    # the root (unchanged up to rounding), the derivative is -J^-1 dF/dp
    y_fixed = jax.lax.stop_gradient(cand.y)
    if rho is None:
        F = lambda y, q: _kkt_residual(q, cand.frame, y, cand.free, cand.pin, opts)  # noqa: E731
    else:
        rho_t = p.active * jnp.asarray(thrust_ratios, dtype)
        rho_t = rho_t / jnp.maximum(jnp.sum(rho_t), jnp.finfo(dtype).tiny)
        F = lambda y, q: _ratio_residual(q, cand.frame, rho_t, y, opts)  # noqa: E731
    J = jax.lax.stop_gradient(cand.jacobian)
    J = jnp.where(ok & jnp.all(jnp.isfinite(J)), J, jnp.eye(J.shape[0], dtype=dtype))
    y_corr = y_fixed - jnp.linalg.solve(J, F(y_fixed, p))
    y = jnp.where(ok, y_corr, y_fixed)
    if rho is None:
        n_a, omega, f = _unpack(p, cand.frame, y[:3 + N])
    else:
        n_a, omega, f = _ratio_unpack(p, cand.frame, rho_t, y)
    f = p.active * f
    # a spin below 1e-12 of the spin scale is rounding of the ordinary hover: exactly 0 (the yaw choice and the
    # equilibrium (25)-(26) read omega == 0)
    w_s, _, _ = _spin_scale(p_sg, n_a)
    omega = jnp.where(jnp.abs(omega) < 1e-12 * w_s, jnp.zeros_like(omega), omega)
    w = omega * n_a
    return HoverSolution(w, omega, n_a, f, propeller_speed(p, f, w), ok, code, res[i], opt[i])


# ------------------------------------------------------------------------------------------------------------
# the C frame and the equilibrium
# ------------------------------------------------------------------------------------------------------------

def c_frame(n_a_B: Float[Array, "3"], d_B: Float[Array, "3"]) -> Float[Array, "3 3"]:
    """``R^{CB}`` of (13)-(14), rows the C axes in B: ``n_a^C = e_z`` and ``d^C = (*, 0, *)`` with ``d_x^C < 0``
    for the body direction ``d`` (the Monospinner's ``n_P``; here the total thrust). If ``d`` is parallel to
    ``n_a``, the C x axis is the projection of B's x (of B's y where that vanishes)."""
    c_z = n_a_B
    nd = jnp.linalg.norm(d_B)
    d = d_B / jnp.where(nd > 0, nd, 1.0)
    cross = jnp.cross(c_z, d)
    nc = jnp.linalg.norm(cross)
    c_y_a = cross / jnp.where(nc > 1e-12, nc, 1.0)
    c_x_a = jnp.cross(c_y_a, c_z)
    flip = c_x_a @ d > 0
    c_x_a = jnp.where(flip, -c_x_a, c_x_a)
    c_y_a = jnp.where(flip, -c_y_a, c_y_a)
    ex = jnp.array([1.0, 0.0, 0.0], dtype=c_z.dtype)
    ey = jnp.array([0.0, 1.0, 0.0], dtype=c_z.dtype)
    px = ex - (ex @ c_z) * c_z
    py = ey - (ey @ c_z) * c_z
    c_x_b = jnp.where(jnp.linalg.norm(px) > 1e-6, px, py)
    c_x_b = c_x_b / jnp.linalg.norm(c_x_b)
    c_y_b = jnp.cross(c_z, c_x_b)
    degenerate = nc <= 1e-12
    return jnp.stack([jnp.where(degenerate, c_x_b, c_x_a), jnp.where(degenerate, c_y_b, c_y_a), c_z])


def equilibrium(p: MulticopterParams, h: HoverSolution) -> Equilibrium:
    """(13)-(15), (25)-(27) with the total thrust ``F = sum f_i n_i`` for ``f_P n_P``: ``v_y = -F_x^C / (omega
    m)``, ``s_x = v_y / omega`` (both 0 for a hover that does not spin, whose horizontal thrust is zero)."""
    F_B = thrust_force_B(p, h.f)
    R_CB = c_frame(h.n_a_B, F_B)
    F_C = R_CB @ F_B
    w = h.omega
    spinning = jnp.abs(w) > 0
    safe = jnp.where(spinning, w, 1.0)
    z = jnp.zeros_like(w)
    vy = jnp.where(spinning, -F_C[0] / (safe * p.mass), z)
    sx = jnp.where(spinning, vy / safe, z)
    s_C = jnp.stack([sx, z, z])
    v_C = jnp.stack([z, vy, z])
    x = jnp.concatenate([s_C, v_C, jnp.zeros(3, w.dtype), jnp.stack([z, z, w])])
    return Equilibrium(R_CB, F_C, s_C, v_C, x, h.f, w)
