"""Energy-based, saturating thrust-direction tracking for a quadrotor: Fritsch, "Fast Tracking Control for the
Thrust Direction of a Quadrotor Helicopter", equations (1)-(49).

Readings of the printed equations that re-deriving them requires (the printed text differs):

* after (9): ``omega_dB_dot = -<omega_B> omega_dB + R_BI <z_dI> z_ddot_dI`` (d/dt of z x z_dot is z x z_ddot);
* (37): ``s_phi(phi) = -sqrt(v_max^2 - 2 J1^-1 tau_xy (phi_l - phi))``;
* (20): the bound is ``tau_z / Omega_bar > c_Omega > b / Omega_bar``;
* (2): an interpolation evaluates psi at the interval end points while the other arguments keep their values;
* (22): the integral spring enters the torque field as ``-varpi(Omega) e_z`` with ``Omega_dot = +omega_tilde_z``;
* (12) bounds ``tau_tilde`` only: the applied torque (10) adds feed-forward and Coriolis terms.

Frames and units: inertial north-east-down (I) and body (B) frames, ``R_BI`` maps I to B coordinates; angles in
rad (config keys ending in ``_deg`` excepted), rates in rad/s, torques in N m, inertias in kg m^2.

Error state ``w = (z_dB, Omega, omega_tilde_B)`` with ``z_dB = R_BI z_dI`` and
``omega_tilde_B = omega_B - omega_dB``, ``omega_dB = R_BI <z_dI> z_dot_dI``.

Parameters: :class:`ThrustDirectionGains` (built from the typed ``parameters`` block by
:meth:`mcdesign.quadrotor.schema.Parameters.gains`); a state-dependent k(w) of (10) is a static callable on the controller.

Everything is written to stay finite (values and forward-mode derivatives) at ``phi = 0`` and ``phi = pi``,
where e_phi and e_perp are undefined, so ``jax.jacfwd`` can linearize the closed loop exactly at both
equilibria.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

__all__ = [
    "SetPoint", "Cone", "Lissajous", "reference_derivatives",
    "Lambda", "chi", "chi2", "switching_curve", "d_phi_acc", "d_phi_dec", "d_phi_star", "d_phi",
    "varpi", "varpi_prime", "omega_d_of_disturbance", "geometry", "tilde_torque", "error_state",
    "input_transform", "control_law", "error_dynamics", "energy", "E_phi",
    "linearization_desired", "linearization_A0", "linearization_undesired",
    "ScalarLeaf", "ThrustDirectionGains", "check_constraints", "ThrustDirectionController",
]

_TINY = 1e-300


# ----------------------------------------------------------------------------------------------------------
# References z_dI(t) with exact first and second derivatives (forward-mode differentiation of the direction)
# ----------------------------------------------------------------------------------------------------------


def reference_derivatives(direction: Callable, t):
    """``{"z", "zd", "zdd"}``: a unit direction ``direction(t)`` and its exact first and second time derivatives."""
    t = jnp.asarray(t, dtype=float)
    d1 = lambda s: jax.jvp(direction, (s,), (jnp.ones_like(s),))[1]  # noqa: E731
    z = direction(t)
    zd = d1(t)
    zdd = jax.jvp(d1, (t,), (jnp.ones_like(t),))[1]
    return {"z": z, "zd": zd, "zdd": zdd}


@dataclass(frozen=True)
class SetPoint:
    """A constant desired direction (inertial frame, north-east-down; hover is (0, 0, 1))."""

    z: tuple = (0.0, 0.0, 1.0)

    def direction(self, t):
        z = jnp.asarray(self.z, dtype=float)
        return z / jnp.linalg.norm(z) + 0.0 * t

    def __call__(self, t):
        return reference_derivatives(self.direction, t)


@dataclass(frozen=True)
class Cone:
    """z_d sweeping a cone of half angle ``half_angle_deg`` about ``axis`` at ``rate`` rad/s."""

    half_angle_deg: float = 30.0
    rate: float = 3.0
    phase: float = 0.0
    axis: tuple = (0.0, 0.0, 1.0)

    def direction(self, t):
        a = np.asarray(self.axis, dtype=float)
        a = a / np.linalg.norm(a)
        b1 = np.cross(a, [1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.cross(a, [0.0, 1.0, 0.0])
        b1 = b1 / np.linalg.norm(b1)
        b2 = np.cross(a, b1)
        al = np.deg2rad(self.half_angle_deg)
        th = self.rate * t + self.phase
        return np.cos(al) * a + np.sin(al) * (jnp.cos(th) * b1 + jnp.sin(th) * b2)

    def __call__(self, t):
        return reference_derivatives(self.direction, t)


@dataclass(frozen=True)
class Lissajous:
    """z_d = p / |p| with p = (ax sin(wx t + phase), ay sin(wy t), 1): a Lissajous figure about hover."""

    ax: float = 0.6
    ay: float = 0.4
    wx: float = 2.0
    wy: float = 3.0
    phase: float = 0.5

    def direction(self, t):
        p = jnp.stack([self.ax * jnp.sin(self.wx * t + self.phase), self.ay * jnp.sin(self.wy * t), jnp.ones_like(t)])
        return p / jnp.linalg.norm(p)

    def __call__(self, t):
        return reference_derivatives(self.direction, t)


# ----------------------------------------------------------------------------------------------------------
# The interpolation helpers (1)-(3) and the damping strategy (32)-(37)
# ----------------------------------------------------------------------------------------------------------


def Lambda(zeta, zl, zu):
    """(1): sin up to zl, constant sin(zl) up to zu, then sin scaled to reach 0 at pi."""
    return jnp.where(zeta <= zl, jnp.sin(zeta),
                     jnp.where(zeta <= zu, jnp.sin(zl), jnp.sin(zl) / jnp.sin(zu) * jnp.sin(zeta)))


def chi(zeta, z1, z2, psi1: Callable, psi2: Callable):
    """(2): psi1 below z1, psi2 above z2, linear in between through psi1(z1) and psi2(z2) (errata: end points)."""
    lin = ((z2 - zeta) * psi1(z1) + (zeta - z1) * psi2(z2)) / (z2 - z1)
    return jnp.where(zeta <= z1, psi1(zeta), jnp.where(zeta <= z2, lin, psi2(zeta)))


def chi2(zeta, z1, z2, z3, z4, psi1: Callable, psi2: Callable):
    """(3): from psi1 to psi2 over [z1, z2] and back to psi1 over [z3, z4]."""
    return chi(zeta, z1, z2, psi1, lambda s: chi(s, z3, z4, psi2, psi1))


def switching_curve(phi, p):
    """(37) as corrected: the phase-plane trajectory of J1 phi_ddot = tau_xy through (phi_l, -v_max)."""
    arg = p.v_max ** 2 - 2.0 / p.J1_hat * p.tau_xy * (p.phi_l - phi)
    return -jnp.sqrt(jnp.maximum(arg, 1e-12))


def d_phi_acc(phidot, T, p):
    """(36), acceleration-supporting damping: the full bound tau_xy pushes phi towards 0 while phi grows."""
    return jnp.where(phidot > 0, (p.tau_xy - T) / jnp.maximum(phidot, p.v_phi), 0.0)


def d_phi_dec(phidot, T, p):
    """(36), deceleration-supporting damping: overcompensates the spring to brake with tau_xy."""
    safe = jnp.where(phidot < -1e-12, phidot, -1.0)
    return -(T + p.tau_xy) / safe


def d_phi_star(phi, phidot, T, p):
    """(35): d_dec below the switching curve s, d_acc above r*s, interpolated in phi_dot in between."""
    s = switching_curve(phi, p)
    return chi(phidot, s, p.r_phi * s, lambda v: d_phi_dec(v, T, p), lambda v: d_phi_acc(v, T, p))


def d_phi(phi, phidot, T, p):
    """(32): delta_phi for phi <= phi_l and phi >= phi_u, d* in between, interpolated over Delta phi."""
    const = lambda f: p.delta_phi + 0.0 * f  # noqa: E731
    return chi2(phi, p.phi_l, p.phi_l + p.dphi, p.phi_u - p.dphi, p.phi_u, const,
                lambda f: d_phi_star(f, phidot, T, p))


# ----------------------------------------------------------------------------------------------------------
# Potential energy (16)-(20), torque field (22), damping (25)-(28), saturation (29)
# ----------------------------------------------------------------------------------------------------------


def varpi(Omega, p):
    """(20): the saturated linear spring c_Omega sat_{Omega_bar}(Omega)."""
    return p.c_Omega * jnp.clip(Omega, -p.Omega_bar, p.Omega_bar)


def varpi_prime(Omega, p):
    return jnp.where(jnp.abs(Omega) < p.Omega_bar, p.c_Omega, 0.0)


def _W(Omega, p):
    """Integral of varpi from 0 to Omega."""
    a = jnp.abs(Omega)
    ob = p.Omega_bar
    return p.c_Omega * jnp.where(a <= ob, 0.5 * a * a, ob * a - 0.5 * ob * ob)


def omega_d_of_disturbance(tau_hat_z, p):
    """Omega_d with varpi(Omega_d) = tau_hat_z (exists for |tau_hat_z| < c_Omega Omega_bar)."""
    return tau_hat_z / p.c_Omega


def E_phi(zdB, p):
    """(17): c_phi times the integral of Lambda from 0 to phi, written with z_dBz near 0 and pi (exact there)."""
    zz = zdB[2]
    c, pl, pu = p.c_phi, p.phi_l, p.phi_u
    phi = jnp.arctan2(jnp.sqrt(zdB[0] ** 2 + zdB[1] ** 2), zz)
    e1 = c * (1.0 - zz)
    e2 = c * (1.0 - jnp.cos(pl)) + c * jnp.sin(pl) * (phi - pl)
    e3 = (c * (1.0 - jnp.cos(pl)) + c * jnp.sin(pl) * (pu - pl)
          + c * jnp.sin(pl) / jnp.sin(pu) * (jnp.cos(pu) - zz))
    return jnp.where(zz >= jnp.cos(pl), e1, jnp.where(zz > jnp.cos(pu), e2, e3))


def energy(zdB, Omega, wt, J, tau_hat_z, p, integral=True):
    """(15)-(17): V = 1/2 wt' J wt + E_phi + E_Omega + E_tau_hat (the last two only with integral action)."""
    V = 0.5 * wt @ (J @ wt) + E_phi(zdB, p)
    if integral:
        Od = omega_d_of_disturbance(tau_hat_z, p)
        V = V + _W(Omega, p) - _W(Od, p) - tau_hat_z * (Omega - Od)
    return V


