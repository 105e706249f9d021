"""Linear models about a relaxed hover: the N-rotor case of :mod:`mcdesign.control.hover_linear` (the
linearization (33) with the N thrusts as inputs, the yaw-reduced system (36) where the vehicle spins, the
motor-augmented pair ``(A_c, B_c)`` of (42)-(43) with one motor state per rotor, the LQR weights of Section 4).

Where the vehicle spins the yaw ``psi`` (the angle between the C frame and the L frame that turns with the spin)
affects no other state (36) and, with one rotor, is never controllable (Section 3.2.1); it is removed, as
Section 3 does. A hover that does not spin keeps it: there the L frame stands still and a multicopter controls
its yaw with differential reaction torques.

A failed rotor's thrust column of ``B`` is zero. Its motor state stays in ``(A_c, B_c)`` as a decoupled first-order
lag driven by its own command: it changes no other state, so the controllability of the pair and the gains of
the working rotors are those of the vehicle without it, and every design of one rotor count has the same shapes.
"""

from __future__ import annotations

from ..control import hover_linear
from ..control.augment import motor_augment
from ..control.hover_linear import REDUCED, YAW, LinearModel, StateLayout, lqr_weights
from .dynamics import DEFAULT_OPTIONS, ModelOptions, cl_dynamics_thrust_input
from .hover import Equilibrium
from .vehicle import MulticopterParams

__all__ = ["StateLayout", "LinearModel", "linearize", "motor_augment", "lqr_weights", "YAW", "REDUCED"]


def linearize(p: MulticopterParams, eq: Equilibrium, opts: ModelOptions = DEFAULT_OPTIONS, *,
              keep_yaw: bool = False) -> LinearModel:
    """Jacobians of (21), (23), (31), (2) at the equilibrium (27) with ``jax.jacfwd``, then (36) (unless
    ``keep_yaw``) and (43) (:func:`mcdesign.control.hover_linear.linearize`)."""
    f = lambda x, u: cl_dynamics_thrust_input(p, x, u, eq.R_CB, eq.omega, opts)  # noqa: E731
    return hover_linear.linearize(f, eq.x, eq.f, p.motor_time_constant, StateLayout(eq.f.shape[-1], keep_yaw))
