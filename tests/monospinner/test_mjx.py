"""MuJoCo / MJX as an independent physics backend: mass properties, open- and closed-loop agreement
with mcdesign's own model, batched MJX fields vs per-candidate compiled models, and the MJX sweep stage
against the native one on a smoke grid. Small models and short horizons (the whole file is well under a
minute on 2 CPU cores)."""

from __future__ import annotations

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("mujoco.mjx")

import mcdesign  # noqa: E402,F401  (float64)
from mcdesign.monospinner import mjx as M  # noqa: E402
from mcdesign.config import load_yaml  # noqa: E402
from mcdesign.monospinner.schema import DesignConfig  # noqa: E402
from mcdesign.monospinner.dynamics import cl_to_inertial, inertial_dynamics  # noqa: E402
from mcdesign.engine import rollout  # noqa: E402
from mcdesign.integrate import rk4_step  # noqa: E402
from mcdesign.monospinner.loop import build, nominal_closed_loop  # noqa: E402
from mcdesign.rotations import quat_to_rotmat  # noqa: E402
from mcdesign.monospinner.vehicle import mass_properties, vehicle_from_components  # noqa: E402

from tests.conftest import PAPER_CONFIG, PAPER_LQR, REPO, jit_design, load_setup, parse_montecarlo  # noqa: E402

FIG6 = REPO / "configs" / "fig6_saturation.yaml"
GROUPS = {"s": slice(0, 3), "v": slice(3, 6), "q": slice(6, 10), "omega": slice(10, 13), "f": slice(13, 14)}


@pytest.fixture(scope="module")
def paper():
    s = load_setup(load_yaml(PAPER_CONFIG))
    p = s.params()
    assert s.control.lqr_costs.weights() == PAPER_LQR
    d = jit_design(p, PAPER_LQR, s.opts)  # the session's compiled design
    return s, p, d


@pytest.fixture(scope="module")
def fig6():
    s = load_setup(load_yaml(FIG6))
    comp, aero = s.vehicle_data
    return s, comp, aero


def _rel_error(X, Xref):
    """Largest error over time of each state group, relative to that group's largest magnitude."""
    out = {}
    for k, sl in GROUPS.items():
        err = np.linalg.norm(X[:, sl] - Xref[:, sl], axis=1).max()
        out[k] = err / max(np.linalg.norm(Xref[:, sl], axis=1).max(), 1e-12)
    return out


@jax.jit
def _native_open_loop(p, x0, f_com, h):
    f = lambda x: inertial_dynamics(p, x, f_com)  # noqa: E731

    def body(x, _):
        x = rk4_step(f, x, h)
        return x, x

    _, xs = jax.lax.scan(body, x0, None, length=2000)
    return jnp.concatenate([x0[None], xs])