def geometry(zdB):
    """phi, sin(phi) and the unit vectors e_phi, e_perp of (21)/(25) (xy parts), safe at the poles."""
    s2 = zdB[0] ** 2 + zdB[1] ** 2
    ok = s2 > _TINY
    s = jnp.sqrt(jnp.where(ok, s2, 1.0))
    e_phi = jnp.where(ok, jnp.array([-zdB[1], zdB[0]]) / s, jnp.array([1.0, 0.0]))
    e_perp = jnp.where(ok, jnp.array([zdB[0], zdB[1]]) / s, jnp.array([0.0, 1.0]))
    s = jnp.where(ok, s, 0.0)
    phi = jnp.arctan2(s, zdB[2])
    return phi, s, e_phi, e_perp


def tilde_torque(zdB, Omega, wt, p, integral=True):
    """The control law (23) with (27)-(29): tau_tilde = T - D(w) omega_tilde, saturated to satisfy (12).

    Returns a dict with ``tau_tilde`` and the intermediate quantities (``T``, ``D``, ``kappa_xy``, ``kappa_z``,
    ``d_phi``, ``phi``, ``phidot``).
    """
    phi, s, e_phi, e_perp = geometry(zdB)
    zz = zdB[2]
    cl, cu = jnp.cos(p.phi_l), jnp.cos(p.phi_u)
    sl, su = jnp.sin(p.phi_l), jnp.sin(p.phi_u)
    low, high = zz >= cl, zz <= cu
    mid = ~low & ~high
    s_mid = jnp.where(mid, s, 1.0)
    # T_phi^phi = c_phi Lambda(phi) e_phi = c_phi (Lambda / sin) (-z_y, z_x): (41) near 0, (42) near pi
    g = jnp.where(low, 1.0, jnp.where(high, sl / su, sl / s_mid))
    T_xy = p.c_phi * g * jnp.array([-zdB[1], zdB[0]])
    T_mag = p.c_phi * g * s
    wt_xy = wt[:2]
    phidot = -(e_phi @ wt_xy)  # (21)
    dphi = d_phi(phi, phidot, T_mag, p)
    dl = p.delta_phi  # d_perp = delta_phi (33)
    D_mid = dphi * jnp.outer(e_phi, e_phi) + dl * jnp.outer(e_perp, e_perp)  # (28)
    D_xy = jnp.where(mid, D_mid, dl * jnp.eye(2))  # (34)
    T_z = -varpi(Omega, p) if integral else jnp.zeros(())
    # (29), xy: the positive kappa with |T_xy - kappa a| = tau_xy (|T_xy| < tau_xy by c_phi sin(phi_l) < tau_xy)
    a = D_xy @ wt_xy
    TT, Ta, aa = T_xy @ T_xy, T_xy @ a, a @ a
    tb2 = p.tau_xy ** 2
    ok = aa > _TINY
    disc = jnp.where(ok, Ta * Ta + aa * (tb2 - TT), 1.0)
    rd = jnp.sqrt(disc)
    k_pos = jnp.where(Ta >= 0, (Ta + rd) / jnp.where(ok, aa, 1.0), (tb2 - TT) / jnp.where(ok, rd - Ta, 1.0))
    kappa_xy = jnp.where(ok, jnp.minimum(1.0, k_pos), 1.0)
    # (29), z
    az = p.d_z * wt[2]
    okz = jnp.abs(az) > _TINY
    kz = (jnp.sign(az) * T_z + p.tau_z) / jnp.where(okz, jnp.abs(az), 1.0)
    kappa_z = jnp.where(okz, jnp.minimum(1.0, kz), 1.0)
    tau_xy = T_xy - kappa_xy * a
    tau_z = T_z - kappa_z * az
    D = jnp.zeros((3, 3)).at[:2, :2].set(kappa_xy * D_xy).at[2, 2].set(kappa_z * p.d_z)
    return {"tau_tilde": jnp.concatenate([tau_xy, tau_z[None]]), "T": jnp.concatenate([T_xy, T_z[None]]),
            "D": D, "kappa_xy": kappa_xy, "kappa_z": kappa_z, "d_phi": dphi, "phi": phi, "phidot": phidot}


