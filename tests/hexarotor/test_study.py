"""Section 7 claims on the simulated closed loop (checked with scipy rotations and numpy hover solutions),
config validation, simulate, the tilt sweep through the shared driver (resume, recorded trajectories), the
figures' content, and a regression test against the numbers of the code before the package move."""

import math
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

import mcdesign  # noqa: F401
from mcdesign.config import ConfigError, validate_config
from mcdesign.hexarotor import MODEL, HexarotorConfig, plots as hplots, scenarios as hs, simulate as hx
from mcdesign.hexarotor.schema import geometry, tilted_direction, vehicle_analysis
from mcdesign.results import read_dataset
from mcdesign.sweeps import run_sweep
from tests.conftest import cf_check

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
DATA = Path(__file__).resolve().parent / "data"
TOP_LEVEL_HZ = 1023 * 0.12  # the highest of the 10-bit levels of 0.12 Hz


def load(name):
    return yaml.safe_load((CONFIGS / name).read_text())


def typed(data) -> HexarotorConfig:
    return validate_config(HexarotorConfig, data)


@pytest.fixture(scope="module")
def cfg():
    return typed(load("hexarotor_simulate.yaml"))


@pytest.fixture(scope="module")
def runs(cfg):
    return {r: (hx.run_three_phase(cfg, r), hx.run_fig5(cfg, r)) for r in (False, True)}


def _rot(q):  # our quaternions are [eta, eps]; scipy wants [x, y, z, w]
    q = np.asarray(q)
    return Rotation.from_quat(np.concatenate([q[..., 1:], q[..., :1]], axis=-1))


def _hover_rates(cfg, d):
    """Independent static-hover solution: [F; M] u = [m g d; 0] with F, M rebuilt from the rotor list."""
    v = cfg.vehicle
    pos, axes = geometry(v)
    sig = np.asarray(v.spin_sign, float)
    F = v.thrust_coefficient * axes.T
    M = (v.thrust_coefficient * np.cross(pos, axes) - (sig * v.drag_coefficient)[:, None] * axes).T
    u = np.linalg.solve(np.vstack([F, M]), np.r_[v.mass * v.gravity * np.asarray(d), 0, 0, 0])
    return np.sqrt(u) / (2 * np.pi)


@pytest.mark.slow
@pytest.mark.parametrize("realistic", [False, True])
def test_three_phase_claims(cfg, runs, realistic):
    tr = runs[realistic][0]
    t, p = tr["t"], tr["p"]
    mg = cfg.vehicle.mass * cfg.vehicle.gravity
    tp = cfg.simulation.three_phase
    p1, p2 = map(np.asarray, tp.reference_positions)
    e1 = np.linalg.norm(p - p1, axis=1)
    e2 = np.linalg.norm(p - p2, axis=1)
    # phase 1: reaches the reference in about 5 s (within 5 cm from 5 s on, not yet at 2 s); f -> m g
    assert e1[(t >= 5) & (t < 10)].max() < 0.05 and e1[np.searchsorted(t, 2.0)] > 0.1
    assert abs(tr["f"][t < 10][-1] - mg) < 2e-3 * mg
    # phase 2: roll settles at pi/18 (within 1 deg from t = 13 s) and the position error within about 5 s
    roll = _rot(tr["q"]).as_euler("ZYX")[:, 2]
    target = math.radians(tp.tilt_roll_deg)
    m2 = (t >= 13) & (t < 20)
    assert np.abs(roll[m2] - target).max() < math.radians(1.0)
    assert e2[(t >= 15) & (t < 20)].max() < 0.05 and e2[np.searchsorted(t, 11.0)] > 0.3
    # phase 3: converges to the reference orientation (angle of q_r^-1 q) without changing the rotor inputs
    qr = Rotation.from_euler("ZYX", np.radians(tp.reference_orientation_rpy_deg)[::-1])
    err = (qr.inv() * _rot(tr["q"])).magnitude()
    assert err[np.searchsorted(t, 20.5)] > math.radians(20) and err[t >= 29].max() < math.radians(1.0)
    assert e2[t >= 20].max() < 0.05
    rates = np.sqrt(np.maximum(tr["u"], 0)) / (2 * np.pi)
    end2, end3 = rates[(t >= 18) & (t < 20)].mean(0), rates[t >= 28].mean(0)
    assert np.abs(end3 - end2).max() < 0.3
    # ... and those steady inputs are the static-hover rates of the tilted zero-moment direction
    np.testing.assert_allclose(end3, _hover_rates(cfg, tilted_direction(tp.tilt_roll_deg)), atol=0.3)
    np.testing.assert_allclose(rates[(t >= 8) & (t < 10)].mean(0), _hover_rates(cfg, [0, 0, 1]), atol=0.3)
    assert not tr["failed"]


