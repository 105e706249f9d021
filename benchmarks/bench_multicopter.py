"""A 100 x 100 grid of the quadrotor with one failed rotor: relaxed hover, design (linear model, PBH, LQR) and
the saturation probability (46)-(54) per rotor and for any rotor, as one jitted, vmapped program.

    python benchmarks/bench_multicopter.py                 # 100 x 100, float64, CPU
    python benchmarks/bench_multicopter.py --n 50 --chunk 2500

The vehicle is ``configs/quadrotor_failures.yaml`` with ``failed_rotors: [0]``; the grid moves its centre of mass
over ``[-2, 2] cm`` in x and y. The first call (compilation included) and a second call on the same shapes (the
compute alone) are timed with ``block_until_ready``; the design counts (hover found, controllable) are printed
so a fast wrong answer shows.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100, help="cells per axis (n x n grid)")
    ap.add_argument("--chunk", type=int, default=10_000, help="cells per compiled call")
    ap.add_argument("--span", type=float, default=0.02, help="half-range of the CoM offset [m]")
    args = ap.parse_args()

    import jax
    import jax.numpy as jnp
    import numpy as np

    import mcdesign  # noqa: F401  (float64)
    from mcdesign.api import load_config
    from mcdesign.multicopter.analysis import design_at
    from mcdesign.multicopter.hover import solve_hover
    from mcdesign.multicopter.linear import StateLayout
    from mcdesign.multicopter.saturation import saturation

    cfg = load_config(REPO / "configs" / "quadrotor_failures.yaml", ["vehicle.failed_rotors=[0]"])
    base = cfg.vehicle.params()
    opts = cfg.vehicle.model_options()
    costs = cfg.control.costs()
    meas = jnp.asarray(np.asarray(cfg.noise.measurement))
    act, dt = float(cfg.noise.actuator), 1.0 / cfg.control.rate_hz
    layout = StateLayout(4, False)

    def cell(offset):
        p = base._replace(r_P_B=base.r_P_B - jnp.stack([offset[0], offset[1], 0.0 * offset[0]]))
        h = solve_hover(p, opts)
        d = design_at(p, h, costs, opts, keep_yaw=False)
        s = saturation(layout, h.f, p.max_thrust, p.active, d.lin.A_c, d.lin.B_c, dt, costs, meas, act)
        return {"hover_ok": h.ok, "controllable": d.controllable, "lqr_ok": d.lqr_ok, "log10_p_any": s.log10_p_any,
                "omega": h.omega}

    program = jax.jit(jax.vmap(cell))
    xs = np.linspace(-args.span, args.span, args.n)
    grid = np.stack(np.meshgrid(xs, xs, indexing="ij"), -1).reshape(-1, 2)
    chunks = [grid[i:i + args.chunk] for i in range(0, len(grid), args.chunk)]

    def run():
        outs = [jax.tree.map(np.asarray, jax.block_until_ready(program(jnp.asarray(c)))) for c in chunks]
        return {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}

    t0 = time.perf_counter()
    run()
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = run()
    second = time.perf_counter() - t0
    print(f"multicopter design grid: {len(grid)} cells ({args.n} x {args.n}), chunk {args.chunk}, "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, {jax.devices()[0].device_kind}")
    print(f"  first call (compile + compute): {first:.2f} s")
    print(f"  second call (compute only):     {second:.2f} s  ({1e6 * second / len(grid):.0f} us per cell)")
    print(f"  hover found: {int(out['hover_ok'].sum())}, controllable: {int(out['controllable'].sum())}, "
          f"LQR: {int(out['lqr_ok'].sum())}, spin range: {out['omega'].min():.2f} .. {out['omega'].max():.2f} rad/s, "
          f"log10 P(any rotor) range: {np.nanmin(out['log10_p_any']):.1f} .. {np.nanmax(out['log10_p_any']):.1f}")


if __name__ == "__main__":
    main()
