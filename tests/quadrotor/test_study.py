"""The Fritsch study through the engine: the paper's central claim (tracking error = set-point error), almost
global convergence over 500+ random starts with the energy law and the bound (12), the undesired equilibrium
against its linearization, the config schema, simulate, and the sweep through the shared driver (resumable,
and regressed against the numbers of the code before the package move)."""

import copy
import functools
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml

import mcdesign  # noqa: F401  (float64)
from mcdesign.config import ConfigError, validate_config
from mcdesign.engine import rollout
from mcdesign.quadrotor import MODEL, controller as td, scenarios as q, simulate as qsim
from mcdesign.quadrotor.plant import QuadrotorParams
from mcdesign.quadrotor.schema import InitialError, QuadrotorConfig
from mcdesign.results import read_dataset
from mcdesign.rotations import uniform_rotation
from mcdesign.sweeps import run_sweep
from tests.conftest import RUNTIME_BOUND, cf_check

HERE = Path(__file__).resolve().parent
CONFIGS = HERE.parents[1] / "configs"
PREMOVE_TINY_SWEEP = HERE / "data" / "premove_tiny_sweep.nc"


def _simulate_config():
    cfg = yaml.safe_load((CONFIGS / "quadrotor_simulate.yaml").read_text())
    cfg["simulation"]["horizon"] = 3.0
    cfg["montecarlo"].update(vehicles=8, horizon=1.0)
    return validate_config(QuadrotorConfig, cfg)


@pytest.fixture(scope="module")
def setup():
    return _simulate_config()


@pytest.fixture(scope="module")
def fixed_runs(setup):
    """The batches simulate() runs (same objects and shapes, so simulate reuses the compiled rollouts):
    per reference its scenario start and the common error-identity start; for the set point also the
    undesired equilibrium exactly and 1e-6 rad away."""
    pp, cp = setup.parameters.plant_params(), setup.parameters.gains()
    out = {}
    for name in ("setpoint", "cone", "lissajous"):
        scen = getattr(setup.scenarios, name)
        loop = q.build_loop(setup, scen.reference.build())
        sc = q.build_scenario(setup, loop, record_every=1)
        errors = [scen, setup.scenarios.error_identity]
        if name == "setpoint":
            errors += [InitialError(phi0_deg=180.0, azimuth_deg=0.0),
                       InitialError(phi0_deg=180.0 - math.degrees(1e-6), azimuth_deg=0.0)]
        out[name] = qsim.run_fixed(loop, sc, pp, cp, q.error_starts(loop, errors))
    return out


@pytest.mark.slow
def test_tracking_error_dynamics_equal_the_set_point_ones(setup, fixed_runs):
    """Same initial error (z_dB, Omega, omega~), a fixed and two moving references: the error trajectories
    agree to integration accuracy, although the vehicle's motion is entirely different."""
    base = fixed_runs["setpoint"][0].trajectory
    for name in ("cone", "lissajous"):
        tr = fixed_runs[name][0].trajectory
        for key in ("zdB", "wt", "Omega", "phi", "tau_tilde"):
            diff = np.abs(tr[key][1] - base[key][1]).max()
            assert diff < 1e-6, (name, key, diff)
        assert np.abs(tr["z_I"][1] - base["z_I"][1]).max() > 0.3  # the references really differ
        assert np.abs(tr["tau"][1] - base["tau"][1]).max() > 1e-2  # ... and so do the applied torques
    assert base["phi"][1][0] > math.radians(100) and base["phi"][1][-1] < math.radians(1e-3)


