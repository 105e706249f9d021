"""The Monospinner's nominal discrete LQG controller behind the engine seam (Section 5.2.1-5.2.2): steady-state
Kalman filter (49) and discrete LQR (50), as struct-of-arrays step functions shared by the engine
(:class:`LQGController`, one vmapped lane) and the fused kernel (:mod:`mcdesign.monospinner.fused`, a block of
lanes).

* measurement deviation ``z`` (9): the measured CoM position in the nominal C frame relative to the reference
  (``s^C - R^CE s_ref^E - s_bar^C``), the remaining measured deviations of (58) and the sensor noise;
* estimator (49): ``x_hat' = (I - K_f C)(A_d x_hat + B_d u_prev) + K_f z`` with ``u_prev`` the command the
  controller sent (after clipping): the physically realizable variant (the estimator cannot know the actuator
  noise; eq. (52) as printed feeds it the true input, the difference in std(u) is ~1e-5 N). The products
  ``A_filter = (I - K_f C) A_d`` and ``B_filter = (I - K_f C) B_d`` are formed once per design
  (:func:`nominal_closed_loop`);
* control (50): ``u = -K_d x_hat``; the command is ``f_bar + u`` and ``u_prev = clip(f_bar + u, 0, max_thrust) -
  f_bar``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..rotations import inv3
from .dynamics import unstack
from .plant import Measurement, PlantParams
from .saturation import MEASURED, ControlParams, DiscreteController, NoiseParams, discrete_controller

__all__ = ["ControllerParams", "controller_params_like", "Products", "multiply_add", "dense", "deviation", "filter_update", "lqr",
           "lqg_init", "lqg_step", "LQGController", "nominal_closed_loop"]


class ControllerParams(NamedTuple):
    """The nominal discrete LQG controller (49)-(50) of one design, in the form its step reads."""

    A_filter: Float[Array, "12 12"]  # (I - K_f C_d) A_d
    B_filter: Float[Array, "12"]  # (I - K_f C_d) B_d
    K_f: Float[Array, "12 9"]  # steady-state Kalman gain of (49)
    K_d: Float[Array, "12"]  # discrete LQR gain of (50), u = -K_d x_hat
    f_bar: Float[Array, ""]  # hover thrust [N]
    max_thrust: Float[Array, ""]  # N
    s_bar_C: Float[Array, "3"]  # nominal CoM position in C [m]


def controller_params_like(dtype) -> ControllerParams:
    """The shapes of one design's :class:`ControllerParams` (``jax.ShapeDtypeStruct`` leaves), for tracing."""
    def s(*shape: int) -> Any:  # a spec standing in for an array leaf
        return jax.ShapeDtypeStruct(shape, dtype)

    return ControllerParams(s(12, 12), s(12), s(12, 9), s(12), s(), s(), s(3))


#: ``products(pairs, offset) -> list``: ``offset_i + sum_(A, v) in pairs sum_j A_ij v_j`` for every row ``i``;
#: how a driver evaluates the matrix-vector products of (49) on its memory layout.
Products = Callable[[list, list], list]


def multiply_add(pairs, offset) -> list:
    """:data:`Products` as scalar multiply-adds (matrices as lists of rows): ``offset_i`` first, then the
    products in order (the Pallas kernel)."""
    out = []
    for i, acc in enumerate(offset):
        for A, v in pairs:
            for j in range(len(v)):
                acc = acc + A[i][j] * v[j]
        out.append(acc)
    return out


def dense(pairs, offset) -> list:
    """:data:`Products` as dense matrix-vector products (matrices as arrays; one lane of the engine)."""
    acc = jnp.stack(offset)
    for A, v in pairs:
        acc = acc + jnp.asarray(A) @ jnp.stack(v)
    return unstack(acc)


def deviation(p: ControllerParams, y: Measurement, ref: list | None) -> list:
    """The measurement deviation ``z`` (9) of (47)-(48): ``s^C - R^CE s_ref^E - s_bar^C``, the other measured
    deviations, plus the sensor noise; ``ref``: the reference ``s_ref^E`` (3) or None when it is zero."""
    s = y.s_C
    if ref is not None:
        R = y.R_CE
        s = [s[i] - (R[i][0] * ref[0] + R[i][1] * ref[1] + R[i][2] * ref[2]) for i in range(3)]
    z = [s[i] - p.s_bar_C[i] for i in range(3)] + list(y.rest)
    if y.noise is not None:
        z = [z[i] + y.noise[i] for i in range(9)]
    return z


