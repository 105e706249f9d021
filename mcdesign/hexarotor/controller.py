"""Zero-moment-direction hierarchical controller (Michieletto, Cenedese, Zaccarian, Franchi, "Hierarchical nonlinear
control for multi-rotor asymptotic stabilization based on zero-moment direction").

Two halves:

* **analysis** (numpy, once per vehicle design): Assumption 1 ``rank(M F_bar) = 3`` (:class:`AssumptionError` with
  the ranks and singular values when it fails), the zero-moment direction ``d*`` (17), ``u_bar`` (Prop. 1),
  ``M_K^dagger`` with ``K = F_bar F_bar^T`` (Lemma 1) and the static-hover rotor rates;
* **controller** (19)-(29): state ``(q_d, f)``; ``omega_d`` (25) plus the orientation term of Remark 3 (63)-(64);
  ``omega_dd`` is the *exact* time derivative of ``omega_d`` along the closed-loop solutions (a forward-mode
  derivative of (25)/(63) along ``p' = v``, ``m v' = -m g e3 + R(q) d* f``, (23), (26)), not Box 1 (30)-(35),
  which equals it only on ``q = q_d`` (Box 1 with its sign and typo errors fixed is kept as ``omega_dd="box1"``
  for comparison; its linearized closed loop is unstable).

Working form of Remark 3 (the printed ``q_r^-1 o q_Delta`` of (62) cannot work): the orientation error is
``q'_Delta = q_r^-1 o q_d`` (``remark3="qd"``, default) or ``q_r^-1 o q`` (``remark3="q"``); ``"printed"`` keeps
(62) as printed, for demonstration only. ``omega'_d = -k_q d* d*^T eps'_Delta`` (64); ``V' = 2 (1 - eta')``.

The controller runs at a fixed period ``dt`` (s): at each step it computes ``u`` from the (delayed, sampled)
measurement and its state, then advances ``(q_d, f)`` over ``dt`` with one RK4 step of (23), (26) with the
measurement held (the command is held over the period: zero-order hold).
The command handed to the plant is a dict whose ``"u"`` is the generalized input (8); the other entries
(``f``, ``q_d``, ``omega_d``, ``omega_dd``) ride along so that scenarios can record them (the engine's ``record``
sees the command but not the controller state).

References ``ref`` are dicts ``{"p": p_r, "d": d*, "q_r": q_r, "k_q": k_q}`` (world frame, m; unit vector;
quaternion; 1/s): ``d*`` (body frame) may change between phases (any direction in ``Im(F M_bar)``;
``u_bar = G d*`` with ``G = M_bar (F M_bar)^+``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from mcdesign.integrate import rk4_step
from mcdesign.rotations import quat_conjugate, quat_multiply, quat_normalize, quat_to_rotmat

from .plant import HZ, MultirotorPlant

__all__ = ["AssumptionError", "ZeroMomentAnalysis", "analyze", "null_space", "ZeroMomentGains", "ZeroMomentParams",
           "controller_params", "ZeroMomentController", "DelayedSampledFeedback", "ideal_closed_loop_rhs"]

E3 = np.array([0.0, 0.0, 1.0])


class AssumptionError(ValueError):
    """Assumption 1 (or a choice of ``d*``) does not hold for a vehicle."""


def null_space(A, rtol=1e-9):
    """Orthonormal basis of ``ker(A)`` (columns) and ``rank(A)``, from the SVD."""
    A = np.asarray(A, dtype=float)
    _, s, Vt = np.linalg.svd(A)
    smax = s[0] if s.size else 0.0
    rank = int(np.sum(s > rtol * max(smax, 1e-300)))
    return Vt[rank:].T.copy(), rank


@dataclass
class ZeroMomentAnalysis:
    """What :func:`analyze` finds for one vehicle (``F`` in N, ``M`` in N m, per unit generalized input)."""

    F: np.ndarray
    M: np.ndarray
    rank_F: int
    rank_M: int
    F_bar: np.ndarray           # orthonormal basis of ker F (15)
    M_bar: np.ndarray           # orthonormal basis of ker M (16)
    sv_MFbar: np.ndarray        # singular values of M F_bar (Assumption 1 <=> three non-zero)
    K: np.ndarray               # F_bar F_bar^T (Lemma 1)
    M_K_dagger: np.ndarray      # K M^T (M K M^T)^-1, n x 3
    G: np.ndarray               # u_bar = G d for d in Im(F M_bar), n x 3
    zero_moment_dim: int        # dim Im(F M_bar): the set of zero-moment directions is that subspace's sphere
    d_star: np.ndarray          # (17)
    u_bar: np.ndarray           # Prop. 1: M u_bar = 0, F u_bar = d*
    hover_u: np.ndarray | None  # u_bar m g ((rad/s)^2; static hover with R(q) d* = e3)
    hover_rates_hz: np.ndarray | None  # sqrt(u)/(2 pi) (Hz); nan where u < 0 (needs a reversed rotor)

    @property
    def hover_feasible(self) -> bool:
        return self.hover_u is not None and bool(np.all(self.hover_u > 0))


def analyze(F, M, d_star=None, *, mass=None, gravity=9.81, rtol=1e-9) -> ZeroMomentAnalysis:
    """Analysis of Section 4 for the input matrices ``F, M`` (3 x n).

    ``d_star=None`` takes the zero-moment direction closest to ``e3`` (the unique one up to sign when
    ``dim Im(F M_bar) = 1``). A given ``d_star`` is normalized and must lie in ``Im(F M_bar)``.
    Raises :class:`AssumptionError` when Assumption 1 fails or ``d_star`` is not a zero-moment direction.
    """
    F = np.asarray(F, dtype=float)
    M = np.asarray(M, dtype=float)
    n = F.shape[1]
    F_bar, rank_F = null_space(F, rtol)
    M_bar, rank_M = null_space(M, rtol)
    MFb = M @ F_bar
    sv = np.linalg.svd(MFb, compute_uv=False) if MFb.size else np.zeros(0)
    scale = max(float(np.linalg.norm(M, 2)) * max(float(np.linalg.norm(F_bar, 2)), 1.0), 1e-300)
    rank_MFb = int(np.sum(sv > rtol * scale))
    if rank_MFb < 3:
        raise AssumptionError(
            f"Assumption 1 fails: rank(M F_bar) = {rank_MFb} < 3 (n = {n} rotors, rank F = {rank_F}, "
            f"rank M = {rank_M}, singular values of M F_bar = {np.array2string(sv, precision=3)}); the rotors "
            "cannot produce an arbitrary moment without changing the force"
            + (" (rank M < 3: some moment direction cannot be produced at all, e.g. no yaw authority with "
               "co-rotating propellers or zero drag)" if rank_M < 3 else "") + ".")
    K = F_bar @ F_bar.T
    MK = K @ M.T @ np.linalg.inv(M @ K @ M.T)
    FMb = F @ M_bar
    G = M_bar @ np.linalg.pinv(FMb, rcond=rtol)
    Uz, sz, _ = np.linalg.svd(FMb) if FMb.size else (np.zeros((3, 0)), np.zeros(0), None)
    zdim = int(np.sum(sz > rtol * max(np.linalg.norm(F, 2), 1e-300)))
    if zdim == 0:  # impossible under Assumption 1 (Prop. 1), kept as a guard
        raise AssumptionError("no zero-moment direction: F M_bar = 0")
    basis = Uz[:, :zdim]
    if d_star is None:
        d = basis @ (basis.T @ E3)
        if np.linalg.norm(d) < 1e-12:
            d = basis[:, 0]
        d = d / np.linalg.norm(d)
        if d[2] < 0:
            d = -d
    else:
        d = np.asarray(d_star, dtype=float)
        d = d / np.linalg.norm(d)
        resid = np.linalg.norm(d - basis @ (basis.T @ d))
        if resid > 1e-8:
            raise AssumptionError(
                f"d* = {np.array2string(d, precision=4)} is not a zero-moment direction: the zero-moment "
                f"directions span a {zdim}-dimensional subspace Im(F M_bar) (distance {resid:.3g})")
    u_bar = G @ d
    hover_u = hover_rates = None
    if mass is not None:
        hover_u = u_bar * mass * gravity
        with np.errstate(invalid="ignore"):
            hover_rates = np.where(hover_u >= 0, np.sqrt(np.abs(hover_u)), np.nan) / HZ
    return ZeroMomentAnalysis(F, M, rank_F, rank_M, F_bar, M_bar, sv, K, MK, G, zdim, d, u_bar, hover_u,
                              hover_rates)


class ZeroMomentGains(NamedTuple):
    """The gains of (22)-(29): floats as configured, jax scalars inside :class:`ZeroMomentParams`
    (:func:`controller_params`)."""

    k_pp: Float[Array, ""] | float
    """Position gain, N/m."""
    k_pd: Float[Array, ""] | float
    """Velocity gain, N s/m."""
    k_ap: Float[Array, ""] | float
    """Attitude proportional gain, 1/s^2."""
    k_ad: Float[Array, ""] | float
    """Attitude derivative gain, 1/s."""
    k_Delta: Float[Array, ""] | float
    """Force gain, 1/s."""


class ZeroMomentParams(NamedTuple):
    """The controller's parameters: the nominal model, the allocation of the analysis (Lemma 1, Prop. 1), the
    gains and the initial controller state; ``n`` rotors."""

    m: Float[Array, ""]
    """Nominal mass, kg."""
    J: Float[Array, "3 3"]
    """Nominal inertia, body frame, kg m^2."""
    g: Float[Array, ""]
    """Gravitational acceleration, m/s^2."""
    Mk: Float[Array, "n 3"]
    """M_K^dagger = K M^T (M K M^T)^-1 (Lemma 1)."""
    G: Float[Array, "n 3"]
    """u_bar = G d for d in Im(F M_bar) (Prop. 1)."""
    gains: ZeroMomentGains
    """The gains of (22)-(29): floats as configured, jax scalars inside :class:`ZeroMomentParams`
    (:func:`controller_params`)."""
    f0: Float[Array, ""]
    """Initial force state f(0), N."""
    qd0: Float[Array, "4"]
    """Initial desired attitude q_d(0)."""


def controller_params(analysis: ZeroMomentAnalysis, *, mass: float, inertia, gravity: float = 9.81,
                      gains: ZeroMomentGains, f0: float | None = None,
                      qd0=(1.0, 0.0, 0.0, 0.0)) -> ZeroMomentParams:
    """The controller's parameters from the nominal model: ``mass`` (kg), ``inertia`` (kg m^2, diagonal or 3 x 3),
    ``gravity`` (m/s^2), the ``gains``; the initial force state ``f0`` (N, default ``m g``) and desired attitude
    ``qd0``."""
    J = np.asarray(inertia, dtype=float)
    J = np.diag(J) if J.shape == (3,) else J
    return ZeroMomentParams(
        m=jnp.asarray(float(mass)), J=jnp.asarray(J), g=jnp.asarray(float(gravity)),
        Mk=jnp.asarray(analysis.M_K_dagger), G=jnp.asarray(analysis.G),
        gains=ZeroMomentGains(*(jnp.asarray(float(v)) for v in gains)),
        f0=jnp.asarray(float(mass * gravity if f0 is None else f0)), qd0=jnp.asarray(qd0, dtype=float))


def _e3():
    return jnp.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class ZeroMomentController:
    """The controller (19)-(29) with Remark 3 behind the engine's controller protocol, at the period ``dt`` (s)."""

    dt: float = 0.002
    omega_dd: str = "exact"        # "exact" | "box1"
    remark3: str = "qd"            # "qd" | "q" | "printed"
    qd0_from_measurement: bool = False

    # -- the control law ---------------------------------------------------------------------------------------
    def parts(self, params: ZeroMomentParams, p, v, q, q_d, f, ref):
        """``omega_d`` (63) and the intermediate quantities of (22)-(27)."""
        gn = params.gains
        m, g = params.m, params.g
        kpp, kpd, kD = gn.k_pp, gn.k_pd, gn.k_Delta
        d = ref["d"]
        e_p = p - ref["p"]
        e_v = v
        f_r = m * g * _e3() - kpp * e_p - kpd * e_v                                      # (22)
        Rd = quat_to_rotmat(quat_normalize(q_d))
        f_D = Rd @ d * f - f_r                                                          # (24)
        nu = kpd * kpp / m * e_p + (kpd**2 / m - kpp) * e_v - (kpd / m + kD) * f_D      # (27)
        w_d = jnp.cross(d, Rd.T @ nu) / f                                               # (25)
        if self.remark3 == "qd":
            qp = quat_multiply(quat_conjugate(ref["q_r"]), q_d)
        elif self.remark3 == "q":
            qp = quat_multiply(quat_conjugate(ref["q_r"]), q)
        elif self.remark3 == "printed":
            qp = quat_multiply(quat_conjugate(ref["q_r"]), quat_multiply(quat_conjugate(q_d), q))
        else:
            raise ValueError(f"unknown remark3 form {self.remark3!r}")
        w_d = w_d - ref["k_q"] * d * (d @ qp[1:])                                        # (63)-(64)
        return w_d, {"e_p": e_p, "e_v": e_v, "f_D": f_D, "nu": nu, "Rd": Rd}

    def omega_d(self, params: ZeroMomentParams, p, v, q, q_d, f, ref):
        return self.parts(params, p, v, q, q_d, f, ref)[0]

    def controller_rhs(self, params: ZeroMomentParams, p, v, q, q_d, f, ref):
        """``(q_d', f')`` of (23), (26)."""
        w_d, aux = self.parts(params, p, v, q, q_d, f, ref)
        q_d_dot = 0.5 * quat_multiply(q_d, jnp.concatenate([jnp.zeros(1), w_d]))
        f_dot = (aux["Rd"] @ ref["d"]) @ aux["nu"]
        return q_d_dot, f_dot

    def omega_dd_exact(self, params: ZeroMomentParams, p, v, q, w, q_d, f, ref):
        """d/dt omega_d along the closed loop: p' = v, v' = -g e3 + R(q) d* f / m, q' = q o w / 2, (23), (26)."""
        v_dot = -params.g * _e3() + quat_to_rotmat(quat_normalize(q)) @ ref["d"] * f / params.m
        q_dot = 0.5 * quat_multiply(q, jnp.concatenate([jnp.zeros(1), w]))
        q_d_dot, f_dot = self.controller_rhs(params, p, v, q, q_d, f, ref)
        fn = lambda p_, v_, q_, qd_, f_: self.omega_d(params, p_, v_, q_, qd_, f_, ref)  # noqa: E731
        return jax.jvp(fn, (p, v, q, q_d, f), (v, v_dot, q_dot, q_d_dot, f_dot))[1]

    def omega_dd_box1(self, params: ZeroMomentParams, p, v, q, q_d, f, ref):
        """Box 1 (30)-(35) with its printed errors fixed (signs of kappa and of k_pp^2/m; xi = 1). Remark 3 not
        included."""
        gn = params.gains
        m = params.m
        kpp, kpd, kD = gn.k_pp, gn.k_pd, gn.k_Delta
        _, a = self.parts(params, p, v, q, q_d, f, ref)
        d, Rd = ref["d"], a["Rd"]
        kappa = -2.0 / f * d @ (Rd.T @ a["nu"])                                         # (35)
        k1 = kpd**2 / m**2 - kpp / m                                                    # (31)
        k2 = -k1 * kpp + kappa * kpd * kpp / m
        k3 = kpd * kpp / m - kpd * k1 + kappa * (kpd**2 / m - kpp)
        k4 = k1 + (kpd / m + kD) * kD - kappa * (kpd / m + kD)
        inner = k1 * quat_to_rotmat(quat_normalize(q)) @ d * f + k2 * a["e_p"] + k3 * a["e_v"] + k4 * a["f_D"]
        return jnp.cross(d, Rd.T @ inner) / f                                           # (30)

    def law(self, params: ZeroMomentParams, y, q_d, f, ref):
        """Generalized input ``u`` (19) and the quantities worth recording."""
        gn = params.gains
        p, v, q, w = y["p"], y["v"], y["q"], y["w"]
        w_d = self.omega_d(params, p, v, q, q_d, f, ref)
        if self.omega_dd == "exact":
            w_dd = self.omega_dd_exact(params, p, v, q, w, q_d, f, ref)
        elif self.omega_dd == "box1":
            w_dd = self.omega_dd_box1(params, p, v, q, q_d, f, ref)
        else:
            raise ValueError(f"unknown omega_dd form {self.omega_dd!r}")
        q_D = quat_multiply(quat_conjugate(q_d), q)                                     # (28)
        J = params.J
        tau_r = -gn.k_ap * q_D[1:] - gn.k_ad * (w - w_d) + jnp.cross(w, J @ w) + J @ w_dd   # (29)
        u = params.Mk @ tau_r + (params.G @ ref["d"]) * f                         # (19)
        return u, {"omega_d": w_d, "omega_dd": w_dd, "tau_r": tau_r}

    # -- engine API ------------------------------------------------------------------------------------------
    def init(self, params, y0, ref0):
        q_d = y0["q"] if self.qd0_from_measurement else params.qd0
        return {"q_d": q_d / jnp.linalg.norm(q_d), "f": params.f0}

    def step(self, params, state, y, ref, t):
        q_d, f = state["q_d"], state["f"]
        u, aux = self.law(params, y, q_d, f, ref)
        rhs = lambda s: self.controller_rhs(params, y["p"], y["v"], y["q"], s[0], s[1], ref)  # noqa: E731
        h = self.dt
        q_new, f_new = rk4_step(lambda s: tuple(rhs(s)), (q_d, f), h)
        new = {"q_d": q_new / jnp.linalg.norm(q_new), "f": f_new}
        return new, {"u": u, "f": f, "q_d": q_d, "omega_d": aux["omega_d"], "omega_dd": aux["omega_dd"]}