@pytest.mark.slow
def test_undesired_equilibrium_stays_exactly_and_a_1e6_offset_leaves_at_the_linear_rate(setup, fixed_runs):
    res, _ = fixed_runs["setpoint"]
    phi_exact, phi_off = res.trajectory["phi"][2], res.trajectory["phi"][3]
    assert np.all(phi_exact == math.pi)
    assert phi_off[0] == pytest.approx(math.pi - 1e-6, abs=1e-12)
    assert phi_off[-1] < math.radians(1.0)
    # near w_u the tilt obeys J1 x'' + delta x' - c' x = 0, c' = c_phi sin(phi_l)/sin(phi_u): from (x0, 0) the
    # growing mode has amplitude -lam_- / (lam_+ - lam_-) x0
    p = setup.parameters.gains()
    J1, d = setup.parameters.inertia[0], float(p.delta_phi)
    c_u = float(p.c_phi * jnp.sin(p.phi_l) / jnp.sin(p.phi_u))
    lp, lm = ((-d + s * math.sqrt(d * d + 4 * J1 * c_u)) / (2 * J1) for s in (1, -1))
    t_pred = math.log(0.1 / (1e-6 * -lm / (lp - lm))) / lp
    t_leave = np.argmax(phi_off < math.pi - 0.1) * setup.simulation.dt
    assert t_leave == pytest.approx(t_pred, rel=0.02)


def test_500_random_starts_converge_with_V_non_increasing_and_the_bound_12(setup):
    """Attitudes uniform on SO(3), error rates up to 3 rad/s, tau_hat_z ~ U(-b, b), plus 4 starts exactly on the
    undesired equilibrium: every other trajectory reaches phi < 1 deg, |tau~| respects (12) at every step and V
    never increases by more than integration error."""
    cp, b = setup.parameters.gains(), setup.parameters.disturbance_bound_b
    n, n_u = 500, 4
    loop = q.build_loop(setup, td.SetPoint())
    sc = q.TrackingScenario(loop, dt=0.002, n_steps=1500, substeps=1, record_every=1, record_kind="energy")
    k1, k2, k3, k4 = jax.random.split(jax.random.PRNGKey(2024), 4)
    R0 = jax.vmap(uniform_rotation)(jax.random.split(k1, n))
    d = jax.random.normal(k2, (n, 3))
    wt0 = 3.0 * jax.random.uniform(k3, (n, 1)) ** (1 / 3) * d / jnp.linalg.norm(d, axis=1, keepdims=True)
    tz = jax.random.uniform(k4, (n,), minval=-b, maxval=b)
    ref0 = loop.reference(jnp.zeros(()))
    xu = [q.error_attitude(InitialError(phi0_deg=180.0, azimuth_deg=0.0, yaw_deg=y), ref0)
          for y in (0.0, 40.0, 130.0, 250.0)]
    R0 = jnp.concatenate([R0, jnp.stack(xu)])
    wt0 = jnp.concatenate([wt0, jnp.zeros((n_u, 3))])
    tz = jnp.concatenate([tz, jnp.zeros(n_u)])
    J = jnp.diag(jnp.asarray(setup.parameters.inertia))
    ep, ec = loop.engine()

    @functools.partial(jax.jit, compiler_options=RUNTIME_BOUND)
    def run(R0, wt0, tz):
        def one(R, w, t):
            pp = QuadrotorParams(J=J, tau_dist=jnp.array([0.0, 0.0, 1.0]) * t)
            epp, ecp = loop.params(pp, cp)
            return rollout(ep, ec, sc, epp, ecp, jax.random.PRNGKey(0), x0=loop.initial_state(R, w), record=True)

        return jax.vmap(one)(R0, wt0, tz)

    res = jax.tree.map(np.asarray, run(R0, wt0, tz))
    phi, V = res.trajectory["phi"], res.trajectory["V"]
    on_wu = np.arange(n + n_u) >= n
    assert phi[~on_wu, 0].max() > math.radians(170)  # the draw includes near-inverted starts
    assert np.all(res.final_stats["phi"][~on_wu] < math.radians(1.0))
    assert np.all(phi[on_wu] == math.pi)
    assert np.array_equal(res.failed, on_wu)
    assert res.trajectory["tt_xy"].max() <= float(cp.tau_xy) * (1 + 1e-12)
    assert res.trajectory["tt_z"].max() <= float(cp.tau_z) * (1 + 1e-12)
    assert res.trajectory["tt_xy"].max() > 0.99 * float(cp.tau_xy)  # the bound is reached, and respected
    assert res.step_stats["excess_xy"].max() < 1e-12 and res.step_stats["excess_z"].max() < 1e-12
    rise = np.diff(V, axis=1).max(axis=1) / V[:, 0]
    assert rise.max() < 1e-9
    assert np.all(V[~on_wu, -1] < 1e-3 * V[~on_wu, 0])


