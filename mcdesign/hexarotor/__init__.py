"""Tilted hexarotor with the zero-moment-direction controller (Michieletto, Cenedese, Zaccarian, Franchi,
"Hierarchical nonlinear control for multi-rotor asymptotic stabilization based on zero-moment direction").

* :mod:`~mcdesign.hexarotor.plant`: the generic multi-rotor (8)-(12) with the realistic effects of Section 7;
* :mod:`~mcdesign.hexarotor.controller`: the analysis of Section 4 and the controller (19)-(29) with Remark 3,
  and the delayed, sampled feedback wrapper;
* :mod:`~mcdesign.hexarotor.scenarios`: the plant, controller and their parameters from the typed config, and the
  scenarios (the engine's seam);
* :mod:`~mcdesign.hexarotor.schema`: the typed config; :mod:`~mcdesign.hexarotor.study`: the tilt-angle sweep;
  :mod:`~mcdesign.hexarotor.simulate`: the time histories of ``simulate``; :mod:`~mcdesign.hexarotor.plots`: the
  figures.

``MODEL`` is the :class:`mcdesign.models.ModelSpec` of ``model: hexarotor_michieletto``.
"""

from mcdesign.models import ModelSpec

from .controller import (
    AssumptionError,
    DelayedSampledFeedback,
    ZeroMomentAnalysis,
    ZeroMomentController,
    ZeroMomentGains,
    ZeroMomentParams,
    analyze,
    controller_params,
    ideal_closed_loop_rhs,
)
from .plant import (
    HZ,
    FeedbackNoise,
    MultirotorParams,
    MultirotorPerturbation,
    MultirotorPlant,
    allocation_matrices,
    nominal_params,
    star_geometry,
)
from .plots import plot_fig5, plot_sweep, plot_three_phase
from .scenarios import HexScenario
from .schema import NAME, HexarotorConfig, defaults, tilted_direction, vehicle_analysis
from .simulate import run_fig5, run_three_phase, simulate as simulate_scenarios
from .study import HexarotorStudy

__all__ = ["MODEL", "HexarotorConfig", "HexarotorStudy", "HexScenario", "simulate_scenarios", "run_three_phase",
           "run_fig5", "plot_three_phase", "plot_fig5", "plot_sweep", "MultirotorPlant", "MultirotorParams",
           "FeedbackNoise", "MultirotorPerturbation", "nominal_params", "star_geometry", "allocation_matrices", "HZ",
           "AssumptionError", "ZeroMomentAnalysis", "analyze", "ZeroMomentGains", "ZeroMomentParams",
           "controller_params", "ZeroMomentController", "DelayedSampledFeedback", "ideal_closed_loop_rhs",
           "defaults", "tilted_direction", "vehicle_analysis"]

MODEL = ModelSpec(
    name=NAME,
    description="tilted hexarotor with the zero-moment-direction controller (Michieletto et al.): the three-phase "
                "and nine-attitude simulations of Section 7, and a Monte Carlo study of the rotor tilt angles",
    schema=HexarotorConfig,
    plot=plot_sweep,
    study=HexarotorStudy,
    simulate=simulate_scenarios,
)
