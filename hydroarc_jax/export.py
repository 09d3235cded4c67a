"""Export gains for a real-time target: JSON, TOML, a C header, or CSV.

An export holds everything the target needs to run the controller without this package:
the gains, the adaptation rates Gamma, the theta bounds and initial estimates, w2, w3, the
scaling factors Sc3 and Sc4, the control period Ts, the reference filter (s + wf)^3 as
continuous (A, B) and zero-order-hold discretised (Ad, Bd) at Ts, the plant constants the
controller's model uses (A1, A2, Vh1, Vh2, kq1, kq2, Ps, Pr, J0, the geometry a, b, L0,
stroke, the valve limit), the scaled-model constants derived from them (spec section 2),
units, provenance and the validation flag. Library use::

    from hydroarc_jax.export import build_export, render
    exp = build_export("tuned/gains.json")          # raises InputError if not validated
    text = render(exp, "c-header")

Numbers are written exactly: JSON/TOML/CSV use Python's ``repr`` (the shortest decimal that
reads back to the same float64), the C header the same decimals (C99 compilers round decimal
literals correctly; a test compiles the header and compares the bits with ``%a``). So
gains.json -> export -> parse gives the same float64 values to the last bit.

Gains that the tuner's validation gate did not pass (``"validated": true`` missing; the
bundled paper gains have no flag), whose acceptance block says they failed
(``validation.acceptance.passed: false``, even beside ``"validated": true``), or whose
validation seal (:mod:`hydroarc_jax.seal`) does not match what is exported (a gain, the plant,
Ts, the verdict changed since the gate judged them; no seal at all) are refused unless
``force=True``; a forced export records ``validated = false`` and ``forced = true`` in every
format.
"""

from __future__ import annotations

import csv
import datetime as _dt
import io as _stdio
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from . import __version__, gains_files, jsonfiles, params_verdict, plant_files, seal
from .axis import SWING_ARM
from .controllers.nominal import resolve_theta
from .controllers.registry import CONTROLLER_NAMES, gain_specs, is_arc
from .controllers.scaling import SC3, SC4, scaled_model
from .errors import InputError
from .params import PlantParams
from .reference import discretize, filter_matrices

EXPORT_FORMAT = "hydroarc.export"
FORMATS = ("json", "toml", "c-header", "csv")
SUFFIXES = {".json": "json", ".toml": "toml", ".h": "c-header", ".csv": "csv"}
DEFAULT_TS = 1e-3


@dataclass(frozen=True)
class Entry:
    """One exported quantity: a float, a vector or matrix of floats, a string, bool or int."""

    section: str
    name: str
    value: object
    unit: str
    description: str


_THETA_NOTE = ("index 0..5 = theta1 (1/(1+J1/J0), -), theta2 (lumped disturbance as a scaled "
               "load pressure, -), theta3 (beta_e kq1 Sc4/(Vh1 sqrt(Sc3)), -), theta4..6 "
               "(leakage Ctm, Cem1, Cem2 times beta_e/Vh1, 1/s)")

_PLANT = (
    ("A1", "m^2", "cap-side piston area"),
    ("A2", "m^2", "rod-side annulus area"),
    ("Vh1", "m^3", "cap-side chamber volume at x = 0 (with hoses)"),
    ("Vh2", "m^3", "rod-side chamber volume at x = 0 (with hoses)"),
    ("beta_e", "Pa", "effective bulk modulus of the oil (theta3, theta4..6 scale with it)"),
    ("Ctm", "m^3/(s Pa)", "internal (cross-piston) leakage coefficient"),
    ("Cem1", "m^3/(s Pa)", "external leakage coefficient, chamber 1"),
    ("Cem2", "m^3/(s Pa)", "external leakage coefficient, chamber 2"),
    ("kq1", "m^3/(s sqrt(Pa) V)", "valve flow gain, chamber 1"),
    ("kq2", "m^3/(s sqrt(Pa) V)", "valve flow gain, chamber 2"),
    ("Ps", "Pa", "supply pressure (gauge)"),
    ("Pr", "Pa", "return pressure (gauge)"),
    ("J0", "kg m^2", "arm inertia about the joint without payload"),
    ("a", "m", "joint to base pivot of the cylinder"),
    ("b", "m", "joint to arm pivot of the cylinder"),
    ("L0", "m", "pin-to-pin length at x = 0; q(x) = phi(L0 + x) - phi(L0), "
                "phi(L) = acos((a^2 + b^2 - L^2)/(2 a b))"),
    ("stroke", "m", "cylinder stroke (x in [0, stroke])"),
    ("u_max", "V", "valve command saturation +-u_max"),
)


# -- reading -----------------------------------------------------------------------------

