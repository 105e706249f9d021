"""``mcdesign sweep`` over the electronics position: the Fig. 6 map, its results file, resume after a
kill, stale checkpoints, and bad input.

One coarse sweep (``configs/fig6_saturation.yaml`` at 0.02 m over the paper's extent, 19 x 21 cells, chunks of
16) runs once through ``mcdesign.cli.main`` in-process; the other sweeps of this module rerun it into other
folders. ``run_sweep`` builds (and jits) its per-cell functions on every call; to pay the compilation once per
module, :func:`shared_compilation` memoizes ``study.hover_cells_fn`` / ``study.design_cells_fn`` on the *content* of
their arguments (same components, aero, options, control, noise -> the same compiled function), which is what
a second identical process would compile anyway.
"""

from __future__ import annotations

import copy
import json
import shutil

import jax
import numpy as np
import pytest
import xarray as xr
import yaml
from scipy import ndimage

import mcdesign
from mcdesign.monospinner import study as sweep
from mcdesign.config import load_yaml
from mcdesign.results import load_npz, read_dataset, save_npz
from mcdesign.sweeps import CheckpointStore, config_hash
from tests.conftest import PAPER_CONFIG, REPO, run_cli
from tests.monospinner.test_saturation import scipy_reference

FIG6_CONFIG = REPO / "configs" / "fig6_saturation.yaml"
RES = 0.02
# 399 cells -> 25 chunks, the last one padded. Small on purpose: jaxlib's batched LAPACK kernels split large
# batches over the CPU thread pool and wait for the pieces; on a 2-core machine two such kernels running at
# once occupy both pool threads and deadlock (seen here with chunks of 100 cells). Chunks of 16 stay below the
# size at which the kernels split.
CHUNK = 16
N_CHUNKS = 25
N_CELLS = 399


# ----------------------------------------------------------------------------------------------------------
# helpers and shared fixtures
# ----------------------------------------------------------------------------------------------------------


def _content_key(args):
    leaves, treedef = jax.tree_util.tree_flatten(args)
    parts = [str(treedef)]
    for leaf in leaves:
        if isinstance(leaf, (str, type)) or leaf is None:
            parts.append(repr(leaf))
        else:
            try:
                a = np.asarray(leaf)
            except (TypeError, ValueError):
                a = None
            if a is None or a.dtype.kind == "O":  # e.g. ModelOptions: compare by value (repr), not address
                parts.append(repr(leaf))
            else:
                parts.append((a.dtype.str, a.shape, a.tobytes()))
    return tuple(parts)


@pytest.fixture(scope="module", autouse=True)
def shared_compilation():
    caches = {}

    def memo(name, fn):
        cache = caches.setdefault(name, {})

        def wrapper(*args):
            k = _content_key(args)
            if k not in cache:
                cache[k] = fn(*args)
            return cache[k]

        return wrapper

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sweep, "hover_cells_fn", memo("hover1", sweep.hover_cells_fn))
        mp.setattr(sweep, "design_cells_fn", memo("design", sweep.design_cells_fn))
        yield caches


def coarse_cfg() -> dict:
    cfg = load_yaml(FIG6_CONFIG)
    cfg["design"]["resolution"] = RES
    cfg["sweep"]["chunk_size"] = CHUNK
    return cfg


def write_cfg(cfg: dict, path):
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def assert_identical(a: xr.Dataset, b: xr.Dataset):
    """Every variable and coordinate bit for bit (NaN where NaN), same dtypes; attributes equal but the
    wall time."""
    assert set(a.variables) == set(b.variables)
    for name in a.variables:
        va, vb = a[name].values, b[name].values
        assert va.dtype == vb.dtype, name
        assert va.shape == vb.shape, name
        if va.dtype.kind == "f":
            assert np.array_equal(va.view(np.uint64 if va.dtype.itemsize == 8 else np.uint32),
                                  vb.view(np.uint64 if vb.dtype.itemsize == 8 else np.uint32)), name
        else:
            assert np.array_equal(va, vb), name
    strip = lambda d: {k: v for k, v in d.items() if k not in ("elapsed_s", "date_created", "command_line", "history", "timing_json")}  # noqa: E731
    assert strip(a.attrs) == strip(b.attrs)


