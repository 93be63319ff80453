"""mmjax: JAX-vectorized Monte Carlo robustness analysis of SMC + NDO on mobile manipulators."""

import jax as _jax

from mmjax import runtime as _backend

_backend.configure()  # XLA CPU multi-output fusion, before the backend starts (see mmjax.backend)

# float64 must be available for the accuracy checks and the float64 mode; the
# dtype of each run is chosen explicitly (`System.dtype`), never implied.
_jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