@pytest.mark.slow
@pytest.mark.parametrize("realistic", [False, True])
def test_fig5_all_nine_converge_within_10s(cfg, runs, realistic):
    tr = runs[realistic][1]
    d = np.asarray(tr["d"])
    assert len(tr["cases_deg"]) == 9
    for i in range(9):
        t = tr["t"][i]
        late = t >= 10.0
        e = np.linalg.norm(tr["p"][i] - tr["p_r"], axis=1)
        tilt = np.arccos(np.clip(_rot(tr["q"][i]).apply(d)[:, 2], -1, 1))
        track = (_rot(tr["q_d"][i]).inv() * _rot(tr["q"][i])).magnitude()
        assert e[late].max() < 0.05 and tilt[late].max() < math.radians(2) and track[late].max() < math.radians(2)
        assert e.max() > 0.5 or tr["cases_deg"][i] == (0.0, 0.0)  # large transients (Fig. 5)
    assert not np.any(tr["failed"])


def test_mass_mismatch_gives_the_predicted_steady_offset(cfg):
    """Equilibrium of (22)-(27) with a true mass m' != m: e_p = -(k_pd/m + k_D) (m' - m) g / (k_D k_pp) e3."""
    plant, ctrl = hs.loop_objects(cfg, False)
    sc = hs.fig5_scenario(cfg)
    pos, axes, _, _, an = vehicle_analysis(cfg.vehicle, d_star=np.asarray(sc.phases[0][2]))
    pp = hs.vehicle_plant_params(cfg, pos, axes, False)
    cp = hs.vehicle_controller_params(cfg, an, 1.0)
    m, g = cfg.vehicle.mass, cfg.vehicle.gravity
    gn = cfg.controller.gains
    dm = 0.05 * m
    pp = pp._replace(m=jnp.asarray(m + dm))
    q_hover = jnp.asarray(Rotation.from_euler("x", math.atan2(sc.phases[0][2][1], sc.phases[0][2][2]))
                          .as_quat()[[3, 0, 1, 2]])
    x0 = hs.initial_states(plant, [sc.phases[0][1]], q_hover[None])
    res = hx.rollout_batch(plant, ctrl, sc, pp, cp, x0, jax.random.split(jax.random.PRNGKey(0), 1), record=True)
    e_end = np.asarray(res.trajectory["p"])[0, -1] - np.asarray(sc.phases[0][1])
    predicted = -(gn.k_pd / m + gn.k_Delta) * dm * g / (gn.k_Delta * gn.k_pp)
    np.testing.assert_allclose(e_end, [0, 0, predicted], atol=2e-3)
    assert abs(predicted) > 0.2  # 5 % of mass costs more than 20 cm: the loop has no integral action on e_p


def test_validate_accepts_the_configs():
    for name in ("hexarotor_simulate.yaml", "hexarotor_tilt.yaml", "hexarotor_tilt_small.yaml"):
        c = typed(load(name))
        assert typed(c.to_dict()) == c  # the resolved config validates to itself
    assert c.effects.rate_max_hz == pytest.approx(TOP_LEVEL_HZ) and c.effects.quantization_bits == 10