def test_configs_validate_and_bad_fields_are_named():
    shipped = [yaml.safe_load(p.read_text()) for p in sorted(CONFIGS.glob("*.yaml"))]
    quadrotor = [c for c in shipped if c.get("model") == "quadrotor_fritsch"]
    assert len(quadrotor) >= 3  # sweep, full sweep, simulate
    for cfg in quadrotor:
        validate_config(QuadrotorConfig, cfg)
    base = yaml.safe_load((CONFIGS / "quadrotor_sweep.yaml").read_text())
    cases = [
        (lambda c: c.update(bogus=1), "bogus"),
        (lambda c: c.setdefault("parameters", {}).update(c_phi=4.0), "parameters.c_phi"),
        (lambda c: c.setdefault("parameters", {}).update(r_phi=1.5), "parameters.r_phi"),
        (lambda c: c.setdefault("parameters", {}).update(c_Omega=0.2), "parameters.c_Omega"),
        (lambda c: c.setdefault("parameters", {}).update(inertia=[1, 2]), "parameters.inertia"),
        (lambda c: c["simulation"].update(loop="euler"), "simulation.loop"),
        (lambda c: c["sweep"]["x"].update(values=[1.0, 3.9]), "sweep.x.values"),
        (lambda c: c["sweep"]["y"].update(param="warp"), "sweep.y.param"),
        (lambda c: c["sweep"].update(disturbance_z=0.05), "sweep.disturbance_z"),
        (lambda c: c.update(model="monospinner"), "model"),
        # range checks of the typed schema
        (lambda c: c.setdefault("parameters", {}).update(inertia=[0.0075, 0.008, 0.013]), "parameters.inertia"),
        (lambda c: c.setdefault("parameters", {}).update(inertia=[0.0075, 0.0075, 0.016]), "parameters.inertia"),
        (lambda c: c.setdefault("parameters", {}).update(torque_bounds={"xy": -1.0}), "parameters.torque_bounds.xy"),
        (lambda c: c.setdefault("parameters", {}).update(k=float("nan")), "parameters.k"),
        (lambda c: c["simulation"].update(dt="0.002"), "simulation.dt"),
        (lambda c: c["simulation"].update(horizon=0.004), "simulation.horizon"),
        (lambda c: c["sweep"].update(horizon=0.004), "sweep.horizon"),
        (lambda c: c["sweep"]["y"].update(param="c_phi"), "sweep.y.param"),
        (lambda c: c["sweep"]["y"].update(values=[0.04, 0.04]), "sweep.y.values"),
        (lambda c: c["sweep"].update(percentiles=[50, 101]), "sweep.percentiles[1]"),
        (lambda c: c["sweep"].update(percentiles=[90, 90]), "sweep.percentiles"),
        (lambda c: c["sweep"].update(record_cell=[1.0, 0.05]), "sweep.record_cell"),
        (lambda c: c["sweep"].update(out_name="a/b"), "sweep.out_name"),
        (lambda c: c["sweep"].update(reference={"type": "spiral"}), "sweep.reference.type"),
        (lambda c: c["sweep"].update(reference={"type": "cone", "half_angle_deg": 200}),
         "sweep.reference.half_angle_deg"),
        (lambda c: c.update(scenarios={"cone": {"wt0": [0, 1]}}), "scenarios.cone.wt0"),
        (lambda c: c.update(montecarlo={"vehicles": 0}), "montecarlo.vehicles"),
        # keys named otherwise (docs/results.md): one clear line naming the key to use
        (lambda c: c.update(montecarlo={"n": 8}), "montecarlo.n"),
        (lambda c: c["sweep"].update(n_vehicles=8), "sweep.n_vehicles"),
        (lambda c: c.update(seed=1), "seed"),
        (lambda c: c.update(montecarlo={"disturbance_z": 0.041}), "montecarlo.disturbance_z"),
    ]
    for mutate, field in cases:
        cfg = copy.deepcopy(base)
        mutate(cfg)
        with pytest.raises(ConfigError) as e:
            validate_config(QuadrotorConfig, cfg)
        assert e.value.field == field, (field, str(e.value))
    # inherited defaults are resolved: the yaw disturbance bound b and the simulation horizon
    c = validate_config(QuadrotorConfig, {"model": "quadrotor_fritsch", "simulation": {"horizon": 2.5}})
    assert c.montecarlo.disturbance_z == c.parameters.disturbance_bound_b and c.montecarlo.horizon == 2.5
    assert c.sweep is None
    with pytest.raises(ConfigError) as e:
        MODEL.study(c)
    assert e.value.field == "sweep"
    assert validate_config(QuadrotorConfig, c.to_dict()) == c


