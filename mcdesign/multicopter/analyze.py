"""The multicopter config -> objects layer: the jitted programs of one design (shared by ``mcdesign analyze``, the
studies and the tests, so that each compiles once per process), the yaw choice, and the ``analyze`` report."""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from ..sweeps import pad_rows
from .analysis import design_at, report
from .hover import solve_hover
from .linear import StateLayout
from .saturation import saturation
from .vehicle import n_rotors

__all__ = ["HOVER", "DESIGN", "SATURATION", "keep_yaw_for", "design_of", "saturation_of", "saturation_report",
           "design_rows", "analyze_config", "format_report"]

#: ``HOVER(p, opts=..., thrust_ratios=None)``: :func:`mcdesign.multicopter.hover.solve_hover`, jitted.
HOVER = jax.jit(solve_hover, static_argnames=("opts", "iterations", "rounds"))
#: ``DESIGN(p, h, costs, opts, keep_yaw=...)``: :func:`mcdesign.multicopter.analysis.design_at`, jitted.
DESIGN = jax.jit(design_at, static_argnames=("opts", "keep_yaw"))
#: ``SATURATION(layout, f_bar, max_thrust, active, A_c, B_c, dt, costs, meas9, act_std, extra, estimator_input)``:
#: :func:`mcdesign.multicopter.saturation.saturation`, jitted.
SATURATION = jax.jit(saturation, static_argnums=(0, 11))


def keep_yaw_for(choice: str, omega) -> bool:
    """Whether the linear model keeps the yaw state: ``keep`` or ``remove`` as configured; ``auto`` keeps it
    exactly where the hover does not spin (``omega == 0``, rad/s)."""
    if choice == "auto":
        return float(omega) == 0.0
    return choice == "keep"


def _noise_numbers(config):
    """``(measurement (9,), actuator, extra rate noise)`` of a config's noise block (host numbers; zeros without
    one)."""
    n = config.noise
    if n is None:
        return np.zeros(9), 0.0, 0.0
    return np.asarray(n.measurement, np.float64), float(n.actuator), float(n.extra_rate_process_noise)


def design_of(config, dtype=None):
    """``(params, hover, design, keep_yaw)`` of a config's vehicle (host side: the yaw choice needs the hover)."""
    p = config.vehicle.params(dtype)
    opts = config.vehicle.model_options()
    ratios = None if config.hover.member == "least_squares" else jnp.asarray(config.hover.thrust_ratios, p.mass.dtype)
    h = HOVER(p, opts, thrust_ratios=ratios)
    keep = keep_yaw_for(config.control.yaw, h.omega) if bool(h.ok) else False
    d = DESIGN(p, h, config.control.costs(), opts, keep_yaw=keep)
    return p, h, d, keep


def saturation_of(config, d, keep_yaw: bool):
    """:func:`mcdesign.multicopter.saturation.saturation` of a design with the config's noise and control."""
    meas, act, extra = _noise_numbers(config)
    p = d.params
    return SATURATION(StateLayout(n_rotors(p), keep_yaw), d.hover.f, p.max_thrust, p.active, d.lin.A_c, d.lin.B_c,
                      1.0 / config.control.rate_hz, config.control.costs(), meas, act, extra,
                      config.control.estimator_input)


@partial(jax.jit, static_argnames=("opts",))
def _hovers(p, ratios, opts):
    """:func:`solve_hover` of a batch of vehicles (vmap; ``ratios`` None or one row per vehicle)."""
    return jax.vmap(lambda p, r: solve_hover(p, opts, thrust_ratios=r))(p, ratios)