def filter_update(p: ControllerParams, x_hat: list, z: list, u_prev, products: Products = multiply_add) -> list:
    """The Kalman filter (49): ``x_hat' = A_filter x_hat + B_filter u_prev + K_f z`` (12)."""
    return products([(p.A_filter, x_hat), (p.K_f, z)], [p.B_filter[i] * u_prev for i in range(12)])


def lqr(p: ControllerParams, x_hat: list, products: Products = multiply_add):
    """(50): ``u = -K_d x_hat`` [N]."""
    return -products([([p.K_d], x_hat)], [jnp.zeros_like(x_hat[0])])[0]


def lqg_init(z: list) -> tuple[list, object]:
    """The controller state at the first control instant: the estimate from the first measurement (the measured
    states of (58), zero velocity) and ``u_prev = 0``."""
    zero = jnp.zeros_like(z[0])
    x_hat = [zero for _ in range(12)]
    for i, m in enumerate(MEASURED):
        x_hat[m] = z[i] + zero
    return x_hat, zero


def lqg_step(p: ControllerParams, x_hat: list, u_prev, z: list, products: Products = multiply_add,
             gain_products: Products = multiply_add):
    """One control step of (49)-(50): ``(x_hat', u_prev', command)`` with ``command = f_bar + u`` (N, before the
    actuator's clipping) and ``u_prev'`` the clipped command's deviation; ``products``, ``gain_products``: how
    the filter's and the gain's matrix-vector products are evaluated."""
    x_hat = filter_update(p, x_hat, z, u_prev, products)
    command = p.f_bar + lqr(p, x_hat, gain_products)
    return x_hat, jnp.clip(command, 0.0, p.max_thrust) - p.f_bar, command


@dataclasses.dataclass(frozen=True)
class LQGController:
    """Steady-state Kalman filter (49) + discrete LQR (50) (:func:`lqg_step`). State ``(x_hat (12), u_prev ())``."""

    def init(self, p: ControllerParams, y0: Measurement, ref0):
        x_hat, u_prev = lqg_init(deviation(_lane(p), y0, unstack(jnp.asarray(ref0, y0.s_C[0].dtype))))
        return jnp.stack(x_hat), u_prev

    def step(self, p: ControllerParams, state, y: Measurement, ref, t):
        x_hat, u_prev = state
        lane = _lane(p)
        ref = unstack(jnp.asarray(ref, y.s_C[0].dtype))
        x_hat, u_prev, command = lqg_step(lane, unstack(x_hat), u_prev, deviation(lane, y, ref), dense, dense)
        return (jnp.stack(x_hat), u_prev), command


def _lane(p: ControllerParams) -> ControllerParams:
    """``p`` as :func:`lqg_step` reads it on one lane with :func:`dense`: the filter's input vector and the
    nominal position as lists, the matrices and the gain as arrays."""
    return p._replace(B_filter=unstack(p.B_filter), s_bar_C=unstack(p.s_bar_C))


def nominal_closed_loop(d, noise: NoiseParams, control: ControlParams):
    """Plant and controller parameters of a :class:`mcdesign.monospinner.analysis.NominalDesign` (jittable):
    the discrete controller (46), (49), (50) at ``control.period_s`` for the noise levels ``noise``, which the
    plant's measurement and actuator also read."""
    dtype = d.lin.A_c.dtype
    meas_std, act_std = jnp.asarray(noise.measurement, dtype), jnp.asarray(noise.actuator, dtype)
    dc: DiscreteController = discrete_controller(d.lin.A_c, d.lin.B_c, control.period_s, control.lqr_costs,
                                                 meas_std, act_std, noise.extra_rate_process_noise)
    eq = d.eq
    x_bar = jnp.concatenate([eq.x[0:8], eq.x[9:12], jnp.atleast_1d(eq.f)])
    pp = PlantParams(d.params, eq.R_CB, x_bar, meas_std, act_std, inv3(d.params.inertia_B))
    IKC = jnp.eye(12, dtype=dc.C_d.dtype) - dc.K_f @ dc.C_d
    cp = ControllerParams(IKC @ dc.A_d, IKC @ dc.B_d, dc.K_f, dc.K_d, eq.f, d.params.max_thrust, eq.s_C)
    return pp, cp, dc.ok
