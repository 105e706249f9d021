"""Fused Monospinner Monte Carlo: the whole closed loop of a vehicle in one GPU kernel (Section 5.2.2 workload).

The engine (:mod:`mcdesign.engine`) is the general seam: ``vmap`` + ``lax.scan`` over any plant/controller pair.
On a GPU that formulation runs several kernels per control step and moves every lane's state through HBM at each
step; at 1e5 lanes it reaches ~1.6e8 vehicle-steps/s on an H100 (benchmarks/RESULTS.md), far from the arithmetic
rate. This module specializes the one workload that sweeps spend their time on, the Monospinner with its LQG
controller (:class:`mcdesign.monospinner.loop.MonospinnerPlant`, ``LQGController``, ``MonospinnerScenario``), and
writes one control step in *struct-of-arrays* form: every scalar of the state is a vector over lanes, so a step
is pure elementwise arithmetic. Two drivers run that same step function:

* ``"pallas"``: a Pallas (Triton) kernel, grid ``(cells, vehicle blocks)``. The per-cell constants (controller
  matrices, nominal frame, geometry) are scalar loads shared by a block; each lane's state stays in registers for
  all the control steps of a call; HBM is read once at the start of a call and written once at its end.
* ``"xla"``: ``lax.scan`` over the same step on ``(cells, vehicles)`` arrays (CPU, and the reference for the
  kernel: tests compare the two, and both against the engine), with the Kalman update as two batched matrix
  products instead of scalar multiply-adds (a smaller XLA program; the same numbers up to rounding).

A rollout is three steps: :func:`fused_start` (perturbed vehicles, initial states, packing and the initial
carry, in XLA for both drivers), :func:`fused_advance` (the loop over a range of control steps, with either
driver; the horizon may be split into consecutive calls, which give the same carry as one call, so a sweep
can report progress between them) and :func:`fused_result`; :func:`fused_monte_carlo` runs all three.

Same closed loop as the engine (measurement (47)-(48) in the nominal C frame, Kalman filter (49) with
``x_hat' = (I - K_f C)(A_d x_hat + B_d u_prev) + K_f z``, LQR (50), actuator noise, clipping, first-order motor
(42), nonlinear plant (1)-(8) with ``substeps`` RK4 steps per period, frozen and failed lanes on divergence).
Perturbed vehicles and initial states come from the engine's own functions with the same keys, so the same
seeds give the same vehicles. The one difference is the noise stream: the kernel draws its Gaussian noise from
a counter-based hash (murmur3's 32-bit finalizer: one per lane and step on ``(lane key, step)``, then one per
draw) and Box-Muller, because ``jax.random`` cannot run inside a Triton kernel. The noise has the same
distribution (24-bit uniforms, so |n| <= 5.9 sigma) but other draws: failure counts agree with the engine
statistically, not draw for draw. The stream depends only on each lane's key, so results do not depend on
chunking, block size or device count.

The step is written so that the Triton program stays small (compile time): the time loop and the 4 RK4 stages
are loops (one traced copy of the dynamics, stage coefficients as exact polynomials of the stage index), the
stage loop's bound is read from the per-cell constants so that neither LLVM nor ptxas unrolls it, and
Box-Muller's angle is a quadrant (2 hash bits) plus an offset in (-pi/4, pi/4) whose sine and cosine are
Taylor polynomials (no libdevice sin/cos with their large-argument reduction).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..engine import RolloutResult
from .saturation import MEASURED

__all__ = ["pack", "FusedRun", "fused_start", "fused_advance", "fused_result", "fused_monte_carlo", "default_impl"]

# ------------------------------------------------------------------------------------------------------------
# packing: per-cell constants (scalars inside the kernel) and per-lane values (vectors)
# ------------------------------------------------------------------------------------------------------------

# (name, shape) of the per-cell constants, in the order of the packed vector.
# n_stages: the RK4 stage loop's bound (4), read inside the kernel so that it is not a compile-time constant.
N_DRAWS = 10  # normals per control step: 9 measurement (47)-(48) + 1 actuator
CELL_LAYOUT = (("M", (12, 12)), ("N", (12,)), ("Kf", (12, 9)), ("K", (12,)), ("f_bar", ()), ("f_max", ()),
               ("s_bar", (3,)), ("R_CB", (3, 3)), ("x_bar", (6,)), ("meas_std", (9,)), ("act_std", ()),
               ("n", (3,)), ("rxn", (3,)), ("kappa", ()), ("kf", ()), ("inv_kf", ()), ("Ip", ()), ("inv_tau", ()),
               ("g", ()), ("n_stages", ()))
# per-lane values: 1/m, I_B and I_B^-1 (symmetric: xx yy zz xy xz yz), drag, initial state (14)
LANE_LAYOUT = (("inv_m", ()), ("I", (6,)), ("Iinv", (6,)), ("drag", (3,)), ("x0", (14,)))


def _size(shape):
    return int(np.prod(shape)) if shape else 1


def _width(layout):
    return sum(_size(s) for _, s in layout)


def _offset(layout, name):
    """Flat position of the first scalar of ``name`` in a packed layout."""
    i = 0
    for n, shape in layout:
        if n == name:
            return i
        i += _size(shape)
    raise KeyError(name)


def _pow2(n):
    return 1 << int(np.ceil(np.log2(max(n, 1))))


CELL_WIDTH, LANE_WIDTH = _pow2(_width(CELL_LAYOUT)), _pow2(_width(LANE_LAYOUT))


def _unpack(get, layout):
    """Nested lists of scalars ``get(i)`` (i = flat position) shaped as ``layout``."""
    out, i = {}, 0
    for name, shape in layout:
        if not shape:
            out[name] = get(i)
        elif len(shape) == 1:
            out[name] = [get(i + a) for a in range(shape[0])]
        else:
            out[name] = [[get(i + a * shape[1] + b) for b in range(shape[1])] for a in range(shape[0])]
        i += _size(shape)
    return out


def _sym(m):
    return jnp.stack([m[..., 0, 0], m[..., 1, 1], m[..., 2, 2], 0.5 * (m[..., 0, 1] + m[..., 1, 0]),
                      0.5 * (m[..., 0, 2] + m[..., 2, 0]), 0.5 * (m[..., 1, 2] + m[..., 2, 1])], axis=-1)


def pack(pp, cp, lane_pp, x0, dtype):
    """Packed arrays of one cell: ``(cell (CELL_WIDTH,), lanes (LANE_WIDTH, V))``.

    ``pp``, ``cp``: the nominal :class:`~mcdesign.monospinner.loop.PlantParams` / ``ControllerParams`` of the cell
    (float64 preferred: the products ``(I - K_f C) A_d`` are formed before the cast to ``dtype``);
    ``lane_pp``: the perturbed PlantParams with a leading vehicle axis; ``x0``: initial states ``(V, 14)``.
    """
    v = pp.vehicle
    C = cp.C_d
    IKC = jnp.eye(12, dtype=C.dtype) - cp.K_f @ C
    kf = v.thrust_coefficient
    cell = [IKC @ cp.A_d, IKC @ cp.B_d, cp.K_f, cp.K_d, cp.f_bar, cp.max_thrust, cp.s_bar_C, pp.R_CB, pp.x_bar[6:12],
            pp.meas_std, pp.act_std, v.n_P_B, jnp.cross(v.r_P_B, v.n_P_B), v.torque_to_thrust, kf, 1.0 / kf,
            v.propeller_inertia, 1.0 / v.motor_time_constant, v.gravity, 4.0]
    flat = jnp.concatenate([jnp.ravel(jnp.asarray(a, C.dtype)) for a in cell])
    flat = jnp.pad(flat, (0, CELL_WIDTH - flat.size)).astype(dtype)
    lv = lane_pp.vehicle
    lanes = jnp.concatenate([(1.0 / lv.mass)[:, None], _sym(lv.inertia_B), _sym(lane_pp.inertia_inv), lv.drag_B, x0],
                            axis=1).astype(dtype)
    lanes = jnp.pad(lanes, ((0, 0), (0, LANE_WIDTH - lanes.shape[1]))).T
    return flat, lanes


# ------------------------------------------------------------------------------------------------------------
# the step, on scalars-or-vectors (struct of arrays)
# ------------------------------------------------------------------------------------------------------------

def _fmix(h):
    """murmur3's 32-bit finalizer (a bijection of uint32 with full avalanche)."""
    h = h ^ (h >> 16)
    h = h * jnp.uint32(0x85EBCA6B)
    h = h ^ (h >> 13)
    h = h * jnp.uint32(0xC2B2AE35)
    return h ^ (h >> 16)