@partial(jax.jit, static_argnames=("opts", "keep_yaw", "with_saturation", "estimator_input"))
def _designs(p, h, costs, dt, meas, act, extra, opts, keep_yaw, with_saturation, estimator_input):
    """:func:`design_at` and :func:`saturation` of a batch of designs that share the yaw choice (vmap): only the
    numbers the rows keep, so that the gains, spectral radius and diagnostics nobody reads are not computed."""
    def one(p, h, costs, dt, meas, act, extra):
        d = design_at(p, h, costs, opts, keep_yaw=keep_yaw)
        out = {"controllable": d.controllable, "lqr_ok": d.lqr_ok}
        if with_saturation:
            s = saturation(StateLayout(n_rotors(p), keep_yaw), h.f, p.max_thrust, p.active, d.lin.A_c, d.lin.B_c,
                           dt, costs, meas, act, extra, estimator_input)
            nan = jnp.asarray(jnp.nan, s.std_u.dtype)
            keep = lambda a: jnp.where(h.ok, a, nan)  # noqa: E731  (no hover: no saturation numbers)
            out.update(log10_p_sat=keep(s.log10_p_any), log10_p_sat_lower=keep(s.log10_p_any_lower),
                       log10_p_leave_rotor=keep(s.log10_p_leave), std_u_rotor=keep(s.std_u))
        return out
    return jax.vmap(one)(p, h, costs, dt, meas, act, extra)


def _stack(trees):
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *trees)


