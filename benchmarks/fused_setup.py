"""The paper vehicle's nominal closed loop and the (plant, controller, scenario) triple for the fused-kernel
benchmarks (shared by bench_fused.py and fused_lowering.py)."""

from __future__ import annotations

from pathlib import Path

import mcdesign  # noqa: F401  (float64 on)
import jax
import jax.numpy as jnp

from mcdesign.config import load_yaml, validate_config
from mcdesign.monospinner.analysis import design
from mcdesign.monospinner.analyze import Setup
from mcdesign.monospinner.controller import nominal_closed_loop
from mcdesign.monospinner.scenarios import build
from mcdesign.monospinner.schema import MonospinnerConfig, MonteCarloConfig

ROOT = Path(__file__).resolve().parents[1]


def paper_loop(steps: int, substeps: int = 1, noise: bool = True):
    """``(pp, cp, (plant, controller, scenario))`` of the paper vehicle, ``steps`` control periods."""
    s = Setup.of(validate_config(MonospinnerConfig, load_yaml(ROOT / "configs" / "monospinner_paper.yaml")))
    d = jax.jit(design, static_argnums=(2,))(s.params(), s.control["lqr_costs"], s.opts)
    pp, cp, ok = nominal_closed_loop(d, s.noise, s.control)
    mc = MonteCarloConfig(vehicles=1, duration_s=steps / s.control["rate_hz"], substeps=substeps, record_every=1,
                          noise=noise)
    return pp, cp, build(mc, s.control, s.opts)


def cells(tree, n: int):
    """``tree`` broadcast to a leading cell axis of ``n``."""
    return jax.tree.map(lambda a: jnp.broadcast_to(a, (n,) + a.shape), tree)
