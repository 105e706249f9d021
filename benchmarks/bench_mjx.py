"""Vehicle-steps per second on the Monte Carlo workload: native engine vs MJX (jit + vmap) vs MuJoCo C through
``mujoco.rollout`` (threads), side by side in one run.

Workload: the paper vehicle (configs/monospinner_paper.yaml) with its LQG controller at 1 kHz, hover scenario,
measurement and actuator noise on, perturbed vehicles (the default perturbation), one RK4 step per control
period. A vehicle-step is one control period of one vehicle.

* native: ``mcdesign.engine.monte_carlo`` (jit + vmap) on the default JAX device;
* mjx: the same engine with :class:`mcdesign.monospinner.mjx.MjxPlant` (``mjx.forward`` at each RK4 stage);
* rollout: MuJoCo C, ``mujoco.rollout`` with ``--threads`` threads, one call per control period (controller and
  force law held over the period, evaluated with JAX/numpy on the host in between: :func:`rollout_closed_loop`,
  this benchmark's own backend, an approximation whose error it reports); plus ``rollout-open``: the
  same models stepped open loop in a single ``rollout`` call (the C physics alone, no controller);
* breakdown: one dynamics evaluation for the whole batch, native vs MJX (forward, and the leaner "smooth"
  pipeline), to show where MJX's time goes.

Needs only jax, numpy, scipy, pyyaml, mcdesign and the mujoco + mujoco-mjx wheels (no network). Examples::

    python benchmarks/bench_mjx.py --batch 64 256 --duration 0.5          # a CPU sandbox
    python benchmarks/bench_mjx.py --batch 1024 16384 65536 --duration 2 --precision float32 --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def _block(tree):
    import jax

    jax.tree.map(lambda a: a.block_until_ready() if hasattr(a, "block_until_ready") else a, tree)
    return tree


def _time(fn, *args, repeats: int = 1):
    """(compile+first run seconds, best of ``repeats`` timed runs)."""
    t0 = time.perf_counter()
    _block(fn(*args))
    first = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        _block(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return first, best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, nargs="+", default=[64, 256], help="vehicles per run")
    ap.add_argument("--duration", type=float, default=0.5, help="simulated seconds (1 kHz control)")
    ap.add_argument("--precision", choices=["float64", "float32"], default="float64",
                    help="native and MJX (MuJoCo C is always float64)")
    ap.add_argument("--threads", type=int, default=os.cpu_count(), help="mujoco.rollout threads")
    ap.add_argument("--rollout-max-batch", type=int, default=4096,
                    help="skip the closed-loop rollout above this batch (it builds one MjModel per vehicle)")
    ap.add_argument("--skip", nargs="*", default=[], choices=["native", "mjx", "rollout", "breakdown"])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--json", type=Path, help="also write the results here")
    args = ap.parse_args(argv)

    import jax
    import jax.numpy as jnp
    import numpy as np

    import mcdesign  # noqa: F401  (float64)
    from mcdesign.config import load_yaml
    from mcdesign.engine import monte_carlo
    from mcdesign.monospinner import mjx as M
    from mcdesign.monospinner.analysis import design
    from mcdesign.monospinner.analyze import Setup
    from mcdesign.monospinner.dynamics import inertial_dynamics
    from mcdesign.monospinner.loop import build, nominal_closed_loop
    from mcdesign.monospinner.schema import MonospinnerConfig, MonteCarloConfig

    dtype = jnp.float32 if args.precision == "float32" else jnp.float64
    setup = Setup.of(MonospinnerConfig.model_validate(load_yaml(REPO / "configs" / "monospinner_paper.yaml")))
    p = setup.params()
    d = jax.jit(design)(p, setup.control.lqr_costs.weights())
    pp64, cp64, _ = nominal_closed_loop(d, setup.noise, setup.control.params())
    cast = lambda t: jax.tree.map(lambda a: a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a, t)  # noqa: E731
    pp, cp = cast(pp64), cast(cp64)
    mc = MonteCarloConfig.model_validate({"duration_s": args.duration, "scenario": "hover", "noise": True})
    plant, ctrl, scen = build(mc, setup.control, setup.opts)
    mplant = M.MjxPlant(plant, p, timestep=scen.dt)
    mplant_smooth = M.MjxPlant(plant, p, timestep=scen.dt, pipeline="smooth")
    steps = scen.n_steps

    info = {"devices": [str(x) for x in jax.devices()], "backend": jax.default_backend(), "cpu_count": os.cpu_count(),
            "machine": platform.machine(), "python": platform.python_version(), "jax": jax.__version__,
            **M.versions(), "precision": args.precision, "duration_s": args.duration, "control_steps": steps,
            "threads": args.threads}
    print(json.dumps(info), flush=True)
    rows = []

    native = jax.jit(lambda pp, cp, k: monte_carlo(plant, ctrl, scen, pp, cp, k).final_state[:, 0:3])
    mjxrun = jax.jit(lambda pp, cp, k: M.mjx_closed_loop(mplant, ctrl, scen, pp, cp, k).failed)

    def record(name, n, first, best, extra=None):
        row = {"backend": name, "batch": n, "first_s": round(first, 3), "run_s": round(best, 4),
               "vehicle_steps_per_s": n * steps / best, **(extra or {})}
        rows.append(row)
        print(f"{name:>14}  batch {n:>7}  compile+run {first:8.2f} s  run {best:9.4f} s  "
              f"{row['vehicle_steps_per_s']:12.4g} vehicle-steps/s" + (f"  {extra}" if extra else ""), flush=True)

    for n in args.batch:
        keys = jax.random.split(jax.random.PRNGKey(0), n)
        if "native" not in args.skip:
            record("native", n, *_time(native, pp, cp, keys, repeats=args.repeats))
        if "mjx" not in args.skip:
            record("mjx", n, *_time(mjxrun, pp, cp, keys, repeats=args.repeats))
        if "rollout" not in args.skip and n <= args.rollout_max_batch:
            timing = {}
            t0 = time.perf_counter()
            x14, _ = rollout_closed_loop(plant, ctrl, scen, pp64, cp64, keys, n_threads=args.threads, timing=timing)
            total = time.perf_counter() - t0
            loop = timing["controller_s"] + timing["force_law_s"] + timing["rollout_s"]
            ref = np.asarray(jax.jit(lambda pp, cp, k: monte_carlo(plant, ctrl, scen, pp, cp, k).final_state[:, 0:3])(
                pp64, cp64, keys))
            extra = {k: round(v, 3) for k, v in timing.items()}
            extra["max_final_pos_diff_vs_native_m"] = float(np.abs(x14[:, 0:3] - ref).max())
            rows.append({"backend": "rollout", "batch": n, "first_s": round(total, 3), "run_s": round(loop, 4),
                         "vehicle_steps_per_s": n * timing["timed_periods"] / loop, **extra})
            print(f"{'rollout':>14}  batch {n:>7}  setup+run {total:8.2f} s  loop {loop:9.4f} s  "
                  f"{rows[-1]['vehicle_steps_per_s']:12.4g} vehicle-steps/s  {extra}", flush=True)
            record("rollout-open", n, *_rollout_open(M, p, scen, n, steps, args.threads))
        if "breakdown" not in args.skip:
            rows.extend(_breakdown(M, inertial_dynamics, mplant, mplant_smooth, pp, n, dtype))

    if args.json:
        args.json.write_text(json.dumps({"info": info, "rows": rows}, indent=1))
    return 0


def set_model_fields(m, fields: dict):
    """A copy of the C model ``m`` with ``fields`` (numpy-convertible) written in."""
    import copy

    import numpy as np

    m2 = copy.deepcopy(m)
    for k, v in fields.items():
        getattr(m2, k)[...] = np.asarray(v, float)
    return m2


def _force_law_np(pv: dict, w, Om, fm, u, drag: str, k_s: float):
    """numpy :func:`mcdesign.monospinner.mjx.force_law` (batched over a leading axis or not)."""
    import numpy as np

    rel = Om - w @ pv["n"]
    thrust = pv["kf"] * rel * np.abs(rel)
    fdot = (u - fm) / pv["tau"]
    safe = np.sqrt(np.maximum(pv["kf"] * fm, np.finfo(float).tiny))
    spin = np.sqrt(np.maximum(fm, 0.0) / pv["kf"])
    tau = pv["kap"] * thrust + pv["IP"] * fdot / (2.0 * safe) + k_s * (spin - rel)
    K = pv["K"]
    if drag == "norm":
        dr = -np.sqrt(np.sum(w * w, -1, keepdims=True) + np.finfo(float).tiny) * K * w
    else:
        dr = -K * w * np.abs(w)
    return tau, thrust, dr


def rollout_closed_loop(plant, controller, scenario, pp, cp, keys, *, n_threads: int | None = None,
                        spin_time_constant: float | None = None, timing: dict | None = None):
    """Closed loops of perturbed vehicles on MuJoCo C through ``mujoco.rollout`` (one call per control period,
    ``substeps`` steps each, ``n_threads`` threads; float64). The controller (jitted, vmapped), the force law and
    the drag are evaluated at the start of each control period and held over it (zero-order hold, unlike the
    per-stage force law of the other two paths). Returns ``(final 14-states (n, 14), failed (n,))``; ``timing``
    (a dict) collects seconds spent in the controller, the force law and ``rollout`` itself."""

    import jax
    import jax.numpy as jnp
    import mujoco
    import numpy as np
    from mujoco import rollout as mj_rollout

    from mcdesign.monospinner.mjx import (
        SPIN_TIME_CONSTANT,
        model_fields,
        model_from_vehicle,
        nominal_fields,
        state_from_mujoco,
        state_to_mujoco,
    )
    from mcdesign.monospinner.mjx.forces import numpy_vehicle

    spin_time_constant = SPIN_TIME_CONSTANT if spin_time_constant is None else spin_time_constant

    n = keys.shape[0]
    n_threads = n_threads or os.cpu_count() or 1
    h = scenario.dt / scenario.substeps
    base = model_from_vehicle(pp.vehicle, timestep=h)
    nominal = nominal_fields(base)

    @jax.jit
    def vehicles(keys):
        kp, kr = jax.vmap(jax.random.split)(keys).transpose(1, 0, 2)
        v = jax.vmap(lambda k: plant.perturb(pp, k).vehicle)(kp)
        return v, kr, jax.vmap(lambda vv: model_fields(nominal, vv))(v)

    veh, kr, fields = vehicles(keys)
    fields = jax.tree.map(np.asarray, fields)
    models = [set_model_fields(base, {k: a[i] for k, a in fields.items()}) for i in range(n)]
    pps = jax.vmap(lambda v: pp._replace(vehicle=v))(veh)

    @jax.jit
    def init(pps, kr):
        def one(pp1, key):
            ik, nk = jax.random.split(key)
            x0 = scenario.initial_state(pp1, ik)
            k0m, _ = jax.random.split(jax.random.fold_in(nk, 0))
            y0 = plant.measure(pp1, x0, k0m)
            return state_to_mujoco(x0, pp1.vehicle), controller.init(cp, y0, scenario.reference(jnp.zeros(()))), nk
        return jax.vmap(one)(pps, kr)

    @jax.jit
    def ctrl(pps, c, xm, nk, k):
        def one(pp1, c1, xm1, nk1):
            km, ka = jax.random.split(jax.random.fold_in(nk1, k))
            y = plant.measure(pp1, state_from_mujoco(xm1), km)
            t = k * scenario.dt
            c_new, command = controller.step(cp, c1, y, scenario.reference(t), t)
            return c_new, plant.actuate(pp1, command, ka)
        return jax.vmap(one)(pps, c, xm, nk)

    xm, cstate, nk = init(pps, kr)
    xm = np.asarray(xm)
    spec_state = mujoco.mjtState.mjSTATE_FULLPHYSICS
    spec_ctrl = mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_QFRC_APPLIED
    nstate = mujoco.mj_stateSize(base, spec_state)
    # the full physics state starts with time (1), qpos (8), qvel (7), act (1), in mjtState bit order
    head = (mujoco.mjtState.mjSTATE_TIME | mujoco.mjtState.mjSTATE_QPOS | mujoco.mjtState.mjSTATE_QVEL
            | mujoco.mjtState.mjSTATE_ACT)
    assert mujoco.mj_stateSize(base, head) == 17
    d0 = mujoco.MjData(base)
    state = np.zeros((n, nstate))
    mujoco.mj_getState(base, d0, state[0], spec_state)
    state[:] = state[0]
    state[:, 1:17] = xm
    datas = [mujoco.MjData(base) for _ in range(n_threads)]
    pv = {k: v for k, v in numpy_vehicle(pp.vehicle).items()}
    K = np.asarray(veh.drag_B)
    k_s = pv["IP"] / spin_time_constant
    control = np.zeros((n, 1, base.nu + base.nv))
    t_ctrl = t_force = t_roll = 0.0
    with mj_rollout.Rollout(nthread=n_threads) as roller:
        for k in range(scenario.n_steps):
            t0 = time.perf_counter()
            cstate, u = ctrl(pps, cstate, jnp.asarray(state[:, 1:17]), nk, k)
            u = np.asarray(u)
            t1 = time.perf_counter()
            pv["K"] = K
            tau, thrust, dr = _force_law_np(pv, state[:, 12:15], state[:, 15], state[:, 16], u, plant.opts.drag, k_s)
            control[:, 0, 0] = u
            control[:, 0, 1] = tau
            control[:, 0, 2] = thrust
            control[:, 0, base.nu + 3:base.nu + 6] = dr
            t2 = time.perf_counter()
            out, _ = roller.rollout(models, datas, state, control, control_spec=spec_ctrl, nstep=scenario.substeps)
            state = out[:, -1, :]
            t3 = time.perf_counter()
            if k > 0:  # the first period includes the controller's compilation
                t_ctrl, t_force, t_roll = t_ctrl + t1 - t0, t_force + t2 - t1, t_roll + t3 - t2
    if timing is not None:
        timing.update({"controller_s": t_ctrl, "force_law_s": t_force, "rollout_s": t_roll,
                       "timed_periods": scenario.n_steps - 1})
    x14 = np.asarray(jax.vmap(state_from_mujoco)(jnp.asarray(state[:, 1:17])))
    ref = np.asarray(scenario.reference(scenario.n_steps * scenario.dt))
    dist = np.linalg.norm(x14[:, 0:3] - ref, axis=1)
    failed = ~(dist <= scenario.failure_distance) | ~np.all(np.isfinite(x14), axis=1)
    return x14, failed


def _rollout_open(M, p, scen, n, steps, threads):
    """The C physics alone: n copies of the nominal model stepped open loop at the hover command (no
    callback: the force-law controls are held at their hover values), one rollout call."""
    import mujoco
    import numpy as np
    from mujoco import rollout as mj_rollout

    m = M.model_from_vehicle(p, timestep=scen.dt / scen.substeps)
    dd = mujoco.MjData(m)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    s0 = np.zeros(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, dd, s0, spec)
    state0 = np.tile(s0, (n, 1))
    ctrl = np.zeros((n, 1, m.nu))
    datas = [mujoco.MjData(m) for _ in range(threads)]
    with mj_rollout.Rollout(nthread=threads) as r:
        t0 = time.perf_counter()
        r.rollout([m] * n, datas, state0, ctrl, nstep=steps * scen.substeps)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        r.rollout([m] * n, datas, state0, ctrl, nstep=steps * scen.substeps)
        best = time.perf_counter() - t0
    return first, best


def _breakdown(M, inertial_dynamics, mplant, mplant_smooth, pp, n, dtype, evals: int = 100):
    """Seconds per dynamics evaluation of the whole batch (``evals`` chained evaluations in one jit)."""
    import jax
    import jax.numpy as jnp

    keys = jax.random.split(jax.random.PRNGKey(1), n)
    params = jax.jit(jax.vmap(lambda k: mplant.perturb(mplant.params(pp), k)))(keys)
    x14 = jnp.concatenate([jnp.zeros(6, dtype), jnp.array([1, 0, 0, 0], dtype), jnp.array([6.6, -2.0, 24.7], dtype),
                           jnp.array([2.1], dtype)])
    xm = jax.jit(jax.vmap(lambda prm: M.state_to_mujoco(x14, prm.pp.vehicle)))(params)
    u = jnp.asarray(2.1, dtype)

    def chain(f, x0):
        return jax.jit(lambda x0: jax.lax.fori_loop(0, evals, lambda i, x: x + 1e-9 * f(x), x0))

    cases = {
        "native f(x)": chain(lambda x: jax.vmap(lambda prm, xx: inertial_dynamics(prm.pp.vehicle, xx, u))(params, x),
                             jnp.tile(x14, (n, 1))),
        "mjx forward": chain(lambda x: jax.vmap(lambda prm, xx: mplant.dynamics(prm, xx, u))(params, x), xm),
        "mjx smooth": chain(lambda x: jax.vmap(lambda prm, xx: mplant_smooth.dynamics(prm, xx, u))(params, x), xm),
    }
    rows = []
    for name, fn in cases.items():
        x0 = jnp.tile(x14, (n, 1)) if name.startswith("native") else xm
        first, best = _time(fn, x0, repeats=2)
        per = best / evals
        rows.append({"backend": f"breakdown: {name}", "batch": n, "s_per_eval": per, "evals_per_s": n / per})
        print(f"  breakdown {name:>12}  batch {n:>7}  {per * 1e6:10.2f} us per batched evaluation  "
              f"({n / per:10.4g} vehicle-evaluations/s)", flush=True)
    return rows


if __name__ == "__main__":
    sys.exit(main())
