"""The results file is read by the scientific Python ecosystem: CF-1.10 attributes on every variable and
coordinate, checked by the IOOS compliance-checker; cells without a Monte Carlo as missing values, so that
xarray's reductions are right; decimal grid coordinates; provenance (commit, package versions, the command or
API call), a plain ``xarray.open_dataset``; the Clopper-Pearson interval of the failure fraction;
per-vehicle outcomes (``--per-vehicle``) and the recorded loops (``--record``) as replays of them; file permissions and stale temporaries; one-line errors for missing
and corrupt results; the driver's gather over many cells; maps of many cells drawn as an image in the SVG, with
the no-hover cells as a hatched region whose outline is the cells' boundaries."""

from __future__ import annotations

import json
import os
import sys

import numpy as np
import pytest
import xarray as xr

import mcdesign
from mcdesign.cf import CONVENTIONS, missing_attributes
from mcdesign.config import ConfigError
from mcdesign.monospinner.hover import HOVER_REASONS
from mcdesign.sweeps import PROVENANCE_PACKAGES, Axis, Stage, git_commit, run_sweep
from tests.conftest import REPO, cf_check, run_cli

SMOKE_MC = REPO / "tests" / "configs" / "smoke_mc.yaml"
CHEAP = ["montecarlo.vehicles=4", "montecarlo.duration_s=0.3"]
PROVENANCE = ("mcdesign_version", "git_commit", "jax_version", "jaxlib_version", "numpy_version", "scipy_version",
              "xarray_version", "h5netcdf_version", "platform", "device_kind", "device_count", "command_line",
              "date_created", "history", "seed", "config_yaml")
# A 2 x 3 grid of which the x = -0.2 m column has no hover solution (Fig. 6), so no Monte Carlo
PARTIAL = CHEAP + ["design.x=[-0.36,-0.2]", "design.y=[-0.08,0.0]", "design.resolution=0.08"]
COUNTS = ("failures", "nonfinite", "inertia_draws_nonphysical")
RECORDED = 3  # --record of the per-vehicle run: its first 3 of 4 vehicles


def _one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    return lines[0]


@pytest.fixture(scope="module")
def per_vehicle_run(tmp_path_factory):
    """One tiny Monte Carlo sweep through the CLI (3 x 3 cells, 4 vehicles, 0.3 s, the engine) with
    --per-vehicle and --record RECORDED, under umask 022, into a folder holding a stale temporary of a killed write."""
    out = tmp_path_factory.mktemp("pv") / "out"
    out.mkdir()
    stale = out / ".results.nc.abc123.tmp"
    stale.write_bytes(b"half a file")
    old = os.umask(0o022)
    try:
        rc, so, err = run_cli(["-q", "sweep", SMOKE_MC, "--out", out, "--record", str(RECORDED), "--per-vehicle",
                               *[a for o in CHEAP for a in ("--set", o)]])
    finally:
        os.umask(old)
    assert rc == 0, err
    return out, stale


@pytest.fixture(scope="module")
def partial_run(tmp_path_factory):
    """A tiny Monte Carlo sweep through the API (2 x 3 cells, 4 vehicles, 0.3 s) in which some cells get no
    Monte Carlo: ``(folder, Dataset returned)``."""
    out = tmp_path_factory.mktemp("partial") / "out"
    return out, mcdesign.sweep(SMOKE_MC, out=out, overrides=PARTIAL, progress=False)


@pytest.mark.slow
def test_counts_are_missing_where_no_monte_carlo_ran(partial_run):
    """xarray's mean and sum of the counts over the cells equal the mean and sum over the cells with a Monte
    Carlo (those with a hover solution and a controllable linear model, from the per-cell flags), on the
    Dataset the API returns and on the file as xarray and :func:`mcdesign.open_results` open it."""
    out, returned = partial_run
    with xr.open_dataset(out / "results.nc") as opened:
        for ds in (returned, opened.load(), mcdesign.open_results(out)):
            ran = ds["hover_ok"].values.astype(bool) & ds["controllable"].values.astype(bool)
            assert ran.any() and (~ran).any(), ran
            for name in COUNTS:
                v = ds[name].values
                assert np.all(np.isnan(v[~ran])), name
                k = v[ran]
                assert np.all((k >= 0) & (k == np.round(k)) & (k <= 4)), (name, k)
                assert float(ds[name].mean()) == pytest.approx(k.sum() / ran.sum(), rel=1e-15), name
                assert float(ds[name].sum()) == k.sum(), name
            assert ds["failures"].attrs["units"] == "1"
            np.testing.assert_array_equal(ds["failure_fraction"].values[ran] * 4, ds["failures"].values[ran])
    assert returned["failures"].dtype == np.float64


