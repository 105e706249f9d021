"""The paper vehicle's nominal closed loop and the (plant, controller, scenario) triple for the fused-kernel
benchmarks (shared by bench_fused.py and fused_lowering.py), and the controller parameters in the form that the
frozen baseline kernel (fused_baseline.py) reads."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import NamedTuple

import mcdesign  # noqa: F401  (float64 on)
import jax
import jax.numpy as jnp
import numpy as np

from mcdesign.config import load_yaml, validate_config
from mcdesign.engine import vehicle_keys
from mcdesign.monospinner.analysis import design
from mcdesign.monospinner.analyze import Setup
from mcdesign.monospinner.controller import nominal_closed_loop
from mcdesign.monospinner.saturation import discrete_controller
from mcdesign.monospinner.scenarios import build
from mcdesign.monospinner.schema import MonospinnerConfig, MonteCarloConfig

ROOT = Path(__file__).resolve().parents[1]


class BaselineControllerParams(NamedTuple):
    """The controller parameters as fused_baseline.py reads them: the discrete model (46), the gains (49)-(50)."""
    A_d: jax.Array
    B_d: jax.Array
    C_d: jax.Array
    K_d: jax.Array
    K_f: jax.Array
    f_bar: jax.Array
    max_thrust: jax.Array
    s_bar_C: jax.Array


def _setup_and_design():
    s = Setup.of(validate_config(MonospinnerConfig, load_yaml(ROOT / "configs" / "monospinner_paper.yaml")))
    return s, jax.jit(design, static_argnums=(2,))(s.params(), s.control.lqr_costs.weights(), s.opts)


def baseline_controller() -> BaselineControllerParams:
    """The paper vehicle's nominal controller for fused_baseline.py."""
    s, d = _setup_and_design()
    dtype = d.lin.A_c.dtype
    dc = discrete_controller(d.lin.A_c, d.lin.B_c, s.control.period_s, s.control.lqr_costs.weights(),
                             jnp.asarray(s.noise.measurement, dtype), jnp.asarray(s.noise.actuator, dtype),
                             s.noise.extra_rate_process_noise)
    return BaselineControllerParams(dc.A_d, dc.B_d, dc.C_d, dc.K_d, dc.K_f, d.eq.f, d.params.max_thrust, d.eq.s_C)


def paper_loop(steps: int, substeps: int = 1, noise: bool = True):
    """``(pp, cp, (plant, controller, scenario))`` of the paper vehicle, ``steps`` control periods."""
    s, d = _setup_and_design()
    pp, cp, ok = nominal_closed_loop(d, s.noise, s.control.params())
    mc = MonteCarloConfig(vehicles=1, duration_s=steps * s.control.period_s, substeps=substeps, record_every=1,
                          noise=noise)
    return pp, cp, build(mc, s.control, s.opts)


def cells(tree, n: int):
    """``tree`` broadcast to a leading cell axis of ``n``."""
    return jax.tree.map(lambda a: jnp.broadcast_to(a, (n,) + a.shape), tree)


def step_ops(mod, pp, cp, triple, dtype):
    """(float ops, int ops) of one control step of one lane: the jaxpr of ``mod.fused_monte_carlo`` (lax.scan
    driver, one cell of one vehicle) over 2 control steps minus that over 1 (loop bodies times their trip counts;
    a matrix product counts its multiplies and adds)."""
    plant, _, scen = triple
    keys = vehicle_keys(0, jnp.arange(1), 1)
    skip = {"convert_element_type", "broadcast_in_dim", "reshape", "squeeze", "dynamic_slice", "concatenate", "slice",
            "transpose", "copy", "pad"}

    def walk(jaxpr, mult):
        fl = it = 0
        for e in jaxpr.eqns:
            subs = [v for v in e.params.values() if hasattr(v, "jaxpr")]
            subs += [b for v in e.params.values() if isinstance(v, tuple) for b in v if hasattr(b, "jaxpr")]
            if subs:
                m = mult * int(e.params.get("length", 1)) if e.primitive.name == "scan" else mult
                for sj in subs:
                    a, b = walk(sj.jaxpr, m)
                    fl, it = fl + a, it + b
                continue
            if e.primitive.name in skip:
                continue
            out = e.outvars[0].aval
            n = int(np.prod(out.shape))
            if e.primitive.name == "dot_general":
                (contract, _), _ = e.params["dimension_numbers"]
                n *= 2 * int(np.prod([e.invars[0].aval.shape[d] for d in contract]))
            if jnp.issubdtype(out.dtype, jnp.floating):
                fl += mult * n
            else:
                it += mult * n
        return fl, it

    def ops(n_steps):
        sc = dataclasses.replace(scen, n_steps=n_steps)
        jp = jax.make_jaxpr(lambda k: mod.fused_monte_carlo(plant, sc, cells(pp, 1), cells(cp, 1), k, dtype,
                                                            impl="xla").failed)(keys)
        return walk(jp.jaxpr, 1)

    (f2, i2), (f1, i1) = ops(2), ops(1)
    return f2 - f1, i2 - i1
