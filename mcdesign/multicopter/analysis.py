"""One multicopter design end to end: relaxed hover -> equilibrium -> linear model -> PBH controllability -> LQR
(a pure, jittable chain), and the host-side report of ``mcdesign analyze``."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..control import lqr
from .controllability import PBH, pbh
from .dynamics import DEFAULT_OPTIONS, ModelOptions
from .hover import HOVER_REASONS, Equilibrium, HoverSolution, equilibrium, solve_hover
from .linear import LinearModel, StateLayout, linearize, lqr_weights
from .vehicle import MulticopterParams, n_rotors

__all__ = ["NominalDesign", "design", "design_at", "report", "CARE_DOUBLING_STEPS"]

#: Doubling steps of the continuous LQR's Riccati solve (:func:`mcdesign.control.care`, whose default is 30): the
#: Cayley-transformed closed loop of spectral radius ``rho`` needs ``2^k >= 36 / (1 - rho)``; 16 steps cover
#: ``1 - rho >= 5.5e-4``, closed-loop poles spread over a factor of about 10^7 in magnitude (the quadrotor and
#: Monospinner designs need at most 11 steps). A design beyond that is reported as not converged (``lqr_ok``
#: false), never with a wrong gain.
CARE_DOUBLING_STEPS = 16


class NominalDesign(NamedTuple):
    """Everything the evaluators need about one nominal vehicle (a pytree)."""

    params: MulticopterParams
    hover: HoverSolution
    eq: Equilibrium
    lin: LinearModel
    K: jax.Array  # (N, n) continuous LQR gain (44), order of the StateLayout
    lqr_ok: jax.Array  # the Riccati solver converged (the pair is stabilizable)
    pbh: PBH  # PBH test (35) of the body pair (A_c[:nb, :nb], A_c[:nb, nb:]) (see design_at)
    controllable: jax.Array  # hover found and (A_c, B_c) controllable


def design_at(p: MulticopterParams, h: HoverSolution, costs: dict | None = None,
              opts: ModelOptions = DEFAULT_OPTIONS, *, keep_yaw: bool = False) -> NominalDesign:
    """Equilibrium, linearization (yaw kept or removed, static), PBH test (35) and continuous LQR (44) at the
    relaxed hover ``h`` of ``p``.

    The PBH test runs on the body pair of (33) or (36), ``(A_11, B_1)`` with the N thrusts as inputs, which
    decides the controllability of the motor-augmented pair: with ``A_c = [[A_11, B_1], [0, -T]]``, ``B_c = [0;
    T]`` and ``T = diag(1 / tau_mot)`` invertible, column operations turn ``[lambda I - A_c, B_c]`` into
    ``[[lambda I - A_11, -B_1, 0], [0, 0, T]]``, so its rank is full exactly where that of ``[lambda I - A_11,
    B_1]`` is (and the motor eigenvalues ``-1 / tau_mot`` are stable)."""
    costs = costs or {}
    dtype = p.inertia_B.dtype
    eq = equilibrium(p, h)
    lin = linearize(p, eq, opts, keep_yaw=keep_yaw)
    lin = jax.tree.map(lambda a: jnp.where(h.ok & jnp.all(jnp.isfinite(a)), a, jnp.zeros_like(a)), lin)
    layout = StateLayout(n_rotors(p), keep_yaw)
    Q, R = lqr_weights(layout, **costs, dtype=dtype)
    K, _, _, info = lqr(lin.A_c, lin.B_c, Q, R, return_info=True, iterations=CARE_DOUBLING_STEPS)
    nb = layout.n_body
    test = pbh(lin.A_c[:nb, :nb], lin.A_c[:nb, nb:])
    return NominalDesign(p, h, eq, lin, K, info.converged & h.ok, test, test.controllable & h.ok)


def design(p: MulticopterParams, costs: dict | None = None, opts: ModelOptions = DEFAULT_OPTIONS, *,
           keep_yaw: bool = False, thrust_ratios=None, omega_guess=None) -> NominalDesign:
    """Relaxed hover (:func:`mcdesign.multicopter.hover.solve_hover`), then :func:`design_at`."""
    h = solve_hover(p, opts, thrust_ratios=thrust_ratios, omega_guess=omega_guess)
    return design_at(p, h, costs, opts, keep_yaw=keep_yaw)


def _tolist(a):
    return np.asarray(a).tolist()


def report(d: NominalDesign, keep_yaw: bool) -> dict:
    """The JSON report of ``mcdesign analyze`` (host side, float64 numbers)."""
    h, eq, lin = d.hover, d.eq, d.lin
    ok = bool(h.ok)
    out: dict[str, Any] = {"hover_ok": ok}
    if not ok:
        out["reason"] = HOVER_REASONS[int(h.code)]
        out["hover_code"] = int(h.code)
        out["hover_candidate"] = {"omega_bar_BE_B": _tolist(h.omega_BE_B), "f_bar": _tolist(h.f),
                                  "residual": float(h.residual)}
        out["controllable"] = False
        out["lqr_ok"] = False
        return out
    out["hover"] = {
        "omega_bar_BE_B": _tolist(h.omega_BE_B),
        "omega_bar": float(h.omega),
        "spinning": bool(abs(float(h.omega)) > 0),
        "n_a_B": _tolist(h.n_a_B),
        "f_bar": _tolist(h.f),
        "Omega_bar": _tolist(h.Omega),
        "thrust_fraction_of_max": _tolist(h.f / d.params.max_thrust),
        "sum_f_squared": float(np.sum(np.asarray(h.f) ** 2)),
        "residual": float(h.residual),
        "optimality": float(h.optimality),
    }
    out["equilibrium"] = {"s_bar_C": _tolist(eq.s_C), "v_bar_C": _tolist(eq.v_C), "R_CB": _tolist(eq.R_CB),
                          "F_C": _tolist(eq.F_C)}
    out["yaw_state"] = "kept" if keep_yaw else "removed"
    out["A_c"] = _tolist(lin.A_c)
    out["B_c"] = _tolist(lin.B_c)
    ev = np.linalg.eigvals(np.asarray(lin.A_c))
    out["eigenvalues"] = [[float(e.real), float(e.imag)] for e in ev[np.lexsort((ev.imag, ev.real))]]
    ev = np.asarray(d.pbh.eigenvalues)
    order = np.lexsort((ev.imag, ev.real))
    out["pbh_eigenvalues"] = [[float(e.real), float(e.imag)] for e in ev[order]]
    out["pbh_sigma_min"] = [float(s) for s in np.asarray(d.pbh.sigma_min)[order]]
    out["controllable"] = bool(d.controllable)
    out["stabilizable"] = bool(d.pbh.stabilizable)
    out["lqr_ok"] = bool(d.lqr_ok)
    out["K_lqr"] = _tolist(d.K)
    return out
