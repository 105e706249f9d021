"""Gradient-based design optimization: maximize robustness over continuous design variables (the problem and the
optimizer; :mod:`mcdesign.monospinner.optimize_report` is the command and its report).

The paper grids the electronics position and picks a cell by eye (Figs. 6-7). Everything from the components to the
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
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..config import ConfigError
from ..engine import monte_carlo, vehicle_keys
from .analysis import design
from .analyze import Setup
from .controller import nominal_closed_loop
from .hover import hover_residual
from .loop import cell_montecarlo
from .saturation import saturation_of_design
from .scenarios import build
from .schema import EvaluateConfig, MonospinnerConfig, MonteCarloConfig, OptimizeConfig, VariableConfig
from .vehicle import vehicle_from_components

__all__ = ["Variable", "Problem", "Compiled", "make_problem", "draw_starts", "optimize", "closed_form",
           "fresh_montecarlo_fn"]


@dataclasses.dataclass(frozen=True)
class Variable:
    """A design variable resolved against the components: ``point``/``pivot`` are indices into
    ``Components.names``, ``axis`` 0/1/2 for x/y/z (position only), ``lo``/``hi`` its bounds (m, kg or deg)."""

    name: str
    kind: str
    point: int
    lo: float
    hi: float
    axis: int = 0  # position only
    pivot: int = -1  # arm_angle / arm_length only

    @classmethod
    def of(cls, v: VariableConfig, names: tuple[str, ...]) -> "Variable":
        return cls(v.label, v.kind, names.index(v.point), float(v.bounds[0]), float(v.bounds[1]), v.axis_index,
                   names.index(v.pivot) if v.kind.startswith("arm_") else -1)


# ------------------------------------------------------------------------------------------------------------
# the problem: variables -> vehicle -> objective terms (pure JAX)
# ------------------------------------------------------------------------------------------------------------

class Problem:
    """A design space and its objective terms for one components config (all methods are pure JAX).

    ``ocfg``: the ``optimize:`` block; ``use_montecarlo``: whether :meth:`terms` runs the smooth Monte Carlo
    objective (common random numbers: the same perturbed vehicles and noise for every design and iteration)."""

    def __init__(self, setup: Setup, ocfg: OptimizeConfig, *, use_montecarlo: bool):
        self.setup = setup
        self.ocfg = ocfg
        self.components, self.aero = setup.vehicle_data
        self.names = self.components.names
        ocfg.check_points(self.names)
        self.variables = tuple(Variable.of(v, self.names) for v in ocfg.variables)
        self.lo = np.array([v.lo for v in self.variables])
        self.hi = np.array([v.hi for v in self.variables])
        self.use_montecarlo = use_montecarlo
        self.x_config = self.config_values()
        mcc = ocfg.montecarlo
        self.plant, self.controller, self.scenario = build(mcc.montecarlo(), setup.control, setup.opts)
        self.mc_keys = vehicle_keys(mcc.seed, jnp.arange(1), mcc.vehicles)[0]

    def key(self) -> str:
        """What defines the objective (everything but the optimizer's settings)."""
        o = self.ocfg
        base = {k: v for k, v in self.setup.config.to_dict().items() if k != "optimize"}
        return json.dumps({"cfg": base, "variables": [dataclasses.asdict(v) for v in self.variables],
                           "hover_margin": o.hover_margin, "penalty": o.penalty, "fold_margin": o.fold_margin,
                           "mc": o.montecarlo.to_dict(), "use_mc": self.use_montecarlo}, sort_keys=True, default=str)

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
        """The VehicleParams of the components at design values ``x`` (d,)."""
        return vehicle_from_components(self.components_at(x), self.aero)

    # --- objective terms -----------------------------------------------------------------------------------
    def terms(self, x) -> dict:
        """Every term at physical design values ``x`` (d,). Non-hovering designs give ``valid = False``."""
        s = self.setup
        assert s.noise is not None  # make_problem refuses a config without a noise block
        p = self.params(x)
        d = design(p, s.control.lqr_costs.weights(), s.opts)
        h = d.hover
        dtype = p.inertia_B.dtype
        tf = h.f / p.max_thrust
        J = jax.jacfwd(lambda w: hover_residual(w, p, s.opts))(h.omega_BE_B)
        sig = jnp.linalg.svd(jnp.where(h.ok, J, jnp.eye(3, dtype=dtype)), compute_uv=False)[-1]
        valid = h.ok & d.lqr_ok
        out = {"thrust_fraction": tf, "hover_ok": h.ok, "hover_sigma_min": sig, "mass": p.mass}
        # the closed form is always computed (it is cheap next to the rollouts, and the report needs it)
        r = saturation_of_design(d, s.noise, s.control.params(), s.control.estimator_input)
        out.update({"log10_p_sat": r.log10_p_sat, "std_u": r.std_u, "log10_p_below_zero": r.log10_p_below_zero,
                    "spectral_radius": r.spectral_radius, "f_bar": h.f, "omega_bar": h.omega})
        valid = valid & r.ok
        if self.use_montecarlo:
            pp, cp, ok = nominal_closed_loop(d, s.noise, s.control.params())
            res = monte_carlo(self.plant, self.controller, self.scenario, pp, cp, self.mc_keys)
            dist = res.final_stats["distance"]
            logd = jnp.log(dist)
            mcc = self.ocfg.montecarlo
            if mcc.measure == "log_distance":
                out["mc"] = jnp.mean(logd)
            else:
                sf = mcc.soft_failure
                out["mc"] = jnp.mean(jax.nn.sigmoid((logd - jnp.log(sf.distance)) / sf.temperature))
            out["mc_log_distance"] = jnp.mean(logd)
            valid = valid & ok & jnp.all(res.finite)
        else:
            out["mc"] = jnp.zeros((), dtype)
            out["mc_log_distance"] = jnp.zeros((), dtype)
        out["valid"] = valid
        return out

    def penalty(self, t):
        """``penalty * max(0, (f_bar / max_thrust - margin) / (1 - margin))^2`` (+ the fold margin term)."""
        o = self.ocfg
        m = o.hover_margin
        excess = jnp.maximum(0.0, (t["thrust_fraction"] - m) / (1.0 - m))
        pen = o.penalty * excess**2
        if o.fold_margin > 0:
            short = jnp.maximum(0.0, 1.0 - t["hover_sigma_min"] / o.fold_margin)
            pen = pen + o.penalty * short**2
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
    value_and_grad: Callable[..., Any]  # (u (B, d), w (2,)) -> ((loss (B,), terms), grad (B, d))
    adam: optax.GradientTransformation

    @classmethod
    def of(cls, problem: Problem, learning_rate, iterations: int):
        # One jitted function per problem definition in this process: a second Problem built from the same config
        # (e.g. the command after a notebook or a test) reuses the compiled program.
        key = problem.key()
        vg = _VG_CACHE.get(key)
        if vg is None:
            vg = jax.jit(jax.vmap(jax.value_and_grad(problem.loss, has_aux=True), in_axes=(0, None)))
            _VG_CACHE[key] = vg
        sched = optax.cosine_decay_schedule(learning_rate, max(1, iterations), alpha=0.05)
        return cls(problem, vg, optax.adam(sched))


def make_problem(config: MonospinnerConfig):
    """``(setup, optimize block, Problem)`` of a config with an ``optimize:`` block."""
    if config.optimize is None:
        raise ConfigError("optimize", "missing required block (design variables and objective)")
    setup = Setup.of(config)
    if setup.vehicle_kind != "components":
        raise ConfigError("vehicle", "optimize needs the components form of the vehicle (vehicle.components)")
    if setup.noise is None:
        raise ConfigError("noise", "optimize needs a noise block (both objectives use it)")
    ocfg = config.optimize
    prob = Problem(setup, ocfg, use_montecarlo=ocfg.effective_weights[1] > 0)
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
    path: dict[str, list] = {"u": [], "loss": [], "accepted": [], "terms": []}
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
# exact re-evaluation
# ------------------------------------------------------------------------------------------------------------

def fresh_montecarlo_fn(prob: Problem, ecfg: EvaluateConfig):
    """Jitted ``(x, keys) -> summary`` of the full Monte Carlo test (Section 5.2.2) at design values ``x``, and
    its scenario."""
    s = prob.setup
    mc = MonteCarloConfig(vehicles=ecfg.vehicles, duration_s=ecfg.duration_s, failure_distance=ecfg.failure_distance,
                          perturbation=prob.ocfg.evaluate_perturbation)
    plant, ctrl, scen = build(mc, s.control, s.opts)

    def f(x, keys):
        p = prob.params(x)
        d = design(p, s.control.lqr_costs.weights(), s.opts)
        pp, cp, ok = nominal_closed_loop(d, s.noise, s.control.params())
        summ, res = cell_montecarlo(plant, ctrl, scen, pp, cp, keys, jnp.float64)
        summ["mean_log_final_distance"] = jnp.mean(jnp.log(res.final_stats["distance"]))
        summ["controller_ok"] = ok & d.hover.ok
        return summ

    return jax.jit(f), scen


def closed_form(comp: Compiled, xs, batch: int) -> list[dict]:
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