@dataclass(frozen=True)
class DelayedSampledFeedback:
    """Wraps a controller: its measurement is ``delay_steps`` control periods old, and ``p, v, q`` are sampled
    every ``sample_every`` periods (held in between) while ``w`` (the IMU) is fresh every period.

    Section 7: 12 ms delay on all feedback, 100 Hz motion capture, 500 Hz control: ``dt = 2 ms``,
    ``delay_steps = 6``, ``sample_every = 5``. Before the first ``delay_steps`` periods the first measurement is
    used. Its state is ``{"inner", "buf", "held", "k"}``.
    """

    inner: Any
    delay_steps: int = 6
    sample_every: int = 5

    def init(self, params, y0, ref0):
        buf = jax.tree.map(lambda a: jnp.stack([a] * (self.delay_steps + 1)), y0)
        return {"inner": self.inner.init(params, y0, ref0), "buf": buf, "held": y0,
                "k": jnp.zeros((), dtype=jnp.int32)}

    def step(self, params, state, y, ref, t):
        buf = jax.tree.map(lambda b, a: jnp.concatenate([b[1:], a[None]]), state["buf"], y)
        yd = jax.tree.map(lambda b: b[0], buf)
        fresh = (state["k"] % self.sample_every) == 0
        held = {k: jnp.where(fresh, yd[k], state["held"][k]) for k in state["held"]}
        y_used = {"p": held["p"], "v": held["v"], "q": held["q"], "w": yd["w"]}
        inner, cmd = self.inner.step(params, state["inner"], y_used, ref, t)
        return {"inner": inner, "buf": buf, "held": held, "k": state["k"] + 1}, cmd


