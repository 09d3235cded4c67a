"""Sweeps over several processes or hosts with ``jax.distributed``.

``hydroarc sweep --distributed`` runs the same command in every process (one per host, or
several on one machine). Each process joins the coordinator, evaluates its contiguous share of
the grid points on its own local devices (the sweep's usual chunked, sharded evaluation), and
the shares are gathered with ``jax.experimental.multihost_utils.process_allgather`` so that
every process holds the whole grid's metrics; process 0 writes the files. The grid points are
independent, so apart from the final gather there is no communication, and the gathered result
equals the single-process sweep (same points, same programs, same chunk width per device).

Where the coordinator and the process layout come from, first match wins:

1. the flags ``--coordinator HOST:PORT --num-processes N --process-id I``;
2. the environment variables ``JAX_COORDINATOR_ADDRESS``, ``JAX_NUM_PROCESSES`` and
   ``JAX_PROCESS_ID``;
3. JAX's own cluster detection (SLURM, Open MPI, Kubernetes, ... : see
   ``jax.distributed.initialize``) when none of the above is given.

Example, two processes on one machine (each in its own shell)::

    hydroarc sweep --grid kp=5:40:8 --out s --distributed \\
        --coordinator 127.0.0.1:12355 --num-processes 2 --process-id 0
    hydroarc sweep --grid kp=5:40:8 --out s --distributed \\
        --coordinator 127.0.0.1:12355 --num-processes 2 --process-id 1
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import jax
import numpy as np

from hydroarc_jax.errors import InputError
from hydroarc_jax.rollout import Metrics

from .sweep import evaluate_points, n_points, split_points

ENV_COORDINATOR = "JAX_COORDINATOR_ADDRESS"
ENV_NUM_PROCESSES = "JAX_NUM_PROCESSES"
ENV_PROCESS_ID = "JAX_PROCESS_ID"


@dataclass(frozen=True)
class DistributedConfig:
    """How to join the run; ``None`` fields are left to JAX's cluster detection."""

    coordinator: str | None = None
    num_processes: int | None = None
    process_id: int | None = None
    timeout_s: int = 300


def _env_int(environ, name: str) -> int | None:
    text = environ.get(name)
    if text is None or text.strip() == "":
        return None
    try:
        return int(text)
    except ValueError:
        raise InputError(f"must be an integer, got {text!r}", field=name) from None


def config_from_args(args, environ=None) -> DistributedConfig:
    """Flags over environment variables; checks the layout (``InputError`` if bad)."""
    environ = os.environ if environ is None else environ
    coordinator = args.coordinator or environ.get(ENV_COORDINATOR) or None
    n = args.num_processes if args.num_processes is not None else _env_int(environ,
                                                                           ENV_NUM_PROCESSES)
    i = args.process_id if args.process_id is not None else _env_int(environ, ENV_PROCESS_ID)
    given = [v is not None for v in (coordinator, n, i)]
    if any(given) and not all(given):
        raise InputError(
            "give all of coordinator address, process count and process id (flags or "
            f"{ENV_COORDINATOR}/{ENV_NUM_PROCESSES}/{ENV_PROCESS_ID}), or none of them for "
            "JAX's cluster detection", field="--distributed")
    if coordinator is not None:
        host, sep, port = coordinator.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise InputError(f"expected HOST:PORT, got {coordinator!r}", field="--coordinator")
    if n is not None and n < 1:
        raise InputError(f"must be >= 1, got {n}", field="--num-processes")
    if i is not None and not 0 <= i < n:
        raise InputError(f"must be in 0 .. {n - 1}, got {i}", field="--process-id")
    timeout = int(getattr(args, "distributed_timeout", 300))
    if timeout < 1:
        raise InputError(f"must be >= 1 s, got {timeout}", field="--distributed-timeout")
    return DistributedConfig(coordinator, n, i, timeout)


def initialize(cfg: DistributedConfig) -> None:
    """Join the run (``jax.distributed.initialize``); must come before any JAX computation.
    A second call in the same process is a no-op."""
    from jax._src import distributed as _dist

    if _dist.global_state.client is not None:  # already joined
        return
    jax.distributed.initialize(coordinator_address=cfg.coordinator,
                               num_processes=cfg.num_processes, process_id=cfg.process_id,
                               initialization_timeout=cfg.timeout_s)


def is_main_process() -> bool:
    """Whether this process writes the outputs (process 0)."""
    return jax.process_index() == 0


def gather_raw(raw_local: dict, n_local: int, sizes) -> dict:
    """All processes' ``{experiment: Metrics}`` (leading axis: their points) concatenated in
    process order. ``raw_local`` may carry padding rows beyond ``n_local``; ``sizes`` is every
    process's point count."""
    from jax.experimental import multihost_utils

    width = int(max(sizes))
    out = {}
    for exp, m in raw_local.items():
        fields = []
        for full in m:
            full = np.asarray(full)
            a = full[:n_local]
            if n_local < width:  # every process must send the same shape; padding is dropped
                a = np.concatenate([a, np.repeat(full[:1], width - n_local, axis=0)], axis=0)
            g = np.asarray(multihost_utils.process_allgather(a))  # (P, width, ...)
            fields.append(np.concatenate([g[p, :s] for p, s in enumerate(sizes)], axis=0))
        out[exp] = Metrics(*fields)
    return out


def evaluate_points_distributed(controller: str, points: dict, **kw) -> dict:
    """:func:`tuning.sweep.evaluate_points` with the points split across the processes of the
    run and the metrics gathered back: the same return value, on every process."""
    P, me = jax.process_count(), jax.process_index()
    sizes = [split_points(points, P, p)[1] for p in range(P)]
    sizes = [sl.stop - sl.start for sl in sizes]
    local, sl = split_points(points, P, me)
    n_local = sl.stop - sl.start
    if n_local == 0:
        # A process whose share is empty (fewer points than processes) evaluates the first
        # point anyway, so that every process runs the same collectives; its rows are dropped.
        local = {k: np.asarray(v)[:1] for k, v in points.items()}
    raw_local = evaluate_points(controller, local, **kw)
    return gather_raw(raw_local, n_local, sizes)
