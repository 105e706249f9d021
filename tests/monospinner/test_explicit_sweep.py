"""Sweeps of one explicit vehicle (``configs/monospinner_paper.yaml``): a 0-dimensional study of its one design, and
``grid:`` blocks over non-design paths (noise) on it.

Independent checks: the saturation probability equals what ``mcdesign analyze --json`` reports for the same design
(another program: the unbatched design of :func:`mcdesign.monospinner.analyze.analyze_config`); P(sat) grows with the
actuator noise (a larger w_act std widens u_true, eqs. (50)-(54)); the grid group at the config's own noise equals
the plain run (same seed and cell index: the same vehicles); ``--record`` replays the sweep's own vehicles of the one
cell (their perturbation draws). Tiny Monte Carlo (2 vehicles, 50 steps), the shapes of
tests/test_configs.py, so the programs are shared.
"""

from __future__ import annotations

import numpy as np
import pytest

import mcdesign
from mcdesign.config import ConfigError, load_yaml
from tests.conftest import PAPER_CONFIG

TINY = ["montecarlo.vehicles=2", "montecarlo.duration_s=0.05"]


def _dim(ds, path: str) -> str:
    """The dim of a grid path (by name or by its coordinate's ``grid_path``)."""
    return next(d for d in ds.dims if d == path or ds[d].attrs.get("grid_path") == path)


@pytest.fixture(scope="module")
def single_run(tmp_path_factory):
    """The explicit vehicle's sweep (the fused implementation, ``auto``) with per-vehicle rows and ``--record 2``:
    ``(folder, Dataset)``."""
    out = tmp_path_factory.mktemp("explicit") / "out"
    return out, mcdesign.sweep(PAPER_CONFIG, out=out, overrides=TINY, record=2, per_vehicle=True, progress=False)


@pytest.fixture(scope="module")
def single(single_run):
    return single_run[1]


@pytest.mark.slow
def test_one_explicit_vehicle_is_a_zero_dimensional_result(single, paper_json):
    ds = single
    assert ds["log10_p_sat"].dims == () and ds["failures"].dims == ()
    assert bool(ds["hover_ok"]) and bool(ds["controllable"])
    sat = paper_json["saturation"]
    np.testing.assert_allclose(float(ds["log10_p_sat"]), sat["log10_p_sat"], rtol=1e-9)
    np.testing.assert_allclose(float(ds["std_u_closed_form"]), sat["std_u"], rtol=1e-9)
    np.testing.assert_allclose(float(ds["f_bar"]), paper_json["hover"]["f_bar"], rtol=1e-12)
    k = int(ds["failures"])
    assert 0 <= k <= 2 and float(ds["failure_fraction"]) == k / 2
    assert ds.attrs["model"] == "monospinner" and np.isnan(ds.attrs["chosen_x"])


@pytest.mark.slow
def test_recorded_loops_of_the_explicit_vehicle_are_its_sweep_vehicles(single_run):
    """``--record 2`` of an explicit vehicle replays vehicles 0 and 1 of its one cell (cell 0, no position): the
    perturbation draws are those of the fused sweep's own vehicles. The replay runs the engine, whose noise
    draws are not the kernel's, so ``failed`` is not compared here (tests/test_results_metadata.py compares it
    for an engine sweep)."""
    out, ds = single_run
    assert ds.attrs["montecarlo_implementation"] == "fused"
    tr = dict(np.load(out / "trajectories.npz"))
    assert int(tr["cell"]) == 0 and np.isnan(tr["x_value"]) and np.isnan(tr["y_value"])
    assert ds["vehicle_mass"].dims == ("vehicle",) and tr["failed"].shape == (2,)
    np.testing.assert_array_equal(tr["vehicle_mass"], ds["vehicle_mass"].values[:2])
    np.testing.assert_array_equal(tr["vehicle_inertia_moments"], ds["vehicle_inertia_moments"].values[:2])
    assert np.unique(tr["vehicle_mass"]).size == 2  # two different vehicles


@pytest.mark.slow
def test_grid_over_noise_on_one_explicit_vehicle(single):
    cfg = load_yaml(PAPER_CONFIG)
    cfg["grid"] = {"noise.actuator": {"values": [0.1, 0.2, 0.4]}}
    ds = mcdesign.sweep(cfg, overrides=TINY, progress=False)
    d = _dim(ds, "noise.actuator")
    assert ds["log10_p_sat"].dims == (d,) and ds.sizes[d] == 3
    p = ds["log10_p_sat"].values
    assert np.all(np.diff(p) > 0), p
    mine = ds.isel({d: 1})
    for name in ("log10_p_sat", "std_u_closed_form", "failures", "std_u_montecarlo"):
        np.testing.assert_array_equal(mine[name].values, single[name].values)


def test_a_design_block_needs_the_components_vehicle():
    cfg = load_yaml(PAPER_CONFIG)
    cfg["design"] = {"vary": "electronics", "x": [-0.4, -0.3], "y": [-0.1, 0.0], "resolution": 0.05}
    with pytest.raises(ConfigError) as e:
        mcdesign.sweep(cfg, overrides=TINY, progress=False)
    assert e.value.field == "design"
