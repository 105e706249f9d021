"""Batched Riccati / Lyapunov solves: mcdesign.control (jit + vmap) vs a scipy loop, side by side.

    python benchmarks/bench_control.py                       # CPU defaults: small batches
    python benchmarks/bench_control.py --batch 1000 10000 100000 --dtype float32   # e.g. on a GPU

Problems: n=12, m=1 DARE (like the Monospinner's motor-augmented system at 1 kHz: a ZOH-discretized
system with poles on/near the unit circle) and n=24 dlyap (Schur-stable A with spectral radius up to
0.9995). mcdesign timings are after a warm-up call (compile excluded, reported separately), with
``block_until_ready``; scipy is timed on a subset and extrapolated per solve. Needs only jax/numpy/scipy.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
import scipy.linalg as sl
import scipy.signal


def _zoh(A, B, dt):
    """Zero-order-hold discretization (scipy's, the independent reference)."""
    return scipy.signal.cont2discrete((A, B, np.eye(len(A)), 0), dt, method="zoh")[:2]


def make_dare(batch, rng, n=12, dt=1e-3):
    """Monospinner-like single-input systems at 1 kHz: lightly damped oscillators (5..30 rad/s), an
    integrator, slow stable/unstable real poles and a first-order motor lag (-13.33, input 13.33) through
    which the single input acts; ZOH at 1 kHz, weights Q = I dt, R = dt (the continuous cost's sampling)."""
    A, B = np.empty((batch, n, n)), np.empty((batch, n, 1))
    for i in range(batch):
        k = n - 1
        blocks, j, have_integrator = [], 0, False
        while j < k:
            if k - j >= 2 and rng.random() < 0.6:
                w, z = rng.uniform(5, 30), rng.uniform(0.0, 0.05)
                blocks.append(np.array([[-z * w, w], [-w, -z * w]]))
                j += 2
            else:
                lam = 0.0 if not have_integrator else rng.uniform(-3, 0.5)  # one integrator (single input)
                have_integrator = True
                blocks.append(np.array([[lam]]))
                j += 1
        U, _ = np.linalg.qr(rng.standard_normal((k, k)))
        Ac = np.zeros((n, n))
        Ac[:k, :k] = U @ sl.block_diag(*blocks) @ U.T
        Ac[:k, k] = rng.standard_normal(k) * 5.0  # motor thrust drives the rigid-body states
        Ac[k, k] = -13.33
        Bc = np.zeros((n, 1))
        Bc[k, 0] = 13.33
        A[i], B[i] = _zoh(Ac, Bc, dt)
    Q = np.broadcast_to(np.eye(n) * dt, (batch, n, n)).copy()
    R = np.broadcast_to(np.eye(1) * dt, (batch, 1, 1)).copy()
    return A, B, Q, R


def make_dlyap(batch, rng, n=24):
    A = rng.standard_normal((batch, n, n))
    rho = np.max(np.abs(np.linalg.eigvals(A)), axis=-1)
    A *= (rng.uniform(0.5, 0.9995, batch) / rho)[:, None, None]
    W = rng.standard_normal((batch, n, n))
    Q = W @ np.swapaxes(W, -1, -2) / n + 1e-3 * np.eye(n)
    return A, Q


def _problem(make, batch, rng, dtype):
    """A batch of problems on the host (numpy, float64) and on the device (``dtype``)."""
    import jax
    import jax.numpy as jnp

    host = make(batch, rng)
    return host, [jax.device_put(jnp.asarray(x, dtype)) for x in host]


def _first(f, args):
    """(result, seconds) of the first call: compile + run."""
    import jax

    t0 = time.perf_counter()
    out = jax.block_until_ready(f(*args))
    return out, time.perf_counter() - t0


def _time(fn, reps):
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, nargs="+", default=[100, 1000])
    p.add_argument("--dtype", choices=["float32", "float64"], default="float64")
    p.add_argument("--scipy-max", type=int, default=200, help="scipy loop is timed on at most this many systems")
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--problems", nargs="+", default=["dare", "dlyap"], choices=["dare", "dlyap"])
    args = p.parse_args(argv)
    if args.dtype == "float32":
        os.environ.setdefault("MCDESIGN_X64", "0")

    import jax
    import jax.numpy as jnp

    import mcdesign  # noqa: F401
    from mcdesign.control import dare, dlyap

    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    dt = jnp.float64 if args.dtype == "float64" else jnp.float32
    dev = jax.devices()[0]
    print(f"# jax {jax.__version__}, device {dev.platform}:{dev.device_kind}, {os.cpu_count()} CPU cores "
          f"({platform.processor() or platform.machine()}), dtype {args.dtype}")

    f_dare = jax.jit(lambda A, B, Q, R: dare(A, B, Q, R, return_info=True))
    f_dare_x = jax.jit(lambda A, B, Q, R: dare(A, B, Q, R)[0])
    f_dlyap = jax.jit(lambda A, Q: dlyap(A, Q, return_info=True))
    rng = np.random.default_rng(0)
    rows = []
    for prob in args.problems:
        for batch in args.batch:
            if prob == "dare":
                host, dev_args = _problem(make_dare, batch, rng, dt)
                out, t_compile = _first(f_dare, dev_args)
                t_jax = _time(lambda: jax.block_until_ready(f_dare(*dev_args)), args.reps)
                t_jax_x = _time(lambda: jax.block_until_ready(f_dare_x(*dev_args)), args.reps)
                conv = float(np.mean(np.asarray(out[3].converged)))
                k = min(batch, args.scipy_max)
                t_sp = _time(lambda: [sl.solve_discrete_are(host[0][i], host[1][i], host[2][i], host[3][i])
                                      for i in range(k)], 1) / k * batch
                Xs = np.array([sl.solve_discrete_are(*(h[i] for h in host)) for i in range(min(k, 50))])
                X = np.asarray(out[0][: len(Xs)], np.float64)
                err = np.nanmedian(np.linalg.norm(X - Xs, axis=(1, 2)) / np.linalg.norm(Xs, axis=(1, 2)))
                rows.append((f"dare n=12 m=1", batch, t_compile, t_jax, t_jax_x, t_sp, conv, err))
            else:
                host, dev_args = _problem(make_dlyap, batch, rng, dt)
                out, t_compile = _first(f_dlyap, dev_args)
                t_jax = _time(lambda: jax.block_until_ready(f_dlyap(*dev_args)), args.reps)
                conv = float(np.mean(np.asarray(out[1].converged)))
                k = min(batch, args.scipy_max)
                t_sp = _time(lambda: [sl.solve_discrete_lyapunov(host[0][i], host[1][i]) for i in range(k)], 1) / k * batch
                Xs = np.array([sl.solve_discrete_lyapunov(host[0][i], host[1][i]) for i in range(min(k, 50))])
                X = np.asarray(out[0][: len(Xs)], np.float64)
                err = np.nanmedian(np.linalg.norm(X - Xs, axis=(1, 2)) / np.linalg.norm(Xs, axis=(1, 2)))
                rows.append((f"dlyap n=24", batch, t_compile, t_jax, float("nan"), t_sp, conv, err))
            r = rows[-1]
            print(f"  done {r[0]} batch {r[1]}", flush=True)

    hdr = (f"| problem | batch | mcdesign compile [s] | mcdesign [ms] | per solve [us] | X only [ms] | "
           f"scipy loop [ms] | speed-up | converged | median rel err vs scipy (50 systems) |")
    print()
    print(hdr)
    print("|" + "---|" * 10)
    for name, b, tc, tj, tx, ts, conv, err in rows:
        print(f"| {name} | {b} | {tc:.1f} | {tj * 1e3:.1f} | {tj / b * 1e6:.1f} | "
              f"{'-' if np.isnan(tx) else f'{tx * 1e3:.1f}'} | {ts * 1e3:.1f} | {ts / tj:.1f}x | {conv:.3f} | {err:.1e} |")


if __name__ == "__main__":
    main()
