"""The fused Monospinner kernel on one GPU: the baseline kernel (benchmarks/fused_baseline.py), the current one
(mcdesign.monospinner.fused) in float32 / float64 and block / constants variants, and the engine, in one process.

Usage: python benchmarks/bench_fused.py [--lanes 100000] [--steps 1000] [--repeats 5] [--variants ...]
       [--check] [--json FILE]
A variant is ``KIND:DTYPE[:BLOCK:WARPS[:CONSTS]]`` with KIND base | new | engine, DTYPE f32 | f64, CONSTS
reload | hoist. Lanes = cells x 200 perturbed vehicles of the paper design (the Fig. 7 workload), noise on.
Per variant: ``first_s`` (first call: trace + compile + one run; with JAX's persistent cache warm, a load),
``run_s`` (median of ``repeats`` device-synchronized runs), vehicle-steps/s, and the share of the FP32 (or FP64)
peak of an H100 SXM (67 / 34 TFLOP/s non-tensor) at the op count of one step (every float op of the step's
jaxpr counts one, loops by their trip counts; integer ops listed apart). ``--check``: the Pallas kernel against
the lax.scan driver of the same step on this device (float64, 2 cells x 64 lanes x 200 steps).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import fused_baseline  # noqa: E402
from fused_setup import baseline_controller, cells, paper_loop, step_ops  # noqa: E402
from mcdesign.engine import monte_carlo, vehicle_keys  # noqa: E402
from mcdesign.monospinner import fused  # noqa: E402

PEAK = {"f32": 67e12, "f64": 34e12}  # H100 SXM, non-tensor FMA = 2 flops
DTYPES = {"f32": jnp.float32, "f64": jnp.float64}
VEHICLES = 200


def _sync(out):
    return jax.block_until_ready(out)


def timed(fn, keys, repeats):
    t0 = time.perf_counter()
    _sync(fn(keys))
    first = time.perf_counter() - t0
    runs = [np.nan]
    for _ in range(repeats):
        t0 = time.perf_counter()
        _sync(fn(keys))
        runs.append(time.perf_counter() - t0)
    return first, float(np.median(runs[1:])) if repeats else np.nan


def make_fn(kind, dtype, block, warps, consts, pp, cp, triple, lanes):
    plant, ctrl, scen = triple
    if kind == "base":
        cp = baseline_controller()
    if kind == "engine":
        cast = lambda t: jax.tree.map(lambda a: a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a, t)  # noqa: E731
        ppc, cpc = cast(pp), cast(cp)
        return jax.jit(lambda k: monte_carlo(plant, ctrl, scen, ppc, cpc, k).failed), \
            vehicle_keys(0, jnp.arange(1), lanes)[0], lanes
    n = max(1, lanes // VEHICLES)
    ppb, cpb = cells(pp, n), cells(cp, n)
    keys = vehicle_keys(0, jnp.arange(n), VEHICLES)
    if kind == "base":
        fn = lambda k: fused_baseline.fused_monte_carlo(plant, scen, ppb, cpb, k, dtype, impl="pallas",  # noqa: E731
                                                        block=block, num_warps=warps).failed
    else:
        fn = lambda k: fused.fused_monte_carlo(plant, scen, ppb, cpb, k, dtype, impl="pallas", block=block,  # noqa: E731
                                               num_warps=warps, consts=consts).failed
    return jax.jit(fn), keys, n * VEHICLES


def check(triple, pp, cp):
    plant, _, scen = triple
    keys = vehicle_keys(1, jnp.arange(2), 64)
    run = lambda **kw: jax.jit(lambda k: fused.fused_monte_carlo(plant, scen, cells(pp, 2), cells(cp, 2), k,  # noqa: E731
                                                                 jnp.float64, **kw))(keys)
    a, b = run(impl="xla"), run(impl="pallas")
    d = float(jnp.max(jnp.abs(a.final_state - b.final_state)))
    nf = int(jnp.sum(a.failed != b.failed))
    print(f"check (float64, 2x64 lanes, {scen.n_steps} steps): max |pallas - xla| final state {d:.2e}, "
          f"failed flags differing {nf}, failures {int(jnp.sum(a.failed))}", flush=True)
    return {"max_abs_diff": d, "failed_differ": nf}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--lanes", type=int, default=100_000)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--variants", nargs="+", default=["new:f32:64:2:reload", "base:f32:64:2", "new:f32:64:2:hoist",
                                                      "new:f32:32:1:reload", "new:f32:128:4:reload",
                                                      "new:f64:64:2:reload", "base:f64:64:2", "engine:f32"])
    ap.add_argument("--check", action="store_true")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    dev = jax.devices()[0]
    print(f"device: {dev.device_kind} ({dev.platform}), jax {jax.__version__}; cache dir "
          f"{jax.config.jax_compilation_cache_dir}", flush=True)
    pp, cp, triple = paper_loop(args.steps)
    rows, out = [], {"device": dev.device_kind, "lanes": args.lanes, "steps": args.steps}
    if args.check:
        out["check"] = check(paper_loop(200)[2], pp, cp)
    ops = {}
    for name, mod, c in (("base", fused_baseline, baseline_controller()), ("new", fused, cp)):
        for dt in ("f32", "f64"):
            ops[name, dt] = step_ops(mod, pp, c, triple, DTYPES[dt])
    print("ops per vehicle-step (float, int):", {f"{k[0]}/{k[1]}": v for k, v in ops.items()}, flush=True)
    print(f"{'variant':24} {'first_s':>8} {'run_s':>8} {'veh-steps/s':>12} {'ops':>6} {'%peak':>6}", flush=True)
    for v in args.variants:
        parts = v.split(":")
        kind, dt = parts[0], parts[1]
        block, warps = (int(parts[2]), int(parts[3])) if len(parts) > 3 else (64, 2)
        consts = parts[4] if len(parts) > 4 else "reload"
        try:
            fn, keys, n_lanes = make_fn(kind, DTYPES[dt], block, warps, consts, pp, cp, triple, args.lanes)
            first, run = timed(fn, keys, args.repeats)
        except Exception as e:  # noqa: BLE001  (report and go on)
            print(f"{v:24} FAILED {type(e).__name__}: {str(e)[:1500]}", flush=True)
            rows.append({"variant": v, "error": f"{type(e).__name__}: {str(e)[:300]}"})
            continue
        rate = n_lanes * args.steps / run
        fl = ops.get((kind, dt), (float("nan"), 0))[0]
        pk = 100 * rate * fl / PEAK[dt]
        print(f"{v:24} {first:8.2f} {run:8.4f} {rate:12.3e} {fl:6.0f} {pk:6.1f}", flush=True)
        rows.append({"variant": v, "first_s": first, "run_s": run, "rate": rate, "float_ops": fl,
                     "int_ops": ops.get((kind, dt), (0, 0))[1], "pct_peak": pk, "lanes": n_lanes})
        out["rows"] = rows
        if args.json:  # after every variant: a timeout keeps what was measured
            Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
