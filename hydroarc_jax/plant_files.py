"""Plant parameter files (``params.json``): validation on load, the ``model`` block, saving,
and the one place that turns "a path, None (bundled) or PlantParams" into parameters.

A parameter file is JSON with SI values and named fields::

    {"format": "hydroarc.plant_params", "version": 1,
     "geometry": {"kind": "linear"},             # optional: absent = the swing arm
     "gravity": {"angle0_deg": 90.0},            # optional: absent = a horizontal plane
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

import numpy as np

from . import input_limits as limits
from .axis import AXIS_KINDS, G_STANDARD, SWING_ARM, Axis, Gravity
from .errors import InputError, check_in_range, finite_number, shown
from .jsonfiles import check_format, data_path, dumps, read_json, sha256_bytes, write_atomic
from .params import NONNEGATIVE_FIELDS, NUMERIC_FIELDS, POSITIVE_FIELDS, PlantParams

PARAMS_FORMAT = "hydroarc.plant_params"
DEFAULT_PARAMS_FILE = "plant_params.json"


def _linkage_cosine(a: float, b: float, L: float) -> float:
    return (a * a + b * b - L * L) / (2.0 * a * b)


#: Fields only the swing-arm kind uses: another kind may leave them out of its file.
SWING_ARM_FIELDS = ("a", "b", "L0")
#: Keys of a ``geometry`` block, per kind (besides ``kind`` and ``_doc``).
GEOMETRY_KEYS = {"swing_arm": ("payload_arm",), "linear": (),
                 "table": ("payload_arm", "x", "q", "q_deg")}
GRAVITY_KEYS = ("angle0_deg", "arm_mass_kg", "arm_com_m", "g", "sense")


def _block(doc: dict, name: str, path) -> dict | None:
    block = doc.get(name)
    if block is None:
        return None
    if not isinstance(block, dict):
        raise InputError(f"expected an object, got {shown(block)}", path, name)
    return {k: v for k, v in block.items() if not k.startswith("_")}  # "_doc": help text


def _numbers(value, path, field) -> tuple:
    if not isinstance(value, list) or not value:
        raise InputError(f"expected a list of numbers, got {shown(value)}", path, field)
    return tuple(finite_number(v, path, f"{field}[{i}]") for i, v in enumerate(value))


def axis_from_doc(doc: dict, path="<dict>") -> Axis:
    """The :class:`~hydroarc_jax.axis.Axis` a params document's ``geometry`` and
    ``gravity`` blocks describe (both optional: the paper's horizontal swing arm)."""
    geo = _block(doc, "geometry", path) or {}
    kind = geo.pop("kind", "swing_arm")
    if kind not in AXIS_KINDS or kind == "callable":
        raise InputError(f"unknown geometry kind {kind!r}; a file may name "
                         f"{', '.join(k for k in AXIS_KINDS if k != 'callable')} (a callable "
                         "geometry is given from Python)", path, "geometry.kind")
    unknown = sorted(set(geo) - set(GEOMETRY_KEYS[kind]))
    if unknown:
        raise InputError(f"unknown key(s) {unknown} for the {kind} kind; valid: "
                         f"{', '.join(('kind',) + GEOMETRY_KEYS[kind])}", path,
                         f"geometry.{unknown[0]}")
    fields = {"kind": kind}
    if "payload_arm" in geo:
        r = finite_number(geo["payload_arm"], path, "geometry.payload_arm")
        if not r > 0:
            raise InputError(f"must be > 0, got {r!r}", path, "geometry.payload_arm")
        fields["payload_arm"] = r
    if kind == "table":
        if "x" not in geo or ("q" in geo) == ("q_deg" in geo):
            raise InputError("a table gives the rod positions 'x' (m) and the joint angles "
                             "as exactly one of 'q' (rad) or 'q_deg' (deg)", path, "geometry")
        x = _numbers(geo["x"], path, "geometry.x")
        qkey = "q" if "q" in geo else "q_deg"
        q = _numbers(geo[qkey], path, f"geometry.{qkey}")
        if qkey == "q_deg":
            q = tuple(math.radians(v) for v in q)
        if len(x) != len(q) or len(x) < 3:
            raise InputError(f"a table needs at least 3 points and as many angles as positions "
                             f"(got {len(x)} and {len(q)})", path, f"geometry.{qkey}")
        if any(b <= a for a, b in zip(x, x[1:])):
            raise InputError("the rod positions must be strictly increasing", path, "geometry.x")
        fields.update(table_x=x, table_q=q)
    grav_doc = doc.get("gravity")
    if grav_doc is not None and grav_doc != "horizontal":
        grav = _block(doc, "gravity", path)
        unknown = sorted(set(grav) - set(GRAVITY_KEYS))
        if unknown:
            raise InputError(f"unknown key(s) {unknown}; valid: {', '.join(GRAVITY_KEYS)} (or "
                             "\"gravity\": \"horizontal\")", path, f"gravity.{unknown[0]}")
        if "angle0_deg" not in grav:
            raise InputError("missing: the arm's angle against the horizontal at q = 0 (deg; "
                             "a linear axis: its incline, 90 = vertical)", path,
                             "gravity.angle0_deg")
        num = {k: finite_number(v, path, f"gravity.{k}") for k, v in grav.items()}
        for k in ("arm_mass_kg", "arm_com_m", "g"):
            if num.get(k, 0.0) < 0:
                raise InputError(f"must be >= 0, got {num[k]!r}", path, f"gravity.{k}")
        if num.get("sense", 1.0) not in (1.0, -1.0):
            raise InputError("must be 1 (extending raises the arm) or -1 (lowers it)", path,
                             "gravity.sense")
        fields["gravity"] = Gravity(angle0=math.radians(num["angle0_deg"]),
                                    arm_mass=num.get("arm_mass_kg", 0.0),
                                    arm_com=num.get("arm_com_m", 0.0),
                                    g=num.get("g", G_STANDARD), sense=num.get("sense", 1.0))
    try:
        return Axis(**fields)
    except ValueError as e:
        raise InputError(str(e), path, "geometry") from None


def axis_document(axis: Axis) -> dict:
    """The ``geometry`` and ``gravity`` blocks of ``axis`` (empty for the paper's arm, so a
    default plant's file stays what it was)."""
    if axis.kind == "callable":
        raise InputError("a callable geometry lives in Python and cannot be written to a "
                         "file; describe it as a table (geometry kind 'table')", field="geometry")
    out = {}
    geo = {"kind": axis.kind}
    if axis.payload_arm is not None and axis.kind != "linear":
        geo["payload_arm"] = float(axis.payload_arm)
    if axis.kind == "table":
        geo["x"] = [float(v) for v in axis.table_x]
        geo["q"] = [float(v) for v in axis.table_q]
    if geo != {"kind": "swing_arm"}:
        out["geometry"] = geo
    if axis.gravity is not None:
        g = axis.gravity
        out["gravity"] = {"angle0_deg": math.degrees(g.angle0), "arm_mass_kg": g.arm_mass,
                          "arm_com_m": g.arm_com, "g": g.g, "sense": g.sense}
    return out


def _check_table(axis: Axis, stroke: float, path) -> None:
    """The lever curve must cover the stroke and keep dq/dx away from zero over it (the
    effective mass (J0 + J1) q'^2 divides the plant's and the controller's equations)."""
    x0, x1 = axis.table_x[0], axis.table_x[-1]
    if x0 > 0.0 or x1 < stroke:
        raise InputError(f"the lever table covers x = {x0:g} .. {x1:g} m, not the whole stroke "
                         f"0 .. {stroke:g} m (a spline outside its points is a guess)", path,
                         "geometry.x")
    s = axis.spline()
    u = (np.linspace(0.0, stroke, 2001) - s.x0) / s.span
    dq = s.c[1] + u * (2.0 * s.c[2] + 3.0 * s.c[3] * u)
    for k, d in zip(s.knots, s.d):
        dq = dq + 3.0 * d * np.maximum(u - k, 0.0) ** 2
    dq = dq / s.span
    if not (np.all(dq > 0) or np.all(dq < 0)):
        raise InputError("the lever curve's slope dq/dx reaches 0 inside the stroke (the rod "
                         "would see an infinite or zero mass there); check the table's "
                         "angles", path, "geometry.q")


def params_from_dict(values: dict, path="<dict>", axis: Axis | None = None) -> PlantParams:
    """Validate a {field: value} mapping into PlantParams (every field required; a kind other
    than the swing arm may leave out the triangle a, b, L0). ``axis``: the axis the values
    belong to (else ``values["axis"]``, else the paper's swing arm)."""
    values = dict(values)
    axis = values.pop("axis", SWING_ARM) if axis is None else axis
    values.pop("axis", None)
    if not isinstance(axis, Axis):
        raise InputError(f"expected an Axis, got {shown(axis)}", path, "axis")
    known = NUMERIC_FIELDS
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise InputError(f"unknown field(s) {unknown}; valid fields: {', '.join(known)}", path, unknown[0])
    if axis.kind != "swing_arm":
        values = {**{k: PlantParams._field_defaults[k] for k in SWING_ARM_FIELDS}, **values}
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
    if axis.kind == "table":
        _check_table(axis, out["stroke"], path)
    # The linkage triangle (a, b, L0 + x) must close, without folding flat, over the stroke.
    a, b, L0, stroke = out["a"], out["b"], out["L0"], out["stroke"]
    c_max = limits.MAX_ABS_LINKAGE_COSINE
    for name, L in (("L0", L0), ("stroke", L0 + stroke)) if axis.kind == "swing_arm" else ():
        if not abs(_linkage_cosine(a, b, L)) <= c_max:
            what = "L0" if name == "L0" else "L0 + stroke"
            raise InputError(f"impossible geometry: the cylinder length {what} = {L:g} m cannot "
                             f"join the pivots a = {a:g} m and b = {b:g} m (it must stay inside "
                             f"|a - b| .. a + b = {abs(a - b):g} .. {a + b:g} m with a margin: "
                             f"|cos| <= {c_max:g} at both ends of the stroke)", path, name)
    return PlantParams(**out, axis=axis)


def load_params(path=None) -> PlantParams:
    """Load a plant parameter file; ``None`` loads the bundled defaults (the paper's plant)."""
    path = Path(path) if path is not None else data_path(DEFAULT_PARAMS_FILE)
    doc = read_json(path)
    check_format(doc, path, PARAMS_FORMAT)
    if "params" not in doc or not isinstance(doc["params"], dict):
        raise InputError("missing the 'params' object", path, "params")
    values = {k: v for k, v in doc["params"].items() if not k.startswith("_")}  # "_doc": help
    return params_from_dict(values, path, axis_from_doc(doc, path))


def params_document(params: PlantParams, **extra) -> dict:
    doc = {"format": PARAMS_FORMAT, "version": 1, "units": "SI", **axis_document(params.axis),
           "params": {k: float(getattr(params, k)) for k in NUMERIC_FIELDS}}
    doc.update(extra)
    return doc


def save_params(path, params: PlantParams, **extra) -> None:
    write_atomic(path, dumps(params_document(params, **extra)))


def resolve_params(params=None) -> tuple:
    """``(PlantParams, source, sha256)`` from a ``PlantParams``, a params.json path, a loaded
    params document (a dict: its ``model`` block travels with it, see
    :func:`plant_config_from_params`) or None (the bundled plant). The one place that turns
    "path or object" into parameters; the sha256 is the file's, or that of the canonical
    document of in-memory parameters (a document's own canonical form)."""
    if isinstance(params, PlantParams):
        doc = dumps(params_document(params)).encode()
        return params, "in-memory PlantParams", sha256_bytes(doc)
    if isinstance(params, dict):
        where = "<params document>"
        if not isinstance(params.get("params"), dict):
            raise InputError("missing the 'params' object", where, "params")
        loaded = params_from_dict(params["params"], where)
        model_block(params)  # validated here, before anything runs on it
        return loaded, "in-memory params document", sha256_bytes(dumps(params).encode())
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

