"""A multicopter ``grid:`` sweep runs every group's design in one vmapped stage (``design_rows``), and each of its
cells equals ``mcdesign analyze`` of that cell's config (the single-design programs, one call per config)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import mcdesign
from mcdesign.api import load_config
from mcdesign.multicopter.analyze import analyze_config

pytestmark = pytest.mark.slow  # the batched and the single-design programs compile (~60 s on 2 cores)

QUADROTOR = "configs/quadrotor_failures.yaml"
FAILED = ["none", "0", "0,1"]  # the ordinary hover (yaw kept), a spinning one and one that needs a large thrust
OFFSETS = [0.0, 0.01]


def _close(a, b, rtol=1e-9):
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert np.array_equal(np.isnan(a), np.isnan(b)), (a, b)
    ok = ~np.isnan(b)
    np.testing.assert_allclose(a[ok], b[ok], rtol=rtol, atol=1e-12)


@pytest.fixture(scope="module")
def grid_sweep(tmp_path_factory):
    grid = {"vehicle.failed_rotors": {"values": FAILED}, "vehicle.com_offset_B.0": {"values": OFFSETS},
            "control.estimator_input": {"values": ["true", "command"]}}
    sets = ["sweep.metrics=[saturation]", f"grid={json.dumps(grid)}", "sweep.chunk_size=8"]
    out = tmp_path_factory.mktemp("grid")
    ds = mcdesign.sweep(QUADROTOR, overrides=sets, out=out, progress=False)
    return ds, sets


def test_the_groups_designs_run_as_one_stage_in_chunks(grid_sweep):
    ds, _ = grid_sweep
    stages = [k for k in json.loads(ds.attrs["timing_json"]) if k.startswith("design")]
    assert stages == ["design"]  # one stage for the 12 groups (two chunks of 8), not one per group
    assert list(ds["vehicle_failed_rotors"].values) == FAILED  # the categorical axis keeps the config's order


def test_every_cell_equals_analyze_of_its_config(grid_sweep):
    """Independent of the batching: ``analyze_config`` runs the single-design programs on the cell's config."""
    ds, _ = grid_sweep
    for failed in FAILED:
        for x in OFFSETS:
            for est in ("true", "command"):
                cfg = load_config(QUADROTOR, ["sweep.metrics=[saturation]", f"vehicle.failed_rotors={failed}",
                                              f"vehicle.com_offset_B=[{x}, 0.0, 0.0]", f"control.estimator_input={json.dumps(est)}"])
                r = analyze_config(cfg)
                cell = ds.sel(vehicle_failed_rotors=failed, vehicle_com_offset_B_0=x, control_estimator_input=est)
                assert bool(cell["hover_ok"]) == r["hover_ok"]
                assert bool(cell["controllable"]) == r["controllable"] and bool(cell["lqr_ok"]) == r["lqr_ok"]
                if not r["hover_ok"]:
                    assert np.isnan(float(cell["log10_p_sat"]))
                    continue
                _close(cell["omega_bar_BE_B"], r["hover"]["omega_bar_BE_B"])
                _close(cell["f_bar"], r["hover"]["f_bar"])
                _close(cell["Omega_bar"], r["hover"]["Omega_bar"])
                s = r["saturation"]
                _close(cell["log10_p_sat"], s["log10_p_any_rotor"])
                _close(cell["log10_p_sat_lower"], s["log10_p_any_rotor_lower"])
                _close(cell["log10_p_leave_rotor"], s["log10_p_leave_rotor"])
                _close(cell["std_u_rotor"], s["std_u"])