def _peek_controller(path: Path) -> str:
    """The controller named in a gains file (load_gains then checks the whole file)."""
    try:
        name = json.loads(path.read_text()).get("controller", "arc1")
    except (OSError, ValueError, AttributeError):
        return "arc1"  # let load_gains report the problem with file and line
    return name if name in CONTROLLER_NAMES else "arc1"


def _resolve_params_file(ref: str, gains_path: Path) -> Path:
    p = Path(ref)
    if p.is_absolute() or p.exists():
        return p
    beside = gains_path.parent / p
    return beside if beside.exists() else p


def _validated_flag(doc: dict, path) -> bool:
    v = doc.get("validated", False)  # missing: not validated (the bundled paper gains)
    if not isinstance(v, bool):
        raise InputError(f"expected true or false, got {v!r}", path, "validated")
    return v


def _acceptance_failures(doc: dict, path):
    """The failed criteria (a list, possibly empty) of a gains file whose acceptance block
    (``validation.acceptance``, written by the tuner's gate) says it failed; None when it
    passed or the file has no acceptance block."""
    val = doc.get("validation")
    acc = val.get("acceptance") if isinstance(val, dict) else None
    if not isinstance(acc, dict) or "passed" not in acc:
        return None
    passed = acc["passed"]
    if not isinstance(passed, bool):
        raise InputError(f"expected true or false, got {passed!r}", path,
                         "validation.acceptance.passed")
    if passed:
        return None
    failed = acc.get("failed")
    return [str(x) for x in failed] if isinstance(failed, list) else []


def _recorded_sha(prov: dict):
    v = next((prov[k] for k in ("params_sha256", "params_hash") if k in prov), None)
    if isinstance(v, str) and re.fullmatch(r"(sha256:)?[0-9a-fA-F]{64}", v):
        return v.split(":")[-1].lower()
    return None


def _plant_source(doc: dict, gains_path: Path, params_path):
    """(PlantParams, description of where they came from, sha256 or None, the file).

    ``provenance.params_file`` is either a path, or (as ``hydroarc tune`` writes it) a text
    starting with "bundled" for the bundled defaults; a recorded ``params_sha256`` must match
    the file found, so a parameter file edited after tuning is not exported silently.
    """
    if params_path is not None:
        p = Path(params_path)
        return (plant_files.load_params(p), str(p),
                jsonfiles.sha256_file(p) if p.is_file() else None, p)
    prov = doc.get("provenance") or {}
    prov = prov if isinstance(prov, dict) else {}
    ref = prov.get("params_file")
    recorded = _recorded_sha(prov)
    if ref is not None and not isinstance(ref, str):
        raise InputError(f"expected a file name, got {ref!r}", gains_path,
                         "provenance.params_file")
    if not ref or ref.strip().lower().startswith("bundled"):
        p, params = jsonfiles.data_path(plant_files.DEFAULT_PARAMS_FILE), plant_files.load_params()
        src = "bundled defaults (data/plant_params.json)"
    else:
        p = _resolve_params_file(ref, gains_path)
        if not p.is_file():
            raise InputError(f"names the parameter file {ref!r}, which is not found (looked "
                             f"in the current folder and beside the gains file); pass "
                             f"--params", gains_path, "provenance.params_file")
        params, src = plant_files.load_params(p), str(p)
    digest = jsonfiles.sha256_file(p)
    if recorded is not None and recorded != digest:
        raise InputError(f"the parameter file {str(p)!r} changed since the gains were tuned "
                         f"(its sha256 differs from the recorded one); pass --params to "
                         f"export against a file explicitly", gains_path,
                         "provenance.params_sha256")
    return params, src, digest, p


def _floats(a):
    a = np.asarray(a, dtype=float)
    return [_floats(r) for r in a] if a.ndim > 1 else [float(v) for v in a]


#: Units and formulas of the scaled-model constants (the values come from
#: :func:`hydroarc_jax.controllers.scaling.scaled_model`, the definition the controller runs).
_SCALED_DOC = {
    "Ac": ("-", "A2/A1"), "kqc": ("-", "kq2/kq1"), "kv": ("-", "Vh2/Vh1"),
    "Ah1": ("1/m", "A1/Vh1; h1 = 1/(1 + Ah1 x1)"), "Ah2": ("1/m", "A2/Vh1; h2 = 1/(kv - Ah2 x1)"),
    "A1b": ("s/m", "A1/(kq1 Sc4 sqrt(Sc3))"), "A2b": ("s/m", "A2/(kq1 Sc4 sqrt(Sc3))"),
    "Psb": ("-", "Ps/Sc3"), "Prb": ("-", "Pr/Sc3"),
}


