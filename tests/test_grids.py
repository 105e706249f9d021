"""Sweeps over any config value (``grid:``): N-D results with one named dim per path, and every cell equal to a
single run of the same config with that value set by ``--set`` (same seed, same numbers)."""

from __future__ import annotations

import collections
import logging

import jax
import numpy as np
import pytest

import mcdesign
from mcdesign.config import ConfigError, load_yaml
from mcdesign.grids import AxisSpec, dim_name
from tests.conftest import REPO, cf_check

SMOKE = REPO / "tests" / "configs" / "smoke_mc.yaml"
SMALL = ["montecarlo.vehicles=4", "montecarlo.duration_s=1.0"]


def _grid_cfg(grid: dict) -> dict:
    cfg = load_yaml(SMOKE)
    cfg["montecarlo"].update(vehicles=4, duration_s=1.0)
    cfg["grid"] = grid
    return cfg


@pytest.fixture(scope="module")
def noise_by_inertia(tmp_path_factory):
    out = tmp_path_factory.mktemp("grid")
    cfg = _grid_cfg({"noise.actuator": {"values": [0.1, 0.3]},
                     "montecarlo.perturbation.inertia": {"start": 0.05, "stop": 0.2, "step": 0.15}})
    return out, mcdesign.sweep(cfg, out=out, progress=False)


@pytest.mark.slow
def test_grid_dims_and_coordinates(noise_by_inertia):
    out, ds = noise_by_inertia
    for d in (ds, mcdesign.open_results(out)):
        assert d["failures"].dims == ("noise_actuator", "montecarlo_perturbation_inertia", "y", "x")
        assert d["noise_actuator"].values.tolist() == [0.1, 0.3]
        assert d["montecarlo_perturbation_inertia"].values.tolist() == [0.05, 0.2]  # exact: 0.05 + 0.15
        a = d["noise_actuator"].attrs
        assert a["units"] == "N" and a["long_name"] == a["grid_path"] == "noise.actuator"
        assert d["montecarlo_perturbation_inertia"].attrs["grid_path"] == "montecarlo.perturbation.inertia"
        assert d["montecarlo_perturbation_inertia"].attrs["units"] == "1"
        assert "grid_json" in d.attrs


@pytest.mark.slow
def test_grid_results_file_passes_the_compliance_checker(noise_by_inertia):
    """``compliance-checker --test=cf:1.10`` (an external tool): no error and no crash on an N-D results file
    (CF-valid dim names, coordinates without _FillValue)."""
    out, _ = noise_by_inertia
    errors, crashed = cf_check(out / "results.nc")
    assert errors == [] and not crashed, (errors, list(crashed))


def test_dim_names():
    assert dim_name("noise.actuator") == "noise_actuator"
    assert dim_name("vehicle.components.points.electronics.position.0") == \
        "vehicle_components_points_electronics_position_0"
    with pytest.raises(ConfigError) as e:
        mcdesign.sweep(_grid_cfg({"noise.actuator": {"values": [0.1]}, "noise_actuator": {"values": [0.2]}}),
                       progress=False)
    assert e.value.field.startswith("grid.noise") and "noise_actuator" in str(e.value)


@pytest.mark.slow
@pytest.mark.parametrize("act,inertia", [(0.3, 0.05), (0.1, 0.2)])
def test_each_cell_equals_a_single_run_with_set(noise_by_inertia, act, inertia):
    _, ds = noise_by_inertia
    one = mcdesign.sweep(SMOKE, overrides=SMALL + [f"noise.actuator={act}", f"montecarlo.perturbation.inertia={inertia}"],
                         progress=False)
    cell = ds.sel(noise_actuator=act, montecarlo_perturbation_inertia=inertia)
    for name in ("failures", "median_final_distance", "log10_p_sat", "hover_ok"):
        np.testing.assert_array_equal(cell[name].values, one[name].values, err_msg=name)


@pytest.mark.slow
def test_grid_values_change_the_numbers(noise_by_inertia):
    """The axes are real: more actuator noise gives a larger Monte Carlo std(u) in the same cells."""
    _, ds = noise_by_inertia
    var = "std_u_montecarlo" if "std_u_montecarlo" in ds else "u_std"
    lo, hi = (ds[var].sel(noise_actuator=a, montecarlo_perturbation_inertia=0.05).values for a in (0.1, 0.3))
    ok = np.isfinite(lo) & np.isfinite(hi)
    assert ok.any() and np.all(hi[ok] > lo[ok])


@pytest.mark.slow
def test_plot_any_two_dims(noise_by_inertia, tmp_path):
    out, _ = noise_by_inertia
    made = mcdesign.plot(out, tmp_path, x="noise_actuator", y="montecarlo_perturbation_inertia", facet="x")
    assert any(p.name == "grid_failures.png" for p in made)
    # the dotted grid paths name the same dims
    again = mcdesign.plot(out, tmp_path / "paths", x="noise.actuator", y="montecarlo.perturbation.inertia", facet="x")
    assert [p.name for p in again] == [p.name for p in made]
    with pytest.raises(ConfigError) as e:
        mcdesign.plot(out, tmp_path, x="nonsense")
    assert e.value.field == "--x"


