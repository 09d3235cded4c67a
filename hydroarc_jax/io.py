"""JSON parameter and gains files, validation, atomic writes, bundled data.

Parameter files are JSON with SI values and named fields::

    {"format": "hydroarc.plant_params", "version": 1,
     "params": {"A1": 2.027e-3, ..., "payload_kg": 0.0},
     "std_errors": {"kq1": 1e-10, ...},          # optional (written by identification)
     "provenance": {...}}                        # optional

Gains files::

    {"format": "hydroarc.gains", "version": 1, "controller": "arc1",
     "gains": {"kp": 19, "k2s": 19, "k3s": 19, "gamma": [0.01, 0.15, 0, 0, 0, 0], ...}}

Every value is checked on load: a missing, unknown, negative (where the physics forbids it) or
non-finite field raises :class:`InputError` naming the file and the field.
"""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from . import limits
from .controllers.registry import (
    ARC_VECTOR_FIELDS, CONTROLLER_NAMES, CONTROLLERS, gain_specs,
)
from .params import N_THETA, NONNEGATIVE_FIELDS, PAYLOAD_RANGE_KG, POSITIVE_FIELDS, PlantParams

PARAMS_FORMAT = "hydroarc.plant_params"
GAINS_FORMAT = "hydroarc.gains"


class InputError(ValueError):
    """Bad user input (a file, a field, a flag). The CLI prints it and exits with code 2."""

    def __init__(self, message: str, path: str | os.PathLike | None = None,
                 field: str | None = None, line: int | None = None):
        self.path, self.field, self.line, self.message = path, field, line, message
        where = ""
        if path is not None:
            where = f"{path}"
            if line is not None:
                where += f", line {line}"
            if field is not None:
                where += f", field '{field}'"
            where += ": "
        elif field is not None:
            where = f"field '{field}': "
        super().__init__(where + message)


# -- bundled data ------------------------------------------------------------------------

def data_dir() -> Path:
    """The folder with the default parameter/gains files and the bundled logs.

    Installed wheels carry the repository's top-level ``data/`` as ``hydroarc_jax/data``;
    in a source checkout (editable install, tests) the top-level folder itself is used.
    """
    packaged = Path(__file__).resolve().parent / "data"
    if packaged.is_dir():
        return packaged
    return Path(__file__).resolve().parent.parent / "data"


def data_path(name: str) -> Path:
    return data_dir() / name


DEFAULT_PARAMS_FILE = "plant_params.json"
DEFAULT_GAINS_FILES = {name: c.default_gains_file for name, c in CONTROLLERS.items()}


# -- atomic writes -----------------------------------------------------------------------