@pytest.mark.parametrize("patch, field", [
    ({"model": "monospinner"}, "model"),
    ({"vehicel": {}}, "vehicel"),
    ({"controller": {"gains": {"k_pp": -1}}}, "controller.gains.k_pp"),
    ({"controller": {"omega_dd": "approx"}}, "controller.omega_dd"),
    ({"vehicle": {"alpha_deg": [30, -30]}}, "vehicle.alpha_deg"),
    # parallel axes and co-rotating propellers: no yaw authority, Assumption 1 fails
    ({"vehicle": {"spin_sign": [1, 1, 1, 1, 1, 1], "alpha_deg": 0, "beta_deg": 0}}, "vehicle"),
    ({"vehicle": {"alpha_deg": 0, "beta_deg": 0}}, "simulation.three_phase.tilt_roll_deg"),
    ({"effects": {"position_attitude_rate_hz": 300}}, "effects.position_attitude_rate_hz"),
    ({"sweep": {"steady_window_s": [5, 50]}}, "sweep.steady_window_s"),
    ({"sweep": {"vehicles": 0}}, "sweep.vehicles"),
    ({"sweep": {"n_vehicles": 3}}, "sweep.n_vehicles"),  # named sweep.vehicles (docs/results.md)
    # upper limits: relative spreads below 1/3 (a 3-sigma draw keeps the mass positive), sane sizes
    ({"sweep": {"perturbation": {"mass_rel": 3.0}}}, "sweep.perturbation.mass_rel"),
    ({"sweep": {"perturbation": {"c_tau_rel": 0.5}}}, "sweep.perturbation.c_tau_rel"),
    ({"sweep": {"vehicles": 10**9}}, "sweep.vehicles"),
    ({"sweep": {"duration_s": 1e5, "steady_window_s": [0, 1]}}, "sweep.duration_s"),
    ({"simulation": {"fig5": {"duration_s": 1e5}}}, "simulation.fig5.duration_s"),
    ({"effects": {"rotor_rate_noise_rel": 2.0}}, "effects.rotor_rate_noise_rel"),
    ({"effects": {"delay_s": 5.0}}, "effects.delay_s"),
    ({"vehicle": {"mass": True}}, "vehicle.mass"),
    ({"vehicle": {"spin_sign": [1, 2, 1, -1, 1, -1]}}, "vehicle.spin_sign[1]"),
])
def test_validate_names_the_bad_field(patch, field):
    cfg = {"model": "hexarotor_michieletto", **patch}
    with pytest.raises(ConfigError) as e:
        typed(cfg)
    assert e.value.field == field


@pytest.mark.slow
def test_simulate_writes_plots_and_summary(cfg, runs, tmp_path):
    summary = MODEL.simulate(cfg, tmp_path)  # compiled rollouts are reused
    for name in ("three_phase_ideal", "three_phase_realistic", "fig5_ideal", "fig5_realistic"):
        for ext in ("png", "svg"):
            assert (tmp_path / f"hexarotor_{name}.{ext}").stat().st_size > 1000
    assert (tmp_path / "summary.json").exists()
    assert summary["fig5_realistic"]["all_converged"] and summary["fig5_realistic"]["max_settle_s"] < 10
    assert summary["analysis"]["rates_within_60_110_hz_phase2"] is False
    m = hx.three_phase_metrics(runs[True][0], 0.05, math.radians(2))
    assert summary["three_phase_realistic"]["phase1_position_settle_s"] == pytest.approx(
        m["phase1_position_settle_s"])


def _same_runs(monkeypatch, runs):
    monkeypatch.setattr(hx, "run_three_phase", lambda cfg, realistic: runs[realistic][0])
    monkeypatch.setattr(hx, "run_fig5", lambda cfg, realistic: runs[realistic][1])


