"""CF-1.10 attributes of the Monospinner sweep results (:meth:`mcdesign.monospinner.study.MonospinnerStudy.to_dataset`):
the ``long_name`` and ``units`` of every variable, or ``flag_values``/``flag_meanings`` for status codes and
bools, with the equation numbers of the paper they come from.
"""

from __future__ import annotations

from ..cf import bool_attrs, flag_attrs
from .hover import HOVER_REASONS

__all__ = ["RENAMES", "VARIABLES", "COORDINATES", "attrs_of"]

# per-cell stage outputs whose name in the results says more
# (``omega_bar_norm``: CF names must differ in more than case, and ``Omega_bar`` is the propeller speed)
RENAMES = {"omega_BE_B": "omega_bar_BE_B", "omega_bar": "omega_bar_norm", "std_u": "std_u_closed_form",
           "u_std": "std_u_montecarlo"}

_HOVER_CODES = {0: "hover solution found", **{k: v for k, v in HOVER_REASONS.items() if k != 0}}


_NO_MC = ("a missing value (NaN, the _FillValue) where no Monte Carlo ran (no hover solution or no controllable "
          "linear model): mean and sum over cells count the simulated cells only")


def _q(long_name: str, units: str) -> dict:
    return {"long_name": long_name, "units": units}


VARIABLES = {
    # hover (11)-(12), Section 3
    "omega_bar_BE_B": _q("hover body rate omega_bar_BE^B in B, (11)-(12)", "rad/s"),
    "hover_code": flag_attrs("hover solution status, (11)-(12)", _HOVER_CODES),
    "hover_ok": bool_attrs("a hover solution (11)-(12) exists", "no hover solution", "hover solution"),
    "f_bar": _q("hover thrust f_bar_P, (11)-(12)", "N"),
    "omega_bar_norm": _q("hover body rate magnitude |omega_bar_BE^B|, (11)-(12)", "rad/s"),
    "Omega_bar": _q("hover propeller speed relative to the body Omega_bar, (11)-(12)", "rad/s"),
    "thrust_fraction": _q("hover thrust over the largest motor thrust, f_bar_P / f_max", "1"),
    "mass": _q("vehicle mass m", "kg"),
    "r_P_x": _q("propeller position r_P^B from the centre of mass, x component in B", "m"),
    "r_P_y": _q("propeller position r_P^B from the centre of mass, y component in B", "m"),
    # linear model (43), controllability (35)-(39), LQR (44)
    "controllable": bool_attrs("the linear model (43) is controllable, (35)-(39)", "not controllable",
                               "controllable"),
    "lqr_ok": bool_attrs("the LQR gain (44) exists and stabilizes (43)", "no LQR gain", "LQR gain"),
    # closed-form saturation probability (46)-(54)
    "std_u_closed_form": _q("standard deviation of the thrust input u_true in closed form, (46)-(54)", "N"),
    "log10_p_sat": _q("log10 of the probability per control step that f_bar + u_true > f_max, (46)-(54)", "1"),
    "log10_p_below_zero": _q("log10 of the probability per control step that f_bar + u_true < 0, (46)-(54)",
                             "1"),
    "spectral_radius": _q("spectral radius of the closed-loop estimator-controller matrix A_tilde, (51)-(53)", "1"),
    "saturation_ok": bool_attrs("the saturation metrics (46)-(54) are defined", "saturation undefined",
                                "saturation defined"),
    "design_precision": flag_attrs("floating-point precision of the cell's design: LQR (44), saturation (46)-(54), "
                                   "controllability (35)-(39)", {32: "float32", 64: "float64"}),
    # nonlinear Monte Carlo test, Section 5.2.2
    "failures": {**_q("number of failed vehicles of the cell (final distance above the failure distance, "
                      "Section 5.2.2)", "1"), "comment": _NO_MC},
    "median_final_distance": _q("median distance from the reference at the end of the run, Section 5.2.2", "m"),
    "saturated_fraction": _q("fraction of control steps with a clipped thrust command, mean over vehicles", "1"),
    "std_u_montecarlo": _q("standard deviation of the thrust input u_true in the Monte Carlo test, Section 5.2.2",
                           "N"),
    "nonfinite": {**_q("number of vehicles whose state became non-finite", "1"), "comment": _NO_MC},
    "inertia_draws_nonphysical": {**_q("number of vehicles of the cell whose perturbed inertia I_B is not physical "
                                       "(not positive definite or breaking the triangle inequality of the "
                                       "principal moments), simulated as drawn, Section 5.2.2", "1"),
                                  "comment": "nonzero only for montecarlo.perturbation.inertia_model: entries; "
                                             + _NO_MC},
    "mc_controller_ok": bool_attrs("the Monte Carlo found the nominal LQG controller (49)-(50)",
                                   "no controller", "controller"),
    "failure_fraction": _q("fraction of failed vehicles of the cell, Section 5.2.2", "1"),
    "failure_fraction_lower": _q("lower end of the 95 % Clopper-Pearson interval of the failure fraction", "1"),
    "failure_fraction_upper": _q("upper end of the 95 % Clopper-Pearson interval of the failure fraction", "1"),
    # per vehicle (--per-vehicle)
    "final_distance": _q("distance of each vehicle from the reference at the end of the run, Section 5.2.2", "m"),
    "failed": bool_attrs("the vehicle failed (final distance above the failure distance or a diverged state)",
                         "held", "failed"),
    "vehicle_mass": _q("perturbed mass m of each vehicle", "kg"),
    "vehicle_inertia_moments": _q("principal moments of the perturbed inertia I_B of each vehicle, ascending",
                                  "kg m2"),
    "vehicle_drag_factor": _q("factor of each vehicle on the diagonal of the drag matrix K_d^B of (7)", "1"),
}

COORDINATES = {
    "axis": _q("axis of the body frame B", "1"),
    "vehicle": _q("vehicle index within the cell", "1"),
    "principal": _q("index of the principal moment of inertia, ascending", "1"),
}


def attrs_of(name: str) -> dict:
    """The CF attributes of the results variable or coordinate ``name`` (a copy; empty when unknown)."""
    return dict(VARIABLES.get(name) or COORDINATES.get(name) or {})
