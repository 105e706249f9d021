"""The multicopter config -> objects layer: the jitted programs of one design (shared by ``mcdesign analyze``, the
studies and the tests, so that each compiles once per process), the yaw choice, and the ``analyze`` report."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .analysis import design_at, report
from .hover import solve_hover
from .linear import StateLayout
from .saturation import saturation
from .vehicle import n_rotors

__all__ = ["HOVER", "DESIGN", "SATURATION", "keep_yaw_for", "design_of", "saturation_of", "saturation_report",
           "analyze_config", "format_report"]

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


def _noise_numbers(config):
    n = config.noise
    return (jnp.asarray(np.asarray(n.measurement, np.float64)), float(n.actuator), float(n.extra_rate_process_noise))


def design_of(config, dtype=None):
    """``(params, hover, design, keep_yaw)`` of a config's vehicle (host side: the yaw choice needs the hover)."""
    p = config.vehicle.params(dtype)
    opts = config.vehicle.model_options()
    ratios = None if config.hover.member == "least_squares" else jnp.asarray(config.hover.thrust_ratios, p.mass.dtype)
    h = HOVER(p, opts, thrust_ratios=ratios)
    keep = keep_yaw_for(config.control.yaw, h.omega) if bool(h.ok) else False
    d = DESIGN(p, h, config.control.costs(), opts, keep_yaw=keep)
    return p, h, d, keep


def saturation_of(config, d, keep_yaw: bool):
    """:func:`mcdesign.multicopter.saturation.saturation` of a design with the config's noise and control."""
    meas, act, extra = _noise_numbers(config)
    p = d.params
    return SATURATION(StateLayout(n_rotors(p), keep_yaw), d.hover.f, p.max_thrust, p.active, d.lin.A_c, d.lin.B_c,
                      1.0 / config.control.rate_hz, config.control.costs(), meas, act, extra,
                      config.control.estimator_input)


def saturation_report(s) -> dict:
    """The ``saturation`` block of ``mcdesign analyze --json``: per rotor and for any rotor (log10 per step)."""
    return {"ok": bool(s.ok), "std_u": np.asarray(s.std_u).tolist(),
            "log10_p_above_max_rotor": np.asarray(s.log10_p_sat).tolist(),
            "log10_p_below_zero_rotor": np.asarray(s.log10_p_below_zero).tolist(),
            "log10_p_leave_rotor": np.asarray(s.log10_p_leave).tolist(),
            "log10_p_any_rotor": float(s.log10_p_any), "log10_p_any_rotor_lower": float(s.log10_p_any_lower),
            "any_rotor_bound": "union (Boole) upper bound sum_i P_i; lower bound max_i P_i",
            "spectral_radius": float(s.spectral_radius)}


def analyze_config(config) -> dict:
    """One design's report: relaxed hover, equilibrium, ``(A_c, B_c)``, PBH controllability, LQR gain and, with a
    noise block and a hover, the saturation probabilities (46)-(54) per rotor and for any rotor."""
    p, h, d, keep = design_of(config)
    out = report(d, keep)
    out["failed_rotors"] = list(config.vehicle.failed)
    out["n_rotors"] = n_rotors(p)
    if config.noise is not None and out["hover_ok"]:
        out["saturation"] = saturation_report(saturation_of(config, d, keep))
    return out


def format_report(r: dict) -> str:
    """A readable summary of an analyze report."""
    np.set_printoptions(precision=4, suppress=True, linewidth=140)
    if not r["hover_ok"]:
        return f"no relaxed hover: {r['reason']}"
    h = r["hover"]
    lines = [f"relaxed hover ({r['n_rotors']} rotors, failed {r['failed_rotors']}):",
             f"  omega_bar_BE^B = {np.array(h['omega_bar_BE_B'])} rad/s (spin {h['omega_bar']:.4f} rad/s about "
             f"n_a = {np.array(h['n_a_B'])})",
             f"  f_bar = {np.array(h['f_bar'])} N   Omega_bar = {np.array(h['Omega_bar'])} rad/s",
             f"linear model: yaw {r['yaw_state']}, {len(r['A_c'])} states; controllable: {r['controllable']}; "
             f"LQR: {r['lqr_ok']}"]
    if "saturation" in r:
        s = r["saturation"]
        lines.append(f"saturation per control step: log10 P(rotor leaves [0, f_max]) = "
                     f"{np.array(s['log10_p_leave_rotor'], dtype=float)}; any rotor <= 10^{s['log10_p_any_rotor']:.3f}")
    return "\n".join(lines)