@pytest.mark.slow
def test_simulate_without_out_writes_nothing(cfg, runs, tmp_path, monkeypatch):
    _same_runs(monkeypatch, runs)
    monkeypatch.chdir(tmp_path)
    summary = MODEL.simulate(cfg, None)
    assert list(tmp_path.iterdir()) == [] and summary["plots"] == []
    assert {"analysis", "three_phase_ideal", "three_phase_realistic", "fig5_ideal", "fig5_realistic"} <= set(summary)
    # a level vehicle cannot lift off before the vertical thrust reaches m g (f(0) = m g / 2)
    for tag in ("ideal", "realistic"):
        tp = summary[f"three_phase_{tag}"]
        assert 0.1 < tp["phase1_thrust_reaches_mg_s"] < tp["phase1_takeoff_s"]


@pytest.fixture
def figures(monkeypatch):
    """The figures the plot functions draw, kept open instead of saved."""
    import matplotlib.pyplot as plt

    figs = []
    monkeypatch.setattr(hplots, "save_figure", lambda fig, stem, **kw: figs.append(fig) or [])
    yield figs
    for f in figs:
        plt.close(f)


@pytest.mark.slow
def test_realistic_rate_panels_show_the_applied_rates(runs, figures, tmp_path):
    """The rotor-rate panels draw the applied (clipped, quantized) rates: never above the top 10-bit level,
    although the commanded sqrt(u) of the Fig. 5 transients goes far beyond it."""
    tr3, tr5 = runs[True]
    assert np.sqrt(np.max(tr5["u"])) / (2 * np.pi) > 130.0
    for tr in (tr3, tr5):
        assert tr["rate_hz"].max() <= TOP_LEVEL_HZ + 1e-9 and tr["rate_hz"].min() >= 0.0
        levels = tr["rate_hz"] / 0.12
        np.testing.assert_allclose(levels, np.round(levels), atol=1e-6)
        np.testing.assert_allclose(tr["rate_limits_hz"], [0.0, TOP_LEVEL_HZ], atol=1e-9)
    hplots.plot_fig5(tr5, tmp_path / "fig5", "t")
    hplots.plot_three_phase(tr3, tmp_path / "three", "t")
    for fig, tr, row in ((figures[0], tr5, 3), (figures[1], tr3, 7)):
        n_t = tr["rate_hz"].shape[-2]
        solid = [ln for ln in fig.axes[row].get_lines() if ln.get_linestyle() == "-" and len(ln.get_xdata()) == n_t]
        assert len(solid) == tr["rate_hz"].shape[-1] * (len(tr["cases_deg"]) if "cases_deg" in tr else 1)
        assert max(np.max(ln.get_ydata()) for ln in solid) <= TOP_LEVEL_HZ + 1e-9


@pytest.mark.slow
def test_three_phase_rows_have_legends(runs, figures, tmp_path):
    hplots.plot_three_phase(runs[False][0], tmp_path / "three", "t")
    axs = figures[0].axes
    expected = {2: ["roll", "pitch", "yaw"], 3: ["x", "y", "z"], 4: ["x", "y", "z"], 5: ["x", "y", "z"]}
    for row, labels in expected.items():  # q_Delta, omega_Delta, e_p, e_v
        legend = axs[row].get_legend()
        assert legend is not None and [t.get_text() for t in legend.get_texts()] == labels
    assert all(ax.get_legend() is not None for ax in axs[:8])


