"""jaxcal: differentiable calibration of robots and their sensors, in JAX.

Importing jaxcal enables float64 in JAX (``jax_enable_x64``): calibration needs it. Everything
public is re-exported here; the implementation lives in private modules.
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

from . import lie, solve  # noqa: E402
# SOLVE_PLACEHOLDER

__version__ = "0.1.0"

__all__ = ["lie", "solve", "Pose", "Solution", "least_squares"]