_GOLDEN = 0x9E3779B9  # 2^32 / golden ratio: the counter increment of the per-draw hashes


def _step_hash(k0, k1, step):
    """One 32-bit word per lane and control step ``step`` (0: the initial measurement): the seed of its draws."""
    return _fmix(k0 ^ (step.astype(jnp.uint32) * jnp.uint32(_GOLDEN))) + k1


def _taylor(x2, coefs):
    acc = coefs[-1]
    for a in coefs[-2::-1]:
        acc = a + x2 * acc
    return acc


# Taylor coefficients of sin(t)/t and cos(t) in t^2, |t| <= pi/4: truncation error < 2e-10 (float32 set) and
# < 5e-17 (float64 set), below the rounding of each dtype.
_SIN = {4: [(-1.0) ** i / float(np.prod(np.arange(1, 2 * i + 2))) for i in range(5)],
        8: [(-1.0) ** i / float(np.prod(np.arange(1, 2 * i + 2))) for i in range(9)]}
_COS = {4: [(-1.0) ** i / float(np.prod(np.arange(1, 2 * i + 1))) for i in range(6)],
        8: [(-1.0) ** i / float(np.prod(np.arange(1, 2 * i + 1))) for i in range(10)]}


def _pair(seed, p, dtype):
    """Normals ``2p`` and ``2p + 1`` of the draws seeded by ``seed`` (Box-Muller: one log, one sqrt, no sin/cos).

    The radius comes from a 24-bit uniform in (0, 1); the angle from a second hash, as a quadrant (2 bits) plus
    an offset t in (-pi/4, pi/4) (24 bits) whose sine and cosine are polynomials."""
    c = jnp.asarray(p).astype(jnp.uint32) * jnp.uint32((2 * _GOLDEN) & 0xFFFFFFFF)
    h1 = _fmix(seed + c)
    h2 = _fmix(seed + c + jnp.uint32(_GOLDEN))
    scale = 1.0 / 16777216.0
    u1 = ((h1 >> 8).astype(jnp.int32).astype(dtype) + 0.5) * scale
    t = (((h2 & jnp.uint32(0xFFFFFF)).astype(jnp.int32).astype(dtype) + 0.5) * scale - 0.5) * (0.5 * np.pi)
    q = (h2 >> 30).astype(jnp.int32)
    key = 8 if jnp.dtype(dtype).itemsize == 8 else 4
    t2 = t * t
    sn = t * _taylor(t2, _SIN[key])
    cs = _taylor(t2, _COS[key])
    swap = (q & 1) == 1
    s_a = jnp.where(swap, cs, sn)
    c_a = jnp.where(swap, sn, cs)
    s_a = jnp.where(q >= 2, -s_a, s_a)  # sin(t + q pi/2)
    c_a = jnp.where((q == 1) | (q == 2), -c_a, c_a)  # cos(t + q pi/2)
    r = jnp.sqrt(-2.0 * jnp.log(u1))
    return r * c_a, r * s_a


