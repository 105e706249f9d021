"""The Monospinner config schema: vehicle, noise, control, design and sweep blocks."""

from __future__ import annotations

import numpy as np

from ..config import ConfigError, check_keys, get_array, get_bool, get_int, get_number

# ----------------------------------------------------------------------------------------------------------
# The Monospinner study's schema
# ----------------------------------------------------------------------------------------------------------

MONOSPINNER_TOP = {"model", "vehicle", "noise", "control", "design", "sweep", "montecarlo", "plot", "description",
                   "backend"}
_EXPLICIT_VEHICLE = {"mass", "inertia_B", "propeller_position_B", "thrust_direction_B", "thrust_coefficient",
                     "torque_to_thrust", "drag_coefficients_B", "propeller_inertia", "motor_time_constant",
                     "max_thrust", "gravity"}
_VEHICLE_OPTIONAL = {"sign_convention", "inertia_B_as_printed_eq55", "drag_model", "spinup_torque"}
_AERO = ("thrust_coefficient", "torque_to_thrust", "drag_coefficients_B", "propeller_inertia",
         "motor_time_constant", "max_thrust", "gravity")


def _check_unit(a: np.ndarray, field: str) -> None:
    n = float(np.linalg.norm(a))
    if abs(n - 1.0) > 1e-6:
        raise ConfigError(field, f"must be a unit vector, has norm {n:.6g}")


def _check_aero(block: dict, field: str) -> dict:
    out = {}
    for key in ("thrust_coefficient", "motor_time_constant", "max_thrust", "gravity"):
        out[key] = get_number(block, key, field, positive=True)
    for key in ("torque_to_thrust", "propeller_inertia"):
        out[key] = get_number(block, key, field, nonnegative=True)
    d = block.get("drag_coefficients_B")
    if isinstance(d, (int, float)) and not isinstance(d, bool):
        d = [float(d)] * 3
        block = {**block, "drag_coefficients_B": d}
    out["drag_coefficients_B"] = get_array(block, "drag_coefficients_B", field, (3,))
    if np.any(out["drag_coefficients_B"] < 0):
        raise ConfigError(f"{field}.drag_coefficients_B", "drag coefficients must be non-negative")
    return out


def parse_vehicle(block, field: str = "vehicle"):
    """Validate a ``vehicle:`` block. Returns ``("explicit", dict)`` or ``("components", (Components, aero))``.

    Explicit keys are those of ``paper_vehicle`` in ``data/monospinner.yaml``; the components form is
    ``components: {points: {name: {position: [x, y, z], mass: kg}}, rods: [[a, b], ...], rod_density,
    propeller_at, thrust_direction}`` beside the aerodynamic/motor keys.
    """
    from . import vehicle as V

    if not isinstance(block, dict):
        raise ConfigError(field, "must be a mapping")
    if "components" in block:
        check_keys(block, field, set(_AERO) | {"components"} | _VEHICLE_OPTIONAL, required=("components",) + _AERO)
        comp = check_keys(block["components"], f"{field}.components",
                          {"points", "rods", "rod_density", "propeller_at", "thrust_direction"},
                          required=("points", "rods", "rod_density", "propeller_at", "thrust_direction"))
        pts = comp["points"]
        if not isinstance(pts, dict) or not pts:
            raise ConfigError(f"{field}.components.points", "must be a non-empty mapping of named points")
        names, positions, masses = [], [], []
        for name, spec in pts.items():
            f = f"{field}.components.points.{name}"
            check_keys(spec, f, {"position", "mass"}, required=("position",))
            positions.append(get_array(spec, "position", f, (3,)))
            masses.append(get_number(spec, "mass", f, default=0.0, nonnegative=True) if "mass" in spec else 0.0)
            names.append(str(name))
        if sum(masses) <= 0:
            raise ConfigError(f"{field}.components.points", "total point mass must be positive")
        rods = comp["rods"]
        if not isinstance(rods, list):
            raise ConfigError(f"{field}.components.rods", "must be a list of [point, point] pairs")
        pairs = []
        for i, r in enumerate(rods):
            if not (isinstance(r, list) and len(r) == 2 and all(x in names for x in r)):
                raise ConfigError(f"{field}.components.rods[{i}]", f"must be a pair of point names from {names}")
            if r[0] == r[1]:
                raise ConfigError(f"{field}.components.rods[{i}]", "a rod needs two different points")
            pairs.append((names.index(r[0]), names.index(r[1])))
        dens = get_number(comp, "rod_density", f"{field}.components", nonnegative=True)
        prop = comp["propeller_at"]
        if prop not in names:
            raise ConfigError(f"{field}.components.propeller_at", f"must be one of the points {names}")
        n = get_array(comp, "thrust_direction", f"{field}.components", (3,))
        _check_unit(n, f"{field}.components.thrust_direction")
        import jax.numpy as jnp

        c = V.Components(points=jnp.asarray(np.array(positions)), point_masses=jnp.asarray(np.array(masses)),
                         rod_density=jnp.asarray(dens), thrust_direction=jnp.asarray(n), rods=tuple(pairs),
                         propeller=names.index(prop), names=tuple(names))
        aero = _check_aero(block, field)
        return "components", (c, aero)
    check_keys(block, field, _EXPLICIT_VEHICLE | _VEHICLE_OPTIONAL, required=tuple(sorted(_EXPLICIT_VEHICLE)))
    out = _check_aero(block, field)
    out["mass"] = get_number(block, "mass", field, positive=True)
    inertia = get_array(block, "inertia_B", field, (3, 3))
    if not np.allclose(inertia, inertia.T, rtol=1e-9, atol=1e-14):
        raise ConfigError(f"{field}.inertia_B", "must be symmetric")
    ev = np.linalg.eigvalsh(inertia)
    if ev[0] <= 0:
        raise ConfigError(f"{field}.inertia_B", f"must be positive definite (eigenvalues {np.round(ev, 10).tolist()})")
    if ev[0] + ev[1] < ev[2] * (1 - 1e-9):
        raise ConfigError(f"{field}.inertia_B", f"principal moments {ev.tolist()} violate the triangle "
                                                "inequality I1 + I2 >= I3 (no physical body has them)")
    out["inertia_B"] = inertia
    out["propeller_position_B"] = get_array(block, "propeller_position_B", field, (3,))
    n = get_array(block, "thrust_direction_B", field, (3,))
    _check_unit(n, f"{field}.thrust_direction_B")
    out["thrust_direction_B"] = n
    return "explicit", out


