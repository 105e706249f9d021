"""Any multicopter given as a list of rotors, with rotor failures: the dynamics (1)-(8) generalised to N rotors,
the relaxed hover of Mueller and D'Andrea (IJRR 2016), the linear model with the yaw removed where the vehicle
spins, PBH controllability, LQR and Kalman filter, the saturation probability (46)-(54) per rotor and for any
rotor, and the Monte Carlo on the shared engine. The Monospinner is the one-rotor case.

``MODEL`` is the :class:`mcdesign.models.ModelSpec` the API and the CLI use.
"""

from __future__ import annotations

from ..models import ModelSpec
from .analysis import NominalDesign, design, design_at, report
from .analyze import analyze_config, format_report
from .hover import HoverSolution, equilibrium, solve_hover
from .schema import MulticopterConfig
from .study import MulticopterStudy, plot_results
from .vehicle import MulticopterParams, from_monospinner, with_failed

__all__ = ["MODEL", "MulticopterConfig", "MulticopterParams", "MulticopterStudy", "NominalDesign", "HoverSolution",
           "design", "design_at", "report", "solve_hover", "equilibrium", "from_monospinner", "with_failed",
           "analyze_config", "format_report"]

MODEL = ModelSpec(
    name="multicopter",
    description="Any multicopter given as a list of rotors, with rotor failures: relaxed hover, linear model, "
                "PBH, LQR, saturation probability per rotor and for any rotor, Monte Carlo",
    schema=MulticopterConfig,
    plot=plot_results,
    study=MulticopterStudy,
    analyze=analyze_config,
    format_report=format_report,
)