@pytest.mark.slow
def test_sweep_small_and_resume_identical(tmp_path):
    conf = typed(load("hexarotor_tilt_small.yaml"))
    run_sweep(MODEL.study(conf), tmp_path, progress=False)
    path = tmp_path / "results.nc"
    ds = read_dataset(path)
    for f in ("hexarotor_tilt_heatmaps.png", "hexarotor_tilt_heatmaps.svg"):
        assert (tmp_path / f).exists()
    assert ds.attrs["model"] == "hexarotor_michieletto" and ds.attrs["seed"] == conf.sweep.seed
    assert "config_yaml" in ds.attrs and ds.attrs["elapsed_s"] > 0
    assert list(ds["failures"].dims) == ["alpha", "beta"] and list(ds["failed"].dims) == ["alpha", "beta",
                                                                                          "vehicle"]
    for name, v in ds.variables.items():
        assert v.attrs.get("units") and v.attrs.get("long_name"), name
    errors, crashed = cf_check(path)  # compliance-checker --test=cf:1.10
    assert errors == [] and not crashed, (errors, list(crashed))
    # parallel axes (alpha = beta = 0): the tilted hover direction is no zero-moment direction -> no vehicle flies,
    # the failures are missing and the reason is kept
    assert not bool(ds["assumption1"].sel(alpha=0, beta=0)) and np.isnan(float(ds["failures"].sel(alpha=0, beta=0)))
    assert np.isnan(float(ds["failure_fraction"].sel(alpha=0, beta=0)))
    assert ds["failures"].attrs["ancillary_variables"] == "assumption1" and "0.0,0.0" in ds.attrs["reasons"]
    ran = ds["assumption1"].values
    np.testing.assert_array_equal(ds["failures"].values[ran], ds["failed"].values[ran].sum(-1))
    np.testing.assert_allclose(ds["failure_fraction"].values[ran], ds["failed"].values[ran].mean(-1))
    # the paper's tilt: hover feasible, rotor rates inside the limits at steady state, nobody lost
    cell = ds.sel(alpha=30, beta=10)
    assert bool(cell["hover_feasible"]) and int(cell["failures"]) == 0
    assert 0 < float(cell["lowest_steady_rate_hz"]) < float(cell["worst_steady_rate_hz"]) < 122.88
    assert float(ds["worst_steady_rate_hz"].max()) <= TOP_LEVEL_HZ + 1e-9
    # resume: drop one Monte Carlo checkpoint and the results; the other must be reused, the result identical
    ck = sorted((tmp_path / "checkpoints").glob("montecarlo_*.npz"))
    assert len(ck) == 2
    kept_mtime = os.stat(ck[0]).st_mtime_ns
    ck[1].unlink()
    path.unlink()
    run_sweep(MODEL.study(conf), tmp_path, progress=False, record=1)
    assert os.stat(ck[0]).st_mtime_ns == kept_mtime and ck[1].exists()
    ds2 = read_dataset(path)
    assert set(ds2.data_vars) == set(ds.data_vars)
    for v in ds.data_vars:
        np.testing.assert_array_equal(ds[v].values, ds2[v].values)
    # `mcdesign plot DIR` redraws this study's figures from its results
    (tmp_path / "hexarotor_tilt_heatmaps.png").unlink()
    from mcdesign.cli import main

    assert main(["plot", str(tmp_path)]) == 0 and (tmp_path / "hexarotor_tilt_heatmaps.png").exists()
    # --record 1: the paper's cell, the same vehicle (same keys) as the sweep's vehicle 0
    tr = np.load(tmp_path / "trajectories.npz")
    assert float(tr["alpha_deg"]) == 30 and float(tr["beta_deg"]) == 10
    steps = round(conf.sweep.duration_s * conf.effects.control_rate_hz) // conf.simulation.record_every
    assert tr["p"].shape == (1, steps, 3) and tr["t"].shape == (steps,)
    assert bool(tr["failed"][0]) == bool(cell["failed"].values[0])
    assert np.linalg.norm(tr["p"][0, -1] - np.asarray(conf.sweep.reference_position)) < 1.0