@pytest.fixture(scope="module")
def coarse(tmp_path_factory):
    """The uninterrupted coarse sweep: (config path, config, out dir, dataset, stdout)."""
    base = tmp_path_factory.mktemp("coarse")
    cfg = coarse_cfg()
    path = write_cfg(cfg, base / "fig6_coarse.yaml")
    out = base / "run"
    rc, so, se = run_cli(["sweep", path, "--out", out])
    assert rc == 0, se
    return path, cfg, out, read_dataset(out / "results.nc"), so


def _interior(ok: np.ndarray, rings: int = 1) -> np.ndarray:
    """ok cells with no no-hover cell in their (2 rings + 1)^2 neighbourhood."""
    return ok & ~ndimage.binary_dilation(~ok, structure=np.ones((3, 3)), iterations=rings)


# ----------------------------------------------------------------------------------------------------------
# the results file
# ----------------------------------------------------------------------------------------------------------


def test_results_file_is_self_describing(coarse):
    path, cfg, out, _, so = coarse
    assert f"results: {out / 'results.nc'}" in so
    ds = xr.open_dataset(out / "results.nc")  # plain xarray, no engine named
    try:
        np.testing.assert_allclose(ds["x"].values, -0.44 + RES * np.arange(19), rtol=0, atol=1e-12)
        np.testing.assert_allclose(ds["y"].values, -0.24 + RES * np.arange(21), rtol=0, atol=1e-12)
        assert ds["x"].attrs["units"] == "m" and ds["y"].attrs["units"] == "m"
        for v in ("hover_ok", "f_bar", "omega_bar_norm", "log10_p_sat", "log10_p_below_zero", "std_u_closed_form",
                  "spectral_radius", "controllable"):
            assert v in ds and ds[v].dims == ("y", "x"), v
        assert ds["f_bar"].attrs["units"] == "N" and ds["std_u_closed_form"].attrs["units"] == "N"
        assert ds.attrs["mcdesign_version"] == mcdesign.__version__
        assert yaml.safe_load(ds.attrs["config_yaml"]) == mcdesign.load_config(path).to_dict()  # resolved
        assert ds.attrs["control_rate_hz"] == 1000.0
        assert json.loads(ds.attrs["noise_measurement_std"]) == cfg["noise"]["measurement"]
        assert (ds.attrs["chosen_x"], ds.attrs["chosen_y"]) == (-0.32, -0.03)
    finally:
        ds.close()
    # read_dataset restores the booleans
    r = read_dataset(out / "results.nc")
    assert r["hover_ok"].dtype == bool and r["controllable"].dtype == bool
    # the sweep drew Fig. 6; `mcdesign plot DIR` redraws it
    for ext in ("png", "svg"):
        assert (out / f"fig6_saturation.{ext}").stat().st_size > 10_000
    rc, so2, _ = run_cli(["plot", out])
    assert rc == 0 and "fig6_saturation.png" in so2 and "fig6_saturation.svg" in so2
    assert not list((out).glob(".*.tmp")) and not list((out / "checkpoints").glob(".*.tmp"))