def ideal_closed_loop_rhs(controller: ZeroMomentController, ctrl_params, plant_params, ref):
    """Continuous-time closed loop (12) + (19)-(29) with ideal actuators: ``z = (x, q_d, f) -> z'`` (``x`` the
    plant state dict, ``q_d`` the desired attitude, ``f`` the force state in N; the control law is evaluated
    continuously, without the sampling of :meth:`ZeroMomentController.step`).

    For analysis (linearization) and for checking ``omega_dd`` against finite differences of ``omega_d``.
    """
    plant = MultirotorPlant(n_rotors=plant_params.positions.shape[0], motor_dynamics=False, quantize=False,
                            limit_rates=False)

    def rhs(z):
        x, q_d, f = z
        y = {"p": x["p"], "v": x["v"], "q": x["q"], "w": x["w"]}
        u, _ = controller.law(ctrl_params, y, q_d, f, ref)
        rate = jnp.sign(u) * jnp.sqrt(jnp.abs(u))
        xd = plant.dynamics(plant_params, x, {"rate": rate, "noise": jnp.zeros_like(u)})
        q_d_dot, f_dot = controller.controller_rhs(ctrl_params, x["p"], x["v"], x["q"], q_d, f, ref)
        return (xd, q_d_dot, f_dot)

    return rhs
