"""Shared fixtures for the Monospinner core tests.

Everything expensive is computed once per session: the paper vehicle, its jitted design (hover ->
equilibrium -> linear model -> LQR), and one in-process run of ``mcdesign analyze --json`` on the shipped
paper config. Helpers that build vehicles from plain numbers live here too, so that the special cases of Section
3.2.3 and the random batches are written the same way everywhere.
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

# The suite is compile-bound on CPU. Three XLA CPU settings cut its compile time and change no result (no
# fast-math: the same HLO, the same IEEE arithmetic): LLVM's expensive optimisations off (a third of the time),
# and the classic loop emitter instead of the MLIR fusion emitters (a third of what is left, measured on
# test_fused + tests/quadrotor: 314 s -> 171 s of CPU). Tests set them before any backend starts; users' runs
# keep XLA's defaults. Subprocesses the tests start inherit XLA_FLAGS unless a test replaces it.
import os as _os

_os.environ["XLA_FLAGS"] = " ".join(
    [_os.environ.get("XLA_FLAGS", ""), "--xla_backend_optimization_level=0", "--xla_llvm_disable_expensive_passes=true",
     "--xla_cpu_use_fusion_emitters=false"]
).strip()

import mcdesign  # noqa: E402,F401  (float64)

#: Per-program compiler options for the few execution-bound tests (hundreds of vehicles over 10 s): full LLVM
#: optimisation costs ~1.5 s more to compile and saves ~9 s of a 200-vehicle x 10 s rollout (measured: engine,
#: compile 2.7 s + run 13.9 s at level 0, 4.1 s + 5.0 s at level 2). ``jax.jit(f, compiler_options=RUNTIME_BOUND)``.
RUNTIME_BOUND = {"xla_backend_optimization_level": 2, "xla_llvm_disable_expensive_passes": False}

#: XLA_FLAGS for a subprocess that simulates four CPU devices (the suite's flags kept, so its programs compile as
#: fast as the suite's own).
FOUR_DEVICES_XLA_FLAGS = _os.environ["XLA_FLAGS"] + " --xla_force_host_platform_device_count=4"

# A persistent compilation cache shared by this session and the CLI subprocesses the tests start (they inherit
# JAX_COMPILATION_CACHE_DIR): identical programs compile once per CI run, which is most of the suite's time.
import os as _os
import tempfile as _tempfile

_CACHE = _os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", _os.path.join(_tempfile.gettempdir(), "mcdesign-jax-cache"))
_os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.3")
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.3)
from mcdesign.monospinner.analysis import design
from mcdesign.config import load_yaml, validate_config
from mcdesign.monospinner.controllability import structured_tests
from mcdesign.monospinner.dynamics import ModelOptions
from mcdesign.monospinner.hover import equilibrium, solve_hover
from mcdesign.monospinner.linear import LqrWeights, linearize
from mcdesign.monospinner.analyze import Setup
from mcdesign.monospinner.schema import MonospinnerConfig
from mcdesign.monospinner.vehicle import VehicleParams, vehicle_from_dict

REPO = Path(__file__).resolve().parents[1]
PAPER_CONFIG = REPO / "configs" / "monospinner_paper.yaml"
DATA_FILE = Path(mcdesign.__file__).resolve().parent / "data" / "monospinner.yaml"


def monospinner_config(cfg: dict) -> MonospinnerConfig:
    """The typed config of a Monospinner config mapping (a :class:`mcdesign.config.ConfigError` if invalid)."""
    return validate_config(MonospinnerConfig, cfg)


def load_setup(cfg: dict) -> Setup:
    """The resolved :class:`Setup` of a Monospinner config mapping."""
    return Setup.of(monospinner_config(cfg))

# One jitted design function for the whole session (the CLI jits the same function with the same static
# argument, so its compilation is shared with the in-process CLI tests).
jit_design = jax.jit(design, static_argnums=(2,))
# The LQR costs of Section 4 (as the multicopter designs take them) and as the config layer hands them to the
# Monospinner's ``design`` (same pytree -> no recompilation).
PAPER_COSTS = {"position": 1.0, "roll_pitch": 10.0, "input": 1.0, "others": 0.0}
PAPER_LQR = LqrWeights(**PAPER_COSTS)


@jax.jit
def _hover_chain_axis(p):
    opts = ModelOptions(drag="axis")
    h = solve_hover(p, opts)
    eq = equilibrium(p, h)
    lin = linearize(p, eq, opts)
    return h, eq, lin, structured_tests(lin.A_S_C, lin.B_S_C, eq.v_C[1], eq.n_P_C[2], p.mass, eq.omega)


def hover_chain(p: VehicleParams, drag: str = "norm"):
    """(HoverSolution, Equilibrium, LinearModel, structured tests) of one vehicle.

    The drag (7) case reuses the session's compiled :data:`jit_design` (same shapes as the paper vehicle);
    the per-axis drag (41) has its own jitted chain.
    """
    if drag == "axis":
        return _hover_chain_axis(p)
    d = jit_design(p, PAPER_LQR, ModelOptions())
    return d.hover, d.eq, d.lin, d.structured


def make_vehicle(*, inertia, r_P, drag, mass=0.208, n_P=(0.0, 0.0, 1.0), kappa=0.016471, kappa_f=6e-6,
                 I_P=0.0, tau_mot=0.075, max_thrust=10.0, g=9.81) -> VehicleParams:
    """A float64 VehicleParams from plain numbers (``inertia`` a 3x3 matrix or a diagonal)."""
    inertia = np.asarray(inertia, float)
    if inertia.ndim == 1:
        inertia = np.diag(inertia)
    a = lambda x: jnp.asarray(np.asarray(x, float), jnp.float64)  # noqa: E731
    return VehicleParams(mass=a(mass), inertia_B=a(inertia), r_P_B=a(r_P), n_P_B=a(n_P), thrust_coefficient=a(kappa_f),
                         torque_to_thrust=a(kappa), drag_B=a(drag), propeller_inertia=a(I_P),
                         motor_time_constant=a(tau_mot), max_thrust=a(max_thrust), gravity=a(g))


@pytest.fixture(scope="session")
def data() -> dict:
    """``mcdesign/data/monospinner.yaml`` (read with the package's YAML loader: ``6e-06`` is a float)."""
    return load_yaml(DATA_FILE)


@pytest.fixture(scope="session")
def published(data) -> dict:
    return data["published"]


@pytest.fixture(scope="session")
def paper_cfg() -> dict:
    return load_yaml(PAPER_CONFIG)


@pytest.fixture(scope="session")
def paper_params(paper_cfg) -> VehicleParams:
    """The vehicle of ``configs/monospinner_paper.yaml``, through the config layer."""
    return load_setup(paper_cfg).params()


@pytest.fixture(scope="session")
def paper_vehicle_from_data(data) -> VehicleParams:
    """The ``paper_vehicle`` block of the data file, keys verbatim."""
    keys = ("mass", "inertia_B", "propeller_position_B", "thrust_direction_B", "thrust_coefficient",
            "torque_to_thrust", "drag_coefficients_B", "propeller_inertia", "motor_time_constant", "max_thrust",
            "gravity")
    return vehicle_from_dict({k: data["paper_vehicle"][k] for k in keys})


@pytest.fixture(scope="session")
def paper_design(paper_params, paper_cfg):
    assert load_setup(paper_cfg).control.lqr_costs.weights() == PAPER_LQR
    return jit_design(paper_params, PAPER_LQR, ModelOptions())


@pytest.fixture(scope="session")
def paper_loop(paper_cfg):
    """``(setup, design, plant params, controller params)`` of the paper vehicle's nominal closed loop."""
    from mcdesign.monospinner.loop import nominal_closed_loop

    s = load_setup(paper_cfg)
    d = jit_design(s.params(), s.control.lqr_costs.weights(), s.opts)
    pp, cp, ok = nominal_closed_loop(d, s.noise, s.control.params())
    assert bool(ok)
    return s, d, pp, cp


@pytest.fixture(scope="session")
def paper_json() -> dict:
    """``mcdesign analyze configs/monospinner_paper.yaml --json`` (the shipped config verbatim, through
    ``mcdesign.cli.main`` in-process, stdout captured): one JSON object on one line."""
    from mcdesign.cli import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["analyze", str(PAPER_CONFIG), "--json"])
    assert rc == 0
    lines = [ln for ln in buf.getvalue().splitlines() if ln.strip()]
    assert len(lines) == 1, "--json must print exactly one JSON object"
    return json.loads(lines[0])


