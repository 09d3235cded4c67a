"""Plant parameter files (``params.json``): validation on load, the ``model`` block, saving,
and the one place that turns "a path, None (bundled) or PlantParams" into parameters.

A parameter file is JSON with SI values and named fields::

    {"format": "hydroarc.plant_params", "version": 1,
     "params": {"A1": 2.027e-3, ..., "payload_kg": 0.0},
     "std_errors": {"kq1": 1e-10, ...},          # optional (written by identification)
     "provenance": {...}}                        # optional

Every value is checked on load: a missing, unknown, negative (where the physics forbids it) or
non-finite field raises :class:`~hydroarc_jax.errors.InputError` naming the file and the field.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from . import input_limits as limits
from .errors import InputError, check_in_range, finite_number, shown
from .jsonfiles import data_path, dumps, read_json, sha256_bytes, write_atomic
from .params import NONNEGATIVE_FIELDS, POSITIVE_FIELDS, PlantParams

PARAMS_FORMAT = "hydroarc.plant_params"
DEFAULT_PARAMS_FILE = "plant_params.json"


def _linkage_cosine(a: float, b: float, L: float) -> float:
    return (a * a + b * b - L * L) / (2.0 * a * b)


def params_from_dict(values: dict, path="<dict>") -> PlantParams:
    """Validate a {field: value} mapping into PlantParams (every field required)."""
    known = PlantParams._fields
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise InputError(f"unknown field(s) {unknown}; valid fields: {', '.join(known)}", path, unknown[0])
    out = {}
    for name in known:
        if name not in values:
            raise InputError("missing (every plant parameter must be given)", path, name)
        v = finite_number(values[name], path, name)
        if name in POSITIVE_FIELDS and not v > 0:
            raise InputError(f"must be > 0, got {v!r}", path, name)
        if name in NONNEGATIVE_FIELDS and v < 0:
            raise InputError(f"must be >= 0, got {v!r}", path, name)
        if name in limits.PLANT_RANGES:
            check_in_range(v, path, name, *limits.PLANT_RANGES[name])
        out[name] = v
    if out["Ps"] <= out["Pr"]:
        raise InputError("supply pressure Ps must exceed return pressure Pr", path, "Ps")
    if abs(out["valve_offset"]) > out["u_max"]:
        raise InputError(f"the null offset {out['valve_offset']!r} V exceeds the valve limit "
                         f"u_max = {out['u_max']!r} V", path, "valve_offset")
    # The linkage triangle (a, b, L0 + x) must close, without folding flat, over the stroke.
    a, b, L0, stroke = out["a"], out["b"], out["L0"], out["stroke"]
    c_max = limits.MAX_ABS_LINKAGE_COSINE
    for name, L in (("L0", L0), ("stroke", L0 + stroke)):
        if not abs(_linkage_cosine(a, b, L)) <= c_max:
            what = "L0" if name == "L0" else "L0 + stroke"
            raise InputError(f"impossible geometry: the cylinder length {what} = {L:g} m cannot "
                             f"join the pivots a = {a:g} m and b = {b:g} m (it must stay inside "
                             f"|a - b| .. a + b = {abs(a - b):g} .. {a + b:g} m with a margin: "
                             f"|cos| <= {c_max:g} at both ends of the stroke)", path, name)
    return PlantParams(**out)


def load_params(path=None) -> PlantParams:
    """Load a plant parameter file; ``None`` loads the bundled defaults (the paper's plant)."""
    path = Path(path) if path is not None else data_path(DEFAULT_PARAMS_FILE)
    doc = read_json(path)
    if "params" not in doc or not isinstance(doc["params"], dict):
        raise InputError("missing the 'params' object", path, "params")
    return params_from_dict(doc["params"], path)


def params_document(params: PlantParams, **extra) -> dict:
    doc = {"format": PARAMS_FORMAT, "version": 1, "units": "SI",
           "params": {k: float(v) for k, v in params._asdict().items()}}
    doc.update(extra)
    return doc


def save_params(path, params: PlantParams, **extra) -> None:
    write_atomic(path, dumps(params_document(params, **extra)))


def resolve_params(params=None) -> tuple:
    """``(PlantParams, source, sha256)`` from a ``PlantParams``, a params.json path or None
    (the bundled plant). The one place that turns "path or object" into parameters; the
    sha256 is the file's, or that of the canonical document of in-memory parameters."""
    if isinstance(params, PlantParams):
        doc = dumps(params_document(params)).encode()
        return params, "in-memory PlantParams", sha256_bytes(doc)
    path = Path(params) if params is not None else data_path(DEFAULT_PARAMS_FILE)
    loaded = load_params(path)
    source = str(path) if params is not None else "bundled default (data/plant_params.json)"
    return loaded, source, sha256_bytes(path.read_bytes())


def read_params_document(params) -> tuple:
    """(document or None, path or None) of "a path, None (bundled), a loaded document or
    PlantParams" (in-memory parameters have no document)."""
    if isinstance(params, PlantParams):
        return None, None
    if isinstance(params, dict):
        return params, None
    path = Path(params) if params is not None else data_path(DEFAULT_PARAMS_FILE)
    return read_json(path), path


#: What a parameter file's ``model`` block may set of :class:`~hydroarc_jax.plant.PlantConfig`.
MODEL_VALVE_ORDERS = (0, 1, 2)
MODEL_MAX_SUBSTEPS = 64
#: The structure of a plant whose file has no ``model`` block: :class:`~hydroarc_jax.plant.
#: PlantConfig`'s defaults (a test keeps them equal), here so that the JAX-free export can
#: tell which plant the gate simulated.
MODEL_DEFAULTS = {"valve_order": 1, "n_substeps": 4}


def model_block(params=None) -> dict:
    """The validated ``model`` block of a parameter file (``hydroarc identify`` writes the
    structure it selected: ``valve_order`` 1 or 2, ``n_substeps``, ``delay_samples``);
    ``{}`` when there is none (the bundled plant, in-memory ``PlantParams``). Raises
    :class:`InputError` naming the file and the field for a value out of range."""
    doc, path = read_params_document(params)
    where = path if path is not None else "<params document>"
    if doc is None or "model" not in doc:
        return {}
    model = doc["model"]
    if not isinstance(model, dict):
        raise InputError("expected an object (valve_order, n_substeps, delay_samples)", where,
                         "model")
    out = {}
    checks = (("valve_order", MODEL_VALVE_ORDERS[0], MODEL_VALVE_ORDERS[-1]),
              ("n_substeps", 1, MODEL_MAX_SUBSTEPS), ("delay_samples", 0, 1000))
    for key, lo, hi in checks:
        if key not in model or model[key] is None:
            continue
        v = model[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or v != int(v) or not lo <= int(v) <= hi:
            raise InputError(f"expected an integer in {lo}..{hi}, got {shown(v)}", where,
                             f"model.{key}")
        out[key] = int(v)
    return out


def plant_structure_of(params=None) -> dict:
    """``{"valve_order", "n_substeps"}`` of the plant a parameter file describes (its
    ``model`` block over :data:`MODEL_DEFAULTS`), without importing JAX."""
    model = model_block(params)
    return {k: model.get(k, v) for k, v in MODEL_DEFAULTS.items()}


def plant_config_from_params(params=None, base=None):
    """The :class:`~hydroarc_jax.plant.PlantConfig` a parameter file's ``model`` block asks
    for (``valve_order``, ``n_substeps``; the rest from ``base``, default ``PlantConfig()``).
    ``delay_samples`` is a property of the logger, not of the plant: it is not simulated."""
    from .plant import PlantConfig

    base = base if base is not None else PlantConfig()
    model = model_block(params)
    return dataclasses.replace(base, **{k: model[k] for k in ("valve_order", "n_substeps")
                                        if k in model})