@pytest.mark.slow
def test_results_files_pass_the_compliance_checker(per_vehicle_run, partial_run):
    """``compliance-checker --test=cf:1.10`` (its Python API): no error and no check that crashes, on a file
    with per-vehicle dims and on one with missing counts."""
    for path in (per_vehicle_run[0] / "results.nc", partial_run[0] / "results.nc"):
        errors, crashed = cf_check(path)
        assert errors == [] and not crashed, (path, errors, list(crashed))


def test_default_grid_coordinates_are_the_decimal_values():
    """The design grid holds the values a user types: ``ds.sel(x=-0.32, y=-0.04)`` selects on the default grid's
    coordinates, every value is its 2-decimal text read back, and none moved by more than rounding."""
    d = mcdesign.load_config(REPO / "configs" / "default.yaml").design
    ds = xr.Dataset(coords={"x": d.x_values, "y": d.y_values})
    cell = ds.sel(x=-0.32, y=-0.04)
    assert float(cell["x"]) == -0.32 and float(cell["y"]) == -0.04
    for v, lo in ((d.x_values, d.x[0]), (d.y_values, d.y[0])):
        assert [float(f"{a:.2f}") for a in v] == v.tolist()
        plain = lo + d.resolution * np.arange(v.size)
        np.testing.assert_allclose(v, plain, rtol=0, atol=1e-15)
    assert d.x_values.size == 10 and d.y_values.size == 11


@pytest.mark.slow
def test_provenance_records_the_commit_the_versions_and_the_command(per_vehicle_run, partial_run, tmp_path):
    """The commit is git's own answer in this checkout and "unknown" outside one (or where git does not track the
    folder, as for a package installed into a virtual environment inside a checkout); the package versions
    are the installed ones; the CLI records its command line, the API the function and its arguments."""
    import subprocess

    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip()
    assert git_commit(REPO / "mcdesign") == head and len(head) == 40
    assert git_commit(tmp_path) == "unknown"
    subprocess.run(["git", "init", "-q", str(tmp_path / "repo")], check=True)
    (tmp_path / "repo" / "venv").mkdir()
    assert git_commit(tmp_path / "repo" / "venv") == "unknown"
    import h5netcdf
    import scipy

    cli = xr.open_dataset(per_vehicle_run[0] / "results.nc")
    api = partial_run[1]
    try:
        for ds in (cli, api):
            assert ds.attrs["git_commit"] == git_commit()
            for name, module in (("numpy", np), ("scipy", scipy), ("xarray", xr), ("h5netcdf", h5netcdf)):
                assert ds.attrs[f"{name}_version"] == module.__version__, name
            assert all(f"{p}_version" in ds.attrs for p in PROVENANCE_PACKAGES)
            assert ds.attrs["history"] == f"{ds.attrs['date_created']} {ds.attrs['command_line']}"
        assert cli.attrs["command_line"].startswith(f"mcdesign -q sweep {SMOKE_MC} --out ")
        assert cli.attrs["command_line"].endswith("--per-vehicle --set montecarlo.vehicles=4 --set "
                                                  "montecarlo.duration_s=0.3")
        assert api.attrs["command_line"] == (f"mcdesign.sweep({str(SMOKE_MC)!r}, out={str(partial_run[0])!r}, "
                                             f"overrides={PARTIAL!r})")
    finally:
        cli.close()


@pytest.mark.slow
def test_results_file_passes_the_cf_check(per_vehicle_run):
    out, _ = per_vehicle_run
    ds = xr.open_dataset(out / "results.nc")  # no engine, no arguments
    try:
        assert missing_attributes(ds) == []
        assert ds.attrs["Conventions"] == CONVENTIONS == "CF-1.10"
        for key in PROVENANCE:
            assert key in ds.attrs, key
        assert ds.attrs["device_count"] >= 1 and ds.attrs["jax_version"]
        assert "std_u_closed_form" in ds and "std_u_montecarlo" in ds
        assert "std_u" not in ds and "u_std" not in ds
        code = ds["hover_code"]
        np.testing.assert_array_equal(code.attrs["flag_values"], sorted(HOVER_REASONS))
        assert len(code.attrs["flag_meanings"].split()) == len(HOVER_REASONS)
        np.testing.assert_array_equal(ds["hover_ok"].attrs["flag_values"], [0, 1])
        assert len(ds["hover_ok"].attrs["flag_meanings"].split()) == 2
        assert ds["failure_fraction"].attrs["units"] == "1" and ds["final_distance"].attrs["units"] == "m"
    finally:
        ds.close()