def _normals(k0, k1, step, n, dtype):
    """The first ``n`` standard normals of control step ``step`` (0: the initial measurement) of the lanes with
    keys ``(k0, k1)``."""
    seed = _step_hash(k0, k1, step)
    out = []
    for p in range((n + 1) // 2):
        out += list(_pair(seed, p, dtype))
    return out[:n]


def _rotmat(w, x, y, z):
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]


def _symv(S, x):
    xx, yy, zz, xy, xz, yz = S
    return [xx * x[0] + xy * x[1] + xz * x[2], xy * x[0] + yy * x[1] + yz * x[2], xz * x[0] + yz * x[1] + zz * x[2]]


def _cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _dynamics(c, lane, x, u, tiny):
    """(1)-(8) + (42), as :func:`mcdesign.monospinner.dynamics.inertial_dynamics` (norm drag, spin-up torque)."""
    v, q, w, f = x[3:6], x[6:10], x[10:13], x[13]
    n = c["n"]
    R = _rotmat(*q)
    f_dot = (u - f) * c["inv_tau"]
    fm = f * lane["inv_m"]
    a = [(R[i][0] * n[0] + R[i][1] * n[1] + R[i][2] * n[2]) * fm for i in range(3)]
    a[2] = a[2] - c["g"]
    kff = jnp.maximum(c["kf"] * f, tiny)
    ir = jax.lax.rsqrt(kff)  # 1 / sqrt(k_f f): spin rate (f / k_f)^(1/2) = k_f f ir / k_f, spin-up 1 / (2 sqrt(k_f f))
    spin = kff * ir * c["inv_kf"]
    Iw = _symv(lane["I"], w)
    h = [Iw[i] - c["Ip"] * spin * n[i] for i in range(3)]
    nrm = jnp.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2] + tiny)
    wxh = _cross(w, h)
    spinup = c["Ip"] * f_dot * (0.5 * ir)
    rhs = [c["rxn"][i] * f + n[i] * (c["kappa"] * f) - nrm * lane["drag"][i] * w[i] - wxh[i] + n[i] * spinup
           for i in range(3)]
    w_dot = _symv(lane["Iinv"], rhs)
    qw, qx, qy, qz = q
    corr = 0.5 * (1.0 - (qw * qw + qx * qx + qy * qy + qz * qz))
    pxw = _cross([qx, qy, qz], w)
    q_dot = [-0.5 * (qx * w[0] + qy * w[1] + qz * w[2]) + corr * qw] + \
            [0.5 * (qw * w[i] + pxw[i]) + corr * q[1 + i] for i in range(3)]
    return list(v) + a + q_dot + w_dot + [f_dot]


