"""Gains files (``gains.json``): validation on load for each controller of the registry, and
saving.

A gains file::

    {"format": "hydroarc.gains", "version": 1, "controller": "arc1",
     "gains": {"kp": 19, "k2s": 19, "k3s": 19, "gamma": [0.01, 0.15, 0, 0, 0, 0],
               "theta0": [0.7, 0.0, null, null, null, null], ...}}

(``null``: theta3..6 from the plant, docs/gains_file.md.)

Every value is checked on load: a missing, unknown, negative or non-finite gain raises
:class:`~hydroarc_jax.errors.InputError` naming the file and the field.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from . import input_limits as limits
from .controllers.registry import ARC_VECTOR_FIELDS, CONTROLLER_NAMES, CONTROLLERS, gain_specs
from .errors import InputError, check_in_range, finite_number
from .controllers.nominal import PLANT_THETA
from .jsonfiles import check_format, data_path, dumps, read_json, write_atomic
from .params import FROM_PLANT, N_THETA

GAINS_FORMAT = "hydroarc.gains"
DEFAULT_GAINS_FILES = {name: c.default_gains_file for name, c in CONTROLLERS.items()}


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
            out[name] = _theta_vector(values[name], name, path)
            if name == "gamma" and min(out[name]) < 0:
                raise InputError("adaptation rates must be >= 0", path, name)
        else:
            v = finite_number(values[name], path, name)
            if name in positive and not v > 0:
                raise InputError(f"must be > 0, got {v!r}", path, name)
            if v < 0:
                raise InputError(f"must be >= 0, got {v!r}", path, name)
            if name == "wf":
                check_in_range(v, path, name, *limits.WF_RANGE,
                             "the reference filter's bandwidth, rad/s")
            if name == "gamma_hold" and v > 1.0:
                raise InputError(f"must be in [0, 1] (a share of the adaptation rates), got "
                                 f"{v!r}", path, name)
            out[name] = v
    g = cls(**out)
    if arc:
        lo, hi, t0 = np.array(g.theta_min), np.array(g.theta_max), np.array(g.theta0)
        for i in range(N_THETA):
            # an entry from the plant (NaN) is checked when it meets the plant: its bounds
            # are made to contain theta0 (controllers/nominal.py)
            if lo[i] > hi[i]:
                raise InputError(f"theta_min[{i}] = {lo[i]} exceeds theta_max[{i}] = {hi[i]}",
                                 path, "theta_min")
            if t0[i] < lo[i] or t0[i] > hi[i]:
                raise InputError(f"theta0[{i}] = {t0[i]} is outside [theta_min, theta_max] = "
                                 f"[{lo[i]}, {hi[i]}]", path, "theta0")
        if lo[0] <= 0 or lo[2] <= 0:
            raise InputError("theta_min[0] and theta_min[2] must be > 0 (they divide)", path, "theta_min")
    return g


def _theta_vector(vec, name, path) -> tuple:
    """A length-6 ARC vector of a gains file. ``theta0``, ``theta_min`` and ``theta_max`` may
    leave theta3..6 to the plant: ``null`` entries, or a list of 2 (theta1, theta2 only); in
    memory those entries are :data:`~hydroarc_jax.params.FROM_PLANT` (NaN). ``gamma`` is
    always 6 numbers."""
    plant_ok = name != "gamma"
    if not isinstance(vec, list) or not (len(vec) == N_THETA or (plant_ok and len(vec) == 2)):
        what = (f"a list of {N_THETA} numbers (null, or a list of 2, leaves theta3..6 to the "
                "plant)" if plant_ok else f"a list of {N_THETA} numbers")
        raise InputError(f"expected {what}", path, name)
    vec = list(vec) + [None] * (N_THETA - len(vec))
    out = []
    for i, v in enumerate(vec):
        if v is None and plant_ok and i in PLANT_THETA:
            out.append(FROM_PLANT)
        elif v is None:
            why = ("theta1 and theta2 have no plant value" if plant_ok
                   else "adaptation rates have no plant value")
            raise InputError(f"expected a number, got null ({why})", path, f"{name}[{i}]")
        else:
            out.append(finite_number(v, path, f"{name}[{i}]"))
    return tuple(out)


def load_gains(path=None, controller: str = "arc1"):
    """Load a gains file. Returns (controller name, gains, document). ``None`` loads the
    bundled default for ``controller`` (the paper's ARC set, the classical PID set)."""
    path = Path(path) if path is not None else data_path(DEFAULT_GAINS_FILES[controller])
    doc = read_json(path)
    check_format(doc, path, GAINS_FORMAT)
    if "controller" not in doc:
        raise InputError(f"missing: name the controller these gains are for "
                         f"({', '.join(CONTROLLER_NAMES)}); gains are not taken for one "
                         f"silently", path, "controller")
    name = doc["controller"]
    if name not in CONTROLLER_NAMES:
        raise InputError(f"unknown controller {name!r}; valid: {', '.join(CONTROLLER_NAMES)}",
                         path, "controller")
    if name != controller and CONTROLLERS[name].gains_type is not CONTROLLERS[controller].gains_type:
        raise InputError(f"gains are for {name!r}, not for {controller!r}", path, "controller")
    if "gains" not in doc or not isinstance(doc["gains"], dict):
        raise InputError("missing the 'gains' object", path, "gains")
    return name, gains_from_dict(controller, doc["gains"], path), doc


def controller_note(path, controller: str) -> str | None:
    """A note when the gains file ``path`` was written for another controller than the one
    it is run as (``arc1`` gains run as ``arc2``: the same fields, another law), else
    None. Reads only the file's ``controller`` field (:func:`load_gains` checks the rest)."""
    if path is None:
        return None
    name = read_json(path).get("controller")
    if isinstance(name, str) and name != controller:
        return (f"{path}: the gains were written for {name!r} and run as {controller!r} "
                f"(the same gain fields, another control law)")
    return None


def gains_values(gains) -> dict:
    """The JSON-able ``gains`` mapping of a gains file: floats, vectors as lists, entries
    "from the plant" (NaN) as ``null``."""
    def num(v):
        v = float(v)
        return None if math.isnan(v) else v

    return {k: ([num(x) for x in np.atleast_1d(v)] if np.ndim(v) else num(v))
            for k, v in gains._asdict().items()}


def gains_document(controller: str, gains, **extra) -> dict:
    values = gains_values(gains)
    doc = {"format": GAINS_FORMAT, "version": 1, "controller": controller, "gains": values}
    doc.update(extra)
    return doc


def save_gains(path, controller: str, gains, **extra) -> None:
    write_atomic(path, dumps(gains_document(controller, gains, **extra)))


def resolve_gains(gains, controller: str) -> tuple:
    """``(gains, source)`` from a gains pytree, a gains.json path or None (the bundled
    default of ``controller``)."""
    if gains is None or isinstance(gains, (str, os.PathLike)):
        source = str(gains) if gains is not None else "bundled default"
        return load_gains(gains, controller)[1], source
    return gains, "in-memory gains"

