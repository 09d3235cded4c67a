"""hydroarc_jax: differentiable swing-arm hydraulics and adaptive robust control in JAX.

Float width: float64 throughout. Identification and the reference checks need it (pressures
of 1e6 Pa beside position errors of 1e-4 m); float32 is measured separately in the
benchmarks before any use. Importing the package does not import JAX (``hydroarc --help``
and the exports that need no JAX stay fast) but guarantees float64 whichever comes first:
if JAX is already imported, ``jax_enable_x64`` is switched on through ``jax.config``;
otherwise ``JAX_ENABLE_X64=1`` is set in the environment, which JAX reads when it is first
imported. The public names below are imported on first use (module ``__getattr__``).
"""

import os as _os
import sys as _sys

from .lazy import lazy_exports as _lazy_exports  # importlib only: no JAX

if "jax" in _sys.modules:
    _sys.modules["jax"].config.update("jax_enable_x64", True)
else:
    _os.environ["JAX_ENABLE_X64"] = "1"

__version__ = "0.1.0"

#: Public name -> the submodule that defines it.
_PUBLIC = {"ArcGains": "params", "PidGains": "params", "PlantParams": "params",
           "SensorParams": "params", "design_model": "params", "PlantConfig": "plant",
           "InputError": "errors", "load_params": "plant_files", "save_params": "plant_files",
           "load_gains": "gains_files", "save_gains": "gains_files"}
__all__ = ["ArcGains", "PidGains", "PlantParams", "SensorParams", "PlantConfig", "design_model",
           "InputError", "load_params", "save_params", "load_gains", "save_gains"]

__getattr__, __dir__ = _lazy_exports(__name__, _PUBLIC, submodules=True)