def run_cli(argv) -> tuple[int, str, str]:
    """``mcdesign ARGV`` through ``mcdesign.cli.main`` in-process (compiled programs shared with the tests):
    ``(exit code, stdout, stderr)``."""
    from mcdesign.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main([str(a) for a in argv])
    return rc, out.getvalue(), err.getvalue()


def parse_montecarlo(block: dict, field: str = "montecarlo"):
    """The typed ``montecarlo:`` block of a mapping (what :func:`mcdesign.monospinner.loop.build` takes)."""
    from mcdesign.monospinner.schema import MonteCarloConfig

    return validate_config(MonteCarloConfig, block, field)


def run_sweep(cfg: dict, out=None, **kw):
    """The Monospinner grid study of a config mapping through the shared driver."""
    from mcdesign.monospinner.study import MonospinnerStudy
    from mcdesign.sweeps import run_sweep as drive

    kw.setdefault("progress", False)
    return drive(MonospinnerStudy(monospinner_config(cfg)), out, **kw)


def cf_check(path) -> tuple[list[str], dict]:
    """The CF-1.10 check of the IOOS ``compliance-checker`` (an external tool) on the netCDF file ``path``:
    ``(errors, exceptions)``, the messages of its high-priority (error) results and the checks that raised."""
    import warnings

    from compliance_checker.runner import CheckSuite

    suite = CheckSuite()
    with warnings.catch_warnings():  # loading every checker announces the deprecated IOOS SOS ones
        warnings.simplefilter("ignore", DeprecationWarning)
        suite.load_all_available_checkers()
    groups, exceptions = suite.run_all(suite.load_dataset(str(path)), ["cf:1.10"], skip_checks=[])["cf:1.10"]
    report = suite.build_structure("cf:1.10", groups, str(path))
    return [f"{r.name}: {m}" for r in report["high_priorities"] for m in r.msgs], exceptions