def _z(c, x, ref):
    """Measurement deviation z of (47)-(48) in the nominal C frame (9 values), before noise."""
    s, q, w, f = x[0:3], x[6:10], x[10:13], x[13]
    inv = jax.lax.rsqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    R = _rotmat(*[a * inv for a in q])  # R^EB
    Rc = c["R_CB"]
    R_CE = [[Rc[i][0] * R[j][0] + Rc[i][1] * R[j][1] + Rc[i][2] * R[j][2] for j in range(3)] for i in range(3)]
    d = [s[j] - ref[j] for j in range(3)] if ref is not None else s
    s_C = [R_CE[i][0] * d[0] + R_CE[i][1] * d[1] + R_CE[i][2] * d[2] for i in range(3)]
    theta = -jnp.arcsin(jnp.clip(R_CE[0][2], -1.0, 1.0))
    phi = jnp.arctan2(R_CE[1][2], R_CE[2][2])
    w_C = [Rc[i][0] * w[0] + Rc[i][1] * w[1] + Rc[i][2] * w[2] for i in range(3)]
    xb = c["x_bar"]
    return [s_C[i] - c["s_bar"][i] for i in range(3)] + [phi - xb[0], theta - xb[1]] + \
        [w_C[i] - xb[2 + i] for i in range(3)] + [f - xb[5]]


def _finite(vals):
    tot = vals[0]
    for a in vals[1:]:
        tot = tot + a
    return jnp.abs(tot) < jnp.inf


class _Static(NamedTuple):
    n_steps: int
    substeps: int
    dt: float
    noise: bool
    kind: str
    step_time: float
    step_size: tuple
    step_ramp_s: float


def _static(plant, scen) -> _Static:
    if scen.kind not in ("hover", "step", "launch"):
        raise ValueError(f"fused rollout: unknown scenario kind {scen.kind!r}")
    if plant.opts.drag != "norm" or not plant.opts.spinup_torque:
        raise ValueError("fused rollout: only the default ModelOptions (norm drag, spin-up torque) are fused; "
                         "use the engine for other model options")
    return _Static(scen.n_steps, scen.substeps, scen.dt, plant.noise, scen.kind, float(scen.step_time),
                   tuple(float(a) for a in scen.step_size), float(scen.step_ramp_s))


def _reference(st: _Static, t, like):
    if st.kind != "step":
        return None
    if st.step_ramp_s > 0:
        on = jnp.clip((t - st.step_time) / st.step_ramp_s, 0.0, 1.0)
    else:
        on = (t >= st.step_time).astype(t.dtype)
    return [jnp.zeros_like(like) + a * on for a in st.step_size]


def _init(st, ld, lane, k0, k1, dtype):
    """Initial carry: the state, the estimate from the first (noisy) measurement, ``u_prev = 0``, alive, sums."""
    c = ld.consts()
    x = list(lane["x0"])
    z = _z(c, x, _reference(st, jnp.asarray(0.0, dtype), x[0]))
    if st.noise:
        nz = _normals(k0, k1, jnp.int32(0), 9, dtype)
        z = [z[i] + c["meas_std"][i] * nz[i] for i in range(9)]
    zero = jnp.zeros_like(x[0])
    xh = [zero for _ in range(12)]
    for i, m in enumerate(MEASURED):
        xh[m] = z[i] + zero
    return tuple(x) + tuple(xh) + (zero, zero + 1.0, zero, zero, zero)


