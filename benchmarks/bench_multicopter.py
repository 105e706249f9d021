"""A 100 x 100 grid of the quadrotor with one failed rotor: relaxed hover, design (linear model, PBH, LQR) and
the saturation probability (46)-(54) per rotor and for any rotor, through the programs a ``grid:`` sweep runs
(:func:`mcdesign.multicopter.analyze.design_rows`: the vmapped hovers, then the vmapped designs and saturation).

    python benchmarks/bench_multicopter.py                      # 100 x 100, float64, CPU, 2 worker processes
    python benchmarks/bench_multicopter.py --workers 1
    python benchmarks/bench_multicopter.py --n 50 --chunk 2500

The vehicle is ``configs/quadrotor_failures.yaml`` with ``failed_rotors: [0]``; the grid moves its centre of mass
over ``[-2, 2] cm`` in x and y (``vehicle.com_offset_B``). ``--workers`` splits the grid over that many processes
(one CPU core each; XLA's CPU client runs one program on about one thread), which compile on their own, wait for
each other, and then compute their shares at the same time, in calls of ``--chunk`` designs (the sweep's
``sweep.chunk_size``).

The first call (compilation included) and the best of ``--repeats`` further calls on the same shapes (the compute
alone, with the host-side stacking of the configs' numbers and the yaw choice between the two programs) are
timed: the wall time from the common start until the last worker is done, and the CPU time (user + system) of
all workers together. On a machine shared with other jobs the CPU time is the steadier number; CPU time /
workers is the wall time on that many free cores. The design counts (hover found, controllable, LQR,
saturation) and result ranges are printed so a fast wrong answer shows.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _configs(offsets):
    """One config per CoM offset ``(x, y)`` [m] (the base config validated once; the offsets set directly)."""
    from mcdesign.api import load_config

    cfg = load_config(REPO / "configs" / "quadrotor_failures.yaml",
                      ["vehicle.failed_rotors=[0]", "sweep.metrics=[saturation]"])
    return [cfg.model_copy(update={"vehicle": cfg.vehicle.model_copy(update={"com_offset_B": [float(x), float(y),
                                                                                              0.0]})})
            for x, y in offsets]


def _worker(part, args, barrier, results, index):
    """Compute ``part`` (CoM offsets) ``1 + repeats`` times after waiting for the other workers; put ``(index,
    first wall, [(wall, CPU) per repeat], rows, jax version)`` on ``results``."""
    import jax
    import numpy as np

    from mcdesign.multicopter.analyze import design_rows

    configs = _configs(part)
    chunks = [configs[i:i + args.chunk] for i in range(0, len(configs), args.chunk)]

    def run():
        rows = [design_rows(c) for c in chunks]
        return {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}

    barrier.wait()
    t0 = time.perf_counter()
    run()
    first = time.perf_counter() - t0
    times = []
    for _ in range(args.repeats):
        barrier.wait()
        t0, c0 = time.perf_counter(), time.process_time()
        out = run()
        times.append((time.perf_counter() - t0, time.process_time() - c0))
    results.put((index, first, times, out, jax.__version__))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100, help="cells per axis (n x n grid)")
    ap.add_argument("--chunk", type=int, default=2500, help="cells per compiled call (per worker)")
    ap.add_argument("--span", type=float, default=0.02, help="half-range of the CoM offset [m]")
    ap.add_argument("--workers", type=int, default=2, help="processes (CPU cores) the grid is split over")
    ap.add_argument("--repeats", type=int, default=2, help="timed calls after the first (the best is reported)")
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
    saturation_ok = np.isfinite(out["log10_p_sat"])

    def best(per_worker):
        """Best repeat: wall = the slowest worker's, CPU = the sum over workers."""
        reps = list(zip(*per_worker))
        return min((max(w for w, _ in r), sum(c for _, c in r)) for r in reps)

    wall, cpu = best([g[2] for g in got])
    first = max(g[1] for g in got)
    n_cells = len(grid)
    print(f"multicopter design grid: {n_cells} cells ({args.n} x {args.n}), chunk {args.chunk}, {args.workers} "
          f"worker(s), {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, jax {got[0][4]}, "
          f"load average {os.getloadavg()[0]:.1f}")
    print(f"  first call (compile + compute): {first:.2f} s wall")
    print(f"  compute (best of {args.repeats}): {wall:.2f} s wall, {cpu:.2f} s CPU "
          f"({1e6 * cpu / n_cells:.0f} us CPU per cell; CPU / workers = {cpu / args.workers:.2f} s)")
    print(f"  hover found: {int(out['hover_ok'].sum())}, controllable: {int(out['controllable'].sum())}, "
          f"LQR: {int(out['lqr_ok'].sum())}, saturation: {int(saturation_ok.sum())}, spin range: "
          f"{out['omega_bar'].min():.2f} .. {out['omega_bar'].max():.2f} rad/s, log10 P(any rotor) range: "
          f"{np.nanmin(out['log10_p_sat']):.1f} .. {np.nanmax(out['log10_p_sat']):.1f}")


if __name__ == "__main__":
    main()