@pytest.mark.slow
def test_per_vehicle_failures_add_up(per_vehicle_run):
    out, _ = per_vehicle_run
    with xr.open_dataset(out / "results.nc") as ds:
        ran = np.isfinite(ds["failures"].values)
        assert ran.sum() >= 5
        for name in ("final_distance", "failed", "vehicle_mass"):
            assert ds[name].dims == ("y", "x", "vehicle"), name
        assert ds["vehicle_inertia_moments"].dims == ("y", "x", "vehicle", "principal")
        assert ds["vehicle_drag_factor"].dims == ("y", "x", "vehicle", "axis")
        np.testing.assert_array_equal(ds["failed"].sum("vehicle").values[ran], ds["failures"].values[ran])
        # the draws are the Section 5.2.2 perturbations: factors within the configured half-ranges
        half = json.loads(ds.attrs["montecarlo"])["perturbation"]
        drag = ds["vehicle_drag_factor"].values[ran]
        assert np.all(np.abs(drag - 1) <= half["drag"] + 1e-12) and np.ptp(drag) > 0
        assert np.unique(ds["vehicle_mass"].values[ran]).size == ran.sum() * ds.sizes["vehicle"]
        d = ds["final_distance"].values[ran]
        assert np.all(np.isfinite(d) & (d >= 0))
        lo, hi = ds["failure_fraction_lower"].values, ds["failure_fraction_upper"].values
        frac = ds["failure_fraction"].values
        assert np.all((lo[ran] <= frac[ran]) & (frac[ran] <= hi[ran]))
        assert np.all(np.isnan(frac[~ran]) & np.isnan(lo[~ran]))


@pytest.mark.slow
def test_recorded_loops_replay_the_sweep_vehicles_of_the_chosen_cell(per_vehicle_run):
    """``--record N`` flies the first N of the sweep's own vehicles of the cell nearest ``design.chosen`` (the
    engine both times): the same perturbed vehicles (their drawn masses and inertias, bit for bit), the same
    failures and final distances as the sweep's per-vehicle rows of that cell."""
    out, _ = per_vehicle_run
    tr = dict(np.load(out / "trajectories.npz"))
    with xr.open_dataset(out / "results.nc") as ds:
        cx, cy = ds.attrs["chosen_x"], ds.attrs["chosen_y"]
        ix, iy = int(np.argmin(np.abs(ds["x"].values - cx))), int(np.argmin(np.abs(ds["y"].values - cy)))
        assert ds["failed"].dims == ("y", "x", "vehicle") and 0 < ix < ds.sizes["x"] - 1  # an inner cell
        cell = ds.isel(x=ix, y=iy, vehicle=slice(0, RECORDED)).load()
        assert int(tr["cell"]) == iy * ds.sizes["x"] + ix
        assert (float(tr["x_value"]), float(tr["y_value"])) == (float(cell["x"]), float(cell["y"]))
    assert tr["failed"].shape == (RECORDED,) and tr["s_E"].shape[:2] == (RECORDED, tr["t"].size)
    np.testing.assert_array_equal(tr["vehicle_mass"], cell["vehicle_mass"].values)
    np.testing.assert_array_equal(tr["vehicle_inertia_moments"], cell["vehicle_inertia_moments"].values)
    np.testing.assert_array_equal(tr["failed"], cell["failed"].values.astype(bool))
    np.testing.assert_allclose(tr["final_distance"], cell["final_distance"].values, rtol=1e-9, atol=0)


def test_the_cell_of_a_point_is_its_nearest_grid_value():
    """:func:`mcdesign.plots.cell_of` (the cell ``--record`` replays and the maps mark) against a brute-force
    nearest centre, on an uneven axis, points outside the edges included (they go to the end cells)."""
    from mcdesign.plots import cell_of

    centres = np.array([-0.36, -0.32, -0.27, -0.20])
    points = np.random.default_rng(3).uniform(-0.5, 0.0, 200)
    nearest = np.argmin(np.abs(centres[None, :] - points[:, None]), axis=1)
    assert [cell_of(centres, p) for p in points] == nearest.tolist()
    assert cell_of(np.array([1.0]), 5.0) == 0