def scaled_constants(p) -> list:
    """The scaled-model constants of spec section 2: (name, value, unit, formula)."""
    sm = scaled_model(p)
    return [(name, float(getattr(sm, name)), *_SCALED_DOC[name]) for name in sm._fields]


class ExportInputs(NamedTuple):
    """What an export needs, read and checked from a gains file (:func:`load_for_export`)."""

    controller: str
    gains: object
    params: object
    Ts: float
    validated: bool
    force: bool
    provenance: dict
    validation: object
    source: dict


#: Where a gains file records the period it was tuned and judged at, first found wins: the
#: gate's seal, the tuner's scenario settings (``hydroarc tune``), then the fields earlier
#: files used.
_PERIOD_FIELDS = (("validation", "seal", "judged", "Ts"), ("provenance", "scenarios", "Ts"),
                  ("Ts_s",), ("provenance", "Ts_s"), ("provenance", "Ts"))


def judged_period(doc: dict):
    """``(Ts, dotted field)`` of the control period a gains document was validated at, or
    ``(None, None)`` when it records none (the bundled paper gains)."""
    for path in _PERIOD_FIELDS:
        node = doc
        for k in path:
            node = node.get(k) if isinstance(node, dict) else None
        if node is not None:
            return node, ".".join(path)
    return None, None


def _check_period(Ts, path, fieldname):
    if isinstance(Ts, bool) or not isinstance(Ts, (int, float)) or not (
            math.isfinite(Ts) and Ts > 0):
        raise InputError(f"Ts must be a number of seconds > 0, got {Ts!r}", path, fieldname)


def load_for_export(gains_path, params_path=None, Ts: float | None = None,
                    force: bool = False) -> ExportInputs:
    """Read a gains file (and its plant) and check it for export.

    The plant constants come from ``params_path`` if given, else from the file named by the
    gains file's ``provenance.params_file`` (checked against ``provenance.params_sha256``
    when recorded; "bundled ..." means the bundled defaults), else from the bundled
    defaults. ``Ts`` defaults to the period the gains were judged at
    (:func:`judged_period`), else 1 ms; another ``Ts`` than the judged one is refused unless
    ``force``, and a forced one is marked not validated (the gate checked the closed loop at
    its period only). Raises :class:`InputError` for bad input and for gains that are not
    validated unless ``force``.
    """
    gains_path = Path(gains_path)
    controller, gains, doc = gains_files.load_gains(gains_path, _peek_controller(gains_path))
    validated = _validated_flag(doc, gains_path)
    if not validated and not force:
        why = ("has no 'validated' flag (for example the bundled paper gains)"
               if "validated" not in doc else "is marked \"validated\": false")
        raise InputError(f"refusing to export: the gains file {why}; gains that have not "
                         f"passed the validation gate ('hydroarc tune') must not reach a "
                         f"target unnoticed. Pass --force to export them anyway",
                         gains_path, "validated")
    failed = _acceptance_failures(doc, gains_path)
    if failed is not None:
        validated = False  # a file that says validated but carries a failed acceptance
        if not force:
            shown = "; ".join(failed[:3]) + (f"; ... ({len(failed)} failed)" if len(failed) > 3
                                             else "")
            raise InputError(f"refusing to export: the gains failed their acceptance "
                             f"check ({shown or 'see validation.acceptance'}). Pass --force "
                             f"to export them anyway", gains_path,
                             "validation.acceptance.passed")
    prov = doc.get("provenance") or {}
    judged, judged_field = judged_period(doc)
    if judged is not None:
        _check_period(judged, gains_path, judged_field)
    if Ts is None:
        Ts = judged if judged is not None else DEFAULT_TS
    _check_period(Ts, gains_path, "Ts_s")
    ts_forced = False
    if judged is not None and float(Ts) != float(judged):
        if not force:
            raise InputError(f"refusing to export for Ts = {float(Ts)!r} s: these gains were "
                             f"tuned and judged at Ts = {float(judged)!r} s, and a period "
                             f"nobody checked is not validated. Export at the judged period "
                             f"(leave --ts out), re-tune at the new one, or pass --force "
                             f"(the export is then marked not validated)", gains_path,
                             judged_field)
        validated, ts_forced = False, True
    params, params_src, params_sha, params_file = _plant_source(doc, gains_path, params_path)
    # a plant whose identification failed is refused, as tune refuses it (FailedParamsError,
    # exit 2) unless forced; then the export is not validated
    params_warnings = params_verdict.check_params_status(params_file, force=force)
    params_failed = params_verdict.params_status(params_file)[0] == "failed"
    if params_failed:
        validated = False
    seal_changes = None
    if validated:
        # the verdict holds only for what the gate judged: recompute its seal from what is
        # about to be exported
        seal_changes = seal.check_seal(doc, gains_path, controller, gains, params,
                                       plant_files.plant_structure_of(params_file), float(Ts))
        if seal_changes:
            validated = False
            if not force:
                raise InputError(f"refusing to export: the gains file says it is validated, "
                                 f"but {seal.describe_changes(seal_changes, doc)}. Re-run the "
                                 f"gate ('hydroarc tune') on what you mean to export, or pass "
                                 f"--force (the export is then marked not validated)",
                                 gains_path, "validation.seal")
    source = {"gains_file": str(gains_path), "gains_sha256": jsonfiles.sha256_file(gains_path),
              "params_source": params_src, "params_sha256": params_sha,
              "Ts_judged": None if judged is None else float(judged)}
    if ts_forced:
        source["Ts_forced"] = True
    if seal_changes:
        source["seal_mismatch"] = list(seal_changes)
    if params_warnings:
        source["params_verdict"] = params_warnings
    return ExportInputs(controller, gains, params, float(Ts), validated, force,
                        prov if isinstance(prov, dict) else {"value": prov},
                        doc.get("validation"), source)