def _rk4(f, x, h, n_stages):
    """One classical RK4 step of ``x' = f(x)`` over ``h`` as a loop over its ``n_stages = 4`` stages (stage j:
    k_j = f(x + c_j h k_{j-1}), weights h/6 (1, 2, 2, 1)); the same step as :func:`mcdesign.integrate.rk4_step`
    up to rounding, traced once instead of four times."""
    def stage(j, carry):
        xs, acc = carry
        k = f(xs)
        jf = j.astype(x[0].dtype)  # weights as exact polynomials of j (0..3): b = h/6 (1, 2, 2, 1), a = h/2 (1, 1, 2, -)
        b = (h / 6.0) * (1.0 + 0.5 * jf * (3.0 - jf))
        a = (0.5 * h) * (1.0 + 0.5 * jf * (jf - 1.0))
        return [xi + a * ki for xi, ki in zip(x, k)], [ai + b * ki for ai, ki in zip(acc, k)]

    _, acc = jax.lax.fori_loop(0, n_stages, stage, (list(x), [jnp.zeros_like(a) for a in x]))
    return [xi + ai for xi, ai in zip(x, acc)]


def _step(st, ld, lane, seed0, k, carry, dtype):
    """One control step of the closed loop (the engine's ``one_step`` for the Monospinner LQG pair): measurement
    (47)-(48), Kalman filter (49), LQR (50), actuator noise and clipping, RK4 of (1)-(8) + (42)."""
    c = ld.consts()
    x, xh, up = list(carry[0:14]), list(carry[14:26]), carry[26]
    alive, sat, su, su2 = carry[27:31]
    tiny = float(jnp.finfo(dtype).tiny)
    t = k.astype(dtype) * st.dt
    z = _z(c, x, _reference(st, t, x[0]))
    if st.noise:
        nz = _normals(seed0[0], seed0[1], k + 1, N_DRAWS, dtype)
        z = [z[i] + c["meas_std"][i] * nz[i] for i in range(9)]
        n_act = nz[9]
    K = c["K"]
    xh_new = ld.estimate(c, xh, z, up)
    u = -(K[0] * xh_new[0])
    for i in range(1, 12):
        u = u - K[i] * xh_new[i]
    f_max = c["f_max"]
    command = c["f_bar"] + u
    up_new = jnp.clip(command, 0.0, f_max) - c["f_bar"]
    applied = command + c["act_std"] * n_act if st.noise else command
    applied = jnp.clip(applied, 0.0, f_max)
    h = st.dt / st.substeps
    xn = jax.lax.fori_loop(0, st.substeps, lambda _, s: _rk4(lambda y: _dynamics(c, lane, y, applied, tiny), s, h,
                                                              ld.n_stages), x)
    s2 = xn[0] * xn[0] + xn[1] * xn[1] + xn[2] * xn[2]
    w2 = xn[10] * xn[10] + xn[11] * xn[11] + xn[12] * xn[12]
    ok = (alive > 0.5) & _finite(xn + xh_new + [up_new]) & (s2 <= 1e8) & (w2 <= 1e8)
    new = [jnp.where(ok, a, b) for a, b in zip(xn + xh_new + [up_new], x + xh + [up])]
    live = alive > 0.5
    du = applied - c["x_bar"][5]
    satd = ((applied >= f_max) | (applied <= 0.0)).astype(dtype)
    sat = sat + jnp.where(live, satd, 0.0)
    su = su + jnp.where(live, du, 0.0)
    su2 = su2 + jnp.where(live, du * du, 0.0)
    return tuple(new) + (ok.astype(dtype), sat, su, su2)


def _estimate_scalar(c, xh, z, up):
    """The Kalman update (49) ``x_hat' = M x_hat + N u_prev + K_f z`` (``M = (I - K_f C) A_d``,
    ``N = (I - K_f C) B_d``) written out entry by entry: 12 x 21 multiply-adds on scalars-or-vectors (the kernel)."""
    M, N, Kf = c["M"], c["N"], c["Kf"]
    xh_new = []
    for i in range(12):
        acc = N[i] * up
        for j in range(12):
            acc = acc + M[i][j] * xh[j]
        for j in range(9):
            acc = acc + Kf[i][j] * z[j]
        xh_new.append(acc)
    return xh_new