def test_axis_forms():
    np.testing.assert_allclose(AxisSpec(start=250, stop=2000, num=4, log=True).grid_values(),
                               [250, 500, 1000, 2000])
    np.testing.assert_allclose(AxisSpec(start=0.0, stop=0.1, step=0.05).grid_values(), [0.0, 0.05, 0.1])
    # the decimal values typed, not 0.1 * 3 = 0.30000000000000004
    assert AxisSpec(start=0.0, stop=0.3, step=0.1).grid_values().tolist() == [0.0, 0.1, 0.2, 0.3]
    assert AxisSpec(start=-0.44, stop=-0.08, step=0.04).grid_values()[9] == -0.08
    assert AxisSpec(values=["a", "b"]).grid_values().tolist() == ["a", "b"]


@pytest.mark.parametrize("grid,field", [
    ({"noise.actuator": {"start": 1.0}}, "grid.noise.actuator"),
    ({"noise.actuator": {"values": [-1.0]}}, "grid.noise.actuator"),
    ({"noise.actuatr": {"values": [0.1]}}, "grid.noise.actuatr"),
])
def test_bad_grids_name_the_field(grid, field):
    with pytest.raises(ConfigError) as e:
        mcdesign.sweep(_grid_cfg(grid), progress=False)
    assert e.value.field.startswith(field), str(e.value)


class _CompileLog(logging.Handler):
    """Counts JAX's "Compiling <name> ..." records (``jax_log_compiles``) by program name."""

    def __init__(self):
        super().__init__()
        self.names = collections.Counter()

    def emit(self, record):
        words = record.getMessage().split()
        if words[:1] == ["Compiling"]:
            self.names[words[1]] += 1


@pytest.mark.slow
def test_one_compile_per_rate(monkeypatch):
    """A grid over ``control.rate_hz`` x ``noise.actuator`` x ``montecarlo.perturbation.inertia`` (8 groups)
    compiles the Monte Carlo program at most once per rate and the design programs at most once: the rate
    changes the step count (a shape), the noise, the perturbation size and (for the design) the rate itself are
    traced numbers of the same program. 1000 Hz with 4 vehicles for 1 s is the program of the module's other
    grid, which may already be compiled in this process (then it is not compiled again). The cache of lowered
    programs is off here, so that the programs compile under their own names (with it they all compile as
    ``jit(call_exported)``)."""
    monkeypatch.setenv("MCDESIGN_CACHE", "0")
    cfg = _grid_cfg({"control.rate_hz": {"values": [500, 1000]}, "noise.actuator": {"values": [0.1, 0.3]},
                     "montecarlo.perturbation.inertia": {"values": [0.05, 0.2]}})
    log = _CompileLog()
    logger = logging.getLogger("jax._src.interpreters.pxla")  # where JAX logs "Compiling ..."
    logger.addHandler(log)
    try:
        with jax.log_compiles(True):
            ds = mcdesign.sweep(cfg, progress=False)
    finally:
        logger.removeHandler(log)
    assert ds["failures"].dims[:3] == ("control_rate_hz", "noise_actuator", "montecarlo_perturbation_inertia")
    assert 1 <= log.names["jit(montecarlo_cells)"] <= 2, log.names  # the nominal designs and their Monte Carlo
    assert log.names["jit(design_cells)"] <= 1 and log.names["jit(nominal_cells)"] == 0, log.names
    # the traced numbers are used: more actuator noise, larger Monte Carlo std(u), at both rates
    lo, hi = (ds["std_u_montecarlo"].sel(noise_actuator=a).values for a in (0.1, 0.3))
    ok = np.isfinite(lo) & np.isfinite(hi)
    assert ok.any() and np.all(hi[ok] > lo[ok])


def test_axis_units_are_the_schema_s_declared_units():
    """A grid axis over a field (or an entry of a list field, or a field of a list's element) takes the units the
    schema's field declares; names and choices (``n/a``) and unknown paths have none."""
    from mcdesign.grids import schema_units
    from mcdesign.multicopter.schema import MulticopterConfig, RotorConfig, VehicleConfig

    def declared(model, name):
        return model.model_fields[name].json_schema_extra["units"]

    assert schema_units(MulticopterConfig, "vehicle.com_offset_B.0") == declared(VehicleConfig, "com_offset_B") == "m"
    assert schema_units(MulticopterConfig, "vehicle.mass") == declared(VehicleConfig, "mass") == "kg"
    assert schema_units(MulticopterConfig, "vehicle.rotors.2.max_thrust") == declared(RotorConfig, "max_thrust")
    assert schema_units(MulticopterConfig, "vehicle.rotors.0.propeller_position_B.1") == \
        declared(RotorConfig, "propeller_position_B")
    assert declared(VehicleConfig, "failed_rotors") == "n/a"
    assert schema_units(MulticopterConfig, "vehicle.failed_rotors") is None
    assert schema_units(MulticopterConfig, "vehicle.no_such_field") is None
