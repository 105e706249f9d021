"""One candidate design end to end: hover -> equilibrium -> linear model -> LQR (a pure, jittable chain), and a
host-side report for ``mcdesign analyze``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..control import lqr
from .controllability import pbh_test, structured_tests
from .dynamics import DEFAULT_OPTIONS, ModelOptions
from .hover import HOVER_REASONS, Equilibrium, HoverSolution, equilibrium, solve_hover
from .linear import LinearModel, LqrWeights, linearize, lqr_weights
from .vehicle import VehicleParams

__all__ = ["NominalDesign", "design", "report"]


class NominalDesign(NamedTuple):
    """Everything the evaluators need about one nominal vehicle (a pytree)."""

    params: VehicleParams
    hover: HoverSolution
    eq: Equilibrium
    lin: LinearModel
    K: jax.Array  # (12,) continuous LQR gain (44), state order (58)
    lqr_ok: jax.Array  # bool: the Riccati solver converged (the pair is stabilizable)
    structured: dict  # U_0, U_i, ctrb(A_S, B_S) tests (37)-(39)
    controllable: jax.Array  # bool, from the structured tests (no eigenvalues: GPU-friendly)


def design(p: VehicleParams, costs: LqrWeights = LqrWeights(), opts: ModelOptions = DEFAULT_OPTIONS,
           omega_guess=None) -> NominalDesign:
    """Hover, equilibrium, linearization, structured controllability tests and the continuous LQR (44)."""
    dtype = p.inertia_B.dtype
    h = solve_hover(p, opts, omega_guess=omega_guess)
    eq = equilibrium(p, h)
    lin = linearize(p, eq, opts)
    # Designs without hover: evaluate the rest on zeros (never NaN: LAPACK on NaN can stall the CPU runtime),
    # and mark everything not ok.
    lin = jax.tree.map(lambda a: jnp.where(h.ok & jnp.all(jnp.isfinite(a)), a, jnp.zeros_like(a)), lin)
    Q, R = lqr_weights(costs, dtype)
    K, _, _, info = lqr(lin.A_c, lin.B_c[:, None], Q, R, return_info=True)
    st = structured_tests(lin.A_S_C, lin.B_S_C, eq.v_C[1], eq.n_P_C[2], p.mass, eq.omega)
    tol = 1e-9 if dtype == jnp.float64 else 1e-4
    ctrl = (st["sigma_U0"] > tol) & (st["sigma_Ui"] > tol) & (st["sigma_ctrb_S"] > tol) & h.ok
    return NominalDesign(p, h, eq, lin, K[0], info.converged & h.ok, st, ctrl)


def _tolist(a):
    return np.asarray(a).tolist()


def report(d: NominalDesign) -> dict:
    """The JSON report of ``mcdesign analyze`` (host side, float64 numbers)."""
    h, eq, lin = d.hover, d.eq, d.lin
    ok = bool(h.ok)
    out: dict[str, Any] = {"hover_ok": ok}
    if not ok:
        out["reason"] = HOVER_REASONS[int(h.code)]
        out["hover_candidate"] = {"omega_bar_BE_B": _tolist(h.omega_BE_B), "f_bar": float(h.f),
                                  "residual": float(h.residual)}
        return out
    out["hover"] = {
        "Omega_bar": float(h.Omega),
        "omega_bar_BE_B": _tolist(h.omega_BE_B),
        "omega_bar": float(h.omega),
        "f_bar": float(h.f),
        "n_a_B": _tolist(h.n_a_B),
        "thrust_fraction_of_max": float(h.f / d.params.max_thrust),
    }
    out["equilibrium"] = {"s_bar_C": _tolist(eq.s_C), "v_bar_C": _tolist(eq.v_C), "R_CB": _tolist(eq.R_CB),
                          "n_P_C": _tolist(eq.n_P_C)}
    out["A_c"] = _tolist(lin.A_c)
    out["B_c"] = _tolist(lin.B_c)
    ev = np.linalg.eigvals(np.asarray(lin.A_c))
    ev = ev[np.lexsort((ev.imag, ev.real))]
    out["eigenvalues"] = [[float(e.real), float(e.imag)] for e in ev]
    full = pbh_test(lin.A, lin.B)
    aug = pbh_test(lin.A_c, lin.B_c)
    out["controllable"] = aug.controllable
    out["stabilizable"] = aug.stabilizable
    out["full_system_stabilizable"] = full.stabilizable
    out["pbh_sigma_min"] = {"full_12_state": [[float(l.real), float(l.imag), float(s)] for l, s in
                                              zip(full.eigenvalues, full.sigma_min)],
                            "A_c_B_c": [[float(l.real), float(l.imag), float(s)] for l, s in
                                        zip(aug.eigenvalues, aug.sigma_min)]}
    st = d.structured
    out["structured_tests"] = {"det_U0": float(st["det_U0"]),
                               "det_Ui": [float(np.real(st["det_Ui"])), float(np.imag(st["det_Ui"]))],
                               "det_ctrb_S": float(st["det_ctrb_S"]),
                               "sigma_U0": float(st["sigma_U0"]), "sigma_Ui": float(st["sigma_Ui"]),
                               "sigma_ctrb_S": float(st["sigma_ctrb_S"])}
    out["lqr_ok"] = bool(d.lqr_ok)
    out["K_lqr"] = _tolist(d.K)
    return out