def build_export(gains_path, params_path=None, Ts: float | None = None,
                 force: bool = False) -> list:
    """Read a gains file (and its plant, :func:`load_for_export`) and return the list of
    :class:`Entry` to export."""
    inp = load_for_export(gains_path, params_path, Ts, force)
    return export_entries(inp.controller, inp.gains, inp.params, Ts=inp.Ts,
                          validated=inp.validated, force=inp.force, provenance=inp.provenance,
                          validation=inp.validation, source=inp.source)


def export_entries(controller: str, gains, params, *, Ts: float = DEFAULT_TS,
                   validated: bool = False, force: bool = False, provenance=None,
                   validation=None, source: dict | None = None) -> list:
    """The list of :class:`Entry` to export for in-memory ``gains`` of ``controller`` on the
    nominal plant ``params`` (no files needed: a notebook user passes the objects).

    ``validated`` says whether the gains passed the tuner's gate; unless ``force``, gains
    that did not are refused (:class:`InputError`). ``provenance`` is the tuner's record,
    ``validation`` its report, ``source`` where the gains and the plant came from.
    """
    if not validated and not force:
        raise InputError("refusing to export gains that have not passed the validation "
                         "gate; pass force=True (--force) to export them anyway",
                         field="validated")
    if isinstance(Ts, bool) or not isinstance(Ts, (int, float)) or not (
            math.isfinite(Ts) and Ts > 0):
        raise InputError(f"Ts must be a number of seconds > 0, got {Ts!r}", field="Ts_s")
    Ts = float(Ts)
    prov = provenance if provenance is not None else {}
    # theta3..6 left to the plant (null in the gains file) become this plant's values: the
    # target runs numbers, and they must be the ones the simulation ran
    gains = resolve_theta(gains, params)

    E = Entry
    out = [
        E("meta", "format", EXPORT_FORMAT, "", "what this file is"),
        E("meta", "version", 1, "", "export format version"),
        E("meta", "controller", controller, "", "arc1: ARC with time-varying inertia; arc2: "
          "constant inertia; pid: PID + feed-forward"),
        E("meta", "validated", bool(validated), "", "passed the tuner's held-out validation"),
        E("meta", "forced", bool(force and not validated), "",
          "exported with --force despite not being validated"),
        E("meta", "Ts", float(Ts), "s", "control period (zero-order hold on u_V)"),
    ]
    wf = float(gains.wf)
    # Scalar gains: the registry's names, units and descriptions (vector entries such as
    # gamma1 .. gamma6 go out as the vectors below).
    scalars = [g for g in gain_specs(controller).values() if g.index is None]
    for g in scalars:
        out.append(E("gains", g.name, float(getattr(gains, g.field)), g.unit, g.description))
    if is_arc(controller):
        out += [
            E("adaptation", "gamma", [float(v) for v in gains.gamma], "per theta unit",
              "diagonal adaptation rates Gamma; 0 freezes that estimate; " + _THETA_NOTE),
            E("adaptation", "theta0", [float(v) for v in gains.theta0], "per theta unit",
              "initial estimates theta_hat(0); theta3..6 the plant's nominal values unless "
              "the gains file pins them (docs/gains_file.md)"),
            E("adaptation", "theta_min", [float(v) for v in gains.theta_min], "per theta unit",
              "projection lower bounds (Euler step of Gamma tau, then clip)"),
            E("adaptation", "theta_max", [float(v) for v in gains.theta_max], "per theta unit",
              "projection upper bounds"),
            E("scaling", "Sc3", float(SC3), "Pa", "pressure scaling: x3 = p1/Sc3, x4 = p2/Sc3"),
            E("scaling", "Sc4", float(SC4), "V", "valve scaling: u = xv/Sc4; u_V = Sc4 u"),
        ]
    # numpy: the same closed-form functions the controller traces (no JAX started here)
    A, B = filter_matrices(wf, xp=np)
    Ad, Bd = discretize(wf, Ts, xp=np)
    state = "state r = [x1d, x1d', x1d''] (m, m/s, m/s^2), input xLd (m)"
    out += [
        E("reference_filter", "A", _floats(A), "1/s^k", "continuous r' = A r + B xLd; " + state
          + "; row 2 gives x1d''' = A[2] r + B[2] xLd"),
        E("reference_filter", "B", _floats(B), "1/s^3", "continuous input vector"),
        E("reference_filter", "Ad", _floats(Ad), "-", "r[k+1] = Ad r[k] + Bd xLd[k] "
          "(exact zero-order-hold discretisation at Ts)"),
        E("reference_filter", "Bd", _floats(Bd), "-", "discrete input vector"),
    ]
    for name, unit, desc in _PLANT:
        out.append(E("plant", name, float(getattr(params, name)), unit, desc))
    if "k4" in gain_specs(controller):  # a valve-aware law: its observer's valve model
        out.append(E("plant", "valve_hz", float(params.valve_hz), "Hz",
                     "nominal valve bandwidth the spool observer assumes"))
    out += _axis_entries(params, E)
    if is_arc(controller):
        for name, v, unit, desc in scaled_constants(params):
            out.append(E("derived", name, float(v), unit, desc + " (scaled model, spec 2)"))
    provenance = {
        **(source or {"gains_file": None, "params_source": "in memory"}),
        "exported_by": f"hydroarc_jax {__version__}",
        "export_date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "tuning": prov if isinstance(prov, dict) else {"value": prov},
    }
    out.append(E("provenance", "provenance", provenance, "", "where these numbers came from"))
    if validation is not None:
        out.append(E("validation", "validation", validation, "",
                     "the validation gate's numbers, as recorded by the tuner"))
    return out


