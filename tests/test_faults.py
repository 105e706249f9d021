"""Fault injection through the CLI: kills at random points of every stage, damaged and foreign checkpoints,
concurrent runs, unwritable outputs, garbage results, a device count that changes between runs, a damaged
manifest, two configs into one folder; and the errors a user can reach (one line, exit 2).

Every case ends with results identical to an uninterrupted run (nothing lost, nothing mixed) or with one line
and exit code 2 before any computation. ``docs/faults.md`` tabulates the cases.
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest
import yaml

import mcdesign
from mcdesign.config import ConfigError, load_yaml
from mcdesign.monospinner.study import MonospinnerStudy
from mcdesign.results import load_npz, read_dataset, save_npz
from tests.conftest import FOUR_DEVICES_XLA_FLAGS
from mcdesign.sweeps import Grid, OutputLock, check_workload, config_hash
from mcdesign.logs import configure
from tests.conftest import run_cli

pytestmark = pytest.mark.slow  # end to end: run by .ci/run after the README's command

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "tests" / "configs" / "smoke_mc.yaml"
STAGES = ("hover1", "design", "montecarlo")


def _config(**sweep) -> dict:
    """The Monte Carlo smoke grid (3 x 3 cells) at the smallest useful size: 3 vehicles, 0.5 s, chunks of two
    cells (design) and one cell (Monte Carlo), so that every stage writes several checkpoints."""
    cfg = copy.deepcopy(load_yaml(SMOKE))
    cfg["montecarlo"].update({"vehicles": 3, "duration_s": 0.5, "chunk_cells": 1})
    cfg["sweep"].update({"chunk_size": 2, "hover_continuation": True, **sweep})
    return cfg


def _lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.strip()]


def _cli_proc(args, env_extra=None) -> subprocess.Popen:
    env = {**os.environ, "JAX_PLATFORMS": "cpu", **(env_extra or {})}
    return subprocess.Popen([sys.executable, "-m", "mcdesign", *map(str, args)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)


def _wait_until_handled(pid: int, signum: int, timeout: float = 30.0) -> None:
    """Wait until process ``pid`` catches ``signum`` (its bit in /proc/PID/status ``SigCgt``). Python installs no
    SIGTERM handler of its own, so for SIGTERM this is the moment ``mcdesign`` starts to import: a signal sent
    before it reaches the interpreter's own startup, which no program can handle, not the command's."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            status = Path(f"/proc/{pid}/status").read_text()
        except OSError:
            return
        caught = next((int(ln.split()[1], 16) for ln in status.splitlines() if ln.startswith("SigCgt:")), 0)
        if caught >> (int(signum) - 1) & 1:
            return
        time.sleep(0.01)


def assert_same(a, b, exact: bool = True):
    """Every data variable equal (NaN where NaN); ``exact=False``: floats to rounding (other batch shapes)."""
    assert set(a.data_vars) == set(b.data_vars)
    for v in a.data_vars:
        x, y = a[v].values, b[v].values
        if exact or x.dtype.kind != "f":
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), v
        else:
            np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-12, err_msg=v)


@pytest.fixture(scope="module")
def ref(tmp_path_factory):
    """``(config path, uninterrupted results folder, Dataset)`` of the smoke config."""
    tmp = tmp_path_factory.mktemp("faults")
    path = tmp / "smoke.yaml"
    path.write_text(yaml.safe_dump(_config()))
    out = tmp / "ref"
    rc, _, err = run_cli(["sweep", path, "--out", out])
    assert rc == 0, err
    ds = read_dataset(out / "results.nc")
    assert 0 < ds["failures"].values.sum() < ds["failures"].size * 3  # some vehicles fail, some do not
    return path, out, ds


def _wait_for(proc, pattern_dir: Path, glob: str, n: int, timeout: float = 300) -> int:
    t0 = time.time()
    while time.time() - t0 < timeout and proc.poll() is None:
        if pattern_dir.is_dir() and len(list(pattern_dir.glob(glob))) >= n:
            break
        time.sleep(0.02)
    return len(list(pattern_dir.glob(glob))) if pattern_dir.is_dir() else 0


# ----------------------------------------------------------------------------------------------------------
# kills
# ----------------------------------------------------------------------------------------------------------

KILLS = np.random.default_rng(20260).integers(1, 4, size=len(STAGES))  # checkpoints of the stage before the signal
DELAYS = np.random.default_rng(20261).uniform(0.0, 0.3, size=len(STAGES))  # s after them


