"""Bad input, one case per row: every case exits 2 with one line naming its field (the CLI, in-process), or raises
a :class:`mcdesign.ConfigError` naming it (the API), before any stage runs.

The rows are the workloads that would not fit (grid cells, control rates, ``grid:`` products, vehicles, horizons,
``--record``, the optimizer's heatmap, for every model), inputs that used to end as internal errors (seeds beyond
the PRNG's range, outputs of the wrong type, distributed flags, a step after the end of a simulation) and inputs
that used to be accepted without a word (foreign or empty results files, ``--out ''``, API arguments of the wrong
type). The table in docs/faults.md lists the same rows. The memory a workload is checked against is pinned to a
16 GiB machine, so the rows that depend on it give the same answer everywhere; nothing here compiles a program.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import yaml

import mcdesign
import mcdesign.sweeps
from mcdesign.config import ConfigError, load_yaml
from mcdesign.results import write_dataset
from tests.conftest import run_cli

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "mcdesign" / "configs"
SMOKE_SAT = ROOT / "tests" / "configs" / "smoke_sat.yaml"
SMOKE_MC = ROOT / "tests" / "configs" / "smoke_mc.yaml"
QUAD = CONFIGS / "quadrotor_sweep.yaml"
HEX = CONFIGS / "hexarotor_tilt_small.yaml"
STORED = ROOT / "tests" / "monospinner" / "data" / "premove_smoke_sat.nc"
MACHINE_BYTES = 16 * 2**30


@pytest.fixture(autouse=True)
def sixteen_gib(monkeypatch):
    """Every memory estimate is checked against a 16 GiB machine."""
    monkeypatch.setattr(mcdesign.sweeps, "memory_bytes", lambda: (MACHINE_BYTES, "RAM"))


def run_cli_lines(argv) -> tuple[int, list[str]]:
    """The exit code and the non-empty stderr lines of ``mcdesign ARGV`` (in-process)."""
    rc, _, err = run_cli(argv)
    return rc, [ln for ln in err.splitlines() if ln.strip() and "Failed to import" not in ln]


def _grid_config(tmp: Path, sizes: list[int]) -> Path:
    """``smoke_sat.yaml`` with a ``grid:`` block of ``len(sizes)`` axes of ``sizes[i]`` values."""
    cfg = load_yaml(SMOKE_SAT)
    paths = ["noise.actuator", "control.lqr_costs.position", "control.lqr_costs.roll_pitch"]
    cfg["grid"] = {p: {"start": 0.1, "stop": 0.2, "num": n} for p, n in zip(paths, sizes)}
    path = tmp / "grid.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def _results(tmp: Path, keep: list[str] | None = None, **attrs) -> Path:
    """A folder with the stored smoke results as a current results file (``model`` attribute set); ``keep``:
    only these variables; ``attrs``: attributes to set."""
    ds = xr.open_dataset(STORED).load()
    ds.attrs["model"] = "monospinner"
    ds.attrs.update(attrs)
    if keep is not None:
        ds = ds[keep]
    folder = tmp / "res"
    folder.mkdir()
    write_dataset(ds, folder / "results.nc")
    return folder


def _results_with_a_folder_at(tmp: Path, name: str) -> Path:
    folder = _results(tmp)
    (folder / name).mkdir()
    return folder


def _foreign(tmp: Path, **attrs) -> Path:
    folder = tmp / "res"
    folder.mkdir()
    xr.Dataset({"temperature": ("time", np.arange(3.0))}, attrs=attrs).to_netcdf(folder / "results.nc",
                                                                               engine="h5netcdf")
    return folder


def _empty_hdf5(tmp: Path) -> Path:
    import h5py

    folder = tmp / "res"
    folder.mkdir()
    h5py.File(folder / "results.nc", "w").close()
    return folder


def _out_with(tmp: Path, name: str, kind: str) -> Path:
    out = tmp / "out"
    out.mkdir()
    (out / name).mkdir() if kind == "folder" else (out / name).write_text("x")
    return out


def _a_file(tmp: Path) -> Path:
    p = tmp / "a_file"
    p.write_text("x")
    return p


def _read_only_mount(tmp: Path) -> Path:
    target = Path("/sys/mcdesign-out")
    try:
        target.mkdir()
    except OSError:
        return target
    target.rmdir()
    pytest.skip("/sys is writable here: no read-only mount to write into")


def _read_only_folder(tmp: Path) -> Path:
    if os.geteuid() == 0:
        pytest.skip("running as root: a read-only mode does not stop root's writes (the mount row covers it)")
    folder = _results(tmp)
    folder.chmod(0o500)
    return folder


S = ["--set"]
#: (id, argv builder (tmp -> argv), exit code, text the one line must contain)
CLI_CASES = [
    # --- workloads that cannot fit or exceed the sanity limits
    ("cells-9e6-memory", lambda t: ["sweep", SMOKE_SAT, "--out", t / "o", *S, "design.resolution=0.0000534"], 2,
     "design.resolution: gathering the results of 8982009 cells would need about"),
    ("cells-3.6e7-limit", lambda t: ["sweep", SMOKE_SAT, "--out", t / "o", *S, "design.resolution=0.0000267"], 2,
     "design.resolution: cells 3.59e+07 exceed the sanity limit"),
    ("cells-1e11-in-validation", lambda t: ["sweep", SMOKE_SAT, "--out", t / "o", *S, "design.resolution=1e-12"],
     2, "design.resolution"),
    ("control-rate-1e9", lambda t: ["sweep", SMOKE_MC, "--out", t / "o", *S, "control.rate_hz=1e9"], 2,
     "control.rate_hz"),
    ("grid-1e10", lambda t: ["sweep", _grid_config(t, [100_000, 100_000]), "--out", t / "o"], 2, "grid:"),
    ("grid-1e15", lambda t: ["sweep", _grid_config(t, [100_000] * 3), "--out", t / "o"], 2, "grid:"),
    ("quadrotor-1e9-vehicles", lambda t: ["sweep", QUAD, "--out", t / "o", *S, "sweep.vehicles=1000000000"], 2,
     "sweep.vehicles"),
    ("hexarotor-1e9-vehicles", lambda t: ["sweep", HEX, "--out", t / "o", *S, "sweep.vehicles=1000000000"], 2,
     "sweep.vehicles"),
    ("hexarotor-record-1e8", lambda t: ["sweep", HEX, "--out", t / "o", "--record", 100_000_000], 2, "--record"),
    ("quadrotor-sweep-dt-1e-9", lambda t: ["sweep", QUAD, "--out", t / "o", *S, "simulation.dt=1e-9"], 2,
     "simulation.dt: steps"),
    ("hexarotor-sweep-horizon", lambda t: ["sweep", HEX, "--out", t / "o", *S, "effects.control_rate_hz=100000", *S,
                                          "sweep.duration_s=600", *S, "simulation.substeps=100"], 2,
     "sweep.duration_s: steps"),
    ("quadrotor-simulate-1e9-vehicles", lambda t: ["simulate", CONFIGS / "quadrotor_simulate.yaml", "--out",
                                                  t / "o", *S, "montecarlo.vehicles=1000000000"], 2,
     "montecarlo.vehicles"),
    ("record-1e8", lambda t: ["sweep", SMOKE_MC, "--out", t / "o", "--record", 100_000_000], 2, "--record"),
    ("quadrotor-record-1e8", lambda t: ["sweep", QUAD, "--out", t / "o", "--record", 100_000_000], 2, "--record"),
    ("optimize-heatmap-1e-6-m", lambda t: ["optimize", CONFIGS / "optimize_2d.yaml", "--out", t / "o", *S,
                                          "optimize.heatmap.resolution=1e-6"], 2, "optimize.heatmap.resolution"),
    ("simulate-control-rate-1e9", lambda t: ["simulate", CONFIGS / "default.yaml", "--out", t / "o", *S,
                                            "control.rate_hz=1e9"], 2, "control.rate_hz"),
    ("quadrotor-simulate-dt-1e-10", lambda t: ["simulate", CONFIGS / "quadrotor_simulate.yaml", "--out", t / "o",
                                              *S, "simulation.dt=1e-10"], 2, "simulation.dt"),
    ("hexarotor-simulate-records", lambda t: ["simulate", CONFIGS / "hexarotor_simulate.yaml", "--out", t / "o",
                                             *S, "effects.control_rate_hz=100000", *S,
                                             "simulation.fig5.duration_s=600", *S,
                                             "simulation.record_every=1"], 2, "simulation.record_every"),
    # --- seeds beyond the range of jax.random.PRNGKey
    ("seed-2**63", lambda t: ["sweep", SMOKE_SAT, "--out", t / "o", *S, f"sweep.seed={2**63}"], 2, "sweep.seed"),
    ("quadrotor-seed-2**64", lambda t: ["sweep", QUAD, "--out", t / "o", *S, f"sweep.seed={2**64}"], 2, "sweep.seed"),
    ("simulate-seed-2**63", lambda t: ["simulate", CONFIGS / "default.yaml", "--out", t / "o", *S,
                                      f"simulate.seed={2**63}"], 2, "simulate.seed"),
    # --- outputs of the wrong type, unwritable or unnamed
    ("results.nc-is-a-folder", lambda t: ["sweep", SMOKE_SAT, "--out", _out_with(t, "results.nc", "folder")], 2,
     "--out"),
    ("checkpoints-is-a-file", lambda t: ["sweep", SMOKE_SAT, "--out", _out_with(t, "checkpoints", "file")], 2,
     "--out"),
    ("lock-is-a-folder", lambda t: ["sweep", SMOKE_SAT, "--out", _out_with(t, ".lock", "folder")], 2, "--out"),
    ("sweep-figure-path-is-a-folder", lambda t: ["sweep", SMOKE_SAT, "--out", _out_with(t, "fig6_saturation.png",
                                                                                      "folder")], 2, "--out"),
    ("figure-path-is-a-folder", lambda t: ["plot", _results_with_a_folder_at(t, "fig6_saturation.png")], 2,
     "fig6_saturation.png"),
    ("out-300-characters", lambda t: ["sweep", SMOKE_SAT, "--out", t / ("o" * 300)], 2, "--out"),
    ("out-empty", lambda t: ["sweep", SMOKE_SAT, "--out", ""], 2, "--out"),
    ("simulate-out-empty", lambda t: ["simulate", CONFIGS / "default.yaml", "--out", ""], 2, "--out"),
    ("simulate-out-is-a-file", lambda t: ["simulate", CONFIGS / "default.yaml", "--out", _a_file(t)], 2, "--out"),
    ("optimize-out-is-a-file", lambda t: ["optimize", CONFIGS / "optimize_2d.yaml", "--out", _a_file(t)], 2,
     "--out"),
    ("simulate-out-read-only-mount", lambda t: ["simulate", CONFIGS / "default.yaml", "--out", _read_only_mount(t)],
     2, "--out"),
    ("optimize-out-read-only-mount", lambda t: ["optimize", CONFIGS / "optimize_2d.yaml", "--out",
                                               _read_only_mount(t)], 2, "--out"),
    ("plot-into-read-only-folder", lambda t: ["plot", _read_only_folder(t)], 2, "dir"),
    ("plot-same-dim-thrice", lambda t: ["plot", _results(t), "--x", "x", "--y", "x", "--facet", "x"], 2, "--y"),
    # --- jax.distributed flags
    ("coordinator-without-port", lambda t: ["sweep", SMOKE_SAT, "--out", t / "o", "--coordinator", "node042",
                                           "--num-processes", 2], 2, "--coordinator"),
    ("coordinator-port-0", lambda t: ["sweep", SMOKE_SAT, "--out", t / "o", "--coordinator", "node042:0",
                                     "--num-processes", 2], 2, "--coordinator"),
    ("num-processes-negative", lambda t: ["sweep", SMOKE_SAT, "--out", t / "o", "--coordinator", "node042:1234",
                                         "--num-processes", -1], 2, "--num-processes"),
    ("process-id-out-of-range", lambda t: ["sweep", SMOKE_SAT, "--out", t / "o", "--coordinator", "node042:1234",
                                          "--num-processes", 2, "--process-id", 2], 2, "--process-id"),
    ("num-processes-without-coordinator", lambda t: ["sweep", SMOKE_SAT, "--out", t / "o", "--num-processes", 2],
     2, "--coordinator"),
    # --- a simulation that ends before its step
    ("simulate-ends-before-the-step", lambda t: ["simulate", CONFIGS / "default.yaml", "--out", t / "o", *S,
                                                "montecarlo.duration_s=0.5"], 2, "montecarlo.duration_s"),
    # --- results that are not mcdesign's, or hold nothing to draw
    ("plot-empty-hdf5", lambda t: ["plot", _empty_hdf5(t)], 2, "'model'"),
    ("plot-foreign-netcdf", lambda t: ["plot", _foreign(t)], 2, "'model'"),
    ("plot-foreign-netcdf-model-monospinner", lambda t: ["plot", _foreign(t, model="monospinner")], 2,
     "'config_yaml'"),
    ("plot-results-without-their-variables", lambda t: ["plot", _results(t, keep=["mass", "f_bar"])], 2,
     "nothing to draw"),
]


@pytest.mark.parametrize("build, rc, text", [c[1:] for c in CLI_CASES], ids=[c[0] for c in CLI_CASES])
def test_cli_refuses_with_one_line(tmp_path, build, rc, text):
    got, lines = run_cli_lines(build(tmp_path))
    assert got == rc, lines
    assert len(lines) == 1 and lines[0].startswith("mcdesign: ") and text in lines[0], lines
    assert "internal error" not in lines[0]
    assert not (tmp_path / "o" / "checkpoints").exists()  # refused before any stage


API_CASES = [
    ("sweep-None", lambda: mcdesign.sweep(None), "config"),
    ("sweep-42", lambda: mcdesign.sweep(42), "config"),
    ("sweep-list", lambda: mcdesign.sweep(["a"]), "config"),
    ("load_config-None", lambda: mcdesign.load_config(None), "config"),
    ("load_config-bytes", lambda: mcdesign.load_config(b"model: monospinner"), "config"),
    ("overrides-int", lambda: mcdesign.load_config(SMOKE_SAT, overrides=[3]), "overrides"),
    ("overrides-one-string", lambda: mcdesign.load_config(SMOKE_SAT, overrides="sweep.seed=1"), "overrides"),
    ("sweep-overrides-int", lambda: mcdesign.sweep(SMOKE_SAT, overrides=[3]), "overrides"),
]


@pytest.mark.parametrize("call, field", [c[1:] for c in API_CASES], ids=[c[0] for c in API_CASES])
def test_api_raises_config_error_naming_the_argument(call, field):
    with pytest.raises(ConfigError) as e:
        call()
    assert e.value.field == field and "\n" not in str(e.value)


def test_seed_at_the_top_of_the_range_is_accepted():
    """The largest seed PRNGKey takes validates (and the check above refuses one more)."""
    cfg = mcdesign.load_config(SMOKE_SAT, [f"sweep.seed={2**63 - 1}"])
    assert cfg.sweep.seed == 2**63 - 1


def test_a_figure_write_that_meets_a_folder_names_the_path(tmp_path):
    """The last line of defence behind the output-folder check: a figure file that cannot be written."""
    import matplotlib.pyplot as plt

    from mcdesign.plots import save_figure

    (tmp_path / "f.png").mkdir()
    with pytest.raises(ConfigError) as e:
        save_figure(plt.figure(), tmp_path / "f")
    assert e.value.field == str(tmp_path / "f.png") and "Is a directory" in e.value.message


def test_a_grid_block_sums_the_workload_of_its_groups():
    """``grid:`` with three values of a traced number: three times the cells and vehicle-steps of the single run,
    the same steps per vehicle and the same chunk."""
    from mcdesign.grids import GridStudy
    from mcdesign.monospinner.study import MonospinnerStudy
    from mcdesign.registry import model_spec
    from mcdesign.sweeps import Grid, check_workload

    single = MonospinnerStudy(mcdesign.load_config(SMOKE_MC))
    one = check_workload(single, Grid(single.axes()))
    cfg = load_yaml(SMOKE_MC)
    cfg["grid"] = {"noise.actuator": {"values": [0.1, 0.2, 0.3]}}
    study = GridStudy(model_spec("monospinner"), mcdesign.load_config(cfg))
    three = check_workload(study, Grid(study.axes()))
    assert three["cells"] == 3 * one["cells"] == 27
    assert three["vehicle_steps"] == 3 * one["vehicle_steps"] == 27 * 6 * 1500
    assert three["steps"] == one["steps"] == 1500 and three["bytes_per_chunk"] == one["bytes_per_chunk"]
    assert three["bytes_per_cell"] == one["bytes_per_cell"]
