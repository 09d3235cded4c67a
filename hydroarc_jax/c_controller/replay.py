"""The closed loop the generated C controller is checked against, recorded for a replay.

:func:`record_closed_loop` runs the rollout's closed loop (the same calls in the same order
as :func:`hydroarc_jax.rollout.rollout`: sensors, estimator, reference filter, controller
step, plant) and records at every sample what a replay of the C ``hydroarc_step`` needs:
the raw readings the estimator consumed, the command, the true position, x1d and the
complete controller state before the sample in the C struct's order (estimator, reference
filter, then the controller state's leaves in ``jax.tree_util`` order). The C tests and
``benchmarks/c_controller.py`` replay these records.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .. import plant, sensors
from ..plant import X
from ..reference import filter_sequence


def record_closed_loop(ctrl, truth, s0, x_ref, noise, sensor_params, config, Ts):
    """``(raw (T, 4), u (T,), x (T,), x1d (T,), state (T, S))`` of one closed-loop run of
    ``ctrl`` on the truth plant ``truth`` (structure ``config``) from state ``s0`` along
    ``x_ref`` with the noise inputs ``noise`` (T, 4). A non-finite command is recorded as 0,
    as the rollout applies it. Traceable (vmap it over cases, jit it)."""
    sp = sensor_params
    sens0 = sensors.init(s0, noise[0], sp)
    y0, _ = sensors.measure(sens0, s0, noise[0], sp, Ts)
    c0 = ctrl.init(y0)
    refs = filter_sequence(ctrl.reference_init(c0, y0), x_ref, ctrl.gains.wf, Ts)

    def body(carry, inp):
        s, sens, c = carry
        ref, nz = inp
        raw = jnp.stack(sensors._raw(s, nz, sp))
        cstate = jnp.concatenate([sens.est, ref[:3]]
                                 + [jnp.ravel(leaf) for leaf in jax.tree_util.tree_leaves(c)])
        y, sens = sensors.measure(sens, s, nz, sp, Ts)
        u, c, _ = ctrl.step(c, y, ref)
        u = jnp.where(jnp.isfinite(u), u, 0.0)
        return (plant.step(s, u, Ts, truth, config), sens, c), (raw, u, s[X], ref[0], cstate)

    return jax.lax.scan(body, (s0, sens0, c0), (refs, noise))[1]