def _compare(new, old, skip=None):
    """Every variable of ``old`` equal in ``new``: counts and flags exactly, floats to 1e-9 relative; ``skip`` maps
    a variable to the cells (boolean mask over its leading dims) not compared."""
    skip = skip or {}
    for name in old.data_vars:
        a, b = old[name].values, new[name].values
        assert a.shape == b.shape, name
        keep = ~np.broadcast_to(skip[name].reshape(skip[name].shape + (1,) * (a.ndim - skip[name].ndim)),
                                a.shape) if name in skip else np.ones(a.shape, bool)
        if a.dtype.kind == "f":
            np.testing.assert_allclose(b[keep], a[keep], rtol=1e-9, atol=0, equal_nan=True, err_msg=name)
        else:
            np.testing.assert_array_equal(b[keep], a[keep], err_msg=name)


@pytest.mark.slow
def test_regression_tilt_small_equals_the_numbers_before_the_package_move():
    """REGRESSION TEST against numbers stored from the code before the package move (``data/
    premove_tilt_small.nc``, written by the former hexarotor sweep from ``configs/hexarotor_tilt_small.yaml``).

    Failure counts and flags must be equal, every float equal to 1e-9 relative, except two deliberate changes:

    * 10-bit quantization has the levels 0 ... 1023 (top 122.76 Hz); the old code also allowed level 1024
      (122.88 Hz), its default rate limit. This changes the lanes that ride the top level, i.e. the vehicles of
      the cells without a feasible hover (they saturate all the time and are lost either way): their final
      position errors differ. With the old quantization restored (rate limit 122.88 Hz and 11 bits, so that
      level 1024 exists again) every number is the old one.
    * ``position_error_m`` is NaN where Assumption 1 fails (no vehicle is flown there); the old file holds the
      error of a substitute vehicle flown with that cell's keys. There ``failures`` (the old ``failure_count``) is
      missing (NaN) and ``failed`` False, where the old file counted every vehicle as lost.
    """
    old = read_dataset(DATA / "premove_tilt_small.nc")
    raw = load("hexarotor_tilt_small.yaml")
    no_a1 = ~old["assumption1"].values
    infeasible = ~old["hover_feasible"].values
    assert no_a1.any() and (infeasible & ~no_a1).any()  # both exceptions are exercised
    assert int(old["failure_count"].sum()) == 6  # the stored counts are not trivial
    old = old.rename({"failure_count": "failures"})

    new = run_sweep(MODEL.study(typed(raw)), None, progress=False)
    skip = {"failures": no_a1, "failed": no_a1}
    _compare(new, old, {**skip, "position_error_m": infeasible, "median_position_error_m": infeasible})
    assert np.all(np.isnan(new["position_error_m"].values[no_a1]))
    assert np.all(np.isnan(new["failures"].values[no_a1])) and not new["failed"].values[no_a1].any()

    old_quantization = typed({**raw, "effects": {"rate_max_hz": 122.88, "quantization_bits": 11}})
    new = run_sweep(MODEL.study(old_quantization), None, progress=False)
    _compare(new, old, {**skip, "position_error_m": no_a1})


def test_workload_counts_the_vehicle_steps_and_the_limit_names_the_field():
    """The resource estimate before running: cells x vehicles x steps x substeps, and a chunk that cannot fit
    is refused naming sweep.chunk_cells."""
    from mcdesign.config import ConfigError
    from mcdesign.sweeps import Grid, check_workload

    conf = typed(load("hexarotor_tilt_small.yaml"))
    study = MODEL.study(conf)
    grid = Grid(study.axes())
    w = check_workload(study, grid)
    sc = study.scenario
    assert w["cells"] == grid.n == 4
    assert w["vehicle_steps"] == 4 * conf.sweep.vehicles * sc.n_steps * max(1, sc.substeps)

    class Huge:  # the same study, with a chunk far beyond any memory
        def __getattr__(self, name):
            return getattr(study, name)

        def workload(self, grid):
            return {**study.workload(grid), "bytes_per_chunk": 1 << 62}

    with pytest.raises(ConfigError) as e:
        check_workload(Huge(), grid)
    assert e.value.field == "sweep.chunk_cells"
