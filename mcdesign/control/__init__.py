"""Riccati / Lyapunov / LQR / Kalman primitives in pure JAX (jit, vmap, grad), python-control conventions."""

from mcdesign.control.discretize import discretize_zoh
from mcdesign.control.kalman import dlqe, kalman_filter_gain
from mcdesign.control.lqr import dlqr, lqr
from mcdesign.control.riccati import SolveInfo, care, dare, default_iterations, dlyap, lyap

__all__ = [
    "SolveInfo",
    "care",
    "dare",
    "default_iterations",
    "discretize_zoh",
    "dlqe",
    "dlqr",
    "dlyap",
    "kalman_filter_gain",
    "lqr",
    "lyap",
]