def test_sweep_cell_equals_analyze_and_scipy(coarse, tmp_path):
    """The map's cell at (-0.32, -0.04) (vmapped, with hover continuation) against `mcdesign analyze --json`
    of the same design (one vehicle) and against the independent scipy reference of test_saturation."""
    _, cfg, _, ds, _ = coarse
    one = {k: copy.deepcopy(cfg[k]) for k in ("model", "vehicle", "control", "noise")}
    one["vehicle"]["components"]["points"]["electronics"]["position"] = [-0.32, -0.04, 0.0]
    rc, so, se = run_cli(["analyze", write_cfg(one, tmp_path / "one.yaml"), "--json"])
    assert rc == 0, se
    js = json.loads(so)
    cell = ds.sel(x=-0.32, y=-0.04, method="nearest")
    assert float(cell["x"]) == pytest.approx(-0.32, abs=1e-12) and float(cell["y"]) == pytest.approx(-0.04, abs=1e-12)
    assert bool(cell["hover_ok"]) and js["hover_ok"]
    assert float(cell["f_bar"]) == pytest.approx(js["hover"]["f_bar"], rel=1e-10)
    s = js["saturation"]
    for k, j in (("std_u_closed_form", "std_u"), ("log10_p_sat", "log10_p_sat"),
                 ("log10_p_below_zero", "log10_p_below_zero"), ("spectral_radius", "spectral_radius")):
        assert float(cell[k]) == pytest.approx(s[j], rel=1e-9), k
    ref = scipy_reference(js["A_c"], js["B_c"], js["hover"]["f_bar"], cfg["vehicle"]["max_thrust"],
                          cfg["control"]["rate_hz"], cfg["control"]["lqr_costs"], cfg["noise"]["measurement"],
                          cfg["noise"]["actuator"])
    assert float(cell["std_u_closed_form"]) == pytest.approx(ref["std_u"], rel=1e-8)
    assert float(cell["log10_p_sat"]) == pytest.approx(ref["log10_p_sat"], abs=1e-6)


# ----------------------------------------------------------------------------------------------------------
# 3. the structure of Fig. 6 at the paper's extent
# ----------------------------------------------------------------------------------------------------------


def test_fig6_structure(coarse):
    _, _, _, ds, _ = coarse
    ok = ds["hover_ok"].values
    lp = ds["log10_p_sat"].values
    x, y = ds["x"].values, ds["y"].values
    # saturation numbers exactly where there is hover
    assert np.array_equal(np.isfinite(lp), ok)
    assert np.all(ds["saturation_ok"].values == ok)
    assert np.all(ds["spectral_radius"].values[ok] < 1)

    # a region without hover: a large connected block on the high-x side of the map
    lab, n = ndimage.label(~ok)
    sizes = np.bincount(lab.ravel())[1:]
    assert sizes.max() >= 0.15 * ok.size
    big = lab == (np.argmax(sizes) + 1)
    X, Y = np.meshgrid(x, y)
    assert X[big].mean() > x.mean()
    assert 0.4 < ok.mean() < 0.9

    # a wide flat low region containing the chosen position (-0.32, -0.03) (between the cells y = -0.04, -0.02)
    lo = np.nanmin(lp)
    flat = ok & (lp < lo + 2)
    assert flat.sum() >= 0.5 * ok.sum()
    i = int(np.argmin(np.abs(x + 0.32)))
    for j in (int(np.argmin(np.abs(y + 0.04))), int(np.argmin(np.abs(y + 0.02)))):
        assert ok[j, i] and flat[j, i]
        nb = lp[max(j - 2, 0):j + 3, max(i - 2, 0):i + 3]  # 5 x 5 cells around it
        assert np.all(np.isfinite(nb))
        assert lp[j, i] - np.nanmin(nb) < 2.0  # within 2 decades of the neighbourhood's minimum
        assert np.nanmax(nb) - np.nanmin(nb) < 1.0  # and the neighbourhood is flat
    lab_flat, _ = ndimage.label(flat)
    chosen_component = lab_flat == lab_flat[int(np.argmin(np.abs(y + 0.04))), i]
    assert chosen_component.sum() >= 0.4 * ok.sum()  # one wide connected region, not a pocket

    # a steep rise of P at the no-hover boundary
    adjacent = ok & ndimage.binary_dilation(~ok)  # 4-neighbours of no-hover cells
    far = _interior(ok, rings=2)
    median = np.nanmedian(lp)
    assert adjacent.sum() >= 20 and far.sum() >= 50
    assert np.nanmax(lp[adjacent]) > median + 4  # several decades above the typical cell
    assert np.percentile(lp[adjacent], 90) > median + 2
    assert np.percentile(lp[adjacent], 90) > np.nanmax(lp[far]) + 1
    # every raised cell sits at the boundary: cells 3 or more cells (0.06 m) from any no-hover cell are within
    # a decade of the median, every cell more than a decade above it is at most 2 cells from the boundary
    dist = ndimage.distance_transform_cdt(ok, metric="chessboard")
    assert np.nanmax(lp[ok & (dist >= 3)]) < median + 1
    assert np.all(dist[ok & (lp > median + 1)] <= 2)
    # ... because the hover thrust rises there (Fig. 6 caption)
    f = ds["f_bar"].values
    assert np.nanmax(f[adjacent]) > np.median(f[far]) + 0.5


