"""hydroarc_jax: differentiable swing-arm hydraulics and adaptive robust control in JAX.

Float width: float64 throughout (``jax_enable_x64`` is switched on when the package is
imported). Identification and the reference checks need it (pressures of 1e6 Pa beside
position errors of 1e-4 m); float32 is measured separately in the benchmarks before any use.
"""

import jax

jax.config.update("jax_enable_x64", True)

from .params import ArcGains, PidGains, PlantParams, SensorParams, design_model  # noqa: E402
from .plant import PlantConfig  # noqa: E402

__version__ = "0.1.0"
__all__ = ["ArcGains", "PidGains", "PlantParams", "SensorParams", "PlantConfig", "design_model"]