def write_atomic(path: str | os.PathLike, data: str | bytes) -> None:
    """Write a file so that readers see either the old content or the whole new one: the
    data goes to a temporary file in the same folder, is flushed to disk, then renamed.

    A symbolic link is written through: its target gets the new content and the link stays
    (renaming over the link would replace it and leave the target stale).
    """
    path = Path(path)
    if path.is_symlink():
        path = Path(os.path.realpath(path))
        if not path.parent.is_dir():
            raise InputError("is a symbolic link into a folder that does not exist", path)
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
    mode = "wb" if isinstance(data, bytes) else "w"
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        # mkstemp creates 0600; give the file the mode a plain open() would have.
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def to_jsonable(obj: Any):
    """numpy / jax scalars and arrays to plain Python, for json.dumps."""
    if isinstance(obj, dict):
        return {k: to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if hasattr(obj, "tolist"):
        return obj.tolist()
    return obj


def dumps(obj) -> str:
    # repr-exact floats: json writes the shortest string that round-trips a float64.
    return json.dumps(to_jsonable(obj), indent=2, allow_nan=False) + "\n"


# -- reading -----------------------------------------------------------------------------

def read_json(path, what: str = "JSON file") -> dict:
    """Read a JSON object from ``path``, refusing what :mod:`json` would accept silently or
    crash on, each as an :class:`InputError` naming the file and line (and the field where
    there is one): a file over :data:`limits.MAX_JSON_BYTES`, bytes that are not UTF-8,
    syntax errors, nesting deeper than :data:`limits.MAX_JSON_DEPTH`, integers longer than
    :data:`limits.MAX_JSON_INT_DIGITS` digits, numbers that overflow a float64 (``1e400``) and
    duplicate keys (``{"kp": 19, "kp": 1e6}``: json keeps the last one)."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = f.read(limits.MAX_JSON_BYTES + 1)
    except FileNotFoundError:
        raise InputError("file not found", path) from None
    except IsADirectoryError:
        raise InputError(f"is a folder, not a {what}", path) from None
    except OSError as e:
        raise InputError(f"cannot read: {e.strerror or e}", path) from None
    except ValueError:  # a NUL character in the name
        raise InputError("is not a usable file name (it holds a NUL character)",
                         repr(str(path))) from None
    if len(data) > limits.MAX_JSON_BYTES:
        raise InputError(f"larger than {limits.MAX_JSON_BYTES // 2**20} MiB, the limit for a "
                         f"{what}", path)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise InputError(f"not UTF-8 text (byte 0x{data[e.start]:02x} at offset {e.start}): "
                         f"not a {what}", path, line=data.count(b"\n", 0, e.start) + 1) from None
    flagged = []

    def parse_int(s):
        if len(s) - s.startswith("-") > limits.MAX_JSON_INT_DIGITS:
            flagged.append(s)
            return 0
        return int(s)

    def parse_float(s):
        v = float(s)
        if math.isinf(v):
            flagged.append(s)
        return v

    def pairs(items):
        d = dict(items)
        if len(d) != len(items):
            flagged.append("duplicate key")
        return d

    try:
        doc = json.loads(text, object_pairs_hook=pairs, parse_int=parse_int,
                         parse_float=parse_float)
    except json.JSONDecodeError as e:
        raise InputError(f"not valid JSON: {e.msg} (column {e.colno})", path, line=e.lineno) from None
    except RecursionError:
        flagged.append("depth")
        doc = None
    if flagged or _depth(doc) > limits.MAX_JSON_DEPTH:
        msg, line, field = _locate_json_problem(text)
        raise InputError(msg, path, field or None, line)
    if not isinstance(doc, dict):
        raise InputError(f"expected a JSON object at the top level, got {type(doc).__name__}",
                         path, line=1)
    return doc


_read_json = read_json


def _depth(doc) -> int:
    """Nesting depth of a decoded JSON value (iterative: no recursion limit)."""
    deepest, todo = 0, [(doc, 0)]
    while todo:
        v, d = todo.pop()
        if isinstance(v, (dict, list)):
            deepest = max(deepest, d + 1)
            if d + 1 > limits.MAX_JSON_DEPTH:
                return d + 1
            todo.extend((x, d + 1) for x in (v.values() if isinstance(v, dict) else v))
    return deepest


_JSON_TOKEN = re.compile(r"""
    (?P<str>"(?:[^"\\]|\\.)*")
  | (?P<num>-?(?:0|[1-9][0-9]*)(?:\.[0-9]+)?(?:[eE][-+]?[0-9]+)?)
  | (?P<open>[{\[]) | (?P<close>[}\]]) | (?P<colon>:) | (?P<comma>,)
  | (?P<ws>\s+) | (?P<other>.)""", re.VERBOSE | re.DOTALL)


def _locate_json_problem(text: str):
    """(message, line, dotted field) of the first structural problem of a syntactically valid
    JSON text: too deep, an over-long integer, a float overflow, a duplicate key."""
    stack = []  # frames: [is_object, keys seen, current key, expecting a key]

    def line(pos):
        return text.count("\n", 0, pos) + 1

    def field(extra=None):
        frames = stack[:-1] if extra is not None else stack
        keys = [f[2] for f in frames if f[0] and f[2] is not None]
        return ".".join(keys + ([extra] if extra is not None else []))

    for m in _JSON_TOKEN.finditer(text):
        kind, tok, pos = m.lastgroup, m.group(), m.start()
        top = stack[-1] if stack else None
        if kind == "open":
            if len(stack) >= limits.MAX_JSON_DEPTH:
                return (f"nested deeper than {limits.MAX_JSON_DEPTH} levels (the limit; these "
                        "files nest 4)", line(pos), field())
            stack.append([tok == "{", set(), None, tok == "{"])
        elif kind == "close":
            if stack:
                stack.pop()
        elif kind == "comma":
            if top is not None and top[0]:
                top[3] = True
        elif kind == "str" and top is not None and top[0] and top[3]:
            key = json.loads(tok)
            if key in top[1]:
                return (f"duplicate key {key!r} (JSON would keep only the last value, "
                        "silently; give each field once)", line(pos), field(key))
            top[1].add(key)
            top[2], top[3] = key, False
        elif kind == "num":
            digits = tok.lstrip("-")
            if digits.isdigit() and len(digits) > limits.MAX_JSON_INT_DIGITS:
                return (f"an integer of {len(digits)} digits (the limit is "
                        f"{limits.MAX_JSON_INT_DIGITS}; a float64 holds at most 309)",
                        line(pos), field())
            if not digits.isdigit() and math.isinf(float(tok)):
                shown = tok if len(tok) <= 40 else tok[:20] + "..." + tok[-10:]
                return (f"the number {shown} overflows a float64 (largest 1.8e308)",
                        line(pos), field())
    return "malformed JSON structure", None, None


def _short(value, n: int = 60) -> str:
    r = repr(value)
    return r if len(r) <= n else r[: n - 15] + " ... " + r[-10:]


def _number(value, path, field) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"expected a number, got {_short(value)}", path, field)
    try:
        v = float(value)
    except OverflowError:
        raise InputError("the integer overflows a float64", path, field) from None
    if not math.isfinite(v):
        raise InputError(f"value {v!r} is not finite", path, field)
    return v


def _check_range(v: float, path, field, lo, hi, reason):
    if not lo <= v <= hi:
        raise InputError(f"{v!r} is outside {lo:g} .. {hi:g}: the limit for {reason}", path,
                         field)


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
        v = _number(values[name], path, name)
        if name in POSITIVE_FIELDS and not v > 0:
            raise InputError(f"must be > 0, got {v!r}", path, name)
        if name in NONNEGATIVE_FIELDS and v < 0:
            raise InputError(f"must be >= 0, got {v!r}", path, name)
        if name in limits.PLANT_RANGES:
            _check_range(v, path, name, *limits.PLANT_RANGES[name])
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
    doc = _read_json(path)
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


#: Gain fields added after version 1 of the gains format; a file without them gets the
#: gains pytree's default (the paper's law: the adaptation schedule off).
OPTIONAL_GAIN_FIELDS = ("gamma_hold", "v_adapt")


def gains_from_dict(controller: str, values: dict, path="<dict>"):
    """Validate a gains mapping for ``controller`` (a name of the controller registry)."""
    spec = CONTROLLERS[controller]
    cls = spec.gains_type
    arc = spec.family == "arc"
    # Scalar fields that must be > 0 (the rest must be >= 0), from the registry.
    positive = {g.field for g in gain_specs(controller).values() if not g.zero_ok}
    known = cls._fields
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise InputError(f"unknown gain(s) {unknown}; valid for {controller}: {', '.join(known)}",
                         path, unknown[0])
    out = {}
    for name in known:
        if name not in values and name in OPTIONAL_GAIN_FIELDS:
            # added after version 1 of the gains format: a file that predates them means
            # the law it was written for (the defaults are the paper's)
            values = {**values, name: cls._field_defaults[name]}
        if name not in values:
            raise InputError("missing", path, name)
        if arc and name in ARC_VECTOR_FIELDS:
            vec = values[name]
            if not isinstance(vec, list) or len(vec) != N_THETA:
                raise InputError(f"expected a list of {N_THETA} numbers", path, name)
            out[name] = tuple(_number(v, path, f"{name}[{i}]") for i, v in enumerate(vec))
            if name == "gamma" and min(out[name]) < 0:
                raise InputError("adaptation rates must be >= 0", path, name)
        else:
            v = _number(values[name], path, name)
            if name in positive and not v > 0:
                raise InputError(f"must be > 0, got {v!r}", path, name)
            if v < 0:
                raise InputError(f"must be >= 0, got {v!r}", path, name)
            if name == "wf":
                _check_range(v, path, name, *limits.WF_RANGE,
                             "the reference filter's bandwidth, rad/s")
            if name == "gamma_hold" and v > 1.0:
                raise InputError(f"must be in [0, 1] (a share of the adaptation rates), got "
                                 f"{v!r}", path, name)
            out[name] = v
    g = cls(**out)
    if arc:
        lo, hi, t0 = np.array(g.theta_min), np.array(g.theta_max), np.array(g.theta0)
        for i in range(N_THETA):
            if not lo[i] <= t0[i] <= hi[i]:
                raise InputError(f"theta0[{i}] = {t0[i]} is outside [theta_min, theta_max] = "
                                 f"[{lo[i]}, {hi[i]}]", path, "theta0")
        if lo[0] <= 0 or lo[2] <= 0:
            raise InputError("theta_min[0] and theta_min[2] must be > 0 (they divide)", path, "theta_min")
    return g


def load_gains(path=None, controller: str = "arc1"):
    """Load a gains file. Returns (controller name, gains, document). ``None`` loads the
    bundled default for ``controller`` (the paper's ARC set, the classical PID set)."""
    path = Path(path) if path is not None else data_path(DEFAULT_GAINS_FILES[controller])
    doc = _read_json(path)
    name = doc.get("controller", controller)
    if name not in CONTROLLER_NAMES:
        raise InputError(f"unknown controller {name!r}; valid: {', '.join(CONTROLLER_NAMES)}",
                         path, "controller")
    if name != controller and CONTROLLERS[name].gains_type is not CONTROLLERS[controller].gains_type:
        raise InputError(f"gains are for {name!r}, not for {controller!r}", path, "controller")
    if "gains" not in doc or not isinstance(doc["gains"], dict):
        raise InputError("missing the 'gains' object", path, "gains")
    return name, gains_from_dict(controller, doc["gains"], path), doc


def gains_document(controller: str, gains, **extra) -> dict:
    values = {k: (list(map(float, np.atleast_1d(v))) if np.ndim(v) else float(v))
              for k, v in gains._asdict().items()}
    doc = {"format": GAINS_FORMAT, "version": 1, "controller": controller, "gains": values}
    doc.update(extra)
    return doc


def save_gains(path, controller: str, gains, **extra) -> None:
    write_atomic(path, dumps(gains_document(controller, gains, **extra)))


# -- path or object ------------------------------------------------------------------------

def resolve_params(params=None) -> tuple:
    """``(PlantParams, source, sha256)`` from a ``PlantParams``, a params.json path or None
    (the bundled plant). The one place that turns "path or object" into parameters; the
    sha256 is the file's, or that of the canonical document of in-memory parameters."""
    import hashlib

    if isinstance(params, PlantParams):
        doc = dumps(params_document(params)).encode()
        return params, "in-memory PlantParams", hashlib.sha256(doc).hexdigest()
    path = Path(params) if params is not None else data_path(DEFAULT_PARAMS_FILE)
    loaded = load_params(path)
    source = str(path) if params is not None else "bundled default (data/plant_params.json)"
    return loaded, source, hashlib.sha256(path.read_bytes()).hexdigest()


#: The identification verdicts a params.json written by ``hydroarc identify`` records.
PARAMS_STATUSES = ("ok", "warning", "failed")


class FailedParamsError(InputError):
    """A parameter file whose identification verdict is ``failed`` was handed to a command
    that builds on it (tune, pipeline) without ``force``. An :class:`InputError` (exit 2)."""

    def __init__(self, message: str, path=None, reasons=()):
        self.reasons = list(reasons)
        super().__init__(message, path, "status")


def _params_doc(params) -> tuple:
    """(document or None, path or None) of "path, None (bundled) or PlantParams"."""
    if isinstance(params, PlantParams):
        return None, None
    if isinstance(params, dict):
        return params, None
    path = Path(params) if params is not None else data_path(DEFAULT_PARAMS_FILE)
    return _read_json(path), path


def params_status(params=None) -> tuple:
    """``(status, reasons)`` recorded in a parameter file (``hydroarc identify`` writes them:
    ``"ok"``, ``"warning"`` or ``"failed"`` and one sentence per reason). ``(None, [])`` for a
    file without a verdict (the bundled plant, a hand-written file) and for in-memory
    ``PlantParams``. ``params``: a path, a loaded document (dict), ``PlantParams`` or None.
    A ``status`` that is not one of :data:`PARAMS_STATUSES`, or ``reasons`` that are not a
    list of strings, raise :class:`InputError` naming the file and the field."""
    doc, path = _params_doc(params)
    where = path if path is not None else "<params document>"
    if doc is None or "status" not in doc:
        return None, []
    status = doc["status"]
    if status not in PARAMS_STATUSES:
        raise InputError(f"unknown identification verdict {_short(status)}; valid: "
                         f"{', '.join(PARAMS_STATUSES)}", where, "status")
    reasons = doc.get("reasons", [])
    if not isinstance(reasons, list) or not all(isinstance(r, str) for r in reasons):
        raise InputError("expected a list of strings (the verdict's reasons)", where, "reasons")
    return status, list(reasons)


def check_params_status(params=None, force: bool = False) -> list:
    """Refuse a parameter file whose identification verdict is ``failed``.

    The one check that ``hydroarc tune``, ``hydroarc pipeline`` (and ``simulate`` /
    ``compare``, which only warn) run before they build on a ``params.json``:

    * ``status: "failed"`` (identify's verdict: the model does not describe the logs, a unit
      slip, nothing identifiable, an estimate at a plausibility bound, a failed stage) raises
      :class:`FailedParamsError` (an :class:`InputError`: exit 2 in the CLI) naming the file
      and the reasons recorded in it, unless ``force`` is true; then it is returned as a
      warning.
    * ``status: "warning"``: passes; the warning and its reasons are returned.
    * ``"ok"``, no verdict (the bundled plant, a hand-written file), in-memory ``PlantParams``:
      passes with nothing to say.

    ``params``: a params.json path, its loaded document, ``PlantParams`` or None (bundled).
    Returns the warning lines for the caller to show (empty when there is nothing to say).
    """
    status, reasons = params_status(params)
    if status is None or status == "ok":
        return []
    path = (Path(params) if isinstance(params, (str, os.PathLike))
            else data_path(DEFAULT_PARAMS_FILE) if params is None else None)
    name = str(path) if path is not None else "the parameter document"
    listed = "; ".join(reasons) if reasons else "no reasons recorded"
    if status == "failed" and not force:
        raise FailedParamsError(
            f"the identification verdict recorded in this file is 'failed' ({listed}): these "
            "parameters do not describe the logged plant; re-identify (see the identify "
            "report), or pass --force (force=True) to use them anyway", path, reasons)
    if status == "failed":
        return [f"{name}: the identification verdict is 'failed' ({listed}); used anyway "
                "because of --force"]
    return [f"{name}: the identification verdict is 'warning' ({listed})"]


#: What a parameter file's ``model`` block may set of :class:`~hydroarc_jax.plant.PlantConfig`.
MODEL_VALVE_ORDERS = (0, 1, 2)
MODEL_MAX_SUBSTEPS = 64


def model_block(params=None) -> dict:
    """The validated ``model`` block of a parameter file (``hydroarc identify`` writes the
    structure it selected: ``valve_order`` 1 or 2, ``n_substeps``, ``delay_samples``);
    ``{}`` when there is none (the bundled plant, in-memory ``PlantParams``). Raises
    :class:`InputError` naming the file and the field for a value out of range."""
    doc, path = _params_doc(params)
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
            raise InputError(f"expected an integer in {lo}..{hi}, got {_short(v)}", where,
                             f"model.{key}")
        out[key] = int(v)
    return out


def plant_config_from_params(params=None, base=None):
    """The :class:`~hydroarc_jax.plant.PlantConfig` a parameter file's ``model`` block asks
    for (``valve_order``, ``n_substeps``; the rest from ``base``, default ``PlantConfig()``).
    ``delay_samples`` is a property of the logger, not of the plant: it is not simulated."""
    import dataclasses

    from .plant import PlantConfig

    base = base if base is not None else PlantConfig()
    model = model_block(params)
    return dataclasses.replace(base, **{k: model[k] for k in ("valve_order", "n_substeps")
                                        if k in model})


def resolve_gains(gains, controller: str) -> tuple:
    """``(gains, source)`` from a gains pytree, a gains.json path or None (the bundled
    default of ``controller``)."""
    if gains is None or isinstance(gains, (str, os.PathLike)):
        source = str(gains) if gains is not None else "bundled default"
        return load_gains(gains, controller)[1], source
    return gains, "in-memory gains"


# -- scenario inputs -----------------------------------------------------------------------

def check_payloads(values, allow_outside: bool = False, field: str = "--payloads-kg") -> list:
    """Payloads in kg, checked against the arm's rating :data:`PAYLOAD_RANGE_KG`.

    Negative or non-finite payloads are always an error; payloads outside the rating are an
    error unless ``allow_outside`` (the caller then warns). Returns a list of floats.
    """
    vals = [float(v) for v in values]
    if not vals:
        raise InputError("no payloads given", field=field)
    lo, hi = PAYLOAD_RANGE_KG
    hard_lo, hard_hi = limits.PAYLOAD_HARD_RANGE_KG
    for v in vals:
        if not math.isfinite(v) or v < 0:
            raise InputError(f"payload {v!r} kg must be finite and >= 0", field=field)
        if not hard_lo <= v <= hard_hi:
            raise InputError(f"payload {v:g} kg is outside {hard_lo:g}..{hard_hi:g} kg, the "
                             f"limit even with --allow-payload-outside (10x the arm's rating: "
                             f"the point-mass inertia model describes no real load beyond)",
                             field=field)
        if not lo <= v <= hi and not allow_outside:
            raise InputError(f"payload {v:g} kg is outside {lo:g}..{hi:g} kg (the arm's "
                             f"rating); pass --allow-payload-outside to use it anyway",
                             field=field)
    return vals


def payloads_outside_rating(values) -> list:
    """The payloads of ``values`` outside the rated range (for a warning)."""
    lo, hi = PAYLOAD_RANGE_KG
    return [float(v) for v in values if not lo <= float(v) <= hi]


# -- limits of flags (hydroarc_jax.limits), checked before any computation ---------------------

def check_duration(value, field: str = "--duration", allow_none: bool = True):
    """A simulated duration in s within :data:`limits.MIN_DURATION_S` ..
    :data:`limits.MAX_DURATION_S`; returns it as a float (or None when allowed)."""
    if value is None and allow_none:
        return None
    lo, hi = limits.MIN_DURATION_S, limits.MAX_DURATION_S
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"expected a duration in seconds, got {_short(value)}", field=field) from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise InputError(f"must be {lo:g} .. {hi:g} s, got {_short(value)} (at least ten 1 ms "
                         f"control periods; at most ten minutes at 1 kHz)", field=field)
    return v