# ----------------------------------------------------------------------------------------------------------
# Error dynamics (8), (11), (14) and the input transformation (10)
# ----------------------------------------------------------------------------------------------------------


def error_state(R, w, ref):
    """z_dB = R z_dI, omega_dB = R <z_dI> z_dot_dI, omega_tilde = omega - omega_dB and omega_dB_dot (errata)."""
    z, zd, zdd = ref["z"], ref["zd"], ref["zdd"]
    wd = R @ jnp.cross(z, zd)
    wd_dot = -jnp.cross(w, wd) + R @ jnp.cross(z, zdd)
    zdB = R @ z
    return zdB / jnp.linalg.norm(zdB), w - wd, wd, wd_dot


def input_transform(w, wd, wd_dot, tau_tilde, J, k):
    """(10): the torque that turns (9) into (11) for the model inertia J and any k."""
    return (k * jnp.cross(w, J @ w) - (k - 1.0) * (jnp.cross(wd, J @ (w - wd)) + jnp.cross(w, J @ wd))
            + J @ wd_dot + tau_tilde)


def control_law(R, w, Omega, ref, p, integral=True, k_fn: Callable | None = None):
    """Torque (10) with tau_tilde from (23); also returns the error state and the law's intermediates."""
    zdB, wt, wd, wd_dot = error_state(R, w, ref)
    out = tilde_torque(zdB, Omega, wt, p, integral)
    k = p.k if k_fn is None else k_fn(zdB, Omega, wt)
    out["tau"] = input_transform(w, wd, wd_dot, out["tau_tilde"], p.J_hat, k)
    out.update(zdB=zdB, wt=wt, Omega=jnp.asarray(Omega, dtype=float), k=k)
    return out


