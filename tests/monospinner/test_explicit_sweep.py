"""Sweeps of one explicit vehicle (``configs/monospinner_paper.yaml``): a 0-dimensional study of its one design, and
``grid:`` blocks over non-design paths (noise) on it.

Independent checks: the saturation probability equals what ``mcdesign analyze --json`` reports for the same design
(another program: the unbatched design of :func:`mcdesign.monospinner.analyze.analyze_config`); P(sat) grows with the
actuator noise (a larger w_act std widens u_true, eqs. (50)-(54)); the grid group at the config's own noise equals
the plain run (same seed and cell index: the same vehicles). Tiny Monte Carlo (2 vehicles, 50 steps), the shapes of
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
def single():
    return mcdesign.sweep(PAPER_CONFIG, overrides=TINY, progress=False)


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