def check_seed(value, field: str = "--seed") -> int:
    """A noise seed within :data:`limits.SEED_RANGE` (32 bits: every generator takes it)."""
    lo, hi = limits.SEED_RANGE
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise InputError(f"must be an integer {lo} .. {hi} (a 32-bit seed), got "
                         f"{_short(value)}", field=field)
    return value


def check_count(value, field: str, hi: int, lo: int = 1, reason: str = "") -> int:
    """An integer count lo .. hi (seeds, iterations, grid points, chunk sizes)."""
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        why = f" ({reason})" if reason else ""
        raise InputError(f"must be an integer {lo} .. {hi}{why}, got {_short(value)}",
                         field=field)
    return value


def check_control_period(value, path=None, field: str = "--ts") -> float:
    """A control period Ts in s within :data:`limits.TS_RANGE_S`."""
    lo, hi = limits.TS_RANGE_S
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"expected a number of seconds, got {_short(value)}", path, field)
    try:
        v = float(value)
    except OverflowError:
        v = math.inf
    if not (math.isfinite(v) and lo <= v <= hi):
        raise InputError(f"the control period must be {lo:g} .. {hi:g} s, got {_short(value)} "
                         f"(beyond, the reference filter's discretisation underflows or is "
                         f"meaningless)", path, field)
    return v