def _axis_entries(params: PlantParams, E) -> list:
    """The axis's structure (geometry kind, payload lever arm, gravity, a lever table as
    its spline coefficients), for any axis but the paper's arm (whose export is as before)."""
    axis = params.axis
    if axis == SWING_ARM:
        return []
    out = [E("plant", "geometry", axis.kind, "-",
             "q(x): swing_arm = the triangle a, b, L0; linear = x (J0 is the moving mass, kg); "
             "table = the spline below; callable = a user's function")]
    out.append(E("plant", "payload_arm", float(axis.lever), "m",
                 "payload lever arm r: J1 = payload_kg r^2 (linear: 1, J1 = payload mass)"))
    if axis.kind == "table":
        s = axis.spline()
        note = ("lever table: q(x) = c0 + c1 u + c2 u^2 + c3 u^3 + sum_k d_k max(u - knot_k, "
                "0)^3, u = (x - lever_x0) / lever_span (rad)")
        out += [E("plant", "lever_x0", float(s.x0), "m", note),
                E("plant", "lever_span", float(s.span), "m", "see lever_x0"),
                E("plant", "lever_c", [float(v) for v in s.c], "rad", "see lever_x0"),
                E("plant", "lever_knots", [float(v) for v in s.knots], "-", "see lever_x0"),
                E("plant", "lever_d", [float(v) for v in s.d], "rad", "see lever_x0")]
    g = axis.gravity
    if g is not None:
        out += [E("plant", "gravity_angle0", float(g.angle0), "rad",
                  "arm elevation at q = 0 (linear: the incline); elevation = angle0 + sense q"),
                E("plant", "gravity_arm_mass", float(g.arm_mass), "kg",
                  "arm mass (its weight is compensated by the ARC's model)"),
                E("plant", "gravity_arm_com", float(g.arm_com), "m", "arm centre of mass"),
                E("plant", "gravity_g", float(g.g), "m/s^2", "gravitational acceleration"),
                E("plant", "gravity_sense", float(g.sense), "-",
                  "+1: extending the rod raises the arm")]
    return out


#: The largest magnitude and the smallest non-zero one a C ``float`` holds: the generated
#: controller's Makefile offers a float build (``-Werror=overflow``), and a value outside
#: would not compile there, or would silently become inf or 0 on a float target.
FLOAT_MAX = 3.4028234663852886e38
FLOAT_TRUE_MIN = 2.0 ** -149


