"""Closed-form input-saturation probability of Section 5.2.1, eqs. (46)-(54).

Every check is against a reference written here without the library's solvers:

* an independent scipy implementation of (46)-(54): ``scipy.signal.cont2discrete`` (checked against ``expm``
  of the augmented matrix) for (46), ``scipy.linalg.solve_discrete_are`` for the discrete LQR gain and for the
  a-priori covariance of the steady-state Kalman filter (49) (filter-form gain
  ``K_f = P C^T (C P C^T + R)^-1``), the extended system (51)-(53) assembled *column by column from the
  literal one-step recursion* (47), (49)-(51) (so the printed (52) is re-derived, not copied),
  ``scipy.linalg.solve_discrete_lyapunov`` for (54a) and ``scipy.stats.norm.logsf`` for the probabilities;
* a long Monte Carlo simulation of the linear closed loop with sampled Gaussian noise (numpy);
* central finite differences for ``jax.grad`` of log10 P(sat) with respect to the electronics position.

The paper config (``configs/monospinner_paper.yaml``) carries the ``noise_stress`` set of
``data/monospinner.yaml``, for which the paper vehicle's P(sat) is about 2e-4.
"""

from __future__ import annotations

import contextlib
import copy
import io
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sla
import scipy.signal
import yaml
from scipy.stats import norm

from mcdesign.monospinner.analysis import design
from mcdesign.cli import main
from mcdesign.config import load_yaml
from mcdesign.monospinner.linear import LqrWeights
from mcdesign.monospinner.saturation import discrete_controller, extended_system, saturation_of_design
from tests.conftest import load_setup
from mcdesign.monospinner.vehicle import vehicle_with_point
from tests.conftest import PAPER_CONFIG, REPO

pytestmark = pytest.mark.numerics

FIG6_CONFIG = REPO / "configs" / "fig6_saturation.yaml"
LN10 = np.log(10.0)
MEASURED = [0, 1, 2, 6, 7, 8, 9, 10, 11]  # (48): every state of (58) but the velocity


# ----------------------------------------------------------------------------------------------------------
# The independent reference
# ----------------------------------------------------------------------------------------------------------


def scipy_reference(A_c, B_c, f_bar, max_thrust, rate_hz, costs, meas_std, act_std, estimator_input="true"):
    """(46)-(54) with scipy only. Returns a dict with the matrices and the numbers."""
    A_c = np.asarray(A_c, float)
    B_c = np.asarray(B_c, float).reshape(12, 1)
    dt = 1.0 / rate_hz
    # (46) ZOH, two ways
    A_d, B_d, *_ = scipy.signal.cont2discrete((A_c, B_c, np.eye(12), np.zeros((12, 1))), dt, method="zoh")
    M = sla.expm(np.block([[A_c, B_c], [np.zeros((1, 13))]]) * dt)
    assert np.allclose(M[:12, :12], A_d, rtol=0, atol=1e-13) and np.allclose(M[:12, 12:], B_d, rtol=0, atol=1e-15)
    # Discrete LQR with the Q, R of Section 4 (state order (58))
    q = np.zeros(12)
    q[0:3] = costs["position"]
    q[6:8] = costs["roll_pitch"]
    q[[3, 4, 5, 8, 9, 10, 11]] = costs["others"]
    Q, R = np.diag(q), np.array([[costs["input"]]])
    X = sla.solve_discrete_are(A_d, B_d, Q, R)
    K_d = np.linalg.solve(R + B_d.T @ X @ B_d, B_d.T @ X @ A_d)[0]
    # (47)-(49): steady-state Kalman filter for process noise act^2 B_d B_d^T and diag(meas^2)
    C = np.eye(12)[MEASURED]
    meas_std = np.asarray(meas_std, float)
    RN = np.diag(meas_std ** 2)
    P = sla.solve_discrete_are(A_d.T, C.T, act_std ** 2 * (B_d @ B_d.T), RN)  # a-priori covariance
    K_f = P @ C.T @ np.linalg.inv(C @ P @ C.T + RN)
    b = B_d[:, 0]

    def step(x, xh, w_meas_next, w_act):
        """One step of (51), (47), (49) with u_true = -K_d x_hat + w_act (50)."""
        u_true = -K_d @ xh + w_act
        x1 = A_d @ x + b * u_true
        z1 = C @ x1 + w_meas_next
        u_est = u_true if estimator_input == "true" else -K_d @ xh  # what the estimator is told
        xh1 = (np.eye(12) - K_f @ C) @ (A_d @ xh + b * u_est) + K_f @ z1
        return np.concatenate([x1, xh1])

    # (53): assemble A~, B~ from the recursion applied to unit vectors (it is linear)
    E = np.eye(34)
    cols = np.stack([step(e[:12], e[12:24], e[24:33], e[33]) for e in E], axis=1)
    At, Bt = cols[:, :24], cols[:, 24:]
    Ct = np.concatenate([np.zeros(12), -K_d])
    Dt = np.zeros(10)
    Dt[9] = 1.0
    Pw = np.diag(np.concatenate([meas_std ** 2, [act_std ** 2]]))
    Px = sla.solve_discrete_lyapunov(At, Bt @ Pw @ Bt.T)  # (54a)
    var_fb = Ct @ Px @ Ct
    var_u = var_fb + Dt @ Pw @ Dt  # (54b)
    std = np.sqrt(var_u)
    return {"A_d": A_d, "B_d": b, "C_d": C, "K_d": K_d, "K_f": K_f, "At": At, "Bt": Bt, "Ct": Ct, "Dt": Dt, "Pw": Pw,
            "Px": Px, "var_feedback": var_fb, "std_u": std,
            "log10_p_sat": norm.logsf((max_thrust - f_bar) / std) / LN10,
            "log10_p_below_zero": norm.logsf(f_bar / std) / LN10,
            "spectral_radius": float(np.max(np.abs(np.linalg.eigvals(At))))}


