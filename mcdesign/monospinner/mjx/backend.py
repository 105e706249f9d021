"""The sweep hook of ``backend: mjx``: the per-cell simulator that
:func:`mcdesign.monospinner.loop.montecarlo_stage` takes (same keys, cells, chunking and outputs as the native
engine; the sweep names the stage ``montecarlo_mjx``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..loop import LQGController, build, summarize
from ..schema import MonteCarloConfig
from .plant import MjxPlant, mjx_closed_loop

__all__ = ["montecarlo_simulator"]


def _plant_for(setup, mc, dtype):

    plant, ctrl, scen = build(mc, setup.control, setup.opts)
    nominal = setup.params(jnp.float64)
    return MjxPlant(plant, nominal, timestep=scen.dt / scen.substeps), ctrl, scen


def _cell_mjx(mplant, scen, pp, cp, keys, mc_dtype, record=False):

    cast = lambda t: jax.tree.map(  # noqa: E731
        lambda a: a.astype(mc_dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a, t)
    pp, cp = cast(pp), cast(cp)
    res = mjx_closed_loop(mplant, LQGController(), scen, pp, cp, keys, record=record)
    return summarize(res, scen.n_steps), res


def montecarlo_simulator(setup, mc: MonteCarloConfig, dtype):
    """The per-cell simulator of :func:`mcdesign.monospinner.loop.montecarlo_stage` on MJX (same keys, cells,
    chunking and outputs as the native engine; the sweep names the stage ``montecarlo_mjx``)."""
    mplant, _, scen = _plant_for(setup, mc, dtype)

    def simulate(pp, cp, keys, mc_dtype, record=False):
        return _cell_mjx(mplant, scen, pp, cp, keys, mc_dtype, record=record)

    return simulate
