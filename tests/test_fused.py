"""Fused Monte Carlo kernel (mcdesign.monospinner.fused): the same closed loop as the engine, checked against it (noise-free,
to rounding), the Pallas kernel (interpret mode on CPU) against its lax.scan driver, its noise against the
normal distribution and the closed-form std(u), and its sweeps against the engine's failure counts."""

from __future__ import annotations

import copy
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

import mcdesign  # noqa: F401
from mcdesign.config import ConfigError, load_yaml
from mcdesign.engine import monte_carlo, vehicle_keys
from mcdesign.monospinner.fused import fused_advance, fused_monte_carlo, fused_start, normals
from mcdesign.monospinner.scenarios import build
from mcdesign.results import read_dataset
from mcdesign.monospinner.saturation import saturation_of_design
from tests.conftest import FOUR_DEVICES_XLA_FLAGS, RUNTIME_BOUND, parse_montecarlo, run_sweep

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "tests" / "configs" / "smoke_mc.yaml"


@pytest.fixture(scope="module")
def paper(paper_loop):
    return paper_loop


def _cells(tree, n):
    return jax.tree.map(lambda a: jnp.broadcast_to(a, (n,) + a.shape), tree)


def _triple(s, **mc):
    return build(parse_montecarlo(mc), s.control, s.opts)


@pytest.mark.parametrize("scenario", ["hover", "launch", "step"])
def test_noise_free_fused_equals_engine(paper, scenario):
    """Same perturbed vehicles, same initial states (launch: random per vehicle), same reference (step: a ramp
    from 0.1 s), no noise: the fused loop and the engine integrate the same equations, so they agree to rounding
    over 0.4 s."""
    s, d, pp, cp = paper
    plant, ctrl, scen = _triple(s, vehicles=4, duration_s=0.4, noise=False, scenario=scenario,
                                step={"time_s": 0.1, "ramp_s": 0.2},
                                perturbation={"inertia": 0.1, "mass": 0.1, "drag": 0.3, "inertia_axes_deg": 10})
    keys = vehicle_keys(3, jnp.arange(2), 4)
    ref = jax.jit(jax.vmap(lambda k: monte_carlo(plant, ctrl, scen, pp, cp, k)))(keys)
    fx = jax.jit(lambda k: fused_monte_carlo(plant, scen, _cells(pp, 2), _cells(cp, 2), k, jnp.float64,
                                             impl="xla"))(keys)
    moved = float(jnp.max(jnp.abs(ref.final_state[..., :3] - ref.final_state[:1, :1, :3])))
    assert moved > 1e-3  # the vehicles differ, so the comparison is not trivial
    np.testing.assert_allclose(fx.final_state, ref.final_state, rtol=0, atol=1e-10)
    for k in ("u", "u2", "saturated"):
        np.testing.assert_allclose(fx.step_stats[k], ref.step_stats[k], rtol=1e-9, atol=1e-10, err_msg=k)
    np.testing.assert_array_equal(fx.failed, ref.failed)


@pytest.mark.slow
def test_pallas_kernel_equals_scan_driver_and_ignores_block_size(paper):
    """The Pallas kernel (run by Pallas's interpreter here) and the lax.scan driver of the same step give the
    same results, with noise and a moving reference; the lane padding (6 vehicles in blocks of 4 or 8), the
    block size and where the per-cell constants are read (each step or once) change nothing."""
    s, d, pp, cp = paper
    plant, _, scen = _triple(s, vehicles=6, duration_s=0.05, noise=True, scenario="step",
                             step={"time_s": 0.01, "ramp_s": 0.02})
    keys = vehicle_keys(1, jnp.arange(2), 6)
    args = (_cells(pp, 2), _cells(cp, 2), keys)
    run = lambda **kw: jax.jit(lambda p, c, k: fused_monte_carlo(plant, scen, p, c, k, jnp.float64, **kw))(*args)  # noqa: E731
    fx = run(impl="xla")
    for block, consts in ((4, "reload"), (8, "hoist")):
        fp = run(impl="pallas", block=block, interpret=True, consts=consts)
        np.testing.assert_allclose(fp.final_state, fx.final_state, rtol=0, atol=1e-12)
        np.testing.assert_allclose(fp.step_stats["u2"], fx.step_stats["u2"], rtol=1e-12)
    assert float(jnp.std(fx.final_state[..., 13])) > 0  # the noise made the vehicles differ


def test_horizon_in_parts_equals_one_call(paper):
    """The horizon run as consecutive calls of ``fused_advance`` (50 steps as 0-7, 7-31, 31-50, the bounds as
    traced int32 scalars, as a sweep runs its parts) gives bit for bit the carry of one call over 0-50: the
    step index alone sets the time and the noise, with the scan driver and with the kernel."""
    s, d, pp, cp = paper
    plant, _, scen = _triple(s, vehicles=6, duration_s=0.05, noise=True, scenario="step",
                             step={"time_s": 0.01, "ramp_s": 0.02})
    keys = vehicle_keys(2, jnp.arange(2), 6)
    run0 = jax.jit(lambda p, c, k: fused_start(plant, scen, p, c, k, jnp.float64))(_cells(pp, 2), _cells(cp, 2), keys)
    for kw in ({"impl": "xla"}, {"impl": "pallas", "block": 4, "interpret": True}):
        advance = jax.jit(lambda r, a, b: fused_advance(plant, scen, r, a, b, jnp.float64, **kw))
        whole = advance(run0, jnp.int32(0), jnp.int32(scen.n_steps)).carry
        run = run0
        for a, b in ((0, 7), (7, 31), (31, scen.n_steps)):
            run = advance(run, jnp.int32(a), jnp.int32(b))
        np.testing.assert_array_equal(np.asarray(run.carry), np.asarray(whole), err_msg=kw["impl"])
        assert float(jnp.std(whole[:, 13])) > 0  # the noise made the vehicles differ