def test_hover_continuation_has_no_branch_jumps(coarse):
    """Away from the boundary, neighbouring cells have nearly the same hover solution; nowhere is the
    second, unstable hover branch (~15.5 N, ERRATA) picked."""
    _, cfg, _, ds, _ = coarse
    ok = ds["hover_ok"].values
    f = ds["f_bar"].values
    w = ds["omega_bar_BE_B"].values
    assert np.all(f[ok] < cfg["vehicle"]["max_thrust"]) and np.all(f[ok] > 1.5)
    inner = _interior(ok, rings=1)
    assert inner.sum() >= 100
    pairs_x = inner[:, :-1] & inner[:, 1:]
    pairs_y = inner[:-1] & inner[1:]
    df = np.concatenate([np.abs(np.diff(f, axis=1))[pairs_x], np.abs(np.diff(f, axis=0))[pairs_y]])
    dw = np.concatenate([np.linalg.norm(np.diff(w, axis=1), axis=-1)[pairs_x],
                         np.linalg.norm(np.diff(w, axis=0), axis=-1)[pairs_y]])
    assert df.max() < 0.1  # N per 0.02 m; the median step is ~0.007 N
    assert dw.max() < 10.0  # rad/s; another branch differs by tens of rad/s
    # second differences along rows: a jump would show as a spike
    row = inner[:, :-2] & inner[:, 1:-1] & inner[:, 2:]
    d2 = np.abs(f[:, :-2] - 2 * f[:, 1:-1] + f[:, 2:])[row]
    assert d2.max() < 0.05


# ----------------------------------------------------------------------------------------------------------
# 5. resume after a kill, stale checkpoints
# ----------------------------------------------------------------------------------------------------------


class _Kill(Exception):
    pass


def test_killed_sweep_resumes_identically(coarse, tmp_path, monkeypatch):
    """Interrupt the same command twice (after 10 and after 20 more checkpoint writes: once inside the hover
    stage, once inside the design stage; plus a half-written temporary file as a SIGKILL during a write would
    leave), then run it to the end: results.nc equals the uninterrupted run's bit for bit."""
    path, _, _, ref, _ = coarse
    out = tmp_path / "run"
    real_save = CheckpointStore.save
    budget = {"n": 0}

    def save_then_maybe_die(self, stage, i, arrays):
        if budget["n"] <= 0:
            raise KeyboardInterrupt
        real_save(self, stage, i, arrays)
        budget["n"] -= 1

    ck = out / "checkpoints"
    monkeypatch.setattr(CheckpointStore, "save", save_then_maybe_die)
    budget["n"] = 10
    rc, _, err = run_cli(["sweep", path, "--out", out])
    assert rc == 130 and "interrupted" in err
    assert sorted(p.name for p in ck.glob("*.npz")) == [f"hover1_c{i * CHUNK:09d}_n{CHUNK}.npz" for i in range(10)]
    assert not (out / "results.nc").exists()
    (ck / ".design_c000000000_n16.npz.x1y2.tmp").write_bytes(b"PK\x03\x04 half a file")
    budget["n"] = 20
    rc, _, err = run_cli(["sweep", path, "--out", out])
    assert rc == 130 and f"hover1: resuming, {10 * CHUNK}/{N_CELLS} cells already done" in err
    assert len(list(ck.glob("hover1_*.npz"))) == N_CHUNKS and len(list(ck.glob("design_*.npz"))) == 5
    assert not (out / "results.nc").exists()
    monkeypatch.setattr(CheckpointStore, "save", real_save)
    rc, _, err = run_cli(["sweep", path, "--out", out])
    assert rc == 0, err
    assert f"design: resuming, {5 * CHUNK}/{N_CELLS} cells already done" in err
    assert_identical(read_dataset(out / "results.nc"), ref)