@pytest.mark.slow
def test_results_file_mode_and_stale_temporaries(per_vehicle_run):
    out, stale = per_vehicle_run
    assert (os.stat(out / "results.nc").st_mode & 0o777) == 0o644
    assert not stale.exists()
    assert not list(out.glob(".*.tmp"))


@pytest.mark.slow
def test_interval_width_map(per_vehicle_run):
    pytest.importorskip("matplotlib")
    import matplotlib

    matplotlib.use("Agg")
    from mcdesign.monospinner.plots import interval_width_map

    out, _ = per_vehicle_run
    with xr.open_dataset(out / "results.nc") as ds:
        fig = interval_width_map(ds)
    assert isinstance(fig, matplotlib.figure.Figure)


def test_per_vehicle_is_refused_by_models_without_it(tmp_path):
    rc, _, err = run_cli(["sweep", REPO / "configs" / "quadrotor_sweep.yaml", "--out", tmp_path / "q",
                          "--per-vehicle"])
    assert rc == 2
    line = _one_line(err)
    assert "--per-vehicle" in line and "quadrotor" in line


def test_mjx_backend_without_mujoco_names_backend(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco raises ImportError
    with pytest.raises(ConfigError) as e:
        mcdesign.sweep(SMOKE_MC, overrides=["backend=mjx"], progress=False)
    assert e.value.field == "backend" and "mcdesign[mjx]" in str(e.value)


def test_plot_without_results_and_with_a_corrupt_file(tmp_path):
    rc, _, err = run_cli(["plot", tmp_path])
    assert rc == 2
    line = _one_line(err)
    assert line.startswith("mcdesign: error:") and "config error" not in line and str(tmp_path) in line
    bad = tmp_path / "results.nc"
    bad.write_bytes(b"\x89HDF\r\n\x1a\n not really")
    rc, _, err = run_cli(["plot", tmp_path])
    assert rc == 2
    line = _one_line(err)
    assert line.startswith("mcdesign: error:") and str(bad) in line


class _CountingStudy:
    """A study of plain numpy stages over ``n`` cells (default 6; no JAX program) in chunks of ``chunk``:
    ``parity`` on every cell, a ``count`` (integer) on the even cells only, and ``code`` (integer) from two
    stages of blocks [0, 2n/3) and [2n/3, n)."""

    model, seed = "toy", 0

    def __init__(self, n: int = 6, chunk: int = 4):
        self.n, self.chunk, self.config = n, chunk, {"toy": n}

    def axes(self):
        return [Axis("i", np.arange(self.n), {"long_name": "cell", "units": "1"})]

    def stages(self, grid):
        ints = lambda cells, k: (np.asarray(cells) * k).astype(np.int32)  # noqa: E731
        split, c = 2 * self.n // 3, self.chunk
        return [Stage("parity", "parity", c, lambda cells, done: {"even": np.asarray(cells) % 2 == 0}),
                Stage("count", "count", c, lambda cells, done: {"count": ints(cells, 10), "seen": cells >= 0},
                      select=lambda done: np.flatnonzero(done["even"])),
                Stage("code_a", "code", c, lambda cells, done: {"code": ints(cells, 1)}, block=(0, split)),
                Stage("code_b", "code", c, lambda cells, done: {"code": ints(cells, -1)}, block=(split, self.n))]

    def to_dataset(self, grid, results):
        return xr.Dataset({k: ("i", v) for k, v in results.items()}, coords=grid.coords())

    def trajectories(self, n, results):
        return None

    def plot(self, ds, out):
        return []


def test_cells_a_stage_skips_are_missing_values():
    """The driver's fill: an integer output of a stage limited to some cells is float64 with NaN in the others
    (so xarray's mean and sum skip them), a bool one False; stages of blocks keep their dtype and fill the grid
    together."""
    ds = run_sweep(_CountingStudy(), progress=False)
    assert ds["count"].dtype == np.float64
    np.testing.assert_array_equal(ds["count"].values, [0, np.nan, 20, np.nan, 40, np.nan])
    assert float(ds["count"].mean()) == 20.0 and float(ds["count"].sum()) == 60.0
    assert ds["seen"].values.tolist() == [True, False, True, False, True, False]
    assert ds["code"].dtype == np.int32 and ds["code"].values.tolist() == [0, 1, 2, 3, -4, -5]


def test_a_large_grid_is_gathered_cell_by_cell_in_place(tmp_path):
    """200,001 cells in uneven chunks, checkpointed to disk, then resumed with another chunk size after some
    checkpoints are lost: every output equals its formula of the cell index (a plain numpy expression), the
    limited stage's cells filled, the blocks joined."""
    n = 200_001
    i = np.arange(n)
    expect = {"even": i % 2 == 0, "count": np.where(i % 2 == 0, 10.0 * i, np.nan), "seen": i % 2 == 0,
              "code": np.where(i < 2 * n // 3, i, -i).astype(np.int32)}
    run_sweep(_CountingStudy(n, chunk=30_011), tmp_path, progress=False)
    for ck in sorted((tmp_path / "checkpoints").glob("*_c*.npz"))[::3]:
        ck.unlink()
    ds = run_sweep(_CountingStudy(n, chunk=47_000), tmp_path, progress=False)
    for k, v in expect.items():
        assert ds[k].dtype == v.dtype, k
        np.testing.assert_array_equal(ds[k].values, v, err_msg=k)


def _map_dataset(nx: int, ny: int) -> xr.Dataset:
    """A Fig. 6-like results Dataset of ``ny x nx`` cells over the design frame: no hover outside an ellipse
    and in a notch, ``log10_p_sat`` a smooth field."""
    x, y = np.linspace(-0.44, -0.08, nx), np.linspace(-0.24, 0.16, ny)
    xx, yy = np.meshgrid(x, y)
    hover = (((xx + 0.26) / 0.2) ** 2 + ((yy + 0.04) / 0.22) ** 2 < 1.0) & ~((xx > -0.2) & (yy > 0.05))
    attrs = {"units": "m", "long_name": "electronics x (design frame)"}
    return xr.Dataset({"hover_ok": (("y", "x"), hover),
                       "log10_p_sat": (("y", "x"), np.where(hover, -7.0 + 3.0 * (xx + 0.44), np.nan))},
                      coords={"x": ("x", x, attrs), "y": ("y", y, {**attrs, "long_name": "electronics y"})},
                      attrs={"control_rate_hz": 1000.0, "chosen_x": -0.32, "chosen_y": -0.03})


@pytest.mark.parametrize("nx,ny", [(9, 7), (103, 99)], ids=["vector", "image"])
def test_maps_svg_size_and_no_hover_region(tmp_path, nx, ny):
    """A map of more than ``RASTER_CELLS`` cells is an image in the SVG (a fifth of the size of the same map as
    10,197 vector cells), a small one stays vector cells; in both, the hatched grey no-hover patch contains
    the centre of every no-hover cell and of no other cell, and has its legend entry."""
    pytest.importorskip("matplotlib")
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.patches import PathPatch

    from mcdesign.monospinner.plots import saturation_map
    from mcdesign.plots import NO_HOVER_LABEL, RASTER_CELLS, save_figure

    ds = _map_dataset(nx, ny)
    fig = saturation_map(ds)
    ax = fig.axes[0]
    (patch,) = [p for p in ax.patches if isinstance(p, PathPatch)]
    assert patch.get_hatch() == "////"
    xx, yy = np.meshgrid(ds["x"].values, ds["y"].values)
    inside = patch.get_path().contains_points(np.column_stack([xx.ravel(), yy.ravel()])).reshape(xx.shape)
    np.testing.assert_array_equal(inside, ~ds["hover_ok"].values)
    assert NO_HOVER_LABEL in [t.get_text() for t in ax.get_legend().get_texts()]
    (mesh,) = ax.collections
    assert mesh.get_rasterized() == (nx * ny > RASTER_CELLS)
    if mesh.get_rasterized():
        fig.savefig(tmp_path / "image.svg", dpi=150)
        mesh.set_rasterized(False)
        fig.savefig(tmp_path / "vector.svg", dpi=150)
        image, vector = (tmp_path / "image.svg").stat().st_size, (tmp_path / "vector.svg").stat().st_size
        assert image < vector / 5, (image, vector)
    else:
        assert [p.name for p in save_figure(fig, tmp_path / "map", dpi=150)] == ["map.png", "map.svg"]
