"""Quadrotor thrust-direction tracking: Fritsch, "Fast Tracking Control for the Thrust Direction of a Quadrotor
Helicopter". The attitude plant (6)-(7) (:mod:`.plant`), the energy-based saturating controller (1)-(49)
(:mod:`.controller`), the typed config (:mod:`.schema`), scenarios, ``simulate`` and the design sweep
(:mod:`.study`), and their figures (:mod:`.plots`). ``MODEL`` is what the registry and the CLI use.
"""

from ..models import ModelSpec
from .controller import Cone, Lissajous, SetPoint, ThrustDirectionController, control_law, controller_params
from .plant import QuadrotorAttitude, nominal_params
from .plots import plot_sweep
from .schema import Parameters, QuadrotorConfig
from .study import Loop, QuadrotorStudy, TrackingScenario, simulate, sweep_study

__all__ = ["MODEL", "QuadrotorConfig", "Parameters", "QuadrotorAttitude", "nominal_params",
           "ThrustDirectionController", "control_law", "controller_params", "SetPoint", "Cone", "Lissajous",
           "Loop", "TrackingScenario", "QuadrotorStudy", "simulate", "sweep_study", "plot_sweep"]

MODEL = ModelSpec(
    name="quadrotor_fritsch",
    description="Quadrotor thrust-direction tracking (Fritsch): energy-based saturating attitude controller, "
                "continuous and sampled closed loops, Monte Carlo over random attitudes and model mismatch",
    schema=QuadrotorConfig,
    plot=plot_sweep,
    study=sweep_study,
    simulate=simulate,
)
