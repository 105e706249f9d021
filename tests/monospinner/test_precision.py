"""Precision as run: a sweep in a process without JAX's x64 mode (``MCDESIGN_X64=0``) records float32 and designs
the cells whose float32 solve fails again in float64, as ``sweep.precision: float32`` does.

The float64 reference is the stored default saturation map (REGRESSION data, ``data/premove_default.nc``, written
by a float64 run of ``configs/default.yaml`` and kept equal by ``test_regression.py``). The grid is two of its
cells, at y = 0.12 m: on it the float32 LQR/controllability test fails at x = -0.20 m, so the fallback runs.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr

from mcdesign.results import read_dataset
from tests.conftest import REPO

OVERRIDES = ["sweep.metrics=[saturation]", "design.resolution=0.12", "design.x=[-0.32,-0.2]", "design.y=[0.12,0.12]"]

SCRIPT = """
import json, sys
import jax, mcdesign
mcdesign.sweep(sys.argv[1], out=sys.argv[2], overrides=sys.argv[3:], progress=False)
print(json.dumps({"x64": jax.config.jax_enable_x64}))
"""


@pytest.mark.slow
def test_a_run_without_x64_records_float32_and_falls_back_to_float64_per_cell(tmp_path):
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-c", SCRIPT, str(REPO / "configs" / "default.yaml"), str(out), *OVERRIDES],
                       cwd=REPO, env={**os.environ, "MCDESIGN_X64": "0"}, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    assert json.loads(r.stdout.strip().splitlines()[-1]) == {"x64": False}
    ds = read_dataset(out / "results.nc")
    assert ds.attrs["precision"] == "float32"
    assert ds["log10_p_sat"].dtype == np.float32
    prec = ds["design_precision"].values.ravel()
    assert set(prec) <= {32, 64} and (prec == 64).any(), "no float32 failure left to fall back from"
    ref = read_dataset(REPO / "tests" / "monospinner" / "data" / "premove_default.nc")
    xs, ys = (xr.DataArray(v.ravel(), dims="cell") for v in np.meshgrid(ds.x.values, ds.y.values))
    ref = ref.sel(x=xs, y=ys, method="nearest")  # the same cells, row-major as ds's (y, x)
    # every cell with a float32 hover solution has the float64 run's flags; the fallback cells its numbers
    got = {k: ds[k].values.ravel() for k in ("hover_ok", "controllable", "lqr_ok", "saturation_ok", "log10_p_sat")}
    hover = got["hover_ok"].astype(bool)
    assert hover[prec == 64].all()
    for k in ("controllable", "lqr_ok", "saturation_ok"):
        np.testing.assert_array_equal(got[k][hover], ref[k].values.ravel()[hover], err_msg=k)
    fb = prec == 64
    np.testing.assert_allclose(got["log10_p_sat"][fb], ref["log10_p_sat"].values.ravel()[fb], rtol=1e-6)
