"""A 100 x 100 grid of the quadrotor with one failed rotor: relaxed hover, design (linear model, PBH, LQR) and
the saturation probability (46)-(54) per rotor and for any rotor, as one jitted, vmapped program.

    python benchmarks/bench_multicopter.py                      # 100 x 100, float64, CPU, 2 worker processes
    python benchmarks/bench_multicopter.py --workers 1 --stages # one process; and each stage timed alone
    python benchmarks/bench_multicopter.py --n 50 --chunk 2500

The vehicle is ``configs/quadrotor_failures.yaml`` with ``failed_rotors: [0]``; the grid moves its centre of mass
over ``[-2, 2] cm`` in x and y. ``--workers`` splits the grid over that many processes (one CPU core each; XLA's
CPU client runs one program on one thread), which compile on their own, wait for each other, and then compute
their shares at the same time.

The first call (compilation included) and the best of ``--repeats`` further calls on the same shapes (the compute
alone) are timed with ``block_until_ready``: the wall time from the common start until the last worker is done,
and the CPU time (user + system) of all workers together. On a machine shared with other jobs the CPU time is the
steadier number; CPU time / workers is the wall time on that many free cores. The design counts (hover found,
controllable, LQR, saturation) and result ranges are printed so a fast wrong answer shows.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _programs(args):
    """The jitted, vmapped programs of one grid cell (by its CoM offset): ``cell`` and its three stages."""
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

    def vehicle(offset):
        return base._replace(r_P_B=base.r_P_B - jnp.stack([offset[0], offset[1], 0.0 * offset[0]]))

    def hover(offset):
        return solve_hover(vehicle(offset), opts)

    def design(offset, h):
        return design_at(vehicle(offset), h, costs, opts, keep_yaw=False)

    def sat(offset, h, d):
        p = vehicle(offset)
        return saturation(layout, h.f, p.max_thrust, p.active, d.lin.A_c, d.lin.B_c, dt, costs, meas, act)

    def cell(offset):
        h = hover(offset)
        d = design(offset, h)
        s = sat(offset, h, d)
        return {"hover_ok": h.ok, "controllable": d.controllable, "lqr_ok": d.lqr_ok, "saturation_ok": s.ok,
                "log10_p_any": s.log10_p_any, "omega": h.omega}

    return {name: jax.jit(jax.vmap(fn)) for name, fn in
            (("cell", cell), ("hover", hover), ("design", design), ("saturation", sat))}


def _worker(part, args, barrier, results, index):
    """Compile, wait for the other workers, compute ``part`` (CoM offsets) ``1 + repeats`` times; put ``(index,
    first wall, [(wall, CPU) per repeat], outputs, stage timings)`` on ``results``."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    programs = _programs(args)
    chunks = [jnp.asarray(part[i:i + args.chunk]) for i in range(0, len(part), args.chunk)]

    def run(program, inputs):
        return [jax.tree.map(np.asarray, jax.block_until_ready(program(*a))) for a in inputs]

    def timed(program, inputs):
        barrier.wait()
        t0 = time.perf_counter()
        run(program, inputs)
        first = time.perf_counter() - t0
        times = []
        for _ in range(args.repeats):
            barrier.wait()
            t0, c0 = time.perf_counter(), time.process_time()
            out = run(program, inputs)
            times.append((time.perf_counter() - t0, time.process_time() - c0))
        return first, times, out

    first, times, outs = timed(programs["cell"], [(c,) for c in chunks])
    out = {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}
    stages = {}
    if args.stages:
        h = [programs["hover"](c) for c in chunks]
        d = [programs["design"](c, hh) for c, hh in zip(chunks, h)]
        for name, inputs in (("hover", [(c,) for c in chunks]), ("design", list(zip(chunks, h))),
                             ("saturation", list(zip(chunks, h, d)))):
            stages[name] = timed(programs[name], inputs)[1]
    results.put((index, first, times, out, stages, jax.__version__))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100, help="cells per axis (n x n grid)")
    ap.add_argument("--chunk", type=int, default=2500, help="cells per compiled call (per worker)")
    ap.add_argument("--span", type=float, default=0.02, help="half-range of the CoM offset [m]")
    ap.add_argument("--workers", type=int, default=2, help="processes (CPU cores) the grid is split over")
    ap.add_argument("--repeats", type=int, default=2, help="timed calls after the first (the best is reported)")
    ap.add_argument("--stages", action="store_true", help="also time hover, design and saturation alone")
    args = ap.parse_args()

    import numpy as np

    xs = np.linspace(-args.span, args.span, args.n)
    grid = np.stack(np.meshgrid(xs, xs, indexing="ij"), -1).reshape(-1, 2)
    parts = np.array_split(grid, args.workers)
    ctx = mp.get_context("spawn")
    barrier, results = ctx.Barrier(args.workers), ctx.Queue()
    procs = [ctx.Process(target=_worker, args=(part, args, barrier, results, i)) for i, part in enumerate(parts)]
    for p in procs:
        p.start()
    got = sorted([results.get() for _ in procs], key=lambda r: r[0])
    for p in procs:
        p.join()
    out = {k: np.concatenate([g[3][k] for g in got]) for k in got[0][3]}

    def best(per_worker):
        """Best repeat: wall = the slowest worker's, CPU = the sum over workers."""
        reps = list(zip(*per_worker))
        return min((max(w for w, _ in r), sum(c for _, c in r)) for r in reps)

    wall, cpu = best([g[2] for g in got])
    first = max(g[1] for g in got)
    n_cells = len(grid)
    print(f"multicopter design grid: {n_cells} cells ({args.n} x {args.n}), chunk {args.chunk}, {args.workers} "
          f"worker(s), {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, jax {got[0][5]}, "
          f"load average {os.getloadavg()[0]:.1f}")
    print(f"  first call (compile + compute): {first:.2f} s wall")
    print(f"  compute (best of {args.repeats}): {wall:.2f} s wall, {cpu:.2f} s CPU "
          f"({1e6 * cpu / n_cells:.0f} us CPU per cell; CPU / workers = {cpu / args.workers:.2f} s)")
    print(f"  hover found: {int(out['hover_ok'].sum())}, controllable: {int(out['controllable'].sum())}, "
          f"LQR: {int(out['lqr_ok'].sum())}, saturation: {int(out['saturation_ok'].sum())}, spin range: "
          f"{out['omega'].min():.2f} .. {out['omega'].max():.2f} rad/s, log10 P(any rotor) range: "
          f"{np.nanmin(out['log10_p_any']):.1f} .. {np.nanmax(out['log10_p_any']):.1f}")
    for name in got[0][4]:
        wall, cpu = best([g[4][name] for g in got])
        print(f"  {name:10s} alone: {wall:.2f} s wall, {cpu:.2f} s CPU ({1e6 * cpu / n_cells:.0f} us CPU per cell)")


if __name__ == "__main__":
    main()