def _tiny_sweep_config():
    cfg = yaml.safe_load((CONFIGS / "quadrotor_sweep.yaml").read_text())
    cfg["sweep"].update(x={"param": "c_phi", "values": [2.4, 3.8]}, y={"param": "delta_phi", "values": [0.04, 0.32]},
                        vehicles=4, chunk_cells=2, horizon=1.0)
    return validate_config(QuadrotorConfig, cfg)


@pytest.fixture(scope="module")
def tiny_sweep(tmp_path_factory):
    """The tiny sweep through the shared driver, with two recorded closed loops: (config, dataset, folder)."""
    cfg = _tiny_sweep_config()
    out = tmp_path_factory.mktemp("quad_sweep")
    ds = run_sweep(MODEL.study(cfg), out, record=2, progress=False)
    return cfg, ds, out


@pytest.mark.slow
def test_sweep_writes_the_grid_and_resume_gives_identical_results(tiny_sweep):
    cfg, ds0, out = tiny_sweep
    ds = read_dataset(out / "results.nc")
    assert ds["failed"].shape == (2, 2, 4)
    assert ds["failed"].dims == ("c_phi", "delta_phi", "vehicle")
    assert ds.attrs["model"] == "quadrotor_fritsch" and ds.attrs["seed"] == cfg.sweep.seed
    for name in ds.data_vars:
        assert ds[name].attrs["units"] and ds[name].attrs["long_name"], name
        np.testing.assert_array_equal(ds[name].values, ds0[name].values)
    tol = math.radians(cfg.simulation.tol_deg)
    np.testing.assert_array_equal(ds["failed"].values, ds["final_phi"].values >= tol)
    np.testing.assert_array_equal(ds["failures"].values, ds["failed"].values.sum(-1))
    np.testing.assert_allclose(ds["failure_fraction"].values, ds["failed"].values.mean(-1))
    ff = ds["failure_fraction"].values  # weak damping (settles in ~1.4 s) fails a 1 s horizon, the paper's
    assert ff[:, 0].min() > ff[:, 1].max()  # delta_phi (p90 ~0.45 s in the full sweep) does not
    assert float(ds["excess_tau_tilde_xy"].max()) < 1e-12
    assert (out / "quadrotor_sweep.png").exists() and (out / "quadrotor_sweep.svg").exists()
    errors, crashed = cf_check(out / "results.nc")  # compliance-checker --test=cf:1.10
    assert errors == [] and not crashed, (errors, list(crashed))
    # resume: one chunk kept (must be reused as is), one lost (must be recomputed identically)
    ckpts = sorted((out / "checkpoints").glob("montecarlo_*.npz"))
    assert len(ckpts) == 2  # 4 cells in chunks of 2
    kept, lost = ckpts
    stamp = kept.stat().st_mtime_ns
    lost.unlink()
    (out / "results.nc").unlink()
    run_sweep(MODEL.study(cfg), out, progress=False)
    ds2 = read_dataset(out / "results.nc")
    assert kept.stat().st_mtime_ns == stamp and lost.exists()
    for name in ds.data_vars:
        np.testing.assert_array_equal(ds[name].values, ds2[name].values)
    # `mcdesign plot DIR` redraws this study's figures from its results
    (out / "quadrotor_sweep.png").unlink()
    from mcdesign.cli import main

    assert main(["plot", str(out)]) == 0 and (out / "quadrotor_sweep.png").exists()


