"""Design optimization: gradients vs central differences, the hover margin, the optimizer vs a grid.

One small problem for the whole module: the paper's 2-D design space (electronics x, y) with the combined
objective (closed-form log10 P(sat) + a tiny Monte Carlo term: 2 perturbed vehicles x 50 ms, fixed common random
numbers), a hover margin of 85 % so that the penalty is active somewhere on the map. Its one compiled, vmapped
value-and-gradient function (batch 8, the objective weights are traced arguments) serves every test: finite
differences, the grid, the optimizer and the command (which compiles the same program: persistent-cache hit).
"""

from __future__ import annotations

import contextlib
import io
import json

import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

import mcdesign  # noqa: F401  (float64)
from mcdesign.cli import main
from mcdesign.config import ConfigError, load_yaml, validate_config
from mcdesign.monospinner.optimize_report import failure_comparison
from mcdesign.monospinner.optimize import Compiled, Problem, closed_form, draw_starts, make_problem, optimize
from mcdesign.monospinner.schema import OptimizeConfig

from tests.conftest import REPO, monospinner_config

B = 8  # batch of every call of the compiled function
SAT, MC = (1.0, 0.0), (0.0, 1.0)


def small_cfg() -> dict:
    cfg = load_yaml(REPO / "configs" / "optimize_2d.yaml")
    o = cfg["optimize"]
    o.update({"objective": "combined", "weights": {"saturation": 1.0, "montecarlo": 1.0}, "hover_margin": 0.85,
              "starts": B, "iterations": 30, "learning_rate": 0.05,
              "montecarlo": {"vehicles": 2, "duration_s": 0.05, "seed": 3},
              "evaluate": {"enabled": False}, "heatmap": {"enabled": False}})
    return cfg


@pytest.fixture(scope="module")
def comp():
    _, ocfg, prob = make_problem(monospinner_config(small_cfg()))
    return Compiled.of(prob, ocfg.learning_rate, ocfg.iterations)


def evaluate(comp, u, w):
    """(loss, terms, grad) at normalized points ``u`` (n, 2), in batches of B (one compiled shape)."""
    u = np.atleast_2d(np.asarray(u, float))
    vals, grads, terms = [], [], []
    for a in range(0, len(u), B):
        blk = u[a:a + B]
        pad = np.concatenate([blk, np.repeat(blk[-1:], B - len(blk), 0)])
        (v, t), g = comp.value_and_grad(jnp.asarray(pad), jnp.asarray(w))
        vals.append(np.asarray(v)[: len(blk)])
        grads.append(np.asarray(g)[: len(blk)])
        terms.append({k: np.asarray(x)[: len(blk)] for k, x in t.items()})
    return (np.concatenate(vals), {k: np.concatenate([t[k] for t in terms]) for k in terms[0]},
            np.concatenate(grads))


# designs (x, y) [m]: the paper's choice, an interior point, near the fold where the hover branch ends (the
# hover Jacobian's smallest singular value ~1e-3: large but finite gradients), and two at 88 % and 97 % thrust,
# inside the penalty zone of the 85 % margin, 1.5 mm and 0.5 mm from the thrust limit of the no-hover block
DESIGNS = np.array([[-0.32, -0.03], [-0.38, 0.08], [-0.2525, 0.065], [-0.2525, -0.04], [-0.251, -0.04]])


@pytest.mark.slow
def test_gradients_match_central_differences(comp):
    prob = comp.problem
    u = prob.to_u(DESIGNS)
    h = 1e-6
    pts = np.concatenate([u + h * e for e in np.eye(2)] + [u - h * e for e in np.eye(2)])
    n = len(u)
    for w in (SAT, MC):
        val, t, g = evaluate(comp, np.concatenate([u, pts]), w)
        assert t["valid"].all()
        assert np.all(np.isfinite(g))
        fp = val[n:].reshape(4, n)
        fd = np.stack([(fp[0] - fp[2]) / (2 * h), (fp[1] - fp[3]) / (2 * h)], axis=1)
        np.testing.assert_allclose(g[:n], fd, rtol=2e-4, atol=1e-5 * (1 + np.abs(fd).max()))
    tf = t["thrust_fraction"][:n]
    pen = t["penalty"][:n]
    assert np.all(pen[:3] == 0) and np.all(tf[3:] > 0.85) and np.all(pen[3:] > 0) and tf[4] > 0.96
    # at 97 % thrust the constraint has taken over: the penalty's gradient dwarfs the saturation gradient
    _, _, g_pen = evaluate(comp, u[4:5], (0.0, 0.0))
    _, _, g_sat = evaluate(comp, u[4:5], SAT)
    assert np.linalg.norm(g_pen) > 3 * np.linalg.norm(g_sat - g_pen)
    assert t["hover_sigma_min"][2] < 0.3 * t["hover_sigma_min"][0]  # the fold point really is near the fold