def test_core_does_not_import_mujoco():
    code = ("import sys, mcdesign.monospinner.loop, mcdesign.monospinner.study, mcdesign.monospinner.mjx; "
            "assert not [m for m in sys.modules if m.split('.')[0] == 'mujoco'], 'mujoco imported'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)


def test_compiled_mass_properties_components(fig6):
    """MuJoCo's compiler (component bodies + rod geoms, fused) vs mass_properties, at the configured and at a
    moved electronics position."""
    s, comp, aero = fig6
    for xy in (None, (-0.40, 0.10)):
        c = comp if xy is None else comp.with_point("electronics", jnp.array([xy[0], xy[1], 0.0]))
        m = M.model_from_components(c, vehicle_from_components(c, aero))
        mass, com, inertia = M.compiled_mass_properties(m)
        m0, c0, I0 = (np.asarray(a) for a in mass_properties(c))
        assert abs(mass - m0) <= 1e-9 * m0
        assert np.linalg.norm(com - c0) <= 1e-9 * np.linalg.norm(c0)
        assert np.abs(inertia - I0).max() <= 1e-9 * np.abs(I0).max()
        np.testing.assert_allclose(M.airframe_com(m), c0, rtol=0, atol=1e-12)


def test_compiled_mass_properties_explicit(paper):
    _, p, _ = paper
    mass, com, inertia = M.compiled_mass_properties(M.model_from_vehicle(p))
    assert abs(mass - float(p.mass)) <= 1e-12
    assert np.abs(com).max() <= 1e-12
    assert np.abs(inertia - np.asarray(p.inertia_B)).max() <= 1e-9 * np.abs(np.asarray(p.inertia_B)).max()


def test_open_loop_matches_native(paper, fig6):
    """MuJoCo C (RK4, h = 5e-4, float64) vs mcdesign's nonlinear model (RK4, same h) over 1 s: from hover,
    from a perturbed start with a motor transient, and on the components model (CoM off the airframe origin)."""
    s, p, d = paper
    h = 5e-4
    x_hover = cl_to_inertial(jnp.concatenate([d.eq.x, d.hover.f[None]]), d.eq.R_CB, 0.0)
    pert = x_hover.at[10:13].add(jnp.array([1.5, -1.0, 2.0])).at[13].add(0.25).at[3:6].add(jnp.array([0.3, 0, -0.2]))
    _, comp, aero = fig6
    pc = vehicle_from_components(comp, aero)
    dc = jit_design(pc, PAPER_LQR, s.opts)
    xc = cl_to_inertial(jnp.concatenate([dc.eq.x, dc.hover.f[None]]), dc.eq.R_CB, 0.0).at[10:13].add(0.5)
    cases = [("hover", p, M.model_from_vehicle(p, timestep=h), x_hover, d.hover.f),
             ("perturbed", p, M.model_from_vehicle(p, timestep=h), pert, d.hover.f - 0.15),
             ("components", pc, M.model_from_components(comp, pc, timestep=h), xc, dc.hover.f + 0.1)]
    for name, v, m, x0, f_com in cases:
        t, X, thrust = M.simulate_open_loop_c(m, v, np.asarray(x0), float(f_com), 1.0)
        Xn = np.asarray(_native_open_loop(v, x0, f_com, h))
        assert X.shape == Xn.shape and abs(t[-1] - 1.0) < 1e-9
        err = _rel_error(X, Xn)
        assert max(err.values()) < 1e-6, (name, err)
        # the thrust from MuJoCo's propeller speed equals the motor state f_P
        np.testing.assert_allclose(thrust, X[:, 13], rtol=1e-9, err_msg=name)
        if name == "hover":  # and the equilibrium is held
            assert np.abs(X[-1, 10:13] - X[0, 10:13]).max() < 1e-9


def test_closed_loop_c_matches_native(paper):
    """LQG controller, no noise, 10 s: MuJoCo C and the native engine end within 1 mm (a perturbed vehicle,
    hand-launched off its hover state)."""
    s, p, d = paper
    pp, cp, ok = nominal_closed_loop(d, s.noise, s.control.params())
    assert bool(ok)
    mc = parse_montecarlo({"duration_s": 10.0, "noise": False, "scenario": "launch",
                           "launch": {"rate_fraction": 0.05, "roll_pitch_deg": 5.0}})
    plant, ctrl, scen = build(mc, s.control, s.opts)
    kp, kr = jax.random.split(jax.random.PRNGKey(7))
    P = plant.perturb(pp, kp)
    r = jax.jit(lambda P, k: rollout(plant, ctrl, scen, P, cp, k))(P, kr)
    m = M.model_from_vehicle(P.vehicle, timestep=scen.dt / scen.substeps)
    xc, failed, fs, _ = M.closed_loop_c(m, plant, ctrl, scen, P, cp, kr)
    assert not failed and not bool(r.failed)
    x0 = np.asarray(scen.initial_state(P, jax.random.split(kr)[0]))
    assert np.linalg.norm(xc[0:3] - x0[0:3]) > 0.01  # the loop did move the vehicle
    assert np.linalg.norm(xc[0:3] - np.asarray(r.final_state[0:3])) < 1e-3  # (measured: ~1e-9 m)


def test_mjx_batched_fields_match_per_candidate_models(paper):
    """vmapped MJX forward with the per-vehicle fields of model_fields == MuJoCo C's mj_forward on a model
    compiled from each perturbed vehicle's MJCF (mujoco#1607: no derived field is left stale)."""
    import mujoco
    from mujoco import mjx

    s, p, d = paper
    pp, cp, _ = nominal_closed_loop(d, s.noise, s.control.params())
    mc = parse_montecarlo({"perturbation": {"inertia": 0.1, "inertia_axes_deg": 20.0, "mass": 0.1, "drag": 0.3}})
    plant, _, _ = build(mc, s.control, s.opts)
    mp = M.MjxPlant(plant, p)
    keys = jax.random.split(jax.random.PRNGKey(1), 4)
    params = jax.jit(jax.vmap(lambda k: mp.perturb(mp.params(pp), k)))(keys)
    x14 = cl_to_inertial(jnp.concatenate([d.eq.x, d.hover.f[None]]), d.eq.R_CB, 0.0).at[10:13].add(
        jnp.array([0.7, -0.4, 1.1])).at[13].add(0.1)
    u = d.hover.f + 0.2
    xm, xdot = jax.jit(jax.vmap(lambda prm: (lambda xm: (xm, mp.dynamics(prm, xm, u)))(
        M.state_to_mujoco(x14, prm.pp.vehicle))))(params)
    xm, xdot = np.asarray(xm), np.asarray(xdot)
    for i in range(keys.shape[0]):
        v = jax.tree.map(lambda a: a[i], params.pp.vehicle)
        m = M.model_from_vehicle(v)
        dd = mujoco.MjData(m)
        dd.qpos[:], dd.qvel[:], dd.act[:] = xm[i, 0:8], xm[i, 8:15], xm[i, 15:16]
        tau, thrust, drag = (np.asarray(a) for a in M.force_law(v, xm[i, 11:14], xm[i, 14], xm[i, 15], u, s.opts))
        dd.ctrl[:] = [u, tau, thrust]
        dd.qfrc_applied[3:6] = drag
        mujoco.mj_forward(m, dd)
        np.testing.assert_allclose(xdot[i, 8:15], dd.qacc, rtol=1e-9, atol=1e-9 * np.abs(dd.qacc).max())
        np.testing.assert_allclose(xdot[i, 15], dd.act_dot[0], rtol=1e-12)
    # and the batched fields are consistent with what MuJoCo compiles for that vehicle
    v0 = jax.tree.map(lambda a: a[0], params.pp.vehicle)
    m0 = M.model_from_vehicle(v0)
    mx = mjx.put_model(m0)
    f0 = jax.tree.map(lambda a: np.asarray(a[0]), params.fields)
    for k in ("body_mass", "body_subtreemass", "body_pos", "actuator_gear", "actuator_dynprm"):
        np.testing.assert_allclose(f0[k], np.asarray(getattr(mx, k)), rtol=1e-12, atol=1e-15, err_msg=k)
    for b in (M.AIRFRAME, M.PROPELLER):  # same inertia tensor (the principal axes may be ordered differently)
        def tensor(inertia, iquat):
            R = np.asarray(quat_to_rotmat(jnp.asarray(iquat)))
            return R @ np.diag(inertia) @ R.T
        np.testing.assert_allclose(tensor(f0["body_inertia"][b], f0["body_iquat"][b]),
                                   tensor(m0.body_inertia[b], m0.body_iquat[b]), rtol=0, atol=1e-15)


@pytest.mark.slow
def test_mjx_sweep_stage_matches_native_on_smoke_grid(fig6):
    """The backend hook: the sweep's Monte Carlo stage with the MJX simulator vs the native engine on the same
    cells, keys and nominal controllers (cell_montecarlo, as mcdesign.monospinner.loop's stage evaluates a cell):
    failure counts within 2 per cell (measured: identical), final distances and std(u) equal to 1e-6."""
    from mcdesign.engine import vehicle_keys
    from mcdesign.monospinner.loop import cell_montecarlo, montecarlo_stage

    s, comp, aero = fig6
    assert s.control.lqr_costs.weights() == PAPER_LQR
    dcfg = DesignConfig.model_validate({"vary": "electronics", "x": [-0.44, -0.08], "y": [-0.24, 0.16],
                                        "resolution": 0.12, "chosen": [-0.32, -0.03]})
    X, Y = np.meshgrid(dcfg.x_values, dcfg.y_values)
    xy = np.stack([X.ravel(), Y.ravel()], axis=1)  # the sweep's cell order: row-major over (y, x)
    designs = [jit_design(vehicle_from_components(comp.with_point("electronics", jnp.array([x, y, 0.0])), aero),
                          PAPER_LQR, s.opts) for x, y in xy]  # the session's compiled design
    res = {"hover_ok": np.array([bool(d.hover.ok) for d in designs]),
           "controllable": np.array([bool(d.controllable) for d in designs]),
           "omega_BE_B": np.array([np.asarray(d.hover.omega_BE_B) for d in designs])}
    ok = res["hover_ok"] & res["controllable"]
    assert 3 <= int(ok.sum()) < xy.shape[0]
    mc = parse_montecarlo({"vehicles": 3, "duration_s": 0.3, "failure_distance": 0.01, "chunk_cells": 16,
                           "record_every": 10})
    seed = 5
    stage, _ = montecarlo_stage(s, dcfg, mc, xy, seed, jnp.float64, simulate=M.montecarlo_simulator(s, mc, jnp.float64),
                                name="montecarlo_mjx")
    cells = stage.select(res)
    np.testing.assert_array_equal(cells, np.flatnonzero(ok))
    b = stage.compute(cells, res)
    plant, ctrl, scen = build(mc, s.control, s.opts)
    native = jax.jit(lambda pp, cp, keys: cell_montecarlo(plant, ctrl, scen, pp, cp, keys, jnp.float64)[0])
    a = {k: [] for k in ("failures", "median_final_distance", "u_std")}
    for i in cells:
        pp, cp, _ = nominal_closed_loop(designs[i], s.noise, s.control.params())
        r = native(pp, cp, vehicle_keys(seed, jnp.array([i]), mc.vehicles)[0])
        for k in a:
            a[k].append(np.asarray(r[k]))
    a = {k: np.array(v) for k, v in a.items()}
    assert np.all(np.abs(a["failures"] - b["failures"]) <= 2)
    assert 0 < a["failures"].sum() < 3 * ok.sum(), a["failures"]  # the threshold makes the cells differ
    np.testing.assert_array_equal(a["failures"], b["failures"])
    np.testing.assert_allclose(b["median_final_distance"], a["median_final_distance"], rtol=1e-6)
    np.testing.assert_allclose(b["u_std"], a["u_std"], rtol=1e-6)
    assert np.all(b["mc_controller_ok"])  # every selected cell has a controller
