"""mcdesign: Monte Carlo robustness design of highly underactuated flying vehicles, in JAX.

Importing the package turns on JAX's float64 mode (the reference precision of every computation here);
set the environment variable ``MCDESIGN_X64=0`` before import to keep JAX's float32 default. Float32 fast
paths are selected explicitly (``dtype=`` arguments / ``precision: float32`` in configs).
"""

import os as _os

import jax as _jax

if _os.environ.get("MCDESIGN_X64", "1") != "0":
    _jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
