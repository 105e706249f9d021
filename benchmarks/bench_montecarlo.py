"""Monte Carlo throughput (vehicle-steps per second) of the Monospinner closed loop (Section 5.2.2 workload).

Usage: python benchmarks/bench_montecarlo.py [--lanes 1000 45000] [--steps 2000] [--dtype float32] [--numpy 4]

Variants, measured in the same run:
  engine   mcdesign.engine.monte_carlo with the project's MonospinnerPlant (I_B^-1 precomputed per vehicle, so
           each RK4 stage is elementwise work that XLA fuses)
  plain    the same vmap + lax.scan rollout with I_B^-1 formed again in every RK4 stage, the baseline
  fused    mcdesign.monospinner.fused (the same closed loop in one Pallas/Triton kernel, state in registers for all steps;
           "fused-xla": the same struct-of-arrays step under lax.scan); lanes = cells x vehicles (200 per cell)
  numpy    a per-vehicle numpy loop of the same closed loop (CPU baseline, a few vehicles)
It also prints the FLOPs per vehicle-step that XLA's cost analysis reports for one control step, and the
fraction of the device's peak FP32 rate (H100 SXM: 67 TFLOP/s non-tensor) reached.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

import mcdesign  # noqa: F401  (float64 on)
import jax
import jax.numpy as jnp

from mcdesign.monospinner.analysis import design
from mcdesign.config import load_yaml
from mcdesign.engine import monte_carlo, vehicle_keys
from mcdesign.monospinner.controller import nominal_closed_loop
from mcdesign.monospinner.scenarios import build
from mcdesign.monospinner.schema import MonospinnerConfig, MonteCarloConfig
from mcdesign.monospinner.analyze import Setup

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
PEAK_FP32 = {"H100": 67e12, "H200": 67e12}


def setup_loop(steps: int, substeps: int):
    cfg = load_yaml(ROOT / "configs" / "monospinner_paper.yaml")
    s = Setup.of(MonospinnerConfig.model_validate(cfg))
    d = design(s.params(), s.control.lqr_costs.weights(), s.opts)
    pp, cp, ok = nominal_closed_loop(d, s.noise, s.control.params())
    mc = MonteCarloConfig.model_validate({"vehicles": 1, "duration_s": steps * s.control.period_s, "substeps": substeps,
                           "record_every": 1})
    return s, pp, cp, build(mc, s.control, s.opts)


import dataclasses

from mcdesign.monospinner.dynamics import inertial_dynamics
from mcdesign.monospinner.plant import MonospinnerPlant


@dataclasses.dataclass(frozen=True)
class PlainPlant(MonospinnerPlant):
    def dynamics(self, params, x, u):
        return inertial_dynamics(params.vehicle, x, u, self.opts)


def cast(tree, dtype):
    return jax.tree.map(lambda a: a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a, tree)


def _time(fn, keys, repeats):
    """(best wall time of ``repeats`` runs, time of the first call: compile + run), seconds."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(keys))
    compile_s = time.perf_counter() - t0
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(keys))
        best = min(best, time.perf_counter() - t0)
    return best, compile_s


def bench_engine(pp, cp, triple, lanes: int, dtype, repeats: int = 2, plain: bool = False):
    plant, ctrl, scen = triple
    if plain:
        plant = PlainPlant(plant.opts, plant.perturbation, plant.noise)
    ppc, cpc = cast(pp, dtype), cast(cp, dtype)
    keys = vehicle_keys(0, jnp.arange(1), lanes)[0]
    fn = jax.jit(lambda k: monte_carlo(plant, ctrl, scen, ppc, cpc, k).failed)
    return _time(fn, keys, repeats)