def _analyze_json(path) -> dict:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["analyze", str(path), "--json"])
    assert rc == 0
    return json.loads(buf.getvalue())


@pytest.fixture(scope="module")
def paper_cfg_raw() -> dict:
    return load_yaml(PAPER_CONFIG)


@pytest.fixture(scope="module")
def command_json(paper_cfg_raw, tmp_path_factory) -> dict:
    """``mcdesign analyze --json`` of the paper config with ``control.estimator_input: command``."""
    cfg = copy.deepcopy(paper_cfg_raw)
    cfg["control"]["estimator_input"] = "command"
    path = tmp_path_factory.mktemp("cmd") / "paper_command.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return _analyze_json(path)


def _reference_for(js: dict, cfg: dict, estimator_input: str) -> dict:
    return scipy_reference(js["A_c"], js["B_c"], js["hover"]["f_bar"], cfg["vehicle"]["max_thrust"],
                           cfg["control"]["rate_hz"], cfg["control"]["lqr_costs"], cfg["noise"]["measurement"],
                           cfg["noise"]["actuator"], estimator_input)


@pytest.fixture(scope="module")
def paper_dc(paper_design, paper_cfg_raw):
    """The library's discrete controller (46)-(50) of the paper vehicle at the config's rate and noise."""
    cfg = paper_cfg_raw
    dc = jax.jit(discrete_controller)(paper_design.lin.A_c, paper_design.lin.B_c, 1.0 / cfg["control"]["rate_hz"],
                                      LqrWeights(**cfg["control"]["lqr_costs"]), jnp.asarray(cfg["noise"]["measurement"]),
                                      jnp.asarray(cfg["noise"]["actuator"]))
    assert bool(dc.ok)
    return dc


@pytest.fixture(scope="module")
def ref_true(paper_json, paper_cfg_raw) -> dict:
    return _reference_for(paper_json, paper_cfg_raw, "true")


@pytest.fixture(scope="module")
def ref_command(command_json, paper_cfg_raw) -> dict:
    return _reference_for(command_json, paper_cfg_raw, "command")


# ----------------------------------------------------------------------------------------------------------
# 1. `mcdesign analyze --json` of the paper config vs the scipy reference
# ----------------------------------------------------------------------------------------------------------


def test_paper_config_carries_noise_stress(paper_cfg_raw, data):
    ns = data["design_study"]["noise_stress"]
    assert paper_cfg_raw["noise"]["measurement"] == ns["measurement"]
    assert paper_cfg_raw["noise"]["actuator"] == ns["actuator"]


def test_saturation_block_keys(paper_json):
    s = paper_json["saturation"]
    assert set(s) >= {"std_u", "log10_p_sat", "log10_p_below_zero", "spectral_radius"}
    assert s["ok"] is True and s["estimator_input"] == "true" and s["rate_hz"] == 1000
    # "about 2e-4" for the paper vehicle with noise_stress (data/monospinner.yaml)
    assert 1e-4 < 10 ** s["log10_p_sat"] < 4e-4


