"""REGRESSION TEST against stored numbers: the smoke and default Monospinner sweeps must give exactly the
results that the code gave before the package was reorganised (files in ``data/``, written by that code from the
same configs: ``tests/configs/smoke_sat.yaml``, ``tests/configs/smoke_mc.yaml``, ``configs/default.yaml``).

Failure counts, hover codes and flags must be equal; log10 P(sat) and every other float equal to 1e-12
relative (the same arithmetic in the same order gives the same bits; the margin only absorbs a different
XLA fusion choice). The default config's Monte Carlo (24 vehicles x 10 s on 110 cells) is too slow for CI: its
saturation map is compared here, its failure counts were compared once by hand when the data was stored.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import mcdesign
from mcdesign.results import read_dataset
from tests.conftest import REPO

DATA = Path(__file__).parent / "data"

# names in the stored files -> names in the results now
RENAMED = {"std_u": "std_u_closed_form", "u_std": "std_u_montecarlo", "omega_bar": "omega_bar_norm"}


def _compare(new, old, names):
    for name in names:
        a, b = old[name].values, new[RENAMED.get(name, name)].values
        assert a.shape == b.shape, name
        if a.dtype.kind == "f":
            np.testing.assert_allclose(b, a, rtol=1e-12, atol=0, equal_nan=True, err_msg=name)
        else:
            np.testing.assert_array_equal(b, a, err_msg=name)


@pytest.mark.parametrize("name", ["smoke_sat", "smoke_mc"])
def test_smoke_sweeps_equal_the_stored_numbers(name):
    old = read_dataset(DATA / f"premove_{name}.nc")
    new = mcdesign.sweep(REPO / "tests" / "configs" / f"{name}.yaml", progress=False)
    assert {RENAMED.get(str(k), str(k)) for k in old.data_vars} <= set(new.data_vars)
    _compare(new, old, old.data_vars)
    if "failures" in old:
        assert int((old["failures"].values > 0).sum()) >= 2  # the stored counts are not trivial


def test_default_saturation_map_equals_the_stored_numbers():
    old = read_dataset(DATA / "premove_default.nc")
    new = mcdesign.sweep(REPO / "configs" / "default.yaml", overrides=["sweep.metrics=[saturation]"], progress=False)
    _compare(new, old, ["hover_ok", "hover_code", "f_bar", "log10_p_sat", "std_u", "controllable"])
    assert np.isfinite(old["log10_p_sat"].values).sum() > 50