@pytest.mark.slow
def test_penalty_takes_over_near_thrust_limit(comp):
    """Along y = -0.04 towards the no-hover block the thrust fraction rises past the margin to 99 % (the block
    starts at the thrust limit, x = -0.25): the penalty grows and its gradient points back (dx < 0)."""
    prob = comp.problem
    xs = np.array([-0.262, -0.258, -0.255, -0.2525, -0.252, -0.2515, -0.251, -0.2505])
    u = prob.to_u(np.stack([xs, np.full_like(xs, -0.04)], 1))
    val, t, g = evaluate(comp, u, (0.0, 0.0))  # the loss is the penalty alone
    assert t["valid"].all()
    np.testing.assert_allclose(val, t["penalty"])
    assert np.all(np.diff(t["thrust_fraction"]) > 0)
    active = t["thrust_fraction"] > 0.85
    assert active.any() and np.all(val[~active] == 0)
    assert np.all(np.diff(val[active]) > 0) and np.all(g[active, 0] > 0)  # descent moves x back (left)


@pytest.mark.slow
def test_no_hover_trials_are_rejected(comp):
    prob = comp.problem
    _, t, _ = evaluate(comp, prob.to_u(np.array([[-0.15, -0.1]])), SAT)  # inside the no-hover block
    assert not t["valid"][0] and not t["hover_ok"][0]


@pytest.mark.slow
def test_optimizer_beats_grid_with_fewer_evaluations(comp):
    """Saturation objective on the 2-D space: Adam from 8 starts (one is the paper's design) reaches at least the
    best cell of a 0.02 m grid (399 cells, the same function) in 8 x 31 value+gradient evaluations."""
    prob = comp.problem
    gx = np.arange(-0.44, -0.08 + 1e-9, 0.02)
    gy = np.arange(-0.24, 0.16 + 1e-9, 0.02)
    X, Y = np.meshgrid(gx, gy)
    xy = np.stack([X.ravel(), Y.ravel()], 1)
    val, t, _ = evaluate(comp, prob.to_u(xy), SAT)
    grid = np.where(t["valid"], val, np.inf)
    best_cell = grid.min()
    u0, screen = draw_starts(comp, B, [[-0.32, -0.03]], 0, SAT)
    res = optimize(comp, u0, SAT, 30)
    assert res["evaluations"] + screen < xy.shape[0]
    assert res["best_loss"] <= best_cell + 1e-9
    acc = res["accepted"]
    # every accepted point is a hovering design inside the box; the best loss of each start never increases
    assert np.all(res["terms"]["hover_ok"][acc]) and np.all((res["u"] >= 0) & (res["u"] <= 1))
    assert res["best_loss"] <= res["loss"][0, 0]  # at least as good as the paper's design (start 0)
    cf = closed_form(comp, np.stack([res["best_x"], [-0.32, -0.03]]), B)
    assert cf[0]["log10_p_sat"] < cf[1]["log10_p_sat"]
    np.testing.assert_allclose(cf[0]["log10_p_sat"], res["best_loss"], rtol=1e-10)


def test_variables_arm_and_mass_rebuild_the_config(comp):
    """Arm variables at their config values reproduce the config's points; moving them moves the point on its arm
    (rods follow); a mass variable changes the total mass by its increment."""
    setup, _, prob = make_problem(monospinner_config(small_cfg()))
    names = setup.vehicle_data[0].names
    block = {"variables": [
        {"kind": "arm_angle", "point": "battery", "pivot": "hub", "bounds": [90, 150]},
        {"kind": "arm_length", "point": "battery", "pivot": "hub", "bounds": [0.1, 0.2]},
        {"kind": "arm_length", "point": "motor", "pivot": "hub", "bounds": [0.12, 0.2]},
        {"kind": "mass", "point": "electronics", "bounds": [0.02, 0.08]}]}
    base = {k: v for k, v in prob.ocfg.to_dict().items() if k not in ("initial", "reference")}
    ocfg = validate_config(OptimizeConfig, {**base, **block}, "optimize")
    p2 = Problem(setup, ocfg, use_montecarlo=False)
    x0 = p2.config_values()
    np.testing.assert_allclose(x0, [120.0, 0.15, 0.15, 0.045], atol=1e-7)
    c0 = p2.components_at(jnp.asarray(x0))
    np.testing.assert_allclose(np.asarray(c0.points), np.asarray(setup.vehicle_data[0].points), atol=1e-12)
    c1 = p2.components_at(jnp.asarray([90.0, 0.1, 0.2, 0.065]))
    i = names.index
    np.testing.assert_allclose(np.asarray(c1.points[i("battery")]), [-0.15, 0.1, 0.0], atol=1e-12)
    np.testing.assert_allclose(np.asarray(c1.points[i("motor")]), [0.05, 0.0, 0.0], atol=1e-12)
    m0, m1 = float(p2.params(jnp.asarray(x0)).mass), float(p2.params(jnp.asarray([120.0, 0.15, 0.15, 0.065])).mass)
    np.testing.assert_allclose(m1 - m0, 0.02, atol=1e-12)