def check_c_float_range(entries) -> None:
    """Refuse (:class:`InputError` naming the entry) a number of ``entries`` that a C float
    cannot hold: the C formats are compiled for float targets too."""
    def bad(v):
        return isinstance(v, float) and math.isfinite(v) and (
            abs(v) > FLOAT_MAX or 0.0 < abs(v) < FLOAT_TRUE_MIN / 2)

    for e in entries:
        if e.section in ("provenance", "validation"):
            continue
        flat = e.value if isinstance(e.value, list) else [e.value]
        flat = [x for row in flat for x in (row if isinstance(row, list) else [row])]
        for v in flat:
            if bad(v):
                raise InputError(f"{v!r} does not fit a C float (|v| <= {FLOAT_MAX:.8g}, "
                                 f"and not below {FLOAT_TRUE_MIN / 2:.3g} unless 0): the C "
                                 f"exports build for float targets too (the generated "
                                 f"Makefile's float build, -Werror=overflow), where it would "
                                 f"not compile or become inf or 0", field=f"{e.section}.{e.name}")


# -- rendering ---------------------------------------------------------------------------

def _num(v: float) -> str:
    """repr: the shortest decimal that reads back to the same float64."""
    if not math.isfinite(v):
        raise ValueError(f"cannot export the non-finite value {v!r}")
    return repr(float(v))


def to_json(entries) -> str:
    doc, units, desc = {}, {}, {}
    for e in entries:
        if e.section in ("provenance", "validation"):
            doc[e.section] = e.value
            continue
        if e.section == "meta":
            doc[e.name] = e.value
        else:
            doc.setdefault(e.section, {})[e.name] = e.value
        key = e.name if e.section == "meta" else f"{e.section}.{e.name}"
        if e.unit:
            units[key] = e.unit
        desc[key] = e.description
    doc["units"] = units
    doc["descriptions"] = desc
    # Python's json writes repr floats: exact round trip.
    return json.dumps(jsonfiles.to_jsonable(doc), indent=2, allow_nan=False) + "\n"


_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _toml_key(k: str) -> str:
    return k if _BARE_KEY.match(k) else toml_value(k)


