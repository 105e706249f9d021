"""Section 7 claims on the simulated closed loop (checked with scipy rotations and numpy hover solutions),
config validation, simulate/sweep entry points and resume."""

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
from mcdesign.config import ConfigError
from mcdesign.results import read_dataset
from mcdesign.hexarotor import study as hx

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def load(name):
    return yaml.safe_load((CONFIGS / name).read_text())


@pytest.fixture(scope="module")
def cfg():
    return hx.resolve(load("hexarotor_simulate.yaml"))


@pytest.fixture(scope="module")
def runs(cfg):
    return {r: (hx.run_three_phase(cfg, r), hx.run_fig5(cfg, r)) for r in (False, True)}


def _rot(q):  # our quaternions are [eta, eps]; scipy wants [x, y, z, w]
    q = np.asarray(q)
    return Rotation.from_quat(np.concatenate([q[..., 1:], q[..., :1]], axis=-1))


def _hover_rates(cfg, d):
    """Independent static-hover solution: [F; M] u = [m g d; 0] with F, M rebuilt from the rotor list."""
    v = cfg["vehicle"]
    pos, axes = hx._geometry(v)
    sig = np.asarray(v["spin_sign"], float)
    F = v["thrust_coefficient"] * axes.T
    M = (v["thrust_coefficient"] * np.cross(pos, axes) - (sig * v["drag_coefficient"])[:, None] * axes).T
    u = np.linalg.solve(np.vstack([F, M]), np.r_[v["mass"] * v["gravity"] * np.asarray(d), 0, 0, 0])
    return np.sqrt(u) / (2 * np.pi)


@pytest.mark.parametrize("realistic", [False, True])
def test_three_phase_claims(cfg, runs, realistic):
    tr = runs[realistic][0]
    t, p = tr["t"], tr["p"]
    mg = cfg["vehicle"]["mass"] * cfg["vehicle"]["gravity"]
    tp = cfg["simulation"]["three_phase"]
    p1, p2 = map(np.asarray, tp["reference_positions"])
    e1 = np.linalg.norm(p - p1, axis=1)
    e2 = np.linalg.norm(p - p2, axis=1)
    # phase 1: reaches the reference in about 5 s (within 5 cm from 5 s on, not yet at 2 s); f -> m g
    assert e1[(t >= 5) & (t < 10)].max() < 0.05 and e1[np.searchsorted(t, 2.0)] > 0.1
    assert abs(tr["f"][t < 10][-1] - mg) < 2e-3 * mg
    # phase 2: roll settles at pi/18 (within 1 deg from t = 13 s) and the position error within about 5 s
    roll = _rot(tr["q"]).as_euler("ZYX")[:, 2]
    target = math.radians(tp["tilt_roll_deg"])
    m2 = (t >= 13) & (t < 20)
    assert np.abs(roll[m2] - target).max() < math.radians(1.0)
    assert e2[(t >= 15) & (t < 20)].max() < 0.05 and e2[np.searchsorted(t, 11.0)] > 0.3
    # phase 3: converges to the reference orientation (angle of q_r^-1 q) without changing the rotor inputs
    qr = Rotation.from_euler("ZYX", np.radians(tp["reference_orientation_rpy_deg"])[::-1])
    err = (qr.inv() * _rot(tr["q"])).magnitude()
    assert err[np.searchsorted(t, 20.5)] > math.radians(20) and err[t >= 29].max() < math.radians(1.0)
    assert e2[t >= 20].max() < 0.05
    rates = np.sqrt(np.maximum(tr["u"], 0)) / (2 * np.pi)
    end2, end3 = rates[(t >= 18) & (t < 20)].mean(0), rates[t >= 28].mean(0)
    assert np.abs(end3 - end2).max() < 0.3
    # ... and those steady inputs are the static-hover rates of the tilted zero-moment direction
    np.testing.assert_allclose(end3, _hover_rates(cfg, hx.tilted_direction(tp["tilt_roll_deg"])), atol=0.3)
    np.testing.assert_allclose(rates[(t >= 8) & (t < 10)].mean(0), _hover_rates(cfg, [0, 0, 1]), atol=0.3)
    assert not tr["failed"]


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
    plant, ctrl = hx._loop(cfg, False)
    sc = hx._fig5_scenario(cfg, 6)
    pos, axes, _, _, an = hx.build_vehicle(cfg, d_star=np.asarray(sc.phases[0][2]))
    pp = hx._plant_params(cfg, pos, axes, False)
    cp = hx._ctrl_params(cfg, an, 1.0)
    m, g = cfg["vehicle"]["mass"], cfg["vehicle"]["gravity"]
    gn = cfg["controller"]["gains"]
    dm = 0.05 * m
    pp["m"] = jnp.asarray(m + dm)
    q_hover = jnp.asarray(Rotation.from_euler("x", math.atan2(sc.phases[0][2][1], sc.phases[0][2][2]))
                          .as_quat()[[3, 0, 1, 2]])
    x0 = {"p": jnp.asarray([sc.phases[0][1]]), "q": q_hover[None]}
    res = hx._jit_initial_batch(plant, ctrl, sc, True)(pp, cp, x0, jax.random.split(jax.random.PRNGKey(0), 1))
    e_end = np.asarray(res.trajectory["p"])[0, -1] - np.asarray(sc.phases[0][1])
    predicted = -(gn["k_pd"] / m + gn["k_Delta"]) * dm * g / (gn["k_Delta"] * gn["k_pp"])
    np.testing.assert_allclose(e_end, [0, 0, predicted], atol=2e-3)
    assert abs(predicted) > 0.2  # 5 % of mass costs more than 20 cm: the loop has no integral action on e_p