@pytest.mark.parametrize("variant", ["true", "command"])
def test_analyze_saturation_matches_scipy(variant, paper_json, command_json, ref_true, ref_command):
    js, ref = (paper_json, ref_true) if variant == "true" else (command_json, ref_command)
    s = js["saturation"]
    assert s["estimator_input"] == variant
    assert s["std_u"] == pytest.approx(ref["std_u"], rel=1e-8, abs=0)
    # log10 P = log(sf(a / std)) / ln 10: d log10 P / d std = a^2 / std^3 phi/sf / ln10; with 1e-8 in std the
    # log10 probabilities agree to ~1e-7 absolute.
    assert s["log10_p_sat"] == pytest.approx(ref["log10_p_sat"], abs=1e-7, rel=0)
    assert s["log10_p_below_zero"] == pytest.approx(ref["log10_p_below_zero"], abs=1e-6, rel=0)
    # Gelfand's formula with 24 squarings: about 1e-6 relative bias (documented), vs numpy eigvals
    assert s["spectral_radius"] == pytest.approx(ref["spectral_radius"], rel=5e-6)
    assert s["spectral_radius"] < 1


def test_estimator_input_variants_differ_slightly(paper_json, command_json, ref_true, ref_command):
    """Same hover/linear model; the two readings of (52) give a small (ERRATA: ~1e-5 N at 0.05 N act. noise)
    but non-zero difference in std(u), and the scipy reference sees the same difference."""
    assert command_json["A_c"] == paper_json["A_c"]
    d_lib = paper_json["saturation"]["std_u"] - command_json["saturation"]["std_u"]
    d_ref = ref_true["std_u"] - ref_command["std_u"]
    assert 1e-7 < abs(d_lib) < 1e-3 * paper_json["saturation"]["std_u"]
    assert d_lib == pytest.approx(d_ref, rel=1e-4)