# SIGKILL (out of memory, a node that goes away) in the Monte Carlo stage, the longest: nothing of the process
# runs after it, so it leaves a stale lock and possibly a half-written temporary file. The SIGTERM tests below
# interrupt every stage and the end of the run; a kill and a SIGTERM leave the same checkpoints behind.
@pytest.mark.parametrize("i", [STAGES.index("montecarlo")], ids=["montecarlo"])
def test_sigkill_in_a_stage_then_rerun_is_identical(ref, tmp_path, i):
    path, _, ds = ref
    out = tmp_path / "run"
    p = _cli_proc(["sweep", path, "--out", out])
    _wait_for(p, out / "checkpoints", f"{STAGES[i]}_c*.npz", int(KILLS[i]))
    time.sleep(DELAYS[i])
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert not (out / "results.nc").exists() or p.returncode == 0
    rc, _, err = run_cli(["sweep", path, "--out", out])
    assert rc == 0, err
    assert "stale lock" in err  # a SIGKILL leaves the lock of a process that is gone
    assert_same(read_dataset(out / "results.nc"), ds)


# SIGTERM (a scheduler's time limit, `timeout`, `kill`) and SIGHUP (a closed terminal; the same handler): every
# stage, plus the end of the run (gather, dataset, figures, write: the signal is sent when the last Monte Carlo
# checkpoint appears).
TERMS = [("hover1", signal.SIGHUP), ("design", signal.SIGTERM), ("montecarlo", signal.SIGTERM),
         ("end", signal.SIGTERM)]


@pytest.mark.parametrize("stage,signum", TERMS, ids=[f"{s}-{signal.Signals(n).name}" for s, n in TERMS])
def test_sigterm_in_a_stage_releases_the_lock_and_resumes_identically(ref, tmp_path, stage, signum):
    path, ref_out, ds = ref
    out = tmp_path / "run"
    if stage == "end":
        glob, n = "montecarlo_c*.npz", len(list((ref_out / "checkpoints").glob("montecarlo_c*.npz")))
    else:
        glob, n = f"{stage}_c*.npz", int(KILLS[STAGES.index(stage)])
    p = _cli_proc(["sweep", path, "--out", out])
    _wait_for(p, out / "checkpoints", glob, n)
    p.send_signal(signum)
    text = p.communicate(timeout=300)[0].decode()
    if stage == "end" and p.returncode == 0:
        pytest.skip("the run ended before the signal arrived")  # a race the fixed checkpoint count loses
    assert p.returncode == 128 + signum, text
    last = _lines(text)[-1]
    assert last.startswith(f"mcdesign: terminated by {signal.Signals(signum).name}") and "Traceback" not in text, text
    assert not (out / ".lock").exists()
    assert len(list((out / "checkpoints").glob(glob))) >= n  # completed chunks are kept
    rc, _, err = run_cli(["sweep", path, "--out", out])
    assert rc == 0, err
    assert "stale" not in err and "resuming" in err, err
    assert_same(read_dataset(out / "results.nc"), ds)


@pytest.mark.parametrize("signum,delay", [(signal.SIGINT, 0.3), (signal.SIGINT, 2.0), (signal.SIGTERM, 0.6)],
                         ids=["INT-0.3s", "INT-2s", "TERM-0.6s"])
def test_signal_during_startup_is_one_line(ref, tmp_path, signum, delay):
    """A signal while the command imports and loads its config (``delay`` after the command's own startup
    handlers are in place): one line, exit 128 + signal, and no results (never a traceback, never a run that goes
    on)."""
    path, _, _ = ref
    out = tmp_path / "run"
    p = _cli_proc(["sweep", path, "--out", out])
    _wait_until_handled(p.pid, signal.SIGTERM)  # the interpreter has reached mcdesign's first line
    time.sleep(delay)
    p.send_signal(signum)
    text = p.communicate(timeout=300)[0].decode()
    assert p.returncode == 128 + signum, text
    assert "Traceback" not in text and _lines(text)[-1].startswith("mcdesign: "), text
    assert not (out / "results.nc").exists() and not (out / ".lock").exists()


# ----------------------------------------------------------------------------------------------------------
# damaged and foreign checkpoints, manifests, configs
# ----------------------------------------------------------------------------------------------------------

def _copy(ref_out: Path, tmp: Path) -> Path:
    out = tmp / "run"
    shutil.copytree(ref_out / "checkpoints", out / "checkpoints")
    return out