def _estimate_stacked(M, Kf):
    """The same update as :func:`_estimate_scalar` as two batched matrix products, for the ``lax.scan`` driver:
    ``M (C, 12, 12)`` and ``Kf (C, 12, 9)`` are the cells' matrices, the states ``(C, V)`` arrays. XLA compiles
    the 252 scalar multiply-adds into a dozen large fusions that each recompute the measurement; two dots keep
    the program about a third smaller (shorter compile) and give the same numbers up to rounding."""
    def estimate(c, xh, z, up):
        like = xh[0]
        zs = jnp.stack([zi + jnp.zeros_like(like) for zi in z], axis=1)  # (C, 9, V)
        out = jnp.einsum("cij,cjv->civ", M, jnp.stack(xh, axis=1)) + jnp.einsum("cij,cjv->civ", Kf, zs)
        return [out[:, i] + c["N"][i] * up for i in range(12)]

    return estimate


CARRY_ROWS = 31  # the loop's carry: state (14), x_hat (12), u_prev, alive, sum saturated, sum du, sum du^2
CARRY_WIDTH = _pow2(CARRY_ROWS)


def _outputs(carry):
    return list(carry[0:14]) + [carry[27], carry[28], carry[29], carry[30]]


# ------------------------------------------------------------------------------------------------------------
# drivers
# ------------------------------------------------------------------------------------------------------------

class _Loader(NamedTuple):
    """Access to the per-cell constants inside the loops: ``consts()`` the named scalars (:data:`CELL_LAYOUT`),
    ``n_stages`` the RK4 stage loop's bound, ``estimate(c, x_hat, z, u_prev)`` the Kalman update (49)."""
    consts: object
    n_stages: object
    estimate: object = _estimate_scalar


def _xla_views(cell, lanes):
    """The per-cell constants (``(C, 1)`` columns), per-lane values (``(C, V)`` rows) and loader of the
    ``lax.scan`` driver (and of the initial carry): ``cell (C, CELL_WIDTH)``, ``lanes (C, LANE_WIDTH, V)``."""
    c = _unpack(lambda i: cell[:, i:i + 1], CELL_LAYOUT)  # sliced once, outside the loop
    lane = _unpack(lambda i: lanes[:, i, :], LANE_LAYOUT)
    n_cells = cell.shape[0]

    def mat(name, shape):
        i = _offset(CELL_LAYOUT, name)
        return cell[:, i:i + _size(shape)].reshape(n_cells, *shape)

    return lane, _Loader(lambda: c, 4, _estimate_stacked(mat("M", (12, 12)), mat("Kf", (12, 9))))


def _steps(st, ld, lane, k0, k1, carry, start, stop, dtype):
    """The carry after the control steps ``start, ..., stop - 1`` (static or traced bounds)."""
    return jax.lax.fori_loop(start, stop, lambda k, cr: _step(st, ld, lane, (k0, k1), k, cr, dtype), carry)


def _advance_xla(st, run, start, stop, dtype):
    """``lax.scan`` driver: the carry of ``run`` advanced over the control steps ``start, ..., stop - 1``."""
    lane, ld = _xla_views(run.cell, run.lanes)
    carry = tuple(run.carry[:, i, :] for i in range(CARRY_ROWS))
    carry = _steps(st, ld, lane, run.keys[:, 0, :], run.keys[:, 1, :], carry, start, stop, dtype)
    return run._replace(carry=jnp.stack(carry, axis=1))


def _kernel(cell_ref, lane_ref, key_ref, carry_ref, bounds_ref, out_ref, *, st, dtype, consts):
    """One program: ``block`` lanes of one cell, from the carry ``carry_ref`` over the control steps
    ``bounds_ref[0], ..., bounds_ref[1] - 1``. ``consts="reload"``: the ~330 per-cell scalars are loaded inside
    the time loop at each step (cached loads, nothing live across the loop); ``"hoist"``: loaded once before it
    (kept in registers or spilled, as the compiler decides)."""
    get = lambda i: cell_ref[i]  # noqa: E731
    bound = lambda name: cell_ref[_offset(CELL_LAYOUT, name)].astype(jnp.int32)  # noqa: E731  (opaque to unrolling)
    if consts == "hoist":
        c = _unpack(get, CELL_LAYOUT)
        load = lambda: c  # noqa: E731
    else:
        load = lambda: _unpack(get, CELL_LAYOUT)  # noqa: E731
    ld = _Loader(load, bound("n_stages"))
    lane = _unpack(lambda i: lane_ref[i, :], LANE_LAYOUT)
    carry = tuple(carry_ref[i, :] for i in range(CARRY_ROWS))
    carry = _steps(st, ld, lane, key_ref[0, :], key_ref[1, :], carry, bounds_ref[0], bounds_ref[1], dtype)
    for i, a in enumerate(carry):
        out_ref[i, :] = a
    for i in range(len(carry), CARRY_WIDTH):
        out_ref[i, :] = jnp.zeros_like(carry[0])


