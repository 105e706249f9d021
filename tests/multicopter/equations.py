"""A plain-numpy statement of the relaxed-hover equilibrium, independent of the package's JAX code: Newton-Euler
(1)-(2) summed over the rotors, with the IJRR relaxed-hover conditions, evaluated at a reported hover.

Written from the physics, not from :mod:`mcdesign.multicopter`: a working rotor ``i`` with thrust ``f_i`` spins
at ``w_i = sqrt(f_i / kappa_f)`` relative to the air, its propeller has the angular momentum
``-sigma_i I_P w_i n_i`` (``sigma = +1`` left-handed, eq. (3)), its reaction torque is ``sigma_i kappa f_i n_i``;
a stopped (failed) propeller turns with the body (momentum ``I_P n_i (n_i . omega)``).
"""

from __future__ import annotations

import numpy as np


def equilibrium_residuals(v: dict, omega_B, f, s_C=None, v_C=None, R_CB=None) -> dict:
    """Dimensionless residuals of a relaxed hover of the vehicle ``v`` (numpy numbers, per-rotor rows) with body
    rate ``omega_B`` [rad/s] and thrusts ``f`` [N]:

    * ``force``: the thrust along the vertical ``n_a`` minus the weight, over ``m g``, with ``n_a`` the spin axis
      (turned up) of a spinning hover and the thrust direction of one that does not spin;
    * ``horizontal`` (non-spinning hover only): the horizontal thrust over ``m g``;
    * ``torque``: ``d/dt h`` in B, i.e. ``omega x h - torques``, over ``m g (max |r| + max kappa)``;
    * with the C-frame equilibrium (``s_C``, ``v_C``, ``R_CB``): ``translation``, the residuals of (21) and (23)
      (over ``g``, with ``g^C = (0, 0, -g)`` since C's z axis is the vertical).
    """
    w = np.asarray(omega_B, float)
    f = np.asarray(f, float)
    act = np.asarray(v["active"], float)
    n, r, sig = np.asarray(v["n_P_B"]), np.asarray(v["r_P_B"]), np.asarray(v["handedness"])
    m, g = float(v["mass"]), float(v["gravity"])
    F = (act * f) @ n
    if np.linalg.norm(w) > 0:
        n_a = w / np.linalg.norm(w)
        n_a = n_a if F @ n_a > 0 else -n_a
        horizontal = 0.0
    else:
        n_a = F / np.linalg.norm(F)
        horizontal = np.linalg.norm(F - (F @ n_a) * n_a) / (m * g)
    h = np.asarray(v["inertia_B"]) @ w
    torque = -np.linalg.norm(w) * np.asarray(v["drag_B"]) * w
    for i in range(len(f)):
        if act[i] > 0:
            h = h - sig[i] * v["propeller_inertia"][i] * np.sqrt(f[i] / v["thrust_coefficient"][i]) * n[i]
            torque = torque + np.cross(r[i], n[i]) * f[i] + sig[i] * v["torque_to_thrust"][i] * f[i] * n[i]
        else:
            h = h + v["propeller_inertia"][i] * n[i] * (n[i] @ w)
    scale_t = m * g * (np.max(np.linalg.norm(r, axis=1)) + np.max(v["torque_to_thrust"]))
    out = {"force": abs(F @ n_a - m * g) / (m * g), "horizontal": horizontal,
           "torque": np.max(np.abs(np.cross(w, h) - torque)) / scale_t, "n_a": n_a}
    if s_C is not None:
        R = np.asarray(R_CB)
        wC, FC = R @ w, R @ F
        s, vel = np.asarray(s_C), np.asarray(v_C)
        s_dot = vel - np.cross(wC, s)
        v_dot = FC / m + np.array([0.0, 0.0, -g]) - np.cross(wC, vel)
        out["translation"] = max(np.max(np.abs(s_dot)) * max(np.linalg.norm(wC), 1.0), np.max(np.abs(v_dot))) / g
        out["c_z_is_vertical"] = float(np.linalg.norm(R[2] - n_a))
    return out