def model_options(block: dict, field: str = "vehicle"):
    from .dynamics import ModelOptions

    drag = block.get("drag_model", "norm")
    if drag not in ("norm", "axis"):
        raise ConfigError(f"{field}.drag_model", f"must be 'norm' (eq. 7) or 'axis' (eq. 41), got {drag!r}")
    return ModelOptions(drag=drag, spinup_torque=get_bool(block, "spinup_torque", field, default=True))


def parse_noise(block, field: str = "noise") -> dict:
    check_keys(block, field, {"measurement", "actuator", "extra_rate_process_noise"},
               required=("measurement", "actuator"))
    meas = get_array(block, "measurement", field, (9,))
    if np.any(meas <= 0):
        raise ConfigError(f"{field}.measurement", "standard deviations must be positive (the Kalman filter needs "
                                                  "a positive definite measurement covariance)")
    return {"measurement": meas, "actuator": get_number(block, "actuator", field, nonnegative=True),
            "extra_rate_process_noise": get_number(block, "extra_rate_process_noise", field, default=0.0,
                                                   nonnegative=True) if "extra_rate_process_noise" in block else 0.0}


def parse_control(block, field: str = "control") -> dict:
    check_keys(block, field, {"rate_hz", "lqr_costs", "estimator_input"})
    costs = block.get("lqr_costs", {})
    check_keys(costs, f"{field}.lqr_costs", {"position", "roll_pitch", "input", "others"})
    c = {k: get_number(costs, k, f"{field}.lqr_costs", default=d, nonnegative=True)
         for k, d in (("position", 1.0), ("roll_pitch", 10.0), ("input", 1.0), ("others", 0.0))}
    if c["input"] <= 0:
        raise ConfigError(f"{field}.lqr_costs.input", "input cost must be positive")
    est = block.get("estimator_input", "true")
    if est not in ("true", "command"):
        raise ConfigError(f"{field}.estimator_input", f"must be 'true' (eq. 52 as printed) or 'command', got {est!r}")
    return {"rate_hz": get_number(block, "rate_hz", field, default=1000.0, positive=True), "lqr_costs": c,
            "estimator_input": est}


def parse_design(block, field: str = "design") -> dict:
    """``design: {vary: <point name>, x: [min, max], y: [min, max], resolution: m, chosen: [x, y]}``."""
    check_keys(block, field, {"vary", "x", "y", "resolution", "chosen", "z"}, required=("vary", "x", "y", "resolution"))
    out = {"vary": block["vary"]}
    if not isinstance(out["vary"], str):
        raise ConfigError(f"{field}.vary", "must be the name of a components point")
    res = get_number(block, "resolution", field, positive=True)
    for ax in ("x", "y"):
        lo, hi = get_array(block, ax, field, (2,))
        if not hi >= lo:
            raise ConfigError(f"{field}.{ax}", f"must be [min, max] with min <= max, got [{lo}, {hi}]")
        n = int(np.floor((hi - lo) / res + 1e-9)) + 1
        if n < 1:
            raise ConfigError(f"{field}.{ax}", "empty grid")
        out[ax] = lo + res * np.arange(n)
    if out["x"].size * out["y"].size > 50_000_000:
        raise ConfigError(f"{field}.resolution", f"grid of {out['x'].size} x {out['y'].size} cells is too large")
    out["resolution"] = res
    out["z"] = get_number(block, "z", field, default=0.0) if "z" in block else 0.0
    out["chosen"] = get_array(block, "chosen", field, (2,)) if "chosen" in block else None
    return out


def parse_sweep(block, field: str = "sweep") -> dict:
    check_keys(block, field, {"metrics", "chunk_size", "seed", "precision", "hover_continuation"})
    metrics = block.get("metrics", ["saturation"])
    if not isinstance(metrics, list) or not metrics or any(m not in ("saturation", "montecarlo") for m in metrics):
        raise ConfigError(f"{field}.metrics", f"must be a non-empty list from [saturation, montecarlo], got {metrics!r}")
    precision = block.get("precision", "float64")
    if precision not in ("float64", "float32"):
        raise ConfigError(f"{field}.precision", f"must be float64 or float32, got {precision!r}")
    return {"metrics": metrics, "chunk_size": get_int(block, "chunk_size", field, default=4096, minimum=1),
            "seed": get_int(block, "seed", field, default=0, minimum=0), "precision": precision,
            "hover_continuation": get_bool(block, "hover_continuation", field, default=True)}
