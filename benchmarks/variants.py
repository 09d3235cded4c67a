"""Earlier implementations of the rollout's reverse mode, for the benchmark's comparisons.

Not part of the package: each context manager swaps one internal function of
:mod:`hydroarc_jax.rollout` for the code it replaced, for the functions traced inside it
(the switch is read when JAX traces, so jit inside the ``with`` block):

- ``"stored"``: the package as it is (``rollout(checkpoint=True)``: the sub-step states kept,
  the hand-written adjoint of the plant's right-hand side);
- ``"stored_autodiff"``: the sub-step states kept, but each sub-step's state and command
  cotangents from ``jax.vjp`` of the sub-step (the code before the hand-written adjoint);
- ``"recompute"``: a plain ``jax.checkpoint`` of the scan body (``plant.step`` in place of
  the rollout's sub-step custom vjp, nothing saved: the backward pass integrates each
  period again).
"""

from __future__ import annotations

from contextlib import contextmanager

import jax

from hydroarc_jax import plant, plant_adjoint
from hydroarc_jax import rollout as ro

VARIANTS = ("stored", "stored_autodiff", "recompute")


def _autodiff_substep_vjp(c, u, dt, p, config, ct):
    """``plant_adjoint.substep_vjp``'s result from ``jax.vjp`` of the sub-step."""
    return jax.vjp(lambda cc, uu: plant._rk4_components(cc, uu, dt, p, config), c, u)[1](ct)


def _plain_plant_step(s, u_V, Ts, truth, config):
    """``plant.step`` itself: nothing named, so the body's checkpoint policy saves nothing."""
    return plant.step(s, u_V, Ts, truth, config)


@contextmanager
def gradient_variant(name: str):
    """Trace ``rollout(checkpoint=True)`` as the variant ``name`` (see the module doc)."""
    if name not in VARIANTS:
        raise ValueError(f"unknown variant {name!r}; one of {VARIANTS}")
    saved = ro._plant_step, plant_adjoint.substep_vjp
    try:
        if name == "stored_autodiff":
            plant_adjoint.substep_vjp = _autodiff_substep_vjp
        elif name == "recompute":
            ro._plant_step = _plain_plant_step
        yield
    finally:
        ro._plant_step, plant_adjoint.substep_vjp = saved
