"""The Monospinner config -> objects layer: a validated :class:`MonospinnerConfig` resolved once into the
numbers the pure functions take (:class:`Setup`), and the ``analyze`` report."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import numpy as np

from .analysis import design, report
from .dynamics import ModelOptions
from .saturation import NoiseParams, saturation_report
from .schema import ControlConfig, MonospinnerConfig

__all__ = ["Setup", "analyze_config", "format_report"]


@dataclasses.dataclass(frozen=True)
class Setup:
    """A Monospinner config resolved for the numerical code.

    ``config``: the typed config; ``opts``: the model options (drag (7) or (41), spin-up torque);
    ``control``: the ``control:`` block (rate, LQR costs, estimator input; :meth:`ControlConfig.params` gives
    the numbers of the controller's design); ``noise``: the noise levels (:meth:`NoiseConfig.params`) or
    ``None`` without a noise block;
    ``components``/``aero``: the components model and its aerodynamic parameters (``None`` for an explicit
    vehicle)."""

    config: MonospinnerConfig
    opts: ModelOptions
    control: ControlConfig
    noise: NoiseParams | None
    components: Any = None
    aero: dict | None = None

    @classmethod
    def of(cls, config: MonospinnerConfig) -> "Setup":
        v = config.vehicle
        comp = v.components.components() if v.components is not None else None
        return cls(config, v.model_options(), config.control,
                   config.noise.params() if config.noise is not None else None, comp,
                   v.aero() if comp is not None else None)

    @property
    def vehicle_kind(self) -> str:
        """``"explicit"`` or ``"components"``."""
        return self.config.vehicle.kind

    @property
    def vehicle_data(self) -> tuple[Any, dict | None]:
        """``(Components, aero)`` of a components vehicle."""
        return self.components, self.aero

    def params(self, dtype=None):
        """Nominal VehicleParams (components: at the configured positions), default float64."""
        return self.config.vehicle.params(dtype)


def analyze_config(config: MonospinnerConfig) -> dict:
    """One design's report (:func:`mcdesign.monospinner.analysis.report`: hover (11)-(12), equilibrium (27),
    A_c/B_c (43), eigenvalues, controllability (35)-(39), LQR gain (44)) plus, with a noise block and a hover
    solution, ``saturation`` (46)-(54)."""
    s = Setup.of(config)
    d = jax.jit(design, static_argnums=(2,))(s.params(), s.control.lqr_costs.weights(), s.opts)
    out = report(d)
    if s.noise is not None and out["hover_ok"]:
        c = s.control
        out["saturation"] = {**saturation_report(d, s.noise, c.params(), c.estimator_input),
                             "rate_hz": c.rate_hz, "estimator_input": c.estimator_input}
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