def bench_fused(pp, cp, triple, lanes: int, dtype, impl: str, block: int, num_warps: int, vehicles: int = 200,
                repeats: int = 2):
    from mcdesign.monospinner.fused import fused_monte_carlo

    plant, _, scen = triple
    n_cells = max(1, lanes // vehicles)
    ppb = jax.tree.map(lambda a: jnp.broadcast_to(a, (n_cells,) + a.shape), pp)
    cpb = jax.tree.map(lambda a: jnp.broadcast_to(a, (n_cells,) + a.shape), cp)
    keys = vehicle_keys(0, jnp.arange(n_cells), vehicles)
    fn = jax.jit(lambda k: fused_monte_carlo(plant, scen, ppb, cpb, k, dtype, impl=impl, block=block,
                                             num_warps=num_warps).failed)
    return (*_time(fn, keys, repeats), n_cells * vehicles)


def flops_per_step(pp, cp, triple, dtype):
    plant, ctrl, scen = triple
    ppc, cpc = cast(pp, dtype), cast(cp, dtype)
    from mcdesign.integrate import rk4_step

    def step(x, c, key):
        km, ka = jax.random.split(key)
        y = plant.measure(ppc, x, km)
        c, cmd = ctrl.step(cpc, c, y, scen.reference(0.0), 0.0)
        u = plant.actuate(ppc, cmd, ka)
        f = lambda s: plant.dynamics(ppc, s, u)  # noqa: E731
        for _ in range(scen.substeps):
            x = rk4_step(f, x, scen.dt / scen.substeps)
        return x, c

    x0 = scen.initial_state(ppc, jax.random.PRNGKey(0))
    c0 = ctrl.init(cpc, plant.measure(ppc, x0, jax.random.PRNGKey(1)), jnp.zeros(3))
    comp = jax.jit(step).lower(x0, c0, jax.random.PRNGKey(2)).compile()
    ca = comp.cost_analysis()
    if isinstance(ca, list):
        ca = ca[0]
    return float(ca.get("flops", float("nan"))) if ca else float("nan")


def fused_flops_per_step(pp, cp, triple, dtype):
    """(float ops, int ops) of one fused control step of one lane, counted on its jaxpr
    (:func:`fused_setup.step_ops`; XLA's cost analysis of this scalar-unrolled code is not meaningful)."""
    from fused_setup import step_ops

    from mcdesign.monospinner import fused

    return step_ops(fused, pp, cp, triple, dtype)


def numpy_loop(pp, cp, triple, n_vehicles: int, steps: int):
    """Per-vehicle numpy closed loop (same equations, float64), for the CPU baseline."""
    plant, ctrl, scen = triple
    dyn = jax.jit(lambda x, u: plant.dynamics(pp, x, u))  # one jitted call per RK4 stage: a typical 'loop' user
    meas = jax.jit(lambda x, k: plant.measure(pp, x, k))
    A, B, K, Kf = (np.asarray(a) for a in (cp.A_filter, cp.B_filter, cp.K_d, cp.K_f))
    f_bar, fmax, sbar = float(cp.f_bar), float(cp.max_thrust), np.asarray(cp.s_bar_C)
    rng = np.random.default_rng(0)
    h = scen.dt / scen.substeps
    t0 = time.perf_counter()
    for v in range(n_vehicles):
        x = np.asarray(scen.initial_state(pp, jax.random.PRNGKey(v)))
        xh = np.zeros(12)
        up = 0.0
        for k in range(steps):
            y = meas(x, jax.random.PRNGKey(k))
            z = np.concatenate([np.asarray(y.s_C) - sbar, np.asarray(y.rest)]) + np.asarray(y.noise)
            xh = A @ xh + B * up + Kf @ z
            u = -K @ xh
            fc = np.clip(f_bar + u + float(pp.act_std) * rng.standard_normal(), 0, fmax)
            up = float(np.clip(f_bar + u, 0, fmax) - f_bar)
            for _ in range(scen.substeps):
                k1 = np.asarray(dyn(x, fc))
                k2 = np.asarray(dyn(x + 0.5 * h * k1, fc))
                k3 = np.asarray(dyn(x + 0.5 * h * k2, fc))
                k4 = np.asarray(dyn(x + h * k3, fc))
                x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--lanes", type=int, nargs="+", default=[256, 2048])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--substeps", type=int, default=1)
    ap.add_argument("--dtype", nargs="+", default=["float32", "float64"])
    ap.add_argument("--variants", nargs="+", default=["engine", "plain"], choices=["engine", "plain", "fused", "fused-xla"])
    ap.add_argument("--blocks", nargs="+", default=["64:2"], help="fused kernel lanes-per-program:num_warps")
    ap.add_argument("--numpy", type=int, default=0, help="vehicles in the numpy loop baseline (0: skip)")
    ap.add_argument("--numpy-steps", type=int, default=200)
    args = ap.parse_args()
    dev = jax.devices()[0]
    print(f"device: {dev.device_kind} ({dev.platform}), jax {jax.__version__}, {jax.device_count()} device(s)")
    s, pp, cp, triple = setup_loop(args.steps, args.substeps)
    print(f"workload: paper vehicle, {args.steps} control steps at {s.control.rate_hz:.0f} Hz, RK4 x{args.substeps}")
    peak = next((v for k, v in PEAK_FP32.items() if k in dev.device_kind), None)
    print(f"{'variant':8} {'dtype':8} {'lanes':>8} {'steps':>6} {'time_s':>9} {'compile_s':>9} {'veh-steps/s':>12} "
          f"{'GFLOP/s':>9} {'%peak32':>7}")
    for dt_name in args.dtype:
        dtype = jnp.float32 if dt_name == "float32" else jnp.float64
        fl = flops_per_step(pp, cp, triple, dtype)
        fl_fused, int_fused = fused_flops_per_step(pp, cp, triple, dtype)
        for lanes in args.lanes:
            def report(variant, t, c, n_lanes):
                rate = n_lanes * args.steps / t
                gf = rate * (fl_fused if variant.startswith("fused") else fl) / 1e9
                pk = f"{100 * gf * 1e9 / peak:7.2f}" if peak and dt_name == "float32" else "      -"
                print(f"{variant:8} {dt_name:8} {n_lanes:8d} {args.steps:6d} {t:9.4f} {c:9.2f} {rate:12.3e} {gf:9.1f} "
                      f"{pk}", flush=True)

            for variant in args.variants:
                if variant.startswith("fused"):
                    impl = "xla" if variant == "fused-xla" else "pallas"
                    for bw in (args.blocks if impl == "pallas" else ["64:2"]):
                        b, w = bw.split(":")
                        name = variant if impl == "xla" else f"fused{b}/{w}"
                        try:
                            report(name, *bench_fused(pp, cp, triple, lanes, dtype, impl, int(b), int(w)))
                        except Exception as e:  # report and go on with the other variants
                            print(f"{name:8} {dt_name:8} {lanes:8d} FAILED: {type(e).__name__}: {str(e)[:2000]}",
                                  flush=True)
                else:
                    report(variant, *bench_engine(pp, cp, triple, lanes, dtype, plain=variant == "plain"), lanes)
        print(f"  (XLA cost analysis: {fl:.0f} FLOPs per vehicle-step (engine), {fl_fused:.0f} float ops + {int_fused} "
              f"integer/logical ops (fused step, counted on its jaxpr), {dt_name})")
    if args.numpy:
        t = numpy_loop(pp, cp, triple, args.numpy, args.numpy_steps)
        rate = args.numpy * args.numpy_steps / t
        print(f"{'numpy':8} {'float64':8} {args.numpy:8d} {args.numpy_steps:6d} {t:9.4f} {'-':>9} {rate:12.3e}")


if __name__ == "__main__":
    main()
