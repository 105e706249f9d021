"""Multi-process sweeps with JAX's distributed runtime: two processes on localhost (CPU, gloo) give
results identical to a single-process run."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mcdesign.results import read_dataset
from tests.conftest import run_cli

pytestmark = pytest.mark.slow  # end to end: run by .ci/run after the README's command

ROOT = Path(__file__).resolve().parents[1]
CFG = ROOT / "tests" / "configs" / "smoke_sat.yaml"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _sweep(out: Path, extra=()):
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    return subprocess.Popen([sys.executable, "-m", "mcdesign", "sweep", str(CFG), "--out", str(out), *extra], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def test_two_processes_equal_one(tmp_path):
    port = _free_port()
    procs = [_sweep(tmp_path / "multi", ["--coordinator", f"127.0.0.1:{port}", "--num-processes", "2",
                                         "--process-id", str(i)]) for i in range(2)]
    rc, _, err = run_cli(["sweep", CFG, "--out", tmp_path / "single"])  # the single process: this one
    assert rc == 0, err
    logs = [p.communicate(timeout=600)[0].decode() for p in procs]
    assert all(p.returncode == 0 for p in procs), "\n".join(log[-1500:] for log in logs)
    a = read_dataset(tmp_path / "single" / "results.nc")
    b = read_dataset(tmp_path / "multi" / "results.nc")
    # each process evaluated its own chunks (5 chunks of 5 cells, alternating) ...
    ck = sorted(p.name for p in (tmp_path / "multi" / "checkpoints").glob("design_*.npz"))
    assert len(ck) == 5
    # ... and process 0 wrote one file equal to the single-process result
    for v in a.data_vars:
        np.testing.assert_array_equal(a[v].values, b[v].values, err_msg=v)
    assert "results:" in logs[0]