def toml_value(v) -> str:
    """One TOML value (bool, int, finite float read back bit for bit, string, list, inline
    table; None items left out): the export's TOML and the pipeline's config file."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return _num(v)
    if isinstance(v, str):
        # JSON escapes are valid in TOML basic strings; DEL is the one control character
        # JSON leaves raw and TOML forbids.
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v if x is not None) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(str(k))} = {toml_value(x)}" for k, x in v.items()
                               if x is not None) + "}"
    raise ValueError(f"cannot write {v!r} to TOML")


def _toml_comment(text: str) -> str:
    return " ".join(str(text).split())


def _toml_table(lines, prefix, d: dict):
    """A free-form mapping (provenance, validation): scalars here, sub-mappings as tables;
    nulls become comments (TOML has no null)."""
    subs = []
    for k, v in d.items():
        if v is None:
            lines.append(f"# {_toml_comment(k)}: null")
        elif isinstance(v, dict):
            subs.append((k, v))
        else:
            lines.append(f"{_toml_key(str(k))} = {toml_value(v)}")
    for k, v in subs:
        lines.append("")
        lines.append(f"[{prefix}.{_toml_key(str(k))}]")
        _toml_table(lines, f"{prefix}.{_toml_key(str(k))}", v)


def to_toml(entries) -> str:
    by_section = {}
    for e in entries:
        by_section.setdefault(e.section, []).append(e)
    meta = {e.name: e for e in by_section.get("meta", [])}
    lines = [f"# hydroarc_jax controller export ({meta['controller'].value}); generated, do "
             f"not edit. Units in the comments; SI unless marked scaled."]
    for e in by_section.pop("meta"):
        lines.append(f"{e.name} = {toml_value(e.value)}  # "
                     + _toml_comment(f"{e.unit + ': ' if e.unit else ''}{e.description}"))
    for section, items in by_section.items():
        lines.append("")
        if section in ("provenance", "validation"):
            lines.append(f"# {_toml_comment(items[0].description)}")
            lines.append(f"[{section}]")
            val = items[0].value
            _toml_table(lines, section, val if isinstance(val, dict) else {"value": val})
            continue
        lines.append(f"[{section}]")
        for e in items:
            lines.append(f"# {_toml_comment(e.description)}")
            lines.append(f"{e.name} = {toml_value(e.value)}"
                         + (f"  # {_toml_comment(e.unit)}" if e.unit else ""))
    return "\n".join(lines) + "\n"


def _c_comment(text) -> str:
    """Text safe inside a C block comment under -Wall -Werror: printable ASCII only, no
    comment delimiters, no trigraphs, no line splices."""
    s = "".join(ch if 32 <= ord(ch) < 127 else "?" for ch in " ".join(str(text).split()))
    s = s.replace("\\", "/")
    while "*/" in s or "/*" in s or "??" in s:
        s = s.replace("*/", "* /").replace("/*", "/ *").replace("??", "? ?")
    return s


def _c_string(text) -> str:
    s = _c_comment(text).replace('"', "'")
    return f'"{s}"'


def _c_value(v) -> str:
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        s = _num(v)
        return f"({s})" if s.startswith("-") else s
    if isinstance(v, str):
        return _c_string(v)
    if isinstance(v, (list, tuple)):
        return "{ " + ", ".join(_c_value(x).strip("()") if isinstance(x, float) else _c_value(x)
                                for x in v) + " }"
    raise ValueError(f"cannot write {v!r} to C")


#: The one naming scheme of the constants of every C artifact (this module's c-header and
#: the generated controller, whose Structured Text uses the same names without the
#: ``HYDROARC_`` prefix): section prefix + upper-case name, then ``_i`` / ``_i_j`` for an
#: element of a vector / matrix. The sections below ``derived`` hold what only the
#: generated controller carries (its velocity estimator, measurement limits, status bits).
CONSTANT_PREFIX = {"meta": "", "gains": "", "adaptation": "", "scaling": "",
                   "reference_filter": "REF_", "plant": "PLANT_", "derived": "SCALED_",
                   "sensor": "SENSOR_", "limits": "LIMIT_", "status": "STATUS_"}


def constant_name(section: str, name: str, index=()) -> str:
    """The schema's name (without ``HYDROARC_``) of ``name`` in ``section``, element
    ``index`` (a tuple; empty for the whole quantity)."""
    return (CONSTANT_PREFIX[section] + name.upper()
            + "".join(f"_{int(i)}" for i in index))


def c_macro_name(e: Entry, index=()) -> str:
    return "HYDROARC_" + constant_name(e.section, e.name, index)


def _flatten(prefix, v, out):
    if isinstance(v, dict):
        for k, x in v.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), x, out)
    elif isinstance(v, (list, tuple)) and any(isinstance(x, (dict, list, tuple)) for x in v):
        for i, x in enumerate(v):
            _flatten(f"{prefix}[{i}]", x, out)
    else:
        out.append((prefix, v))
    return out


#: The gate's headline numbers a summary shows, where the validation record has them.
_HEADLINE = ("validated", "loss_tuned", "loss_initial", "reasons")


def validation_summary(validation) -> dict:
    """What the C header and the CSV carry of the validation record (the record itself goes
    to its own file, :func:`validation_record_path`): its sha256 (of the canonical JSON),
    the fingerprint where the record has one (the seal's sha256 over everything the gate
    judged, :mod:`hydroarc_jax.seal`), the gate's headline numbers (losses, the
    acceptance verdict and how many criteria failed) and any other top-level number."""
    out = {"record_sha256": jsonfiles.sha256_json(jsonfiles.to_jsonable(
        validation, nonfinite_as_null=True))}
    if not isinstance(validation, dict):
        return out
    seal_ = validation.get("seal")  # the gate's fingerprint of what it judged
    if isinstance(seal_, dict) and isinstance(seal_.get("sha256"), str):
        out["fingerprint"] = seal_["sha256"]
    for k, v in validation.items():
        if k in _HEADLINE or (isinstance(v, (int, float)) and not isinstance(v, bool)):
            if isinstance(v, (int, float, str, bool)) or (k == "reasons" and isinstance(v, list)):
                out[k] = "; ".join(map(str, v)) if isinstance(v, list) else v
    acc = validation.get("acceptance")
    if isinstance(acc, dict):
        if isinstance(acc.get("passed"), bool):
            out["acceptance_passed"] = acc["passed"]
        if isinstance(acc.get("summary"), str):
            out["acceptance_summary"] = acc["summary"]
        if isinstance(acc.get("failed"), list):
            out["acceptance_failed"] = len(acc["failed"])
    return out


def validation_record_path(out) -> Path:
    """Where a file export's validation record goes: beside it, ``NAME.validation.json``."""
    out = Path(out)
    return out.with_name(out.stem + ".validation.json")