@pytest.mark.slow
def test_sweep_matches_the_numbers_stored_before_the_package_move(tiny_sweep):
    """Regression test against numbers stored from the code before the package move (the old study module's
    own sweep driver, same tiny config): the shared driver, typed config and shared metrics must give the same
    vehicles (same keys per global cell index) and the same results."""
    _, ds, _ = tiny_sweep
    old = read_dataset(PREMOVE_TINY_SWEEP)
    assert old["failed"].dims == ds["failed"].dims
    for name in ("c_phi", "delta_phi", "vehicle", "percentile"):
        np.testing.assert_array_equal(old[name].values, ds[name].values)
    np.testing.assert_array_equal(old["failed"].values, ds["failed"].values)
    for name in ("final_phi", "settle_time"):
        np.testing.assert_allclose(ds[name].values, old[name].values, rtol=1e-9, atol=0)


@pytest.mark.slow
def test_recorded_trajectories_are_the_sweep_vehicles_of_the_first_cell(tiny_sweep):
    cfg, ds, out = tiny_sweep
    tr = dict(np.load(out / "trajectories.npz"))
    assert int(tr["cell"]) == 0 and tr["phi"].shape == (2, tr["t"].size)
    np.testing.assert_allclose(tr["t"][1] - tr["t"][0], cfg.simulation.dt * cfg.simulation.record_every)
    first = ds.isel(c_phi=0, delta_phi=0, vehicle=slice(0, 2))
    np.testing.assert_array_equal(tr["failed"], first["failed"].values)
    np.testing.assert_allclose(tr["final_phi"], first["final_phi"].values, rtol=1e-12)


@pytest.mark.slow
def test_simulate_writes_plots_and_a_summary_consistent_with_the_runs(setup, fixed_runs, tmp_path):
    summary = qsim.simulate(setup, tmp_path)
    for name in ("setpoint", "tracking", "error_identity", "montecarlo"):
        assert (tmp_path / f"quadrotor_{name}.png").stat().st_size > 10_000
        assert (tmp_path / f"quadrotor_{name}.svg").exists()
    assert json.loads((tmp_path / "quadrotor_summary.json").read_text()) == json.loads(json.dumps(summary))
    base = fixed_runs["setpoint"][0].trajectory
    diff = max(np.abs(fixed_runs["cone"][0].trajectory[k][1] - base[k][1]).max() for k in ("zdB", "wt", "Omega"))
    assert summary["error_identity"]["max_abs_difference"]["cone"] == pytest.approx(diff, rel=1e-12)
    assert summary["undesired_equilibrium"]["exact"]["final_phi_deg"] == 180.0
    assert summary["montecarlo"]["failures"] == 0
    assert summary["linearization"]["n_unstable_undesired"] == 2
    sp = summary["setpoint"]
    assert sp["settle_time"] >= sp["time_optimal_bound"]  # no |tau| <= tau_xy law beats bang-bang
    assert MODEL.simulate(setup, None) == summary  # without a folder: the same numbers, nothing written
