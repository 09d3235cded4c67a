"""Gains files as the validation gate writes them, for tests of what reads them (export):
``validated: true`` with the seal of what was judged (:mod:`hydroarc_jax.seal`, the function
the gate itself calls)."""

from __future__ import annotations

from hydroarc_jax import gains_files, plant_files
from hydroarc_jax.seal import make_seal


def save_sealed(path, controller, gains, params=None, *, params_file=None, Ts=1e-3,
                validation=None, reference=None, **extra):
    """Write ``gains`` to ``path`` as validated, sealed for the plant ``params`` (default: the
    one in ``params_file``, else the bundled plant) at ``Ts``; ``validation``: more of the
    report's fields; ``extra``: more top-level fields (provenance ...)."""
    if params is None:
        params = plant_files.load_params(params_file)
    val = dict(validation or {})
    acc = (val.get("acceptance") or {}).get("spec") if isinstance(val.get("acceptance"),
                                                                  dict) else None
    val["seal"] = make_seal(controller, gains, params, plant_files.plant_structure_of(
        params_file), acc, reference if reference is not None else gains, Ts, True)
    gains_files.save_gains(path, controller, gains, validated=True, validation=val, **extra)
    return path