def test_validate_accepts_the_configs():
    for name in ("hexarotor_simulate.yaml", "hexarotor_tilt.yaml", "hexarotor_tilt_small.yaml"):
        hx.validate(load(name))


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
    ({"sweep": {"n_vehicles": 0}}, "sweep.n_vehicles"),
])
def test_validate_names_the_bad_field(patch, field):
    cfg = {"model": "hexarotor_michieletto", **patch}
    with pytest.raises(ConfigError) as e:
        hx.validate(cfg)
    assert e.value.field == field


def test_simulate_writes_plots_and_summary(cfg, runs, tmp_path):
    summary = hx.simulate(load("hexarotor_simulate.yaml"), tmp_path)  # compiled rollouts are reused
    for name in ("three_phase_ideal", "three_phase_realistic", "fig5_ideal", "fig5_realistic"):
        for ext in ("png", "svg"):
            assert (tmp_path / f"hexarotor_{name}.{ext}").stat().st_size > 1000
    assert (tmp_path / "summary.json").exists()
    assert summary["fig5_realistic"]["all_converged"] and summary["fig5_realistic"]["max_settle_s"] < 10
    assert summary["analysis"]["rates_within_60_110_hz_phase2"] is False
    m = hx.three_phase_metrics(runs[True][0], 0.05, math.radians(2))
    assert summary["three_phase_realistic"]["phase1_position_settle_s"] == pytest.approx(
        m["phase1_position_settle_s"])


def test_sweep_small_and_resume_identical(tmp_path):
    conf = load("hexarotor_tilt_small.yaml")
    path = hx.sweep(conf, tmp_path)
    ds = read_dataset(path)
    n = conf["sweep"]["n_vehicles"]
    for f in ("hexarotor_tilt_heatmaps.png", "hexarotor_tilt_heatmaps.svg"):
        assert (tmp_path / f).exists()
    # parallel axes (alpha = beta = 0): the tilted hover direction is no zero-moment direction -> all fail
    assert not bool(ds["assumption1"].sel(alpha=0, beta=0)) and int(ds["failure_count"].sel(alpha=0, beta=0)) == n
    # the paper's tilt: hover feasible, rotor rates inside the limits at steady state, nobody lost
    cell = ds.sel(alpha=30, beta=10)
    assert bool(cell["hover_feasible"]) and int(cell["failure_count"]) == 0
    assert 0 < float(cell["lowest_steady_rate_hz"]) < float(cell["worst_steady_rate_hz"]) < 122.88
    # resume: drop the second chunk and the results; the first chunk must be reused, the result identical
    ck = sorted((tmp_path / "checkpoints").glob("chunk_*.npz"))
    assert len(ck) == 2
    first_mtime = os.stat(ck[0]).st_mtime_ns
    ck[1].unlink()
    path.unlink()
    ds2 = read_dataset(hx.sweep(conf, tmp_path, resume=True))
    assert os.stat(ck[0]).st_mtime_ns == first_mtime
    for v in ds.data_vars:
        np.testing.assert_array_equal(ds[v].values, ds2[v].values)
