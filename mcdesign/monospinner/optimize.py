"""Gradient-based design optimization (issue 8): maximize robustness over continuous design variables.

The paper grids the electronics position and picks a cell by eye. Everything from the components to the
closed-form saturation probability and the Monte Carlo rollouts is differentiable, so here the designer declares
design variables with box bounds and optimizes them with optax (Adam) from several starts at once (one
``vmap`` over the starts).

Design variables (``optimize.variables`` of a components config; each has ``bounds: [lo, hi]``):

* ``position``: one coordinate (``axis: x|y|z``) of a named point [m];
* ``mass``: the mass of a named point [kg];
* ``arm_angle`` / ``arm_length``: a point on an arm from a ``pivot`` point, in polar coordinates in the x-y
  plane of the design frame (angle in degrees from +x, length in m); the coordinate not declared keeps its
  config value; the rods follow.

Objectives (minimized; lower is more robust):

* ``saturation``: log10 P(f_bar + u_true > max thrust) per control step, the closed form (46)-(54);
* ``montecarlo``: a smooth Monte Carlo measure over a *fixed* set of common random numbers (perturbed vehicles
  and noise sequences drawn once), differentiated through the rollouts: ``log_distance`` = mean over the
  vehicles of ``log(final distance to the reference [m])`` after a short horizon, or ``soft_failure`` = mean of
  ``sigmoid((log d - log d_fail) / temperature)``;
* ``combined``: ``w_sat * saturation + w_mc * montecarlo``.

Hover-existence margin: ``penalty * max(0, (f_bar / max_thrust - margin) / (1 - margin))^2`` is added, so the
penalty takes over before the thrust limit; optionally a second margin on the smallest singular value of the
(dimensionless) hover Jacobian (``fold_margin``) keeps designs away from the fold where the hover branch ends
(on the paper's map most of the no-hover boundary is such a fold at ~60 % thrust, not the thrust limit).
A trial point without a hover solution (or with a non-finite value/gradient) is rejected: the start goes back
to its last accepted point with half the step (a backtracking safeguard on top of Adam).

Variables are optimized in normalized box coordinates ``u in [0, 1]^d`` (projected after every step), so one
learning rate suits metres, degrees and kilograms alike.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..config import ConfigError, check_keys, get_bool, get_int, get_number

__all__ = ["Variable", "parse_optimize", "Problem", "make_problem", "optimize", "run_optimize", "OPTIMIZE_KEYS"]

OPTIMIZE_KEYS = {"variables", "objective", "weights", "hover_margin", "penalty", "fold_margin", "method",
                 "learning_rate", "iterations", "starts", "initial", "seed", "montecarlo", "evaluate", "heatmap",
                 "reference"}
_KINDS = ("position", "mass", "arm_angle", "arm_length")
_AXES = {"x": 0, "y": 1, "z": 2}


@dataclasses.dataclass(frozen=True)
class Variable:
    name: str
    kind: str
    point: int  # index into Components.names
    lo: float
    hi: float
    axis: int = 0  # position only
    pivot: int = -1  # arm_angle / arm_length only


# ------------------------------------------------------------------------------------------------------------
# config
# ------------------------------------------------------------------------------------------------------------

def _parse_variable(spec, i: int, names: tuple) -> Variable:
    f = f"optimize.variables[{i}]"
    check_keys(spec, f, {"name", "kind", "point", "axis", "pivot", "bounds"}, required=("kind", "point", "bounds"))
    kind = spec["kind"]
    if kind not in _KINDS:
        raise ConfigError(f"{f}.kind", f"must be one of {', '.join(_KINDS)}, got {kind!r}")
    if spec["point"] not in names:
        raise ConfigError(f"{f}.point", f"unknown point {spec['point']!r} (points: {', '.join(names)})")
    b = spec["bounds"]
    if not (isinstance(b, list) and len(b) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                        for v in b)):
        raise ConfigError(f"{f}.bounds", "must be [lo, hi] (numbers)")
    lo, hi = float(b[0]), float(b[1])
    if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
        raise ConfigError(f"{f}.bounds", f"must be finite with lo < hi, got [{lo}, {hi}]")
    axis, pivot = 0, -1
    if kind == "position":
        if spec.get("axis") not in _AXES:
            raise ConfigError(f"{f}.axis", f"a position variable needs axis x, y or z, got {spec.get('axis')!r}")
        axis = _AXES[spec["axis"]]
    if kind == "mass" and lo < 0:
        raise ConfigError(f"{f}.bounds", "a mass must be non-negative")
    if kind in ("arm_angle", "arm_length"):
        if spec.get("pivot") not in names or spec.get("pivot") == spec["point"]:
            raise ConfigError(f"{f}.pivot", f"an arm variable needs a pivot point other than the point itself "
                                            f"(points: {', '.join(names)})")
        pivot = names.index(spec["pivot"])
        if kind == "arm_length" and lo <= 0:
            raise ConfigError(f"{f}.bounds", "an arm length must be positive")
    default_name = f"{spec['point']}_{spec.get('axis', '')}" if kind == "position" else f"{spec['point']}_{kind}"
    return Variable(str(spec.get("name", default_name)), kind, names.index(spec["point"]), lo, hi, axis, pivot)


def parse_optimize(block, names: tuple) -> dict:
    """Validate the ``optimize:`` block (``names``: the components' point names)."""
    f = "optimize"
    check_keys(block, f, OPTIMIZE_KEYS, required=("variables",))
    vs = block["variables"]
    if not isinstance(vs, list) or not vs:
        raise ConfigError(f"{f}.variables", "must be a non-empty list")
    variables = tuple(_parse_variable(s, i, names) for i, s in enumerate(vs))
    seen = set()
    for v in variables:
        key = (v.kind, v.point, v.axis)
        if key in seen or v.name in {w.name for w in variables if w is not v}:
            raise ConfigError(f"{f}.variables", f"variable {v.name!r} is declared twice")
        seen.add(key)
    for v in variables:
        if v.kind == "position" and any(w.kind.startswith("arm_") and w.point == v.point for w in variables):
            raise ConfigError(f"{f}.variables", f"point {names[v.point]!r} has both position and arm variables")
    obj = block.get("objective", "saturation")
    if obj not in ("saturation", "montecarlo", "combined"):
        raise ConfigError(f"{f}.objective", f"must be saturation, montecarlo or combined, got {obj!r}")
    w = check_keys(block.get("weights", {}), f"{f}.weights", {"saturation", "montecarlo"})
    weights = {"saturation": get_number(w, "saturation", f"{f}.weights", default=1.0, nonnegative=True),
               "montecarlo": get_number(w, "montecarlo", f"{f}.weights", default=1.0, nonnegative=True)}
    if obj == "saturation":
        weights["montecarlo"] = 0.0
    elif obj == "montecarlo":
        weights["saturation"] = 0.0
    method = block.get("method", "adam")
    if method != "adam":
        raise ConfigError(f"{f}.method", f"only 'adam' is implemented, got {method!r}")
    mc = check_keys(block.get("montecarlo", {}), f"{f}.montecarlo",
                    {"vehicles", "duration_s", "measure", "seed", "soft_failure", "perturbation", "substeps"})
    measure = mc.get("measure", "log_distance")
    if measure not in ("log_distance", "soft_failure"):
        raise ConfigError(f"{f}.montecarlo.measure", f"must be log_distance or soft_failure, got {measure!r}")
    sf = check_keys(mc.get("soft_failure", {}), f"{f}.montecarlo.soft_failure", {"distance", "temperature"})
    ev = check_keys(block.get("evaluate", {}), f"{f}.evaluate",
                    {"vehicles", "duration_s", "seed", "failure_distance", "perturbation", "enabled"})
    hm = check_keys(block.get("heatmap", {}), f"{f}.heatmap",
                    {"resolution", "results", "montecarlo_resolution", "montecarlo_results", "enabled", "slice"})
    if hm.get("slice", "best") not in ("best", "reference"):
        raise ConfigError(f"{f}.heatmap.slice", "must be best or reference")
    init = block.get("initial", [])
    if not (isinstance(init, list) and all(isinstance(r, list) and len(r) == len(variables) for r in init)):
        raise ConfigError(f"{f}.initial", f"must be a list of starts, each a list of {len(variables)} numbers")
    ref = block.get("reference")
    if ref is not None and not (isinstance(ref, list) and len(ref) == len(variables)):
        raise ConfigError(f"{f}.reference", f"must be a list of {len(variables)} numbers (the baseline design)")
    margin = get_number(block, "hover_margin", f, default=0.9, positive=True, maximum=1.0)
    if margin >= 1.0:
        raise ConfigError(f"{f}.hover_margin", "must be below 1 (a fraction of max_thrust)")
    return {
        "variables": variables,
        "objective": obj,
        "weights": weights,
        "hover_margin": margin,
        "penalty": get_number(block, "penalty", f, default=100.0, nonnegative=True),
        "fold_margin": get_number(block, "fold_margin", f, default=0.0, nonnegative=True),
        "method": method,
        "learning_rate": get_number(block, "learning_rate", f, default=0.03, positive=True),
        "iterations": get_int(block, "iterations", f, default=60, minimum=1),
        "starts": get_int(block, "starts", f, default=8, minimum=1),
        "initial": [[float(v) for v in r] for r in init],
        "reference": None if ref is None else [float(v) for v in ref],
        "seed": get_int(block, "seed", f, default=0, minimum=0),
        "mc": {"vehicles": get_int(mc, "vehicles", f"{f}.montecarlo", default=16, minimum=1),
               "duration_s": get_number(mc, "duration_s", f"{f}.montecarlo", default=2.0, positive=True),
               "substeps": get_int(mc, "substeps", f"{f}.montecarlo", default=1, minimum=1),
               "measure": measure,
               "seed": get_int(mc, "seed", f"{f}.montecarlo", default=1, minimum=0),
               "soft_distance": get_number(sf, "distance", f"{f}.montecarlo.soft_failure", default=0.5, positive=True),
               "soft_temperature": get_number(sf, "temperature", f"{f}.montecarlo.soft_failure", default=0.5,
                                              positive=True),
               "perturbation": mc.get("perturbation", {})},
        "evaluate": {"enabled": get_bool(ev, "enabled", f"{f}.evaluate", default=True),
                     "vehicles": get_int(ev, "vehicles", f"{f}.evaluate", default=200, minimum=1),
                     "duration_s": get_number(ev, "duration_s", f"{f}.evaluate", default=10.0, positive=True),
                     "failure_distance": get_number(ev, "failure_distance", f"{f}.evaluate", default=5.0,
                                                    positive=True),
                     "seed": get_int(ev, "seed", f"{f}.evaluate", default=20260, minimum=0),
                     "perturbation": ev.get("perturbation", mc.get("perturbation", {}))},
        "heatmap": {"enabled": get_bool(hm, "enabled", f"{f}.heatmap", default=True),
                    "resolution": get_number(hm, "resolution", f"{f}.heatmap", default=0.005, positive=True),
                    "results": hm.get("results"),
                    "montecarlo_resolution": get_number(hm, "montecarlo_resolution", f"{f}.heatmap", default=0.02,
                                                        positive=True),
                    "montecarlo_results": hm.get("montecarlo_results"),
                    "slice": hm.get("slice", "best")},
    }


# ------------------------------------------------------------------------------------------------------------
# the problem: variables -> vehicle -> objective terms (pure JAX)
# ------------------------------------------------------------------------------------------------------------

class Problem:
    """A design space and its objective terms for one components config (all methods are pure JAX)."""

    def __init__(self, setup, ocfg: dict, *, use_montecarlo: bool):
        from ..engine import vehicle_keys
        from .loop import build, parse_montecarlo

        self.setup = setup
        self.ocfg = ocfg
        self.variables = ocfg["variables"]
        self.components, self.aero = setup.vehicle_data
        self.names = self.components.names
        self.lo = np.array([v.lo for v in self.variables])
        self.hi = np.array([v.hi for v in self.variables])
        self.use_montecarlo = use_montecarlo
        self.x_config = self.config_values()
        mcc = ocfg["mc"]
        mc = parse_montecarlo({"vehicles": mcc["vehicles"], "duration_s": mcc["duration_s"],
                               "substeps": mcc["substeps"], "perturbation": mcc["perturbation"]},
                              "optimize.montecarlo")
        self.mc_parsed = mc
        self.plant, self.controller, self.scenario = build(mc, setup.control, setup.opts)
        # common random numbers: the same perturbed vehicles and noise for every design and iteration
        self.mc_keys = vehicle_keys(mcc["seed"], jnp.arange(1), mcc["vehicles"])[0]

    def key(self) -> str:
        """What defines the objective (everything but the optimizer's settings)."""
        o = self.ocfg
        return json.dumps({"cfg": self.setup.raw, "variables": [dataclasses.asdict(v) for v in self.variables],
                           "hover_margin": o["hover_margin"], "penalty": o["penalty"], "fold_margin": o["fold_margin"],
                           "mc": o["mc"], "use_mc": self.use_montecarlo}, sort_keys=True, default=str)

    @property
    def dim(self) -> int:
        return len(self.variables)

    # --- variables <-> vehicles ----------------------------------------------------------------------------
    def config_values(self) -> np.ndarray:
        """The variables' values in the config's components (the baseline design)."""
        pts = np.asarray(self.components.points)
        pm = np.asarray(self.components.point_masses)
        out = []
        for v in self.variables:
            if v.kind == "position":
                out.append(pts[v.point, v.axis])
            elif v.kind == "mass":
                out.append(pm[v.point])
            else:
                d = pts[v.point, :2] - pts[v.pivot, :2]
                out.append(np.degrees(np.arctan2(d[1], d[0])) if v.kind == "arm_angle" else np.hypot(d[0], d[1]))
        return np.array(out, float)

    def to_x(self, u):
        return jnp.asarray(self.lo) + (jnp.asarray(self.hi) - jnp.asarray(self.lo)) * u

    def to_u(self, x):
        return (np.asarray(x, float) - self.lo) / (self.hi - self.lo)

    def components_at(self, x):
        c = self.components
        pts0 = c.points
        pts, pm = pts0, c.point_masses
        for i, v in enumerate(self.variables):
            if v.kind == "position":
                pts = pts.at[v.point, v.axis].set(x[i])
            elif v.kind == "mass":
                pm = pm.at[v.point].set(x[i])
        arm_points = sorted({v.point for v in self.variables if v.kind.startswith("arm_")})
        for p in arm_points:
            vs = {v.kind: (i, v) for i, v in enumerate(self.variables) if v.point == p and v.kind.startswith("arm_")}
            pivot = next(v.pivot for _, v in vs.values())
            d0 = pts0[p, :2] - pts0[pivot, :2]
            length = x[vs["arm_length"][0]] if "arm_length" in vs else jnp.linalg.norm(d0)
            ang = jnp.deg2rad(x[vs["arm_angle"][0]]) if "arm_angle" in vs else jnp.arctan2(d0[1], d0[0])
            pts = pts.at[p, :2].set(pts[pivot, :2] + length * jnp.stack([jnp.cos(ang), jnp.sin(ang)]))
        return dataclasses.replace(c, points=pts, point_masses=pm)

    def params(self, x):
        from .vehicle import vehicle_from_components

        return vehicle_from_components(self.components_at(x), self.aero)

    # --- objective terms -----------------------------------------------------------------------------------
    def terms(self, x) -> dict:
        """Every term at physical design values ``x`` (d,). Non-hovering designs give ``valid = False``."""
        from .analysis import design
        from .hover import hover_residual

        s = self.setup
        p = self.params(x)
        d = design(p, s.control["lqr_costs"], s.opts)
        h = d.hover
        dtype = p.inertia_B.dtype
        tf = h.f / p.max_thrust
        J = jax.jacfwd(lambda w: hover_residual(w, p, s.opts))(h.omega_BE_B)
        sig = jnp.linalg.svd(jnp.where(h.ok, J, jnp.eye(3, dtype=dtype)), compute_uv=False)[-1]
        valid = h.ok & d.lqr_ok
        out = {"thrust_fraction": tf, "hover_ok": h.ok, "hover_sigma_min": sig, "mass": p.mass}
        # the closed form is always computed (it is cheap next to the rollouts, and the report needs it)
        from .saturation import saturation_of_design

        r = saturation_of_design(d, s.noise, s.control)
        out.update({"log10_p_sat": r.log10_p_sat, "std_u": r.std_u, "log10_p_below_zero": r.log10_p_below_zero,
                    "spectral_radius": r.spectral_radius, "f_bar": h.f, "omega_bar": h.omega})
        valid = valid & r.ok
        if self.use_montecarlo:
            from ..engine import monte_carlo
            from .loop import nominal_closed_loop

            pp, cp, ok = nominal_closed_loop(d, s.noise, s.control)
            res = monte_carlo(self.plant, self.controller, self.scenario, pp, cp, self.mc_keys)
            dist = res.final_stats["distance"]
            logd = jnp.log(dist)
            mcc = self.ocfg["mc"]
            if mcc["measure"] == "log_distance":
                out["mc"] = jnp.mean(logd)
            else:
                out["mc"] = jnp.mean(jax.nn.sigmoid((logd - jnp.log(mcc["soft_distance"])) / mcc["soft_temperature"]))
            out["mc_log_distance"] = jnp.mean(logd)
            valid = valid & ok & jnp.all(res.finite)
        else:
            out["mc"] = jnp.zeros((), dtype)
            out["mc_log_distance"] = jnp.zeros((), dtype)
        out["valid"] = valid
        return out

    def penalty(self, t):
        o = self.ocfg
        m = o["hover_margin"]
        excess = jnp.maximum(0.0, (t["thrust_fraction"] - m) / (1.0 - m))
        pen = o["penalty"] * excess**2
        if o["fold_margin"] > 0:
            short = jnp.maximum(0.0, 1.0 - t["hover_sigma_min"] / o["fold_margin"])
            pen = pen + o["penalty"] * short**2
        return pen

    def loss(self, u, w):
        """``w = (w_sat, w_mc)``: loss at normalized ``u``, with the terms (and the penalty) as aux."""
        t = self.terms(self.to_x(u))
        pen = self.penalty(t)
        t["penalty"] = pen
        val = w[0] * t["log10_p_sat"] + w[1] * t["mc"] + pen
        t["valid"] = t["valid"] & jnp.isfinite(val)
        return val, t


_VG_CACHE: dict = {}


@dataclasses.dataclass
class Compiled:
    """The jitted, vmapped functions of one problem (compile once, share everywhere)."""

    problem: Problem
    value_and_grad: object  # (u (B, d), w (2,)) -> ((loss (B,), terms), grad (B, d))
    adam: object

    @classmethod
    def of(cls, problem: Problem, learning_rate, iterations: int):
        import optax

        # One jitted function per problem definition in this process: a second Problem built from the same config
        # (e.g. the command after a notebook or a test) reuses the compiled program.
        key = problem.key()
        vg = _VG_CACHE.get(key)
        if vg is None:
            vg = jax.jit(jax.vmap(jax.value_and_grad(problem.loss, has_aux=True), in_axes=(0, None)))
            _VG_CACHE[key] = vg
        sched = optax.cosine_decay_schedule(learning_rate, max(1, iterations), alpha=0.05)
        return cls(problem, vg, optax.adam(sched))


def make_problem(cfg: dict):
    """(setup, parsed optimize block, Problem) of a config with an ``optimize:`` block."""
    from .analyze import load_setup

    if "optimize" not in cfg:
        raise ConfigError("optimize", "missing required block (design variables and objective)")
    base = {k: v for k, v in cfg.items() if k != "optimize"}
    setup = load_setup(base)
    if setup.vehicle_kind != "components":
        raise ConfigError("vehicle", "optimize needs the components form of the vehicle (vehicle.components)")
    if setup.noise is None:
        raise ConfigError("noise", "optimize needs a noise block (both objectives use it)")
    ocfg = parse_optimize(cfg["optimize"], setup.vehicle_data[0].names)
    w = ocfg["weights"]
    prob = Problem(setup, ocfg, use_montecarlo=w["montecarlo"] > 0)
    return setup, ocfg, prob


# ------------------------------------------------------------------------------------------------------------
# the optimizer: Adam from several starts (vmapped), projected onto the box, with a backtracking safeguard
# ------------------------------------------------------------------------------------------------------------

def _np(tree):
    return jax.tree.map(np.asarray, tree)


def draw_starts(comp: Compiled, n: int, initial_x, seed: int, weights, max_rounds: int = 30):
    """``n`` valid starts (normalized): the explicit ``initial_x`` first, then uniform draws in the box; draws
    without a hover solution are replaced. Returns (u0 (n, d), evaluations spent)."""
    prob = comp.problem
    rng = np.random.default_rng(seed)
    w = jnp.asarray(weights, float)
    init = [prob.to_u(x) for x in initial_x]
    if any(np.any((u < 0) | (u > 1)) for u in init):
        raise ConfigError("optimize.initial", "every start must lie inside the bounds")
    u = np.array(init[:n] + [rng.uniform(size=prob.dim) for _ in range(n - min(n, len(init)))]).reshape(n, prob.dim)
    fixed = np.arange(n) < len(init)
    evals = 0
    for _ in range(max_rounds):
        (val, t), g = comp.value_and_grad(jnp.asarray(u), w)
        evals += n
        ok = np.asarray(t["valid"]) & np.all(np.isfinite(np.asarray(g)), axis=1)
        if np.any(fixed & ~ok):
            raise ConfigError("optimize.initial", f"start(s) {np.flatnonzero(fixed & ~ok).tolist()} have no hover "
                                                  "solution")
        if ok.all():
            return u, evals
        u[~ok] = rng.uniform(size=(int((~ok).sum()), prob.dim))
    raise ConfigError("optimize.variables", f"could not draw {n} starts with a hover solution in {max_rounds} rounds")


def optimize(comp: Compiled, u0, weights, iterations: int, *, verbose: bool = False) -> dict:
    """Adam from the starts ``u0`` (B, d), all at once. Returns the path (every trial point, its loss, terms and
    whether it was accepted), the best accepted point and the number of value+gradient evaluations."""
    prob = comp.problem
    w = jnp.asarray(weights, float)
    B = u0.shape[0]
    state = jax.vmap(comp.adam.init)(jnp.asarray(u0))
    update = jax.jit(jax.vmap(comp.adam.update))
    u_trial = np.array(u0, float)
    u_acc = u_trial.copy()
    step = np.zeros_like(u_trial)
    scale = np.ones(B)
    best_loss = np.full(B, np.inf)
    best_u = u_trial.copy()
    path = {"u": [], "loss": [], "accepted": [], "terms": []}
    evals = 0
    for it in range(iterations + 1):
        (val, t), g = comp.value_and_grad(jnp.asarray(u_trial), w)
        evals += B
        val, t, g = np.asarray(val), _np(t), np.asarray(g)
        good = t["valid"] & np.isfinite(val) & np.all(np.isfinite(g), axis=1)
        path["u"].append(u_trial.copy())
        path["loss"].append(np.where(good, val, np.nan))
        path["accepted"].append(good)
        path["terms"].append({k: np.asarray(v) for k, v in t.items()})
        better = good & (val < best_loss)
        best_loss = np.where(better, val, best_loss)
        best_u[better] = u_trial[better]
        if verbose:
            print(f"  iter {it:3d}: best loss per start {np.array2string(best_loss, precision=4)}", file=sys.stderr,
                  flush=True)
        if it == iterations:
            break
        g_safe = np.where(good[:, None], g, 0.0)
        upd, new_state = update(jnp.asarray(g_safe), state)
        upd = np.asarray(upd)
        # accepted: take the Adam step (its state advances); rejected: back to the last accepted point, half step
        state = jax.tree.map(lambda a, b: jnp.where(jnp.asarray(good).reshape((-1,) + (1,) * (a.ndim - 1)), a, b),
                             new_state, state)
        u_acc = np.where(good[:, None], u_trial, u_acc)
        scale = np.where(good, np.minimum(1.0, 2.0 * scale), 0.5 * scale)
        step = np.where(good[:, None], upd, step)
        u_trial = np.clip(u_acc + scale[:, None] * step, 0.0, 1.0)
    x_best_all = np.asarray(prob.to_x(jnp.asarray(best_u)))
    i = int(np.argmin(best_loss))
    return {"u": np.array(path["u"]), "loss": np.array(path["loss"]), "accepted": np.array(path["accepted"]),
            "terms": {k: np.array([p[k] for p in path["terms"]]) for k in path["terms"][0]},
            "best_u_per_start": best_u, "best_x_per_start": x_best_all, "best_loss_per_start": best_loss,
            "best_start": i, "best_u": best_u[i], "best_x": x_best_all[i], "best_loss": float(best_loss[i]),
            "evaluations": evals}


# ------------------------------------------------------------------------------------------------------------
# exact re-evaluation, heatmaps, the command
# ------------------------------------------------------------------------------------------------------------

def fresh_montecarlo_fn(prob: Problem, ecfg: dict):
    """Jitted ``(x, keys) -> summary`` of the full Monte Carlo test (Section 5.2.2) at design values ``x``."""
    from .analysis import design
    from .loop import build, cell_montecarlo, nominal_closed_loop, parse_montecarlo

    s = prob.setup
    mc = parse_montecarlo({"vehicles": ecfg["vehicles"], "duration_s": ecfg["duration_s"],
                           "failure_distance": ecfg["failure_distance"], "perturbation": ecfg["perturbation"]},
                          "optimize.evaluate")
    plant, ctrl, scen = build(mc, s.control, s.opts)

    def f(x, keys):
        p = prob.params(x)
        d = design(p, s.control["lqr_costs"], s.opts)
        pp, cp, ok = nominal_closed_loop(d, s.noise, s.control)
        summ, res = cell_montecarlo(plant, ctrl, scen, pp, cp, keys, jnp.float64)
        summ["mean_log_final_distance"] = jnp.mean(jnp.log(res.final_stats["distance"]))
        summ["controller_ok"] = ok & d.hover.ok
        return summ

    return jax.jit(f), scen


def closed_form(comp: "Compiled", xs, batch: int) -> list[dict]:
    """The closed-form numbers (and the terms) of designs ``xs`` (n, d), through the optimizer's compiled
    function (no extra compilation): exact values at those designs."""
    prob = comp.problem
    xs = np.atleast_2d(np.asarray(xs, float))
    parts = []
    for a in range(0, xs.shape[0], batch):
        blk = prob.to_u(xs[a:a + batch])
        u = np.concatenate([blk, np.repeat(blk[-1:], batch - blk.shape[0], 0)])
        (_, t), _ = comp.value_and_grad(jnp.asarray(u), jnp.zeros(2))
        parts.append({k: np.asarray(v)[: blk.shape[0]] for k, v in t.items()})
    t = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    keys = ("log10_p_sat", "std_u", "log10_p_below_zero", "spectral_radius", "valid", "hover_ok", "f_bar",
            "thrust_fraction", "mass", "omega_bar", "hover_sigma_min", "mc", "mc_log_distance")
    return [{k: (bool(t[k][i]) if t[k].dtype == bool else float(t[k][i])) for k in keys if k in t}
            for i in range(xs.shape[0])]


def _electronics_axes(prob: Problem, vary: str):
    """Indices of the x and y position variables of the point ``vary`` (or None)."""
    ix = [i for i, v in enumerate(prob.variables) if v.kind == "position" and prob.names[v.point] == vary and v.axis == 0]
    iy = [i for i, v in enumerate(prob.variables) if v.kind == "position" and prob.names[v.point] == vary and v.axis == 1]
    return (ix[0], iy[0]) if ix and iy else None


def saturation_map(prob: Problem, dcfg: dict, x_slice, resolution: float, chunk: int = 512) -> dict:
    """A Fig. 6 map (log10 P(sat)) over the design grid of ``design:`` at ``resolution``, the other variables at
    ``x_slice``, through :mod:`mcdesign.monospinner.study`'s per-cell function (chunked with one compiled size)."""
    from .study import Grid, _design_fn, _pad

    xs = dcfg["x"][0] + resolution * np.arange(int(np.floor((dcfg["x"][-1] - dcfg["x"][0]) / resolution + 1e-9)) + 1)
    ys = dcfg["y"][0] + resolution * np.arange(int(np.floor((dcfg["y"][-1] - dcfg["y"][0]) / resolution + 1e-9)) + 1)
    g = Grid(xs, ys, dcfg["z"])
    comp = prob.components_at(jnp.asarray(x_slice, float))
    s = prob.setup
    fn = _design_fn(comp, prob.aero, dcfg["vary"], dcfg["z"], s.opts, jnp.float64, s.control, s.noise)
    chunk = min(chunk, g.n)
    parts = []
    for a in range(0, g.n, chunk):
        xy = _pad(g.xy[a:a + chunk], chunk)
        r = _np(fn(jnp.asarray(xy), jnp.full((chunk, 1, 3), np.nan)))
        parts.append({k: v[: min(chunk, g.n - a)] for k, v in r.items()})
    r = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    ny, nx = g.shape
    lp = np.where(r["hover_ok"] & r["saturation_ok"], r["log10_p_sat"], np.nan)
    return {"x": xs, "y": ys, "log10_p_sat": lp.reshape(ny, nx), "hover_ok": r["hover_ok"].reshape(ny, nx),
            "thrust_fraction": r["thrust_fraction"].reshape(ny, nx), "cells": g.n}


def montecarlo_map(prob: Problem, comp_mc: Compiled, dcfg, x_slice, resolution: float, axes) -> dict:
    """A coarse map of the smooth Monte Carlo objective (the optimizer's common random numbers), other variables at
    ``x_slice``; evaluated with the optimizer's compiled function in batches of its size."""
    xs = dcfg["x"][0] + resolution * np.arange(int(np.floor((dcfg["x"][-1] - dcfg["x"][0]) / resolution + 1e-9)) + 1)
    ys = dcfg["y"][0] + resolution * np.arange(int(np.floor((dcfg["y"][-1] - dcfg["y"][0]) / resolution + 1e-9)) + 1)
    X, Y = np.meshgrid(xs, ys)
    pts = np.repeat(np.asarray(x_slice, float)[None], X.size, 0)
    pts[:, axes[0]], pts[:, axes[1]] = X.ravel(), Y.ravel()
    prob_mc = comp_mc.problem
    f = jax.jit(jax.vmap(lambda x: prob_mc.terms(x)))
    out, ok = [], []
    chunk = 64
    for a in range(0, len(pts), chunk):
        blk = pts[a:a + chunk]
        pad = np.concatenate([blk, np.repeat(blk[-1:], chunk - len(blk), 0)])
        t = _np(f(jnp.asarray(pad)))
        out.append(t["mc"][: len(blk)])
        ok.append(t["valid"][: len(blk)])
    mcv = np.concatenate(out)
    valid = np.concatenate(ok)
    return {"x": xs, "y": ys, "mc": np.where(valid, mcv, np.nan).reshape(X.shape), "hover_ok": valid.reshape(X.shape)}


def plot_paths(out: Path, panels: list, paths_xy: list, best_xy, chosen_xy, grid_best_xy, title: str) -> list[Path]:
    """Heatmaps (one per panel: dict with x, y, z, label, cmap) with the optimizer paths on top."""
    from matplotlib import colors

    from .plots import _edges, _mpl

    plt = _mpl()
    fig, axes = plt.subplots(1, len(panels), figsize=(6.6 * len(panels), 6.0), constrained_layout=True, squeeze=False)
    for ax, pn in zip(axes[0], panels):
        z = np.asarray(pn["z"], float)
        xe, ye = _edges(pn["x"]), _edges(pn["y"])
        fin = z[np.isfinite(z)]
        lo, hi = (np.nanmin(fin), np.nanmax(fin)) if fin.size else (0.0, 1.0)
        if pn.get("vmax") is not None:
            hi = pn["vmax"]
        m = ax.pcolormesh(xe, ye, np.ma.masked_invalid(z), cmap=pn.get("cmap", "viridis"),
                          norm=colors.Normalize(lo, hi), shading="flat")
        no = ~np.asarray(pn["hover_ok"], bool)
        if no.any():
            ax.pcolormesh(xe, ye, np.ma.masked_where(~no, no.astype(float)), cmap=colors.ListedColormap(["0.85"]),
                          shading="flat")
        cb = fig.colorbar(m, ax=ax, shrink=0.85)
        cb.set_label(pn["label"])
        for k, p in enumerate(paths_xy):
            ax.plot(p[:, 0], p[:, 1], "-", color="white", lw=2.2, alpha=0.9)
            ax.plot(p[:, 0], p[:, 1], "-", color="C1", lw=1.1, label="optimizer paths" if k == 0 else None)
            ax.plot(p[0, 0], p[0, 1], "o", ms=5, mfc="C1", mec="k", mew=0.6, label="starts" if k == 0 else None)
        if grid_best_xy is not None and pn.get("grid_best", False):
            ax.plot(*grid_best_xy, marker="s", ms=9, mfc="none", mec="cyan", mew=1.8, ls="none",
                    label=f"best grid cell ({grid_best_xy[0]:.3f}, {grid_best_xy[1]:.3f})")
        if chosen_xy is not None:
            ax.plot(*chosen_xy, marker="*", ms=15, mfc="red", mec="white", mew=1.0, ls="none",
                    label=f"paper's design ({chosen_xy[0]:.2f}, {chosen_xy[1]:.2f})")
        ax.plot(*best_xy, marker="P", ms=13, mfc="yellow", mec="k", mew=1.0, ls="none",
                label=f"optimized ({best_xy[0]:.3f}, {best_xy[1]:.3f})")
        ax.set_xlim(xe[0], xe[-1])
        ax.set_ylim(ye[0], ye[-1])
        ax.set_aspect("equal")
        ax.set_xlabel("electronics x in the design frame [m]")
        ax.set_ylabel("electronics y in the design frame [m]")
        ax.set_title(pn["title"], fontsize=9)
        ax.legend(loc="lower left", fontsize=7, framealpha=0.85)
    fig.suptitle(title, fontsize=10)
    made = []
    for ext in ("png", "svg"):
        p = out / f"optimize_paths.{ext}"
        fig.savefig(p, dpi=130)
        made.append(p)
    plt.close(fig)
    return made


def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return v.item()
    return v


def run_optimize(cfg: dict, out: Path, *, verbose: bool = True) -> dict:
    """``mcdesign optimize CONFIG --out DIR``: optimize, re-evaluate, save the path, plot. Returns the summary
    (also written to ``DIR/optimize.json``)."""
    from .schema import parse_design
    from ..engine import vehicle_keys
    from ..results import atomic_write_bytes, save_npz

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    setup, ocfg, prob = make_problem(cfg)
    dcfg = parse_design(cfg["design"]) if "design" in cfg else None
    w = ocfg["weights"]
    weights = (w["saturation"], w["montecarlo"])
    t0 = time.time()
    comp = Compiled.of(prob, ocfg["learning_rate"], ocfg["iterations"])
    u0, screen_evals = draw_starts(comp, ocfg["starts"], ocfg["initial"], ocfg["seed"], weights)
    t_start = time.time()
    res = optimize(comp, u0, weights, ocfg["iterations"], verbose=verbose)
    t_opt = time.time() - t_start
    x_best = res["best_x"]
    x_ref = np.array(ocfg["reference"]) if ocfg["reference"] is not None else prob.x_config
    names = [v.name for v in prob.variables]
    summary = {"objective": ocfg["objective"], "weights": w, "variables": names,
               "bounds": [[v.lo, v.hi] for v in prob.variables],
               "best": dict(zip(names, x_best.tolist())), "reference": dict(zip(names, x_ref.tolist())),
               "best_loss": res["best_loss"], "evaluations": {"value_and_gradient": res["evaluations"],
                                                             "start_screening": screen_evals},
               "starts": ocfg["starts"], "iterations": ocfg["iterations"],
               "time_s": {"optimization_incl_compile": round(t_opt + (t_start - t0), 2), "loop": round(t_opt, 2)},
               "best_per_start": {"x": res["best_x_per_start"].tolist(), "loss": res["best_loss_per_start"].tolist()}}
    # exact re-evaluation: closed form and a fresh Monte Carlo with new seeds, best vs reference design
    cf = closed_form(comp, np.stack([x_best, x_ref]), ocfg["starts"])
    summary["closed_form"] = {"best": cf[0], "reference": cf[1]}
    ev = ocfg["evaluate"]
    if ev["enabled"]:
        fmc, scen = fresh_montecarlo_fn(prob, ev)
        keys = vehicle_keys(ev["seed"], jnp.arange(1), ev["vehicles"])[0]
        te = time.time()
        mb = _np(fmc(jnp.asarray(x_best), keys))
        mr = _np(fmc(jnp.asarray(x_ref), keys))
        summary["fresh_montecarlo"] = {
            "vehicles": ev["vehicles"], "duration_s": ev["duration_s"], "seed": ev["seed"],
            "failure_distance": ev["failure_distance"],
            "best": {k: _jsonable(v) for k, v in mb.items()}, "reference": {k: _jsonable(v) for k, v in mr.items()},
            "time_s": round(time.time() - te, 2)}
    # the path
    save_npz(out / "optimize_path.npz", u=res["u"], x=np.asarray(prob.to_x(jnp.asarray(res["u"]))), loss=res["loss"],
             accepted=res["accepted"], lo=prob.lo, hi=prob.hi, best_x=x_best,
             **{f"terms_{k}": v for k, v in res["terms"].items()})
    # heatmaps with the paths (the electronics plane)
    hm = ocfg["heatmap"]
    axes = _electronics_axes(prob, dcfg["vary"]) if dcfg is not None else None
    if hm["enabled"] and axes is not None:
        x_slice = x_best if hm["slice"] == "best" else x_ref
        th = time.time()
        if hm["results"]:
            from ..results import read_dataset

            ds = read_dataset(hm["results"])
            sat = {"x": ds["x"].values, "y": ds["y"].values, "log10_p_sat": ds["log10_p_sat"].values,
                   "hover_ok": ds["hover_ok"].values.astype(bool), "cells": int(ds["x"].size * ds["y"].size)}
        else:
            sat = saturation_map(prob, dcfg, x_slice, hm["resolution"])
        lp = np.where(sat["hover_ok"], sat["log10_p_sat"], np.nan)
        j, i = np.unravel_index(np.nanargmin(lp), lp.shape)
        grid_best = (float(sat["x"][i]), float(sat["y"][j]))
        summary["grid"] = {"resolution": hm["resolution"] if not hm["results"] else float(np.diff(sat["x"][:2])[0]),
                           "cells": sat["cells"], "best_cell": grid_best, "best_cell_log10_p_sat": float(lp[j, i]),
                           "slice": hm["slice"], "time_s": round(time.time() - th, 2)}
        panels = [{"x": sat["x"], "y": sat["y"], "z": lp, "hover_ok": sat["hover_ok"], "grid_best": True,
                   "label": "log10 P(f_bar + u_true > max thrust)", "cmap": "viridis",
                   "title": f"Fig. 6 map, {sat['cells']} cells at {summary['grid']['resolution']:g} m"}]
        if hm["montecarlo_results"]:
            from ..results import read_dataset

            ds = read_dataset(hm["montecarlo_results"])
            nveh = json.loads(ds.attrs.get("montecarlo", "{}")).get("vehicles", "?")
            panels.append({"x": ds["x"].values, "y": ds["y"].values,
                           "z": np.where(ds["hover_ok"].values, ds["failures"].values.astype(float), np.nan),
                           "hover_ok": ds["hover_ok"].values.astype(bool), "cmap": "magma_r",
                           "label": f"failures of {nveh}", "title": "Fig. 7 map (results file)"})
        elif ocfg["weights"]["montecarlo"] > 0:
            m = montecarlo_map(prob, comp, dcfg, x_slice, hm["montecarlo_resolution"], axes)
            mcc = ocfg["mc"]
            panels.append({"x": m["x"], "y": m["y"], "z": m["mc"], "hover_ok": m["hover_ok"], "cmap": "magma_r",
                           "label": f"smooth MC objective ({mcc['measure']})",
                           "title": f"Fig. 7-style map of the optimizer's MC objective: {mcc['vehicles']} vehicles, "
                                    f"{mcc['duration_s']:g} s, {m['x'].size * m['y'].size} cells at "
                                    f"{hm['montecarlo_resolution']:g} m"})
        U = res["u"]
        X = np.asarray(prob.to_x(jnp.asarray(U)))
        paths = [X[:, k][:, list(axes)] for k in range(X.shape[1])]
        chosen = tuple(dcfg["chosen"]) if dcfg["chosen"] is not None else None
        others = [n for i, n in enumerate(names) if i not in axes]
        slice_note = (f"; other variables ({', '.join(others)}) at the {hm['slice']} design's values" if others else "")
        figs = plot_paths(out, panels, paths, (x_best[axes[0]], x_best[axes[1]]), chosen, grid_best,
                          f"{ocfg['objective']} objective: {ocfg['starts']} Adam starts x {ocfg['iterations']} "
                          f"iterations = {res['evaluations']} value+gradient evaluations{slice_note}")
        summary["figures"] = [str(p) for p in figs]
    atomic_write_bytes(out / "optimize.json", json.dumps(_jsonable(summary), indent=1).encode())
    return summary
