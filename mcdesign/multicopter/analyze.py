"""The multicopter config -> objects layer: the jitted programs of one design (shared by ``mcdesign analyze``, the
studies and the tests, so that each compiles once per process), the yaw choice, and the ``analyze`` report."""

from __future__ import annotations

import jax

from .analysis import design_at
from .hover import solve_hover
from .saturation import saturation

__all__ = ["HOVER", "DESIGN", "SATURATION", "keep_yaw_for"]

#: ``HOVER(p, opts=..., thrust_ratios=None)``: :func:`mcdesign.multicopter.hover.solve_hover`, jitted.
HOVER = jax.jit(solve_hover, static_argnames=("opts", "iterations", "rounds"))
#: ``DESIGN(p, h, costs, opts, keep_yaw=...)``: :func:`mcdesign.multicopter.analysis.design_at`, jitted.
DESIGN = jax.jit(design_at, static_argnames=("opts", "keep_yaw"))
#: ``SATURATION(layout, f_bar, max_thrust, active, A_c, B_c, dt, costs, meas9, act_std, extra, estimator_input)``:
#: :func:`mcdesign.multicopter.saturation.saturation`, jitted.
SATURATION = jax.jit(saturation, static_argnums=(0, 11))


def keep_yaw_for(choice: str, omega) -> bool:
    """Whether the linear model keeps the yaw state: ``keep`` or ``remove`` as configured; ``auto`` keeps it
    exactly where the hover does not spin (``omega == 0``, rad/s)."""
    if choice == "auto":
        return float(omega) == 0.0
    return choice == "keep"