def error_dynamics(zdB, Omega, wt, tau_tilde, tau_hat_z, J, k):
    """The open-loop error dynamics (8), (11), (14): d/dt of (z_dB, Omega, omega_tilde)."""
    zdB_dot = -jnp.cross(wt, zdB)
    wt_dot = jnp.linalg.solve(J, (k - 1.0) * jnp.cross(wt, J @ wt) + tau_tilde + tau_hat_z * jnp.array([0.0, 0.0, 1.0]))
    return zdB_dot, wt[2], wt_dot


# ----------------------------------------------------------------------------------------------------------
# Linearizations (45), (48), (49)
# ----------------------------------------------------------------------------------------------------------


def _second_order(J, C, B):
    n = C.shape[0]
    Ji = np.linalg.inv(np.asarray(J))
    return np.block([[np.zeros((n, n)), np.eye(n)], [-Ji @ C, -Ji @ B]])


def _pnum(p: ThrustDirectionGains) -> ThrustDirectionGains:
    return ThrustDirectionGains(*(np.asarray(v, dtype=float) for v in p))


def linearization_desired(p, J, tau_hat_z=0.0, integral=True):
    """(45): A_d in the coordinates (z_dBy, -z_dBx, Omega, omega_tilde); without integral action A_d with its
    third row and column deleted (5 x 5)."""
    p = _pnum(p)
    dvarpi = float(varpi_prime(omega_d_of_disturbance(tau_hat_z, p), p))
    A = _second_order(J, np.diag([p.c_phi, p.c_phi, dvarpi]), np.diag([p.delta_phi, p.delta_phi, p.d_z]))
    return A if integral else np.delete(np.delete(A, 2, 0), 2, 1)


