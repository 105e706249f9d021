"""Quadrotor thrust-direction tracking: Fritsch, "Fast Tracking Control for the Thrust Direction of a Quadrotor
Helicopter". The attitude plant (6)-(7) (:mod:`.plant`), the energy-based saturating controller (1)-(49)
(:mod:`.controller`), the closed loops and the tracking scenario behind the engine seam (:mod:`.scenarios`), the
typed config (:mod:`.schema`), the design sweep (:mod:`.study`), the time histories of ``simulate``
(:mod:`.simulate`) and their figures (:mod:`.plots`). ``MODEL`` is what the registry and the CLI use.
"""

from ..models import ModelSpec
from .controller import (
    Cone,
    Lissajous,
    SetPoint,
    ThrustDirectionController,
    ThrustDirectionGains,
    control_law,
)
from .plant import QuadrotorAttitude, QuadrotorParams, nominal_params
from .plots import plot_sweep
from .scenarios import ClosedLoopParams, Loop, TrackingScenario
from .schema import Parameters, QuadrotorConfig
from .simulate import simulate as simulate_scenarios
from .study import QuadrotorStudy, sweep_study

__all__ = ["MODEL", "QuadrotorConfig", "Parameters", "QuadrotorAttitude", "QuadrotorParams", "nominal_params",
           "ThrustDirectionController", "ThrustDirectionGains", "control_law", "SetPoint",
           "Cone", "Lissajous", "ClosedLoopParams", "Loop", "TrackingScenario", "QuadrotorStudy", "simulate_scenarios",
           "sweep_study", "plot_sweep"]

MODEL = ModelSpec(
    name="quadrotor_fritsch",
    description="Quadrotor thrust-direction tracking (Fritsch): energy-based saturating attitude controller, "
                "continuous and sampled closed loops, Monte Carlo over random attitudes and model mismatch",
    schema=QuadrotorConfig,
    plot=plot_sweep,
    study=sweep_study,
    simulate=simulate_scenarios,
)