def test_discrete_matrices_match_scipy(paper_dc, ref_true, ref_command):
    """The library's (46), K_d, K_f and (51)-(53) against the scipy reference (which re-derives (52) from the
    recursion: for 'true' this is the printed (52), for 'command' B_d -> K_f C_d B_d in the w_act column)."""
    dc = paper_dc
    np.testing.assert_allclose(dc.A_d, ref_true["A_d"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(dc.B_d, ref_true["B_d"], rtol=1e-10, atol=1e-16)
    np.testing.assert_array_equal(dc.C_d, ref_true["C_d"])
    np.testing.assert_allclose(dc.K_d, ref_true["K_d"], rtol=1e-7, atol=1e-9 * np.abs(ref_true["K_d"]).max())
    np.testing.assert_allclose(dc.K_f, ref_true["K_f"], rtol=1e-7, atol=1e-9 * np.abs(ref_true["K_f"]).max())
    for ref, variant in ((ref_true, "true"), (ref_command, "command")):
        At, Bt, Ct, Dt = extended_system(dc, variant)
        np.testing.assert_allclose(At, ref["At"], rtol=0, atol=1e-8 * np.abs(ref["At"]).max())
        np.testing.assert_allclose(Bt, ref["Bt"], rtol=0, atol=1e-8 * np.abs(ref["Bt"]).max())
        np.testing.assert_allclose(Ct, ref["Ct"], rtol=1e-7, atol=1e-9 * np.abs(ref["Ct"]).max())
        np.testing.assert_array_equal(Dt, ref["Dt"])


# ----------------------------------------------------------------------------------------------------------
# 2. Monte Carlo of the linear closed loop vs the Lyapunov value
# ----------------------------------------------------------------------------------------------------------


def _simulate_loop(A_d, b, C, K_d, K_f, meas_std, act_std, *, chains=256, burn=8000, steps=4000, seed=0):
    """The literal loop (47), (49)-(51) with the estimator fed the true input (52), many chains in parallel
    from rest; returns samples of u_true and of its feedback part -K_d x_hat after the burn-in."""
    rng = np.random.default_rng(seed)
    x = np.zeros((chains, 12))
    xh = np.zeros((chains, 12))
    IKC_T = (np.eye(12) - K_f @ C).T
    Ad_T, Kf_T, C_T = A_d.T, K_f.T, C.T
    s_u = s_fb = s_mean = 0.0
    for k in range(burn + steps):
        u_fb = -xh @ K_d
        u = u_fb + act_std * rng.standard_normal(chains)
        x = x @ Ad_T + np.outer(u, b)
        z = x @ C_T + meas_std * rng.standard_normal((chains, 9))
        xh = (xh @ Ad_T + np.outer(u, b)) @ IKC_T + z @ Kf_T
        if k >= burn:
            s_u += float(u @ u)
            s_fb += float(u_fb @ u_fb)
            s_mean += float(u.sum())
    n = chains * steps
    return np.sqrt(s_u / n), np.sqrt(s_fb / n), s_mean / n


def test_monte_carlo_std_u_matches_lyapunov(paper_json, paper_dc, paper_cfg_raw, ref_true):
    """10^6 samples (256 chains x 4000 steps after 8000 steps of burn-in: rho(A~)^8000 ~ 6e-4) of the literal
    loop (47), (49)-(51) with the library's gains give std(u_true) within 2% of the library's Lyapunov value,
    and its feedback part alone within 5% of the (54a) value (~1% of Var(u) here; the rest is w_act)."""
    cfg = paper_cfg_raw
    dc = paper_dc
    meas = np.asarray(cfg["noise"]["measurement"], float)
    act = float(cfg["noise"]["actuator"])
    std_u, std_fb, mean = _simulate_loop(*(np.asarray(a) for a in (dc.A_d, dc.B_d, dc.C_d, dc.K_d, dc.K_f)), meas, act)
    lyap = paper_json["saturation"]["std_u"]
    assert std_u == pytest.approx(lyap, rel=0.02)
    assert std_fb == pytest.approx(np.sqrt(ref_true["var_feedback"]), rel=0.05)
    assert abs(mean) < 5 * lyap / np.sqrt(256 * 4)  # zero mean (within a generous CLT bound)


def test_monte_carlo_extended_system(paper_json, paper_dc, paper_cfg_raw, ref_true):
    """(53) as the library assembles it, simulated directly (x~[k+1] = A~ x~ + B~ w~, u = C~ x~ + D~ w~, w~
    sampled): std(u_true) within 2% of (54), and the loop's share C~ x~ within 5% of sqrt(C~ P C~^T)."""
    meas = np.asarray(paper_cfg_raw["noise"]["measurement"], float)
    act = float(paper_cfg_raw["noise"]["actuator"])
    At, Bt, Ct, Dt = (np.asarray(a) for a in extended_system(paper_dc, "true"))
    sd = np.concatenate([meas, [act]])
    rng = np.random.default_rng(1)
    chains, burn, steps = 256, 8000, 4000
    xt = np.zeros((chains, 24))
    s_u = s_fb = 0.0
    At_T, Bt_T = At.T, Bt.T
    for k in range(burn + steps):
        w = rng.standard_normal((chains, 10)) * sd
        if k >= burn:
            fb = xt @ Ct
            u = fb + w @ Dt
            s_u += float(u @ u)
            s_fb += float(fb @ fb)
        xt = xt @ At_T + w @ Bt_T
    n = chains * steps
    assert np.sqrt(s_u / n) == pytest.approx(paper_json["saturation"]["std_u"], rel=0.02)
    assert np.sqrt(s_fb / n) == pytest.approx(np.sqrt(ref_true["var_feedback"]), rel=0.05)


# ----------------------------------------------------------------------------------------------------------
# 4. jax.grad of log10 P(sat) w.r.t. the electronics position vs central finite differences
# ----------------------------------------------------------------------------------------------------------


def test_grad_log10_p_sat_wrt_electronics_position():
    """Through hover (implicit function theorem), both Riccati equations and the Lyapunov equation. At the
    chosen design and at a point with much steeper P (nearer the no-hover boundary)."""
    setup = load_setup(load_yaml(FIG6_CONFIG))
    comp, aero = setup.vehicle_data
    noise, control = setup.noise, setup.control.params()

    def log10_p(xy):
        p = vehicle_with_point(comp, aero, "electronics", jnp.stack([xy[0], xy[1], jnp.zeros((), xy.dtype)]), jnp.float64)
        d = design(p, control.lqr_costs, setup.opts)
        s = saturation_of_design(d, noise, control)
        return s.log10_p_sat, d.hover.ok & s.ok

    vg = jax.jit(jax.vmap(jax.value_and_grad(log10_p, has_aux=True)))
    # the chosen design (P ~ 3e-8) and a point near the no-hover boundary (P ~ 1e-2, 200x steeper)
    centres = np.array([[-0.32, -0.03], [-0.25, 0.0]])
    h = 1e-5
    pts = [centres]
    for e in (np.array([h, 0.0]), np.array([0.0, h])):
        pts += [centres + e, centres - e]
    (vals, ok), grads = vg(jnp.asarray(np.concatenate(pts)))
    vals, grads = np.asarray(vals), np.asarray(grads)
    assert np.all(np.asarray(ok)), "every point must have a hover solution (else the gradient is cut)"
    assert np.all(np.isfinite(vals)) and np.all(np.isfinite(grads))
    n = len(centres)
    fd = np.stack([(vals[n:2 * n] - vals[2 * n:3 * n]) / (2 * h), (vals[3 * n:4 * n] - vals[4 * n:5 * n]) / (2 * h)], 1)
    g = grads[:n]
    assert np.all(np.abs(g) > 1e-2)  # a real slope, not a flat zero
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())
