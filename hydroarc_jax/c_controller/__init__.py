"""A deployable C99 controller and an IEC 61131-3 Structured Text function block (ARC1,
ARC2, PID+FF, ARC1-V, ARC2-V) generated from the JAX controller.

::

    from hydroarc_jax.c_controller import render_c_controller, write_c_controller
    files = render_c_controller("arc1", gains, params, Ts=1e-3)   # {name: text}
    write_c_controller("out/ctrl", "arc1", gains, params)         # writes the five files

The law is generated from the jaxpr of the JAX controller (its ``jax.jvp`` derivatives
already expanded into primitives by JAX), so the C and the JAX closed loop compute the same
thing; see :mod:`hydroarc_jax.c_controller.generate`.
"""

from .generate import (CONTROLLERS, FILES, MARKER, ST_FILES, STATUS_BITS, render_c_controller,
                       render_st_controller, write_c_controller, write_st_controller)
from .jaxpr_to_c import UnsupportedPrimitive

__all__ = ["render_c_controller", "write_c_controller", "render_st_controller",
           "write_st_controller", "FILES", "ST_FILES", "STATUS_BITS", "MARKER", "CONTROLLERS",
           "UnsupportedPrimitive"]