@pytest.mark.parametrize("block, field", [
    ({}, "optimize.variables"),
    ({"variables": [{"kind": "size", "point": "battery", "bounds": [0, 1]}]}, "optimize.variables[0].kind"),
    ({"variables": [{"kind": "position", "point": "battery", "bounds": [0, 1]}]}, "optimize.variables[0].axis"),
    ({"variables": [{"kind": "position", "point": "nose", "axis": "x", "bounds": [0, 1]}]},
     "optimize.variables[0].point"),
    ({"variables": [{"kind": "mass", "point": "battery", "bounds": [0.1, 0.05]}]}, "optimize.variables[0].bounds"),
    ({"variables": [{"kind": "arm_angle", "point": "battery", "bounds": [0, 1]}]}, "optimize.variables[0].pivot"),
    ({"variables": [{"kind": "mass", "point": "battery", "bounds": [0, 1]}], "objective": "fast"},
     "optimize.objective"),
    ({"variables": [{"kind": "mass", "point": "battery", "bounds": [0, 1]}], "hover_margin": 1.0},
     "optimize.hover_margin"),
])
def test_config_errors_name_the_field(block, field):
    with pytest.raises(ConfigError) as e:
        validate_config(OptimizeConfig, block, "optimize").check_points(("motor", "hub", "battery", "electronics"))
    assert e.value.field == field


@pytest.mark.parametrize("kb, kr, n", [(22, 34, 200), (0, 5, 20), (3, 3, 10), (7, 0, 7), (0, 0, 5)])
def test_failure_comparison_matches_scipy(kb, kr, n):
    """Clopper-Pearson intervals from the beta quantiles and Fisher's two-sided exact test, against scipy."""
    c = failure_comparison({"best": kb, "reference": kr}, n)
    for name, k in (("best", kb), ("reference", kr)):
        ci = stats.binomtest(k, n).proportion_ci(0.95, method="exact")
        np.testing.assert_allclose(c[name]["interval"], [ci.low, ci.high], rtol=1e-10, atol=1e-14)
        assert c[name]["failures"] == k and c[name]["failure_fraction"] == k / n
    odds, p = stats.fisher_exact([[kb, n - kb], [kr, n - kr]], alternative="two-sided")
    assert c["test"]["p_value"] == pytest.approx(p, rel=1e-12) and c["test"]["name"] == "Fisher exact, two-sided"
    assert c["test"]["significant"] == (p < 0.05)
    if (kb, kr, n) == (22, 34, 200):  # docs/optimize.md's 200-vehicle numbers: not separated
        assert 0.10 < p < 0.12 and not c["test"]["significant"] and "not separated" in c["test"]["verdict"]
    if (kb, kr, n) == (7, 0, 7):
        assert c["test"]["significant"] and c["test"]["verdict"].startswith("reference")


@pytest.mark.slow
def test_command_writes_path_and_summary(comp, tmp_path):
    """``mcdesign optimize`` on the module's problem (same program: compiled once per CI run), few iterations."""
    import yaml

    cfg = small_cfg()
    cfg["optimize"]["iterations"] = 3
    cfg["optimize"]["evaluate"] = {"enabled": True, "vehicles": 6, "duration_s": 0.3, "failure_distance": 0.004}
    path = tmp_path / "opt.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))  # same point order: same program
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["optimize", str(path), "--out", str(tmp_path / "out")])
    assert rc == 0
    printed = json.loads(buf.getvalue().strip().splitlines()[-1])
    s = json.loads((tmp_path / "out" / "optimize.json").read_text())
    assert printed["best"] == s["best"] and s["evaluations"]["value_and_gradient"] == B * 4
    c, fm = s["comparison"], s["fresh_montecarlo"]
    assert printed["comparison"] == c and c["vehicles"] == 6
    for name in ("best", "reference"):
        assert c[name]["failures"] == fm[name]["failures"]
    kb, kr = c["best"]["failures"], c["reference"]["failures"]
    assert c["test"]["p_value"] == pytest.approx(stats.fisher_exact([[kb, 6 - kb], [kr, 6 - kr]])[1], rel=1e-12)
    z = np.load(tmp_path / "out" / "optimize_path.npz")
    assert z["u"].shape == (4, B, 2) and z["x"].shape == (4, B, 2) and z["accepted"].shape == (4, B)
    ref = s["closed_form"]["reference"]  # the combined loss of the reference (penalty 0 at 62 % thrust)
    assert s["best_loss"] <= ref["log10_p_sat"] + ref["mc"] + 1e-9
    bad = tmp_path / "bad.yaml"
    cfg["optimize"]["variables"][0]["bounds"] = [1, 0]
    bad.write_text(yaml.safe_dump(cfg, sort_keys=False))
    with contextlib.redirect_stderr(io.StringIO()) as err:
        assert main(["optimize", str(bad), "--out", str(tmp_path / "o2")]) == 2
    assert "optimize.variables[0].bounds" in err.getvalue()