def test_truncated_checkpoint_is_named_and_recomputed(ref, tmp_path):
    path, ref_out, ds = ref
    out = _copy(ref_out, tmp_path)
    ck = sorted((out / "checkpoints").glob("design_*.npz"))[1]
    ck.write_bytes(ck.read_bytes()[: ck.stat().st_size // 2])
    rc, _, err = run_cli(["sweep", path, "--out", out])
    assert rc == 0, err
    assert any(ck.name in ln and "unreadable" in ln for ln in err.splitlines()), err
    assert_same(read_dataset(out / "results.nc"), ds)


def test_foreign_checkpoints_are_named_and_recomputed(ref, tmp_path):
    """A hover1 checkpoint under a design name (another stage) and a design checkpoint of another config."""
    path, ref_out, ds = ref
    out = _copy(ref_out, tmp_path)
    ck = out / "checkpoints"
    designs = sorted(ck.glob("design_*.npz"))
    shutil.copy(sorted(ck.glob("hover1_*.npz"))[0], designs[0])
    other = load_npz(designs[2])
    other["_config_hash"] = np.array("0123456789abcdef")
    other["f_bar"] = other["f_bar"] + 1.0
    save_npz(designs[2], **other)
    rc, _, err = run_cli(["sweep", path, "--out", out])
    assert rc == 0, err
    for f in (designs[0], designs[2]):
        assert any(f.name in ln and "another sweep" in ln for ln in err.splitlines()), err
    assert_same(read_dataset(out / "results.nc"), ds)


@pytest.mark.parametrize("damage", ["deleted", "garbage"])
def test_damaged_manifest_discards_the_checkpoints(ref, tmp_path, damage):
    path, ref_out, ds = ref
    out = _copy(ref_out, tmp_path)
    manifest = out / "checkpoints" / "manifest.json"
    if damage == "deleted":
        manifest.unlink()
    else:
        manifest.write_bytes(b"\x00{not json")
    rc, _, err = run_cli(["sweep", path, "--out", out])
    assert rc == 0, err
    assert "discarding checkpoints" in err and "resuming" not in err, err
    assert_same(read_dataset(out / "results.nc"), ds)


def _snapshot(folder: Path) -> dict:
    """Every file under ``folder`` (relative name -> bytes)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_changed_config_is_refused_then_restart_discards_it(ref, tmp_path):
    """The issue's case: a finished folder rerun with ``--set sweep.metrics=[saturation]``. Without --restart:
    exit 2 naming both config hashes, every byte of the folder unchanged. With ``-q --restart``: a warning
    (shown under -q) lists what was discarded, the results equal the new config run alone, and no figure of
    the old run (fig7_montecarlo) remains."""
    path, ref_out, ds = ref
    out = tmp_path / "run"
    shutil.copytree(ref_out, out)
    before = _snapshot(out)
    assert (out / "fig7_montecarlo.png").exists()
    changed = ["--set", "sweep.metrics=[saturation]"]
    old_hash = json.loads((out / "checkpoints" / "manifest.json").read_text())["config_hash"]
    new_hash = config_hash(mcdesign.load_config(path, ["sweep.metrics=[saturation]"]))
    rc, _, err = run_cli(["sweep", path, "--out", out, *changed])
    assert rc == 2
    lines = _lines(err)
    assert len(lines) == 1 and lines[0].startswith("mcdesign: error: --out:"), err
    assert old_hash in lines[0] and new_hash in lines[0] and "--restart" in lines[0], err
    assert _snapshot(out) == before
    fresh = mcdesign.api.sweep(path, overrides=["sweep.metrics=[saturation]"], progress=False)
    rc, _, err = run_cli(["-q", "sweep", path, "--out", out, "--restart", *changed])
    assert rc == 0, err
    assert any("--restart: discarded" in ln and "checkpoints/" in ln and "results.nc" in ln
               and "fig7_montecarlo.png" in ln for ln in _lines(err)), err
    got = read_dataset(out / "results.nc")
    assert got.attrs["config_hash"] == new_hash and "failures" not in got
    assert_same(got, fresh)
    assert not (out / "fig7_montecarlo.png").exists() and not (out / "fig7_montecarlo.svg").exists()
    assert (out / "fig6_saturation.png").exists()


def test_results_of_another_config_without_checkpoints_are_refused(ref, tmp_path):
    """Only a results.nc (its checkpoints deleted) of another seed: refused, the file unchanged."""
    path, ref_out, _ = ref
    out = tmp_path / "run"
    out.mkdir()
    shutil.copy(ref_out / "results.nc", out / "results.nc")
    before = _snapshot(out)
    rc, _, err = run_cli(["sweep", path, "--out", out, "--set", "sweep.seed=11"])
    assert rc == 2 and len(_lines(err)) == 1 and "holds the results of another config" in err, err
    assert _snapshot(out) == before


def test_device_count_change_between_runs(ref, tmp_path):
    """Hover, design and the first Monte Carlo chunks on 4 (forced host) devices, killed in the Monte Carlo;
    resumed on 1 device: the results equal the 1-device run's (so 4 devices give the same engine failure counts;
    tests/test_fused.py checks the same for the fused step)."""
    path, _, ds = ref
    out = tmp_path / "run"
    p = _cli_proc(["sweep", path, "--out", out], {"XLA_FLAGS": FOUR_DEVICES_XLA_FLAGS})
    n = _wait_for(p, out / "checkpoints", "montecarlo_c*.npz", 2)
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert n >= 2 and len(list((out / "checkpoints").glob("design_c*.npz"))) > 0
    rc, _, err = run_cli(["sweep", path, "--out", out])
    assert rc == 0, err
    assert "design: resuming" in err
    assert_same(read_dataset(out / "results.nc"), ds, exact=False)


# ----------------------------------------------------------------------------------------------------------
# locks and unwritable outputs
# ----------------------------------------------------------------------------------------------------------

def test_a_locked_folder_is_untouched_by_a_refused_sweep(ref, tmp_path):
    """While a sweep runs, a second one of another config with --restart is refused (exit 2, one line naming
    the holder, not a config error) and touches nothing: the checkpoints and a temporary file of the first
    (a write in progress on slow storage) are still there."""
    path, _, _ = ref
    out = tmp_path / "run"
    p = _cli_proc(["sweep", path, "--out", out])
    try:
        _wait_for(p, out / "checkpoints", "*.npz", 1)
        pending = out / ".results.nc.x1y2.tmp"
        pending.write_bytes(b"a write in progress")
        kept = {q.name: q.read_bytes() for q in (out / "checkpoints").glob("*.*") if q.suffix in (".npz", ".json")
                and not q.name.startswith(".")}  # the completed files (not the first sweep's writes in progress)
        rc, _, err = run_cli(["sweep", path, "--out", out, "--restart", "--set", "sweep.seed=11"])
        assert pending.exists()
        assert all((out / "checkpoints" / name).read_bytes() == data for name, data in kept.items())
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait()
    assert rc == 2
    lines = _lines(err)
    assert len(lines) == 1 and f"pid {p.pid} on {socket.gethostname()}" in lines[0], err
    assert lines[0].startswith("mcdesign: error: --out:"), err


def test_lock_of_another_host_says_how_to_break_it(ref, tmp_path):
    path, _, ds = ref
    out = tmp_path / "run"
    out.mkdir()
    (out / ".lock").write_text(json.dumps({"host": "node042", "pid": 24187, "started": "2026-12-18T03:00:00+00:00"}))
    rc, _, err = run_cli(["sweep", path, "--out", out])
    assert rc == 2
    lines = _lines(err)
    assert len(lines) == 1 and lines[0].startswith("mcdesign: error: --out:"), err
    for part in ("pid 24187 on node042", "ssh node042 ps -p 24187", "--break-lock", f"delete {out / '.lock'}"):
        assert part in lines[0], (part, err)
    assert not (out / "checkpoints").exists()
    rc, _, err = run_cli(["-q", "sweep", path, "--out", out, "--break-lock"])
    assert rc == 0, err
    assert "breaking the lock" in err and "node042" in err, err
    assert not (out / ".lock").exists()
    assert_same(read_dataset(out / "results.nc"), ds)


@pytest.mark.parametrize("content,why", [
    (b'{"pid": "abc"}', "pid 'abc' is not a positive integer"),
    (json.dumps({"host": socket.gethostname(), "pid": -1}).encode(), "pid -1 is not a positive integer"),
    (json.dumps({"host": "node042", "pid": True}).encode(), "pid True is not a positive integer"),
    (b"[24187, 42]", "a JSON list, not a mapping"),
    (b"\x00\xffgarbage", "unreadable: UnicodeDecodeError"),
    (b"not json {", "not JSON"),
    (b"", "not JSON"),
    (b'{"pid": 24187}', "host None is not a host name"),
], ids=["pid_text", "pid_negative", "pid_bool", "json_list", "binary", "garbage", "empty", "no_host"])
def test_malformed_lock_is_stale_with_a_message(tmp_path, capsys, content, why):
    """The lock itself (no sweep needed): a lock that names no host and positive integer pid is taken over,
    with a warning saying why; the lock then holds this process, and is removed on exit."""
    configure()
    (tmp_path / ".lock").write_bytes(content)
    with OutputLock(tmp_path):
        assert json.loads((tmp_path / ".lock").read_text())["pid"] == os.getpid()
    err = capsys.readouterr().err
    assert "taking over the lock" in err and why in err, err
    assert not (tmp_path / ".lock").exists()


def test_stale_lock_is_taken_over(ref, tmp_path):
    path, _, ds = ref
    out = tmp_path / "run"
    out.mkdir()
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    (out / ".lock").write_text(json.dumps({"host": socket.gethostname(), "pid": gone.pid}))
    rc, _, err = run_cli(["sweep", path, "--out", out])
    assert rc == 0, err
    assert "taking over the stale lock" in err
    assert not (out / ".lock").exists()
    assert_same(read_dataset(out / "results.nc"), ds)


def _out_is_file(tmp: Path) -> Path:
    f = tmp / "a_file"
    f.write_text("x")
    return f


def _out_under_a_file(tmp: Path) -> Path:
    return _out_is_file(tmp) / "sub" / "dir"


def _out_read_only(tmp: Path) -> Path:
    if os.geteuid() == 0:
        pytest.skip("running as root: a read-only mode does not stop root's writes (covered by the path under a "
                    "file)")
    d = tmp / "ro"
    d.mkdir()
    d.chmod(0o500)
    return d / "out"


@pytest.mark.parametrize("make", [_out_is_file, _out_under_a_file, _out_read_only], ids=lambda f: f.__name__[5:])
def test_unwritable_out_exits_2_before_any_work(ref, tmp_path, make):
    path, _, _ = ref
    out = make(tmp_path)
    t0 = time.time()
    rc, so, err = run_cli(["sweep", path, "--out", out])
    assert rc == 2
    lines = _lines(err)
    assert len(lines) == 1 and lines[0].startswith("mcdesign: config error: --out:"), err
    assert time.time() - t0 < 10  # nothing was computed


# ----------------------------------------------------------------------------------------------------------
# garbage given to plot
# ----------------------------------------------------------------------------------------------------------

def _empty(d: Path, ref_nc: Path):
    (d / "results.nc").write_bytes(b"")


def _garbage(d: Path, ref_nc: Path):
    (d / "results.nc").write_bytes(np.random.default_rng(0).bytes(4096))


def _truncated(d: Path, ref_nc: Path):
    data = ref_nc.read_bytes()
    (d / "results.nc").write_bytes(data[: len(data) // 2])


def _folder(d: Path, ref_nc: Path):
    (d / "results.nc").mkdir()


@pytest.mark.parametrize("make", [_empty, _garbage, _truncated, _folder], ids=lambda f: f.__name__[1:])
@pytest.mark.parametrize("target", ["folder", "file"])
def test_plot_of_garbage_is_one_line_exit_2(ref, tmp_path, make, target):
    make(tmp_path, ref[1] / "results.nc")
    rc, so, err = run_cli(["plot", tmp_path if target == "folder" else tmp_path / "results.nc"])
    assert rc == 2
    lines = _lines(err)
    assert len(lines) == 1 and lines[0].startswith(("mcdesign: error:", "mcdesign: config error:")), err
    assert "results.nc" in lines[0] and "Traceback" not in err


# ----------------------------------------------------------------------------------------------------------
# errors a user can reach, resource limits
# ----------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("sets,field", [
    (["backend=mjx", "montecarlo.precision=float32"], "montecarlo.precision"),
    (['montecarlo.step.size_m=["a", 1, 0]'], "montecarlo.step.size_m"),
    (["montecarlo.vehicles=20000", "montecarlo.duration_s=3600", "design.resolution=0.01"],
     "montecarlo.vehicles"),
    (["montecarlo.chunk_cells=100000000", "montecarlo.vehicles=1000000"], "montecarlo.chunk_cells"),
    (["sweep.chunk_size=100000000", "design.resolution=0.0001"], "sweep.chunk_size"),
], ids=["mjx_float32", "step_size_garbage", "vehicle_steps", "mc_chunk_memory", "design_chunk_memory"])
def test_bad_input_is_one_line_exit_2(tmp_path, sets, field):
    out = tmp_path / "out"
    argv = ["sweep", ROOT / "configs" / "default.yaml", "--out", out]
    for s in sets:
        argv += ["--set", s]
    rc, _, err = run_cli(argv)
    assert rc == 2
    lines = [ln for ln in _lines(err) if "Failed to import" not in ln]  # mujoco's optional warp backend
    assert len(lines) == 1 and lines[0].startswith(f"mcdesign: config error: {field}"), err
    assert not (out / "checkpoints").exists()


def test_record_negative_names_record(tmp_path):
    rc, _, err = run_cli(["sweep", ROOT / "configs" / "default.yaml", "--out", tmp_path, "--record", "-3"])
    assert rc == 2 and _lines(err) == [_lines(err)[0]] and "--record" in err


def test_quadrotor_horizon_has_an_upper_limit(tmp_path):
    rc, _, err = run_cli(["sweep", ROOT / "configs" / "quadrotor_sweep.yaml", "--out", tmp_path, "--set",
                          "simulation.horizon=1e8"])
    assert rc == 2 and len(_lines(err)) == 1 and "simulation.horizon" in err, err


def test_cell_limit_and_force(monkeypatch):
    # the cell limit alone: on a machine with 1 TiB, the results of these 1.4e7 cells fit in memory
    monkeypatch.setattr(mcdesign.sweeps, "memory_bytes", lambda: (2**40, "RAM"))
    study = mcdesign.api.load_config(ROOT / "configs" / "default.yaml", ["design.resolution=0.0001",
                                                                         "sweep.metrics=[saturation]",
                                                                         "sweep.chunk_size=1000"])
    s = MonospinnerStudy(study)
    grid = Grid(s.axes())
    with pytest.raises(ConfigError, match="design.resolution"):
        check_workload(s, grid)
    w = check_workload(s, grid, force=True)
    assert w["cells"] == grid.n > 10_000_000


def test_long_run_has_an_eta():
    cfg = mcdesign.api.load_config(ROOT / "configs" / "default.yaml", ["montecarlo.vehicles=2000",
                                                                       "montecarlo.duration_s=3600"])
    s = MonospinnerStudy(cfg)
    w = check_workload(s, Grid(s.axes()))
    assert w["eta_s"] > 3600


def _subprocess(args, env):
    return subprocess.run([sys.executable, "-m", "mcdesign", *map(str, args)], env={**os.environ, **env},
                          capture_output=True, text=True, timeout=300)


def test_jax_platforms_cuda_on_a_cpu_machine_is_one_line():
    if any(d.platform == "gpu" for d in jax.devices()):
        pytest.skip("this machine has a GPU")
    r = _subprocess(["analyze", ROOT / "configs" / "default.yaml"], {"JAX_PLATFORMS": "cuda"})
    assert r.returncode == 2
    assert len(_lines(r.stderr)) == 1 and "JAX_PLATFORMS" in r.stderr, r.stderr


def test_configs_validate_without_x64():
    """``MCDESIGN_X64=0``: the shipped configs validate (inertia checks in numpy float64) and analyze runs."""
    code = ("import mcdesign, jax; assert not jax.config.jax_enable_x64; "
            "[mcdesign.load_config(f'configs/{n}.yaml') for n in ('default', 'optimize_2d', 'monospinner_paper')]; "
            "r = mcdesign.api.analyze('configs/default.yaml'); assert r['hover_ok'], r; print('ok')")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env={**os.environ, "MCDESIGN_X64": "0"},
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stderr[-2000:]


def test_float32_design_falls_back_to_float64_where_it_fails():
    """The default grid in float32: the cells whose float32 controllability, Riccati or Lyapunov test fails are
    designed again in float64, so float32 and float64 give the same cells with ``controllable``, a converged
    LQR and saturation solve, and so the same cells for the Monte Carlo stage (it takes the cells with
    ``hover_ok & controllable``). The float64 sweep is the one of test_regression's default saturation map."""
    got = {p: mcdesign.api.sweep(ROOT / "configs" / "default.yaml",
                                 overrides=["sweep.metrics=[saturation]", f"sweep.precision={p}"], progress=False)
           for p in ("float64", "float32")}
    a, b = got["float64"], got["float32"]
    assert (b["design_precision"].values == 64).any(), "no float32 failure left to fall back from"
    assert set(np.unique(a["design_precision"].values)) == {64}
    for name in ("hover_ok", "controllable", "lqr_ok", "saturation_ok"):
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)
    assert (b["hover_ok"].values & b["controllable"].values).sum() > 50
