"""The Monospinner design study's config -> objects layer (validated once, then pure functions take over)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from .schema import (MONOSPINNER_TOP, check_keys, model_options, parse_control, parse_noise,
                     parse_vehicle)
from .dynamics import ModelOptions

__all__ = ["Setup", "load_setup", "analyze_config", "format_report"]


@dataclasses.dataclass(frozen=True)
class Setup:
    """A validated Monospinner config."""

    raw: dict
    vehicle_kind: str  # "explicit" | "components"
    vehicle_data: Any  # dict (explicit) or (Components, aero)
    opts: ModelOptions
    control: dict
    noise: dict | None

    def params(self, dtype=None):
        """Nominal VehicleParams (components: at the configured positions)."""
        import jax.numpy as jnp

        from .vehicle import vehicle_from_components, vehicle_from_dict

        dtype = dtype or jnp.float64
        if self.vehicle_kind == "explicit":
            return vehicle_from_dict(self.vehicle_data, dtype)
        comp, aero = self.vehicle_data
        return vehicle_from_components(comp, aero).astype(dtype)


def load_setup(cfg: dict) -> Setup:
    check_keys(cfg, "", MONOSPINNER_TOP, required=("vehicle",))
    kind, data = parse_vehicle(cfg["vehicle"])
    opts = model_options(cfg["vehicle"])
    control = parse_control(cfg.get("control", {}))
    noise = parse_noise(cfg["noise"]) if "noise" in cfg else None
    setup = Setup(cfg, kind, data, opts, control, noise)
    if kind == "components":
        from .vehicle import validate_vehicle

        validate_vehicle(setup.params(), "vehicle")
    return setup


def analyze_config(cfg: dict) -> dict:
    """``mcdesign analyze --json``: the report of :func:`mcdesign.monospinner.analysis.report` (+ ``saturation``)."""
    import jax

    from .analysis import design, report

    s = load_setup(cfg)
    p = s.params()
    d = jax.jit(design, static_argnums=(2,))(p, s.control["lqr_costs"], s.opts)
    out = report(d)
    if s.noise is not None and out["hover_ok"]:
        from .saturation import saturation_report

        out["saturation"] = saturation_report(d, s.noise, s.control)
    return out


def format_report(r: dict) -> str:
    """Readable summary of an analyze report."""
    lines = []
    if not r["hover_ok"]:
        return f"no hover solution: {r['reason']}"
    h, e = r["hover"], r["equilibrium"]
    np.set_printoptions(precision=4, suppress=True, linewidth=140)
    lines.append("hover solution (11)-(12):")
    lines.append(f"  omega_bar_BE^B = {np.array(h['omega_bar_BE_B'])} rad/s   |omega| = {h['omega_bar']:.4f} rad/s")
    lines.append(f"  f_bar = {h['f_bar']:.4f} N ({100 * h['thrust_fraction_of_max']:.1f}% of max)   "
                 f"Omega_bar = {h['Omega_bar']:.1f} rad/s")
    lines.append(f"  n_a^B = {np.array(h['n_a_B'])}")
    lines.append("equilibrium (27):")
    lines.append(f"  s_bar^C = {np.array(e['s_bar_C'])} m   v_bar^C = {np.array(e['v_bar_C'])} m/s   "
                 f"n_P^C = {np.array(e['n_P_C'])}")
    lines.append("A_c (43), state order (58):")
    lines.append(str(np.array(r["A_c"])))
    ev = ", ".join(f"{a:+.3f}{b:+.3f}i" for a, b in r["eigenvalues"])
    lines.append(f"eigenvalues of A_c: {ev}")
    lines.append(f"(A_c, B_c) controllable: {r['controllable']}; full 12-state system stabilizable: "
                 f"{r['full_system_stabilizable']}")
    lines.append(f"K_lqr (44) = {np.array(r['K_lqr'])}")
    if "saturation" in r:
        s = r["saturation"]
        lines.append(f"saturation (46)-(54): std(u_true) = {s['std_u']:.5g} N, log10 P(f > max) = "
                     f"{s['log10_p_sat']:.3f}, log10 P(f < 0) = {s['log10_p_below_zero']:.3f}, "
                     f"closed-loop spectral radius = {s['spectral_radius']:.6f}")
    return "\n".join(lines)