def linearization_A0(p, J):
    """(48): A_0 = A_d with its third column replaced by zeros (C_0 = diag(c_phi, c_phi, 0))."""
    p = _pnum(p)
    return _second_order(J, np.diag([p.c_phi, p.c_phi, 0.0]), np.diag([p.delta_phi, p.delta_phi, p.d_z]))


def linearization_undesired(p, J, tau_hat_z=0.0, integral=True):
    """(49): A_u in the coordinates (-z_dBy, z_dBx, Omega, omega_tilde); 5 x 5 without integral action."""
    p = _pnum(p)
    cu = -p.c_phi * np.sin(p.phi_l) / np.sin(p.phi_u)
    dvarpi = float(varpi_prime(omega_d_of_disturbance(tau_hat_z, p), p))
    A = _second_order(J, np.diag([cu, cu, dvarpi]), np.diag([p.delta_phi, p.delta_phi, p.d_z]))
    return A if integral else np.delete(np.delete(A, 2, 0), 2, 1)


# ----------------------------------------------------------------------------------------------------------
# Parameters and the engine controller
# ----------------------------------------------------------------------------------------------------------

ScalarLeaf = Float[Array, ""] | Float[np.ndarray, ""] | float
"""A scalar leaf of :class:`ThrustDirectionGains`: a jax scalar in the programs, a numpy scalar or a float on the
host (config validation, linearizations, a sweep cell's value)."""