def test_changed_config_is_refused_and_restart_discards_it(coarse, tmp_path):
    path, cfg, done, ref, _ = coarse
    out = tmp_path / "run"
    shutil.copytree(done / "checkpoints", out / "checkpoints")
    # Tamper with one checkpoint: the same config reuses it (the resume is real) ...
    ck = out / "checkpoints" / f"design_c{0:09d}_n{CHUNK}.npz"
    arrays = load_npz(ck)
    arrays["f_bar"] = arrays["f_bar"] + 1.0
    save_npz(ck, **arrays)
    rc, _, err = run_cli(["sweep", path, "--out", out])
    assert rc == 0, err
    tampered = read_dataset(out / "results.nc")
    np.testing.assert_array_equal(tampered["f_bar"].values.ravel()[:CHUNK], ref["f_bar"].values.ravel()[:CHUNK] + 1.0)
    # ... a changed config (here only the seed) is refused, the checkpoints kept; --restart discards them all
    # and recomputes everything
    cfg2 = copy.deepcopy(cfg)
    cfg2["sweep"]["seed"] = 1
    kept = {p.name: p.read_bytes() for p in (out / "checkpoints").iterdir()}
    rc, _, err = run_cli(["sweep", write_cfg(cfg2, tmp_path / "seed1.yaml"), "--out", out])
    assert rc == 2 and "holds the checkpoints of another config" in err, err
    assert {p.name: p.read_bytes() for p in (out / "checkpoints").iterdir()} == kept
    rc, _, err = run_cli(["sweep", tmp_path / "seed1.yaml", "--out", out, "--restart"])
    assert rc == 0, err
    assert "--restart: discarded checkpoints/" in err
    assert "resuming" not in err
    fresh = read_dataset(out / "results.nc")
    assert fresh.attrs["seed"] == 1 and yaml.safe_load(fresh.attrs["config_yaml"]) == \
        mcdesign.load_config(cfg2).to_dict()
    for name in ref.data_vars:
        assert np.array_equal(fresh[name].values, ref[name].values, equal_nan=True), name
    manifest = json.loads((out / "checkpoints" / "manifest.json").read_text())
    assert manifest["config_hash"] == config_hash(mcdesign.load_config(tmp_path / "seed1.yaml"))


# ----------------------------------------------------------------------------------------------------------
# 6. bad input: exit 2, one line naming the field
# ----------------------------------------------------------------------------------------------------------


def _bad_empty_grid(cfg):
    cfg["design"]["x"] = [-0.08, -0.44]
    return "design.x"


def _bad_design_key(cfg):
    cfg["design"]["resolutoin"] = 0.02
    return "design.resolutoin"


def _bad_missing_noise(cfg):
    del cfg["noise"]
    return "noise"


def _bad_vary(cfg):
    cfg["design"]["vary"] = "camera"
    return "design.vary"


def _bad_explicit_vehicle(cfg):
    """An explicit vehicle is swept as its one design: a design block on it is the error."""
    cfg["vehicle"] = load_yaml(PAPER_CONFIG)["vehicle"]
    return "design"


@pytest.mark.parametrize("breaker", [_bad_empty_grid, _bad_design_key, _bad_missing_noise, _bad_vary,
                                     _bad_explicit_vehicle], ids=lambda f: f.__name__[5:])
def test_bad_sweep_input_exits_2_naming_the_field(breaker, tmp_path):
    cfg = coarse_cfg()
    field = breaker(cfg)
    out = tmp_path / "out"
    rc, so, err = run_cli(["sweep", write_cfg(cfg, tmp_path / "bad.yaml"), "--out", out])
    assert rc == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"mcdesign: config error: {field}:"), err
    assert not (out / "results.nc").exists()
