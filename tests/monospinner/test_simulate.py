"""``mcdesign.monospinner.simulate``: the Fig. 8 reference step and the Fig. 9 hand launch.

Small shapes (6 s at 1 kHz: the nominal position loop needs ~5 s to settle, two perturbed vehicles): compilation dominates. Independent checks: the nominal
lane against a separate :func:`mcdesign.engine.rollout` of the noise-free nominal loop, the overshoot recomputed
from that trajectory, the launch state's deviations against the configured fraction/angle, convergence to the
new reference of the noise-free nominal step, and recovery of noise-free nominal launches.
"""

from __future__ import annotations

import copy
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mcdesign.config import load_yaml
from mcdesign.engine import rollout, vehicle_keys
from mcdesign.monospinner import analyze, loop
from mcdesign.monospinner.analysis import design
from mcdesign.monospinner.simulate import run_scenarios, simulate, summarize_scenario

from ..conftest import PAPER_CONFIG, monospinner_config

pytestmark = pytest.mark.slow  # end to end: run by .ci/run after the README's command

MC = {"duration_s": 6.0, "record_every": 10, "step": {"time_s": 0.2, "size_m": [0.0, 0.2, 0.0], "ramp_s": 0.3},
      "launch": {"rate_fraction": 0.3, "roll_pitch_deg": 20.0}}
N, SEED = 2, 3


@pytest.fixture(scope="module")
def cfg():
    c = copy.deepcopy(load_yaml(PAPER_CONFIG))
    c["montecarlo"] = copy.deepcopy(MC)
    return c


@pytest.fixture(scope="module")
def setup(cfg):
    return analyze.Setup.of(monospinner_config(cfg))


@pytest.fixture(scope="module")
def settings(cfg):
    return monospinner_config(cfg).montecarlo.settings()


@pytest.fixture(scope="module")
def runs(setup, settings):
    return run_scenarios(setup, settings, vehicles=N, seed=SEED)


def test_shapes_and_summary_keys(runs):
    for kind in ("step", "launch"):
        r = runs[kind]
        n_t = r["t"].shape[0]
        assert n_t == 600 and np.isclose(r["t"][1] - r["t"][0], 0.01)
        assert r["s_E"].shape == (N + 1, n_t, 3) and r["roll_pitch"].shape == (N + 1, n_t, 2)
        assert r["omega_B"].shape == (N + 1, n_t, 3) and r["f"].shape == r["f_com"].shape == (N + 1, n_t)
        s = summarize_scenario(r)
        for key in ("vehicles", "duration_s", "settle_time_s", "max_deviation_m", "recovered_fraction",
                    "nominal_recovered", "final_distance_m", "settled_fraction"):
            assert key in s, key
        assert s["vehicles"] == N and s["duration_s"] == pytest.approx(6.0)
    assert "overshoot_m" in summarize_scenario(runs["step"])


def test_nominal_step_matches_a_separate_rollout_and_converges(runs, setup, settings):
    """Lane 0 of the step is the noise-free nominal loop: rerun it with the engine directly (plant with noise off,
    no perturbation) and recompute the overshoot and the final error from that trajectory."""
    mc = dict(settings, scenario="step", noise=False)
    plant, ctrl, scen = loop.build(mc, setup.control, setup.opts)
    d = design(setup.params(jnp.float64), setup.control.lqr_costs.weights(), setup.opts)
    pp, cp, ok = loop.nominal_closed_loop(d, setup.noise, setup.control.params())
    assert bool(ok)
    key = jax.random.split(vehicle_keys(SEED, jnp.asarray([0]), N + 1)[0, 0])[1]
    res = jax.jit(lambda pp, cp, k: rollout(plant, ctrl, scen, pp, cp, k, record=True))(pp, cp, key)
    s_ref = np.asarray(res.trajectory["s_E"])  # (n_t, 3), m
    r = runs["step"]
    np.testing.assert_allclose(r["s_E"][0], s_ref, atol=1e-9)
    size = np.array(MC["step"]["size_m"])
    along = (s_ref - s_ref[0]) @ (size / np.linalg.norm(size))
    overshoot = max(0.0, along.max() - np.linalg.norm(size))
    s = summarize_scenario(r)
    assert s["overshoot_m"]["nominal"] == pytest.approx(overshoot, abs=1e-12)
    assert s["max_deviation_m"]["nominal"] >= overshoot
    # the noise-free nominal vehicle tracks the new reference: it ends close to it and never strays far
    # (the CoM circles on the hover orbit s_bar^C of (27), a few mm, so the error never vanishes)
    final_err = np.linalg.norm(s_ref[-1] - size)
    assert final_err < 0.05, final_err
    assert np.isfinite(s["settle_time_s"]["nominal"]) and s["settle_time_s"]["nominal"] < 6.0 - 0.2
    assert bool(~res.failed) and s["nominal_recovered"]
    # it hovers in place before the step (the reference is zero there)
    before = r["t"] < MC["step"]["time_s"]
    assert np.linalg.norm(r["s_E"][0, before], axis=-1).max() < 0.01