class ThrustDirectionGains(NamedTuple):
    """The controller's parameters: model inertia, torque bounds (12) and gains; angles in rad. Leaves are
    scalars except ``J_hat``; numpy leaves for config validation, jax leaves for the programs."""

    J_hat: Float[Array, "3 3"] | Float[np.ndarray, "3 3"]
    """Model inertia used in (10), body frame B, kg m^2."""
    J1_hat: ScalarLeaf
    """Roll/pitch moment of the switching curve (37), kg m^2."""
    tau_xy: ScalarLeaf
    """Roll/pitch bound of (12), N m."""
    tau_z: ScalarLeaf
    """Yaw bound of (12), N m."""
    phi_l: ScalarLeaf
    """Lower region boundary of (1), rad."""
    phi_u: ScalarLeaf
    """Upper region boundary of (1), rad."""
    dphi: ScalarLeaf
    """Interpolation width Delta phi of (32), rad."""
    c_phi: ScalarLeaf
    """Spring gain of (17), N m/rad."""
    delta_phi: ScalarLeaf
    """Damping delta_phi = d_perp of (32), (33), N m s."""
    v_max: ScalarLeaf
    """Largest tilt rate of the switching curve (37), rad/s."""
    v_phi: ScalarLeaf
    """Ramp rate of the damping (36), rad/s."""
    r_phi: ScalarLeaf
    """Switching-curve ratio of (35), 1."""
    c_Omega: ScalarLeaf
    """Integral spring gain of (20), N m/rad."""
    Omega_bar: ScalarLeaf
    """Integral state bound of (20), rad."""
    d_z: ScalarLeaf
    """Yaw damping, N m s."""
    k: ScalarLeaf
    """Constant k of the input transformation (10), 1."""


def check_constraints(p: ThrustDirectionGains, b: float) -> list[tuple[str, str]]:
    """The paper's constraints on the gains; a list of (parameter, violated condition), empty if all hold."""
    p = _pnum(p)
    bad = []
    if not 0 < p.phi_l < p.phi_u < np.pi:
        bad.append(("phi_l_deg", "need 0 < phi_l < phi_u < 180 deg"))
    if not p.c_phi * np.sin(p.phi_l) < p.tau_xy:
        bad.append(("c_phi", "need c_phi < tau_xy / sin(phi_l) (17)"))
    if not 0 < p.dphi < 0.5 * (p.phi_u - p.phi_l):
        bad.append(("delta_phi_deg", "need 0 < Delta phi < (phi_u - phi_l) / 2 (32)"))
    if not 0 < p.r_phi < 1:
        bad.append(("r_phi", "need 0 < r_phi < 1 (35)"))
    for name in ("v_phi", "v_max", "delta_phi", "d_z", "c_phi", "tau_xy", "tau_z", "Omega_bar", "J1_hat"):
        if not getattr(p, name) > 0:
            bad.append((name, "must be positive"))
    if not 0 < b < p.tau_z:
        bad.append(("disturbance_bound_b", "need 0 < b < tau_z (13)"))
    if not b / p.Omega_bar < p.c_Omega < p.tau_z / p.Omega_bar:
        bad.append(("c_Omega", "need b / Omega_bar < c_Omega < tau_z / Omega_bar (20)"))
    return bad


@dataclass(frozen=True)
class ThrustDirectionController:
    """Sampled-data form for the engine: the law is evaluated at each control instant and held (ZOH).

    The integrator (14) is advanced by forward Euler over the elapsed control period with the previous sample
    of omega_tilde_z (causal). ``integral=False`` drops E_Omega and E_tau_hat (T_z = 0). ``k_fn(z_dB, Omega,
    omega_tilde)`` optionally replaces the constant k of (10).
    """

    integral: bool = True
    k_fn: Callable | None = None

    def init(self, params, y0, ref0):
        return {"Omega": jnp.zeros(()), "t": jnp.zeros(()), "wz": jnp.zeros(())}

    def step(self, params, state, y, ref, t):
        t = jnp.asarray(t, dtype=float)
        Omega = state["Omega"] + (t - state["t"]) * state["wz"]
        out = control_law(y["R"], y["w"], Omega, ref, params, self.integral, self.k_fn)
        new = {"Omega": Omega, "t": t, "wz": out["wt"][2]}
        command = {"tau": out["tau"], "tau_tilde": out["tau_tilde"], "zdB": out["zdB"], "wt": out["wt"],
                   "Omega": Omega, "bounds": jnp.stack([params.tau_xy, params.tau_z])}
        return new, command