def _advance_pallas(st, run, start, stop, dtype, block: int, num_warps: int, interpret: bool, consts: str):
    """Pallas (Triton) driver, grid ``(cells, vehicle blocks)``: as :func:`_advance_xla`. Vehicles are padded to
    a multiple of ``block`` (repeating the last) for the call and cut back after it."""
    from jax.experimental import pallas as pl

    n_cells, _, V = run.lanes.shape
    Vp = -(-V // block) * block
    pad = ((0, 0), (0, 0), (0, Vp - V))
    carry = jnp.pad(run.carry, ((0, 0), (0, CARRY_WIDTH - CARRY_ROWS), (0, 0)))
    bounds = jnp.stack([jnp.asarray(start, jnp.int32), jnp.asarray(stop, jnp.int32)])
    kern = functools.partial(_kernel, st=st, dtype=dtype, consts=consts)
    kw = {}
    if not interpret:
        from jax.experimental.pallas import triton as plt

        kw["compiler_params"] = plt.CompilerParams(num_warps=num_warps, num_stages=1)
    out = pl.pallas_call(
        kern,
        out_shape=jax.ShapeDtypeStruct((n_cells, CARRY_WIDTH, Vp), dtype),
        grid=(n_cells, Vp // block),
        in_specs=[pl.BlockSpec((None, CELL_WIDTH), lambda i, j: (i, 0)),
                  pl.BlockSpec((None, LANE_WIDTH, block), lambda i, j: (i, 0, j)),
                  pl.BlockSpec((None, 2, block), lambda i, j: (i, 0, j)),
                  pl.BlockSpec((None, CARRY_WIDTH, block), lambda i, j: (i, 0, j)),
                  pl.BlockSpec((2,), lambda i, j: (0,))],
        out_specs=pl.BlockSpec((None, CARRY_WIDTH, block), lambda i, j: (i, 0, j)),
        interpret=interpret, **kw,
    )(run.cell, jnp.pad(run.lanes, pad, mode="edge"), jnp.pad(run.keys, pad, mode="edge"),
      jnp.pad(carry, pad, mode="edge"), bounds)
    return run._replace(carry=out[:, :CARRY_ROWS, :V])


def default_impl() -> str:
    """``"pallas"`` on GPUs, ``"xla"`` elsewhere."""
    return "pallas" if jax.default_backend() == "gpu" else "xla"


def _lane_keys(key):
    """Two uint32 words per lane from a JAX key (the rollout key of the engine's split)."""
    data = jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else key
    return data.astype(jnp.uint32)


class FusedRun(NamedTuple):
    """A fused Monte Carlo between two control steps: ``cell (C, CELL_WIDTH)`` the packed per-cell constants,
    ``lanes (C, LANE_WIDTH, V)`` the packed per-lane values, ``keys (C, 2, V)`` the lanes' noise keys (uint32),
    ``carry (C, CARRY_ROWS, V)`` the loop's carry (state, estimate, last command, alive, sums)."""
    cell: jax.Array
    lanes: jax.Array
    keys: jax.Array
    carry: jax.Array


def fused_start(plant, scenario, pp, cp, keys, dtype=jnp.float32) -> FusedRun:
    """The fused Monte Carlo of ``C`` nominal cells before its first control step: the perturbed vehicles and
    initial states (the engine's functions and key splits), packed (:func:`pack`), and the initial carry (the
    estimate from the first noisy measurement, ``u_prev = 0``, alive, zero sums).

    ``pp``, ``cp``: nominal PlantParams / ControllerParams with a leading cell axis ``C``; ``keys``: ``(C, V, 2)``
    vehicle keys (:func:`mcdesign.engine.vehicle_keys`), split as the engine does into a perturbation key and a
    rollout key."""
    st = _static(plant, scenario)

    def per_cell(ppc, cpc, kc):
        kp, kr = jnp.moveaxis(jax.vmap(jax.random.split)(kc), 1, 0)
        lane_pp = jax.vmap(plant.perturb, in_axes=(None, 0))(ppc, kp)
        init_key, noise_key = jnp.moveaxis(jax.vmap(jax.random.split)(kr), 1, 0)  # as engine.rollout splits
        x0 = jax.vmap(scenario.initial_state)(lane_pp, init_key)
        cell, lanes = pack(ppc, cpc, lane_pp, x0, dtype)
        return cell, lanes, _lane_keys(noise_key).T

    cell, lanes, lk = jax.vmap(per_cell)(pp, cp, keys)
    lane, ld = _xla_views(cell, lanes)
    carry = _init(st, ld, lane, lk[:, 0, :], lk[:, 1, :], dtype)
    return FusedRun(cell, lanes, lk, jnp.stack(carry, axis=1))


def fused_advance(plant, scenario, run: FusedRun, start, stop, dtype=jnp.float32, *, impl: str | None = None,
                  block: int = 64, num_warps: int = 2, interpret: bool = False,
                  consts: str = "reload") -> FusedRun:
    """``run`` advanced over the control steps ``start, ..., stop - 1`` (ints or traced int32 scalars; the step
    index sets the time and the noise draws, so any split of ``0, ..., n_steps - 1`` into consecutive calls gives
    the same carry as one call). ``impl``: ``"pallas"`` / ``"xla"`` (default: pallas on GPU); ``block``: lanes
    per kernel program (a power of two); ``num_warps``: Triton warps per program; ``interpret``: run the kernel
    in Pallas's interpreter (CPU tests); ``consts``: ``"reload"`` (per-cell constants re-read at each control
    step) or ``"hoist"`` (read once)."""
    st = _static(plant, scenario)
    impl = impl or default_impl()
    if impl not in ("pallas", "xla"):
        raise ValueError(f"fused rollout: impl must be 'pallas' or 'xla', got {impl!r}")
    if consts not in ("reload", "hoist"):
        raise ValueError(f"fused rollout: consts must be 'reload' or 'hoist', got {consts!r}")
    if block < 1 or block & (block - 1):
        raise ValueError(f"fused rollout: block must be a power of two, got {block}")
    if impl == "pallas":
        return _advance_pallas(st, run, start, stop, dtype, block, num_warps, interpret, consts)
    return _advance_xla(st, run, start, stop, dtype)


def fused_result(scenario, run: FusedRun) -> RolloutResult:
    """The :class:`~mcdesign.engine.RolloutResult` of a run after its last control step: leaves ``(C, V, ...)``
    (no trajectory), as :func:`mcdesign.monospinner.loop.summarize` accepts."""
    out = jnp.stack(_outputs([run.carry[:, i, :] for i in range(CARRY_ROWS)]), axis=2)  # (C, V, 18)
    dtype = run.carry.dtype
    xf = out[..., :14]
    alive = out[..., 14] > 0.5
    ref_f = scenario.reference(scenario.n_steps * scenario.dt).astype(dtype)
    dist = jnp.linalg.norm(xf[..., 0:3] - ref_f, axis=-1)
    failed = ~alive | ~(dist <= scenario.failure_distance)
    stats = {"saturated": out[..., 15], "u": out[..., 16], "u2": out[..., 17]}
    return RolloutResult(xf, failed, alive, stats, {"failed": failed, "distance": dist}, None)


def fused_monte_carlo(plant, scenario, pp, cp, keys, dtype=jnp.float32, *, impl: str | None = None,
                      block: int = 64, num_warps: int = 2, interpret: bool = False,
                      consts: str = "reload") -> RolloutResult:
    """Rollouts of ``keys.shape[1]`` perturbed copies of each of ``C`` nominal cells over the whole horizon:
    :func:`fused_start`, :func:`fused_advance` over ``0, ..., n_steps - 1`` and :func:`fused_result` (arguments
    as theirs)."""
    run = fused_start(plant, scenario, pp, cp, keys, dtype)
    run = fused_advance(plant, scenario, run, 0, scenario.n_steps, dtype, impl=impl, block=block,
                        num_warps=num_warps, interpret=interpret, consts=consts)
    return fused_result(scenario, run)