def test_noise_is_standard_normal_and_independent():
    """The kernel's counter-based noise: N(0, 1) marginals (Kolmogorov-Smirnov), no correlation between the draws
    of one step, between consecutive steps or between neighbouring lanes."""
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(4000))
    k0, k1 = keys[:, 0].astype(jnp.uint32), keys[:, 1].astype(jnp.uint32)
    draw = jax.jit(lambda k: jnp.stack(normals(k0, k1, k, 10, jnp.float64)))
    a = np.stack([np.asarray(draw(jnp.int32(k))) for k in range(3)])  # (steps, draws, lanes)
    flat = a.ravel()
    assert abs(flat.mean()) < 4 / np.sqrt(flat.size)
    assert abs(flat.std() - 1) < 0.01
    assert scipy.stats.kstest(flat, "norm").pvalue > 1e-3
    pairs = [(a[0, 0], a[0, 1]), (a[0, 8], a[0, 9]), (a[0, 3], a[1, 3]), (a[0, 0, :-1], a[0, 0, 1:])]
    for x, y in pairs:
        assert abs(np.corrcoef(x, y)[0, 1]) < 4 / np.sqrt(x.size)


@pytest.mark.slow
def test_fused_std_of_u_matches_the_closed_form(paper):
    """With noise and no perturbation, the empirical std of the thrust command over 200 vehicles x 10 s is within
    5 % of the closed form of the saturation module (as for the engine, tests/test_montecarlo.py); float32 (the
    same noise draws) ends within 1 mm of float64 (the float32 error, measured); a destabilizing gain fails every
    vehicle without a NaN."""
    s, d, pp, cp = paper
    plant, _, scen = _triple(s, vehicles=200, duration_s=10.0, noise=True,
                             perturbation={"inertia": 0.0, "mass": 0.0, "drag": 0.0})
    keys = vehicle_keys(0, jnp.arange(1), 200)
    f = jax.jit(lambda c: fused_monte_carlo(plant, scen, _cells(pp, 1), _cells(c, 1), keys, jnp.float64,
                                            impl="xla"), compiler_options=RUNTIME_BOUND)
    res = f(cp)
    closed = float(saturation_of_design(d, s.noise, s.control.params(), "command").std_u)
    mean = np.asarray(res.step_stats["u"]) / scen.n_steps
    empirical = float(np.sqrt(np.mean(np.asarray(res.step_stats["u2"]) / scen.n_steps - mean**2)))
    assert abs(empirical / closed - 1) < 0.05, (empirical, closed)
    assert int(jnp.sum(res.failed)) == 0
    r32 = jax.jit(lambda c: fused_monte_carlo(plant, scen, _cells(pp, 1), _cells(c, 1), keys, jnp.float32,
                                              impl="xla"), compiler_options=RUNTIME_BOUND)(cp)
    err = np.abs(np.asarray(r32.final_stats["distance"]) - np.asarray(res.final_stats["distance"]))
    assert err.max() < 1e-3, err.max()
    bad = f(cp._replace(K_d=-3.0 * cp.K_d))
    assert int(jnp.sum(bad.failed)) == 200
    assert bool(jnp.all(jnp.isfinite(bad.final_state)))


@pytest.mark.slow
def test_fused_sweep_agrees_with_engine_and_ignores_chunks_and_devices(tmp_path):
    """Smoke grid: fused failure counts within 2 per cell of the engine's (other noise draws, same vehicles);
    fused results identical for chunks of 9 cells in one process and chunks of 4 over 4 devices (shard_map)."""
    cfg = load_yaml(SMOKE)
    run_sweep(cfg, tmp_path / "engine")
    fused = copy.deepcopy(cfg)
    fused["montecarlo"].update(implementation="fused", chunk_cells=9)
    run_sweep(fused, tmp_path / "fused")
    eng, fu = (read_dataset(tmp_path / n / "results.nc") for n in ("engine", "fused"))
    assert (eng.attrs["montecarlo_implementation"], fu.attrs["montecarlo_implementation"]) == ("engine", "fused")
    diff = np.abs(fu.failures.values.astype(int) - eng.failures.values.astype(int))
    assert diff.max() <= 2, diff
    assert (fu.failures.values >= 0).all() and fu.failures.values.max() > 0
    assert abs(float(fu.std_u_montecarlo.mean()) / float(eng.std_u_montecarlo.mean()) - 1) < 0.05
    four = copy.deepcopy(fused)
    four["montecarlo"]["chunk_cells"] = 4
    cfg_path = tmp_path / "four.yaml"
    import yaml

    cfg_path.write_text(yaml.safe_dump(four))
    env = {**os.environ, "XLA_FLAGS": FOUR_DEVICES_XLA_FLAGS, "JAX_PLATFORMS": "cpu"}
    p = subprocess.run([sys.executable, "-m", "mcdesign", "sweep", str(cfg_path), "--out", str(tmp_path / "dev4")],
                       env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    d4 = read_dataset(tmp_path / "dev4" / "results.nc")
    np.testing.assert_array_equal(d4.failures.values, fu.failures.values)
    np.testing.assert_allclose(d4.std_u_montecarlo.values, fu.std_u_montecarlo.values, rtol=1e-9)


def test_bad_implementation_and_mjx_combination_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="montecarlo.implementation"):
        parse_montecarlo({"implementation": "turbo"})
    cfg = load_yaml(SMOKE)
    cfg["montecarlo"]["implementation"] = "fused"
    cfg["backend"] = "mjx"
    with pytest.raises(ConfigError, match="montecarlo.implementation"):
        run_sweep(cfg, tmp_path / "x")
