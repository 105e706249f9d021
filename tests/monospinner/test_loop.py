"""Monte Carlo engine for the Monospinner: closed-loop behaviour against independent references,
determinism across chunking (devices and resumes: tests/test_faults.py), float32 vs float64."""

from __future__ import annotations

import copy
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mcdesign  # noqa: F401
from mcdesign.config import load_yaml
from mcdesign.engine import vehicle_keys
from mcdesign.monospinner.loop import cell_montecarlo
from mcdesign.monospinner.scenarios import build
from mcdesign.results import read_dataset
from mcdesign.monospinner.saturation import saturation_of_design
from tests.conftest import RUNTIME_BOUND, parse_montecarlo, run_sweep

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "tests" / "configs" / "smoke_mc.yaml"


@pytest.fixture(scope="module")
def paper(paper_loop):
    return paper_loop


def _run(s, pp, cp, mc_block, n, record=False, seed=0):
    mc = parse_montecarlo(mc_block)
    plant, ctrl, scen = build(mc, s.control, s.opts)
    keys = vehicle_keys(seed, jnp.arange(1), n)[0]
    f = jax.jit(lambda pp, cp, k: cell_montecarlo(plant, ctrl, scen, pp, cp, k, jnp.float64, record=record),
                compiler_options=RUNTIME_BOUND)
    summ, res = f(pp, cp, keys)
    return f, keys, summ, res, scen


QUIET = {"noise": False, "perturbation": {"inertia": 0.0, "mass": 0.0, "drag": 0.0}}


def test_noise_free_unperturbed_holds_hover_and_nobody_fails(paper):
    s, d, pp, cp = paper
    # without noise and perturbation every vehicle is the nominal one: a few lanes suffice
    _, _, summ, res, scen = _run(s, pp, cp, {**QUIET, "vehicles": 8, "duration_s": 10.0, "record_every": 100},
                                 8, record=True)
    assert int(summ["failures"]) == 0
    # The CoM circles the reference at radius s_bar_x at constant height: the position error is the
    # deviation from that circle.
    sE = np.asarray(res.trajectory["s_E"])  # (8, T, 3)
    radius = np.linalg.norm(sE[..., :2], axis=-1)
    sx = float(d.eq.s_C[0])
    assert np.max(np.abs(radius - sx)) < 1e-3
    assert np.max(np.abs(sE[..., 2])) < 1e-3


def test_reference_step_converges_to_the_new_reference(paper):
    s, d, pp, cp = paper
    _, _, summ, res, scen = _run(s, pp, cp, {**QUIET, "vehicles": 1, "scenario": "step", "duration_s": 14.0,
                                             "step": {"time_s": 1.0, "size_m": [0.0, 1.0, 0.0], "ramp_s": 4.0}}, 1)
    final = np.asarray(res.final_state[0, :3])
    # the CoM ends on its hover circle (radius s_x ~ 4 mm) around (0, 1, 0)
    assert abs(np.linalg.norm(final[:2] - [0.0, 1.0]) - float(d.eq.s_C[0])) < 5e-3
    assert abs(final[2]) < 5e-3


@pytest.fixture(scope="module")
def noisy(paper):
    s, d, pp, cp = paper
    block = {"noise": True, "vehicles": 200, "duration_s": 10.0,
             "perturbation": {"inertia": 0.0, "mass": 0.0, "drag": 0.0}}
    f, keys, summ, res, scen = _run(s, pp, cp, block, 200)
    return f, keys, summ, res


def test_std_of_u_matches_the_closed_form(paper, noisy):
    s, d, pp, cp = paper
    _, _, summ, res = noisy
    # the simulation's estimator sees the command (it cannot know the actuator noise)
    closed = float(saturation_of_design(d, s.noise, s.control.params(), "command").std_u)
    n = res.step_stats["u"].shape[-1] if res.step_stats["u"].ndim > 1 else None
    steps = 10_000
    mean = np.asarray(res.step_stats["u"]) / steps
    var = np.asarray(res.step_stats["u2"]) / steps - mean**2
    empirical = float(np.sqrt(np.mean(var)))
    assert n is None
    assert abs(empirical / closed - 1) < 0.05, (empirical, closed)


def test_destabilizing_gain_fails_every_vehicle(paper, noisy):
    s, d, pp, cp = paper
    f, keys, _, _ = noisy
    summ, res = f(pp, cp._replace(K_d=-3.0 * cp.K_d), keys)
    assert int(summ["failures"]) == 200
    assert bool(jnp.all(jnp.isfinite(res.final_state)))  # diverged lanes are frozen, never NaN


# --------------------------------------------------------------------------------------------------------
# determinism of sweeps: chunk size; float32 vs float64 (devices, kills and resumes: tests/test_faults.py)
# --------------------------------------------------------------------------------------------------------

def _cfg(**mc):
    cfg = load_yaml(SMOKE)
    cfg = copy.deepcopy(cfg)
    cfg["montecarlo"].update(mc)
    return cfg


@pytest.fixture(scope="module")
def reference_sweep(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mc")
    out = tmp / "all"
    run_sweep(_cfg(chunk_cells=9), out)
    return tmp, read_dataset(out / "results.nc")


def _same_mc(a, b, exact=False):
    """Failure counts identical; continuous metrics identical (same chunk shapes) or equal to rounding (other
    batch shapes vectorize differently)."""
    np.testing.assert_array_equal(a["failures"].values, b["failures"].values)
    for v in ("median_final_distance", "saturated_fraction", "std_u_montecarlo"):
        if exact:
            np.testing.assert_array_equal(a[v].values, b[v].values, err_msg=v)
        else:
            np.testing.assert_allclose(a[v].values, b[v].values, rtol=1e-9, atol=1e-12, err_msg=v)


@pytest.mark.slow
def test_failure_counts_do_not_depend_on_chunk_size(reference_sweep):
    tmp, ref = reference_sweep
    assert ref["failures"].values.max() > 0 and (ref["failures"].values >= 0).all()  # non-trivial counts
    out = tmp / "chunk4"
    run_sweep(_cfg(chunk_cells=4), out)  # 4 does not divide 9: a padded last chunk
    _same_mc(ref, read_dataset(out / "results.nc"))


@pytest.mark.slow
def test_float32_failure_counts_within_two_of_float64(reference_sweep):
    tmp, ref = reference_sweep
    out = tmp / "f32"
    run_sweep(_cfg(chunk_cells=9, precision="float32"), out)
    f32 = read_dataset(out / "results.nc")
    diff = np.abs(f32["failures"].values.astype(int) - ref["failures"].values.astype(int))
    assert diff.max() <= 2, diff


def test_auto_implementation_picks_fused_wherever_it_applies():
    """``montecarlo.implementation: auto`` (the default): the fused step with the native plant and the default
    model options, on every backend (one noise stream on CPUs and GPUs); the engine on MJX and with other model
    options; explicit choices stay."""
    from mcdesign.monospinner.dynamics import DEFAULT_OPTIONS, ModelOptions
    from mcdesign.monospinner.loop import choose_implementation

    assert choose_implementation("auto", DEFAULT_OPTIONS, True) == "fused"
    assert choose_implementation("auto", DEFAULT_OPTIONS, False) == "engine"  # MJX simulator
    assert choose_implementation("auto", ModelOptions(drag="axis"), True) == "engine"
    assert choose_implementation("auto", ModelOptions(spinup_torque=False), True) == "engine"
    assert choose_implementation("engine", DEFAULT_OPTIONS, True) == "engine"
    assert choose_implementation("fused", DEFAULT_OPTIONS, True) == "fused"
    assert parse_montecarlo({}).implementation == "auto"
