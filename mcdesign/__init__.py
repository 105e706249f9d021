"""mcdesign: Monte Carlo robustness design of highly underactuated flying vehicles, in JAX.

Importing the package turns on JAX's float64 mode (the reference precision of every computation here);
set the environment variable ``MCDESIGN_X64=0`` before import to keep JAX's float32 default. Float32 fast
paths are selected explicitly (``dtype=`` arguments / ``precision: float32`` in configs).
"""

import os as _os

# XLA's CPU runtime can deadlock when several batched LAPACK kernels (LU, triangular solves, SVD) share a small
# thread pool (seen on 2-core machines: every thread waits on work queued behind itself). The concurrency-
# optimized scheduler is what interleaves them; turning it off removes the hang. The flag only concerns the CPU
# backend and is read when a backend starts, so it must be set before the first computation.
_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
if _os.environ.get("MCDESIGN_XLA_CPU_WORKAROUND", "1") != "0" and _FLAG not in _os.environ.get("XLA_FLAGS", ""):
    _os.environ["XLA_FLAGS"] = (_os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()

import jax as _jax  # noqa: E402

if _os.environ.get("MCDESIGN_X64", "1") != "0":
    _jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