def to_c_header(entries) -> str:
    """A C99 header of macros (scalars, string literals and brace initialisers), e.g.
    ``static const double gamma[HYDROARC_GAMMA_LEN] = HYDROARC_GAMMA;``."""
    meta = {e.name: e.value for e in entries if e.section == "meta"}
    lines = ["/*", f" * hydroarc_jax controller export: {_c_comment(meta['controller'])}."
             " Generated; do not edit.",
             " * SI units unless marked scaled (the paper's scaled state space, spec section 2).",
             " * Arrays are brace initialisers: static const double g[HYDROARC_GAMMA_LEN] ="
             " HYDROARC_GAMMA;"]
    if not meta["validated"]:
        lines.append(" * WARNING: these gains are NOT validated (exported with --force).")
    for key, v in _flatten("", next(e.value for e in entries if e.section == "provenance"), []):
        lines.append(f" * provenance {_c_comment(key)}: {_c_comment(v)}")
    val = [e.value for e in entries if e.section == "validation"]
    if val:  # the summary; the record itself is a file of its own (validation_record_path)
        for key, v in validation_summary(val[0]).items():
            lines.append(f" * validation {_c_comment(key)}: {_c_comment(v)}")
    lines += [" */", "#ifndef HYDROARC_EXPORT_H", "#define HYDROARC_EXPORT_H", ""]
    section = None
    for e in entries:
        if e.section in ("provenance", "validation"):
            continue
        if e.section != section:
            section = e.section
            lines.append(f"/* --- {section} --- */")
        name = c_macro_name(e)
        v = e.value
        comment = _c_comment(f"{e.unit + ': ' if e.unit else ''}{e.description}")
        if isinstance(v, list):
            rows = len(v)
            if isinstance(v[0], list):
                lines.append(f"#define {name}_ROWS {rows}")
                lines.append(f"#define {name}_COLS {len(v[0])}")
            else:
                lines.append(f"#define {name}_LEN {rows}")
        lines.append(f"/* {comment} */")
        lines.append(f"#define {name} {_c_value(v)}")
        if isinstance(v, list):  # and element by element, the generated controller's names
            for idx in np.ndindex(np.shape(v)):
                x = v[idx[0]] if len(idx) == 1 else v[idx[0]][idx[1]]
                lines.append(f"#define {c_macro_name(e, idx)} {_c_value(x)}")
    # A declaration, so that the header alone is not an empty translation unit (-pedantic).
    lines += ["", "enum hydroarc_export_info { HYDROARC_EXPORT_FORMAT_VERSION = 1 };", "",
              "#endif /* HYDROARC_EXPORT_H */", ""]
    return "\n".join(lines)


def to_csv(entries) -> str:
    """One row per number: section, name, index ("" for a scalar, "i" or "i,j"), value,
    unit, description. Provenance and validation rows hold their flattened keys."""
    buf = _stdio.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["section", "name", "index", "value", "unit", "description"])

    def cell(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float):
            return _num(v)
        if v is None:
            return ""
        return str(v)

    for e in entries:
        if e.section in ("provenance", "validation"):
            value = validation_summary(e.value) if e.section == "validation" else e.value
            for key, v in _flatten("", value, []):
                if isinstance(v, (list, tuple)):
                    v = json.dumps(jsonfiles.to_jsonable(v))
                w.writerow([e.section, key, "", cell(v), "", ""])
            continue
        v = e.value
        if isinstance(v, list):
            for i, x in enumerate(v):
                if isinstance(x, list):
                    for j, y in enumerate(x):
                        w.writerow([e.section, e.name, f"{i},{j}", cell(y), e.unit, e.description])
                else:
                    w.writerow([e.section, e.name, str(i), cell(x), e.unit, e.description])
        else:
            w.writerow([e.section, e.name, "", cell(v), e.unit, e.description])
    return buf.getvalue()


RENDERERS = {"json": to_json, "toml": to_toml, "c-header": to_c_header, "csv": to_csv}


def render(entries, fmt: str) -> str:
    try:
        return RENDERERS[fmt](entries)
    except KeyError:
        raise InputError(f"unknown format {fmt!r}; valid: {', '.join(FORMATS)}",
                         field="--format") from None


def export_gains(gains_path, fmt: str, out=None, params_path=None, Ts: float | None = None,
                 force: bool = False) -> str:
    """Build, render and (if ``out``) atomically write an export. Returns the text.

    Everything is checked and rendered before the file is touched, so bad input or a
    refused export leaves ``out`` as it was.
    """
    if fmt not in FORMATS:
        raise InputError(f"unknown format {fmt!r}; valid: {', '.join(FORMATS)}",
                         field="--format")
    entries = build_export(gains_path, params_path, Ts, force)
    if fmt == "c-header":
        check_c_float_range(entries)
    text = render(entries, fmt)
    if out is not None:
        out = Path(out)
        if out.is_dir():
            raise InputError("is a folder; give a file name", path=out)
        val = [e.value for e in entries if e.section == "validation"]
        if val:  # the full record, beside the export (the header and CSV hold a summary)
            jsonfiles.write_atomic(validation_record_path(out), jsonfiles.dumps(
                {"format": "hydroarc.validation-record", "version": 1,
                 "export": out.name, "summary": validation_summary(val[0]),
                 "validation": val[0]}))
        jsonfiles.write_atomic(out, text)
    return text
