"""The Monospinner (Zhang, Mueller and D'Andrea): vehicle model, hover, linearization, controllability, LQR,
the closed-form saturation probability, the Monte Carlo design study and the design optimizer.

``MODEL`` is the :class:`mcdesign.models.ModelSpec` the API and the CLI use: the config schema
(:class:`MonospinnerConfig`), ``analyze`` (Section 6: (11)-(12), (27), (43), (35)-(39), (44), (46)-(54)), the grid
study of Section 5.2 (:class:`MonospinnerStudy`), ``simulate`` (Figs. 8 and 9) and ``optimize``.
"""

from __future__ import annotations

from ..models import ModelSpec
from .analysis import NominalDesign, design, report
from .analyze import Setup, analyze_config, format_report
from .controller import LQGController, nominal_closed_loop
from .dynamics import DEFAULT_OPTIONS, ModelOptions
from .hover import equilibrium, solve_hover
from .optimize import Compiled, Problem, make_problem
from .optimize_report import run_optimize
from .plant import MonospinnerPerturbation, MonospinnerPlant
from .plots import plot_results
from .scenarios import MonospinnerScenario, build
from .schema import (
                     ComponentsConfig,
                     ControlConfig,
                     DesignConfig,
                     MonospinnerConfig,
                     MonteCarloConfig,
                     NoiseConfig,
                     OptimizeConfig,
                     SweepConfig,
                     VehicleConfig,
)
from .simulate import simulate as simulate_scenarios
from .study import MonospinnerStudy
from .vehicle import Components, VehicleParams, vehicle_from_components, vehicle_with_point

__all__ = ["MODEL", "MonospinnerConfig", "VehicleConfig", "ComponentsConfig", "NoiseConfig", "ControlConfig",
           "DesignConfig", "SweepConfig", "MonteCarloConfig", "OptimizeConfig", "Setup", "analyze_config",
           "format_report", "MonospinnerStudy", "simulate_scenarios", "run_optimize", "make_problem", "Problem", "Compiled",
           "VehicleParams", "Components", "vehicle_from_components", "vehicle_with_point", "ModelOptions",
           "DEFAULT_OPTIONS", "NominalDesign", "design", "report", "solve_hover", "equilibrium", "MonospinnerPlant",
           "LQGController", "MonospinnerScenario", "MonospinnerPerturbation", "build", "nominal_closed_loop", "plot_results"]

MODEL = ModelSpec(
    name="monospinner",
    description="The Monospinner (one propeller, no control surfaces): hover, linear model, LQR, saturation "
                "probability, Monte Carlo design study, closed-loop scenarios and design optimization",
    schema=MonospinnerConfig,
    plot=plot_results,
    study=MonospinnerStudy,
    simulate=simulate_scenarios,
    analyze=analyze_config,
    format_report=format_report,
    optimize=run_optimize,
    study_options=("per_vehicle",),
)
