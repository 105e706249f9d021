"""Fig. 6 throughput: design + closed-form saturation probability per grid cell (Section 5.2.1).

Usage: python benchmarks/bench_saturation.py [--cells 0] [--chunk 16384] [--dtype float32 float64] [--sample 20]

``--cells 0`` evaluates the whole paper-resolution grid (0.001 m over the default extent, ~145,000 cells).
Variants in the same run:
  mcdesign   hover (3 Newton starts) -> jacfwd linearization -> ZOH -> 2 DAREs (SDA) -> dlyap (doubling) ->
             log10 P(sat), vmapped over a chunk of cells, jitted once (times exclude compilation)
  scipy      a straightforward per-cell loop: the same jitted single-cell hover/linearization, then
             scipy.signal.cont2discrete, scipy.linalg.solve_discrete_are (x2), solve_discrete_lyapunov and
             scipy.stats.norm.logsf, on a sample of cells (extrapolated cells/s)
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import mcdesign
from mcdesign.monospinner.analysis import design
from mcdesign.monospinner.analyze import Setup
from mcdesign.monospinner.study import design_cells_fn
from mcdesign.monospinner.vehicle import vehicle_with_point

ROOT = Path(__file__).resolve().parents[1]


def scipy_cell(d, noise, control):
    """The saturation probability (46)-(54) of one design with scipy (``noise``: NoiseParams, ``control``:
    the ControlConfig)."""
    import scipy.linalg as sl
    import scipy.signal as ss
    from scipy.stats import norm

    A, B = np.asarray(d.lin.A_c), np.asarray(d.lin.B_c)[:, None]
    dt = control.period_s
    Ad, Bd, *_ = ss.cont2discrete((A, B, np.eye(12), np.zeros((12, 1))), dt, method="zoh")
    c = control.lqr_costs
    q = np.full(12, c.others)
    q[0:3], q[6:8] = c.position, c.roll_pitch
    Q, R = np.diag(q), np.array([[c.input]])
    X = sl.solve_discrete_are(Ad, Bd, Q, R)
    Kd = np.linalg.solve(Bd.T @ X @ Bd + R, Bd.T @ X @ Ad)
    C = np.eye(12)[[0, 1, 2, 6, 7, 8, 9, 10, 11]]
    Rn = np.diag(np.asarray(noise.measurement) ** 2)
    P = sl.solve_discrete_are(Ad.T, C.T, float(noise.actuator) ** 2 * Bd @ Bd.T, Rn)
    Kf = P @ C.T @ np.linalg.inv(C @ P @ C.T + Rn)
    n = 12
    At = np.block([[Ad, -Bd @ Kd], [Kf @ C @ Ad, (np.eye(n) - Kf @ C) @ Ad - Bd @ Kd]])
    Bt = np.block([[np.zeros((n, 9)), Bd], [Kf, Bd]])
    Pw = np.diag(np.concatenate([np.asarray(noise.measurement) ** 2, [float(noise.actuator) ** 2]]))
    Px = sl.solve_discrete_lyapunov(At, Bt @ Pw @ Bt.T)
    Ct = np.concatenate([np.zeros(n), -Kd[0]])
    std = np.sqrt(Ct @ Px @ Ct + float(noise.actuator) ** 2)
    return norm.logsf((float(d.params.max_thrust) - float(d.hover.f)) / std) / np.log(10)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cells", type=int, default=0, help="0: the whole grid")
    ap.add_argument("--chunk", type=int, default=16384)
    ap.add_argument("--dtype", nargs="+", default=["float64", "float32"])
    ap.add_argument("--sample", type=int, default=20)
    ap.add_argument("--resolution", type=float, default=0.001)
    args = ap.parse_args()
    dev = jax.devices()[0]
    print(f"device: {dev.device_kind} ({dev.platform}), jax {jax.__version__}")
    cfg = mcdesign.load_config(ROOT / "configs" / "fig6_saturation.yaml", [f"design.resolution={args.resolution}"])
    s = Setup.of(cfg)
    dcfg = cfg.design
    X, Y = np.meshgrid(dcfg.x_values, dcfg.y_values)  # cells: the row-major flattening of the (y, x) grid
    grid_xy = np.stack([X.ravel(), Y.ravel()], axis=1)
    n_grid = grid_xy.shape[0]
    n = n_grid if args.cells <= 0 else min(args.cells, n_grid)
    comp, aero = s.vehicle_data
    print(f"grid: {X.shape[1]} x {X.shape[0]} = {n_grid} cells at {args.resolution} m; timing {n} cells")
    print(f"{'variant':9} {'dtype':8} {'cells':>8} {'chunk':>6} {'time_s':>9} {'compile_s':>9} {'cells/s':>10}")
    for dt_name in args.dtype:
        dtype = jnp.float32 if dt_name == "float32" else jnp.float64
        fn = design_cells_fn(s, dcfg.vary, dcfg.z, dtype, s.noise)
        chunk = min(args.chunk, n)
        n_chunks = int(np.ceil(n / chunk))
        xy = np.concatenate([grid_xy[:n], np.repeat(grid_xy[n - 1:n], n_chunks * chunk - n, 0)])
        xs = [jnp.asarray(xy[i * chunk:(i + 1) * chunk], dtype) for i in range(n_chunks)]
        g = jnp.full((chunk, 1, 3), jnp.nan, dtype)
        t0 = time.perf_counter()
        jax.block_until_ready(fn(xs[0], g))
        comp_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        outs = [fn(x, g) for x in xs]
        jax.block_until_ready(outs)
        t = time.perf_counter() - t0
        ok = np.concatenate([np.asarray(o["hover_ok"]) for o in outs])[:n]
        lp = np.concatenate([np.asarray(o["log10_p_sat"]) for o in outs])[:n]
        print(f"{'mcdesign':9} {dt_name:8} {n:8d} {chunk:6d} {t:9.3f} {comp_s:9.2f} {n / t:10.3e}   "
              f"(hover ok {ok.mean():.2f}, finite log10P {np.isfinite(lp).mean():.2f})", flush=True)
    if args.sample:
        def cell_design(xy):
            position = jnp.stack([xy[0], xy[1], jnp.asarray(dcfg.z, xy.dtype)])
            return design(vehicle_with_point(comp, aero, dcfg.vary, position, jnp.float64), s.control.lqr_costs.weights(),
                          s.opts)

        single = jax.jit(cell_design)
        rng = np.random.default_rng(0)
        idx = rng.choice(n_grid, size=min(args.sample, n_grid), replace=False)
        single(jnp.asarray(grid_xy[idx[0]]))  # compile
        t0 = time.perf_counter()
        done = 0
        for i in idx:
            d = single(jnp.asarray(grid_xy[i]))
            if bool(d.hover.ok):
                scipy_cell(d, s.noise, s.control)
            done += 1
        t = time.perf_counter() - t0
        print(f"{'scipy':9} {'float64':8} {done:8d} {1:6d} {t:9.3f} {'-':>9} {done / t:10.3e}   (per-cell loop, sample)")


if __name__ == "__main__":
    main()