def _bucket(n: int, size: int) -> int:
    """``n`` rounded up to a multiple of ``size / 8`` (at most 8 batch shapes per program and chunk size)."""
    step = max(1, -(-size // 8))
    return min(size, -(-n // step) * step)


def _pad(tree, size: int):
    """Every leaf padded to ``size`` rows (:func:`mcdesign.sweeps.pad_rows`; the padding's results are dropped)."""
    return jax.tree.map(lambda a: pad_rows(a, size), tree)


def design_rows(configs: Sequence) -> dict[str, np.ndarray]:
    """The design numbers of the study's results (hover, controllability, LQR and, with the saturation metric,
    (46)-(54) per rotor and for any rotor) of many configs (the designs of a ``grid:`` sweep's cells), one row per config, as a few vmapped programs: the
    relaxed hovers at once, then design and saturation for the cells that keep the yaw and for those that remove
    it (and once more for each other model option, hover member or estimator input). Each row equals
    :func:`design_of` and :func:`saturation_of` of its config to rounding (a batched program may order its
    floating-point sums differently). The configs share the rotor count and the metrics."""
    rows: dict[str, np.ndarray] | None = None
    programs: dict = {}
    for i, c in enumerate(configs):
        programs.setdefault((c.vehicle.model_options(), c.hover.member, c.control.estimator_input), []).append(i)
    for (opts, member, estimator_input), indices in programs.items():
        part = _design_rows(opts, member, estimator_input, [configs[i] for i in indices], len(configs))
        if rows is None:
            rows = {k: np.empty((len(configs), *v.shape[1:]), v.dtype) for k, v in part.items()}
        for k, v in part.items():
            rows[k][indices] = v
    assert rows is not None
    return rows


def _design_rows(opts, member, estimator_input, configs, size) -> dict[str, np.ndarray]:
    """:func:`design_rows` of configs that share the static choices; ``size`` the chunk the batches are
    rounded against (:func:`_bucket`)."""
    n = len(configs)
    with_sat = "saturation" in configs[0].sweep.metrics
    p = _pad(_stack([c.vehicle.host_params() for c in configs]), _bucket(n, size))
    ratios = None if member == "least_squares" else \
        _pad(np.stack([np.asarray(c.hover.thrust_ratios, np.float64) for c in configs]), _bucket(n, size))
    h = jax.tree.map(lambda a: np.asarray(a)[:n], _hovers(p, ratios, opts))
    p = jax.tree.map(lambda a: a[:n], p)
    ok = h.ok.astype(bool)
    keep = np.array([keep_yaw_for(c.control.yaw, w) if o else False for c, w, o in zip(configs, h.omega, ok)])
    rows: dict[str, np.ndarray] = {
        "hover_ok": ok, "hover_code": h.code.astype(np.int32), "omega_bar_BE_B": h.omega_BE_B,
        "omega_bar": h.omega, "f_bar": h.f, "Omega_bar": h.Omega,
        "failed_count": np.array([len(c.vehicle.failed) for c in configs], np.int32),
        "controllable": np.zeros(n, bool), "lqr_ok": np.zeros(n, bool)}
    if with_sat:
        N = h.f.shape[1]
        rows.update(log10_p_sat=np.full(n, np.nan), log10_p_sat_lower=np.full(n, np.nan),
                    log10_p_leave_rotor=np.full((n, N), np.nan), std_u_rotor=np.full((n, N), np.nan))
    noise = [_noise_numbers(c) for c in configs]
    data = {"costs": _stack([c.control.costs() for c in configs]),
            "dt": np.array([1.0 / c.control.rate_hz for c in configs]),
            "meas": np.stack([m for m, _, _ in noise]),
            "act": np.array([a for _, a, _ in noise]), "extra": np.array([e for _, _, e in noise])}
    for keep_yaw in (False, True):
        idx = np.flatnonzero(keep == keep_yaw)
        if idx.size == 0:
            continue
        pp, hh, dd = _pad(jax.tree.map(lambda a: a[idx], (p, h, data)), _bucket(idx.size, size))
        out = _designs(pp, hh, dd["costs"], dd["dt"], dd["meas"], dd["act"], dd["extra"], opts, keep_yaw,
                       with_sat, estimator_input)
        for k, v in out.items():
            rows[k][idx] = np.asarray(v)[: idx.size]
    return rows


def saturation_report(s) -> dict:
    """The ``saturation`` block of ``mcdesign analyze --json``: per rotor and for any rotor (log10 per step)."""
    return {"ok": bool(s.ok), "std_u": np.asarray(s.std_u).tolist(),
            "log10_p_above_max_rotor": np.asarray(s.log10_p_sat).tolist(),
            "log10_p_below_zero_rotor": np.asarray(s.log10_p_below_zero).tolist(),
            "log10_p_leave_rotor": np.asarray(s.log10_p_leave).tolist(),
            "log10_p_any_rotor": float(s.log10_p_any), "log10_p_any_rotor_lower": float(s.log10_p_any_lower),
            "any_rotor_bound": "union (Boole) upper bound sum_i P_i; lower bound max_i P_i",
            "spectral_radius": float(s.spectral_radius)}


def analyze_config(config) -> dict:
    """One design's report: relaxed hover, equilibrium, ``(A_c, B_c)``, PBH controllability, LQR gain and, with a
    noise block and a hover, the saturation probabilities (46)-(54) per rotor and for any rotor."""
    p, h, d, keep = design_of(config)
    out = report(d, keep)
    out["failed_rotors"] = list(config.vehicle.failed)
    out["n_rotors"] = n_rotors(p)
    if config.noise is not None and out["hover_ok"]:
        out["saturation"] = saturation_report(saturation_of(config, d, keep))
    return out


def format_report(r: dict) -> str:
    """A readable summary of an analyze report."""
    np.set_printoptions(precision=4, suppress=True, linewidth=140)
    if not r["hover_ok"]:
        return f"no relaxed hover: {r['reason']}"
    h = r["hover"]
    lines = [f"relaxed hover ({r['n_rotors']} rotors, failed {r['failed_rotors']}):",
             f"  omega_bar_BE^B = {np.array(h['omega_bar_BE_B'])} rad/s (spin {h['omega_bar']:.4f} rad/s about "
             f"n_a = {np.array(h['n_a_B'])})",
             f"  f_bar = {np.array(h['f_bar'])} N   Omega_bar = {np.array(h['Omega_bar'])} rad/s",
             f"linear model: yaw {r['yaw_state']}, {len(r['A_c'])} states; controllable: {r['controllable']}; "
             f"LQR: {r['lqr_ok']}"]
    if "saturation" in r:
        s = r["saturation"]
        lines.append(f"saturation per control step: log10 P(rotor leaves [0, f_max]) = "
                     f"{np.array(s['log10_p_leave_rotor'], dtype=float)}; any rotor <= 10^{s['log10_p_any_rotor']:.3f}")
    return "\n".join(lines)
