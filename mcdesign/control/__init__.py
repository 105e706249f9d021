"""Riccati / Lyapunov / LQR / Kalman primitives in pure JAX (jit, vmap, grad), python-control conventions; the
models' shared motor augmentation (:mod:`mcdesign.control.augment`), linearization about hover with its state layout
and LQR weights (:mod:`mcdesign.control.hover_linear`) and saturation loop (46)-(54) (:mod:`mcdesign.control.lqg`)."""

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
