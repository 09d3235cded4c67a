"""Shard a vmapped batch over devices: one mesh axis, padding to a multiple of the devices.

The sweep's work is embarrassingly parallel: every row of a batch (one grid point) is an
independent closed-loop simulation. So the batch axis is split over a one-dimensional
:class:`jax.sharding.Mesh` with ``shard_map``: each device runs ``vmap(fn)`` over its own
rows, there is no communication, and the result comes back sharded along the same axis.

``shard_map`` (rather than a ``jit`` with sharded inputs and XLA's sharding propagation) is
used because it states the decomposition instead of hoping for it: the per-device program is
exactly ``vmap(fn)`` over ``rows / n_devices`` rows, whatever the partitioner would decide
about a ``lax.scan`` inside. With one device it is a plain ``jit(vmap(fn))``.

Padding repeats the last row (not zeros): a padded row is a valid input (for example a
positive gain), so it cannot produce a NaN or a slow, diverging rollout; its output is dropped.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P  # noqa: F401

# One mesh convention for the whole package: the core's (a one-axis "batch" mesh over the
# local devices, which is also each process's share in a jax.distributed run).
from hydroarc_jax.parallel import BATCH_AXIS, batch_mesh  # noqa: E402


def padded_size(n: int, multiple: int) -> int:
    """The smallest multiple of ``multiple`` that is >= n (and >= multiple)."""
    return max(multiple, -(-n // multiple) * multiple)


def pad_batch(tree, size: int):
    """Pad every leaf's leading axis to ``size`` rows by repeating its last row."""

    def pad(a):
        a = jnp.asarray(a)
        n = a.shape[0]
        if n == size:
            return a
        if n == 0 or n > size:
            raise ValueError(f"cannot pad a batch of {n} rows to {size}")
        return jnp.concatenate([a, jnp.repeat(a[-1:], size - n, axis=0)], axis=0)

    return jax.tree_util.tree_map(pad, tree)


def unpad_batch(tree, n: int):
    """The first ``n`` rows of every leaf."""
    return jax.tree_util.tree_map(lambda a: a[:n], tree)


def batch_size(tree) -> int:
    sizes = {np.shape(a)[0] for a in jax.tree_util.tree_leaves(tree)}
    if len(sizes) != 1:
        raise ValueError(f"batched leaves disagree on the leading axis: {sorted(sizes)}")
    return sizes.pop()


def sharded_vmap(fn: Callable, mesh: Mesh | None = None) -> Callable:
    """``fn(row, shared) -> out`` vmapped over ``row`` and split over the mesh's devices.

    Returns ``run(batch, shared) -> outputs``: ``batch`` is a pytree whose leaves share a
    leading axis of any length; ``shared`` is a pytree given whole to every row (replicated
    on every device: the reference trajectory, the noise of the common random numbers).
    The batch is padded to a multiple of the device count, placed with a
    ``NamedSharding`` along ``"batch"``, evaluated, and the padding dropped. Keep the
    returned function and call it with batches of one fixed size (the sweep pads every
    chunk to its chunk size) so it compiles once.
    """
    mesh = batch_mesh() if mesh is None else mesh
    n_dev = mesh.devices.size
    row_sharding = NamedSharding(mesh, P(BATCH_AXIS))
    replicated = NamedSharding(mesh, P())
    per_device = jax.vmap(fn, in_axes=(0, None))
    if n_dev == 1:
        compiled = jax.jit(per_device)
    else:
        # check_vma=False: the rows are independent and the output is sharded like the
        # input, so there is no collective to check; with the check on, a scan whose carry
        # starts from a replicated value (the reference filter's) fails to type-check.
        compiled = jax.jit(jax.shard_map(
            per_device, mesh=mesh, in_specs=(P(BATCH_AXIS), P()), out_specs=P(BATCH_AXIS),
            check_vma=False,
        ))

    def run(batch, shared=None):
        n = batch_size(batch)
        padded = pad_batch(batch, padded_size(n, n_dev))
        padded = jax.device_put(padded, row_sharding)
        shared = jax.device_put(shared, replicated)
        return unpad_batch(compiled(padded, shared), n)

    run.mesh = mesh
    return run