def test_launch_states_and_noise_free_recovery(runs, setup, settings):
    """Launch lanes start with |omega - omega_bar| = rate_fraction |omega_bar| and roll/pitch off by the angle;
    noise-free nominal launches from half those offsets all recover (recovered fraction 1)."""
    omega_bar = runs["step"]["omega_B"][0, 0]  # the nominal hover body rates (rad/s), the step's start
    w0 = runs["launch"]["omega_B"][:, 0]
    dev = np.linalg.norm(w0 - omega_bar, axis=1) / np.linalg.norm(omega_bar)
    # the launch perturbs the C-frame rates of the *nominal* equilibrium; perturbed lanes start from it too
    np.testing.assert_allclose(dev, MC["launch"]["rate_fraction"], rtol=1e-6)
    # half the paper's launch offsets: at the full 30 % / 20 deg in random directions the LQR (50) saturates the
    # thrust for most of the first seconds and about half of the noise-free nominal launches are lost
    mild = dict(settings, launch_rate_fraction=0.15, launch_roll_pitch_deg=10.0)
    clean = run_scenarios(setup, mild, vehicles=N, seed=SEED + 1, scenarios=("launch",), perturb=False, noise=False)
    s = summarize_scenario(clean["launch"])
    assert set(clean) == {"launch"}
    assert s["recovered_fraction"] == 1.0 and s["nominal_recovered"]
    assert np.all(clean["launch"]["finite"])
    # recovering means coming back: the final distance is below the largest excursion of each lane
    err = np.linalg.norm(clean["launch"]["s_E"], axis=-1)
    assert np.all(err[:, -1] < err.max(axis=1))


def test_simulate_writes_figures_and_json(cfg, tmp_path):
    summary = simulate(cfg, tmp_path, vehicles=N, seed=SEED)
    for stem in ("fig8_step", "fig9_launch"):
        for ext in ("png", "svg"):
            assert (tmp_path / f"{stem}.{ext}").stat().st_size > 1000
    on_disk = json.loads((tmp_path / "simulate.json").read_text())
    assert on_disk == summary
    assert on_disk["seed"] == SEED and on_disk["vehicles"] == N
    for kind in ("step", "launch"):
        assert on_disk[kind]["vehicles"] == N and on_disk[kind]["duration_s"] == pytest.approx(6.0)
        assert 0.0 <= on_disk[kind]["recovered_fraction"] <= 1.0
    # the typed config gives the same numbers; without out nothing is written
    again = simulate(monospinner_config(cfg), None, vehicles=N, seed=SEED)
    assert again["step"] == summary["step"] and "figures" not in again


def test_the_cli_writes_the_fig8_fig9_plots_and_the_summary(tmp_path):
    """``mcdesign simulate configs/monospinner_paper.yaml --out D`` (shortened with --set): Fig. 8/9 time
    histories and the JSON summary, the same summary on stdout."""
    import contextlib
    import io
    import json as _json

    from mcdesign.cli import main
    from tests.conftest import PAPER_CONFIG

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["simulate", str(PAPER_CONFIG), "--out", str(tmp_path), "--set", "montecarlo.duration_s=2.0",
                   "--set", "simulate.vehicles=2"])
    assert rc == 0
    for name in ("fig8_step.png", "fig8_step.svg", "fig9_launch.png", "fig9_launch.svg", "simulate.json"):
        assert (tmp_path / name).exists(), name
    printed, stored = _json.loads(buf.getvalue()), _json.loads((tmp_path / "simulate.json").read_text())
    assert printed["step"] == stored["step"] and printed["vehicles"] == 2
    for key in ("settle_time_s", "recovered_fraction"):
        assert any(key in k for k in stored["step"]), stored["step"].keys()
