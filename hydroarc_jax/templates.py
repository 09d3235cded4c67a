"""Plant-file templates: every field with its unit, meaning and plausible range.

``hydroarc params new --geometry KIND`` writes :func:`params_template` as a file a user
edits. The help sits beside the values in ``"_doc"`` objects, one per block: JSON has no
comments, and a help text in the same file cannot drift from the file the way a separate
commented TOML twin would (the loader ignores every key that starts with ``_``). The values
are defaults that simulate stably with the bundled gains.
"""

from __future__ import annotations

import math

from .axis import Axis, Gravity
from .params import NUMERIC_FIELDS, PlantParams

TEMPLATE_KINDS = ("swing_arm", "linear", "table")

#: field -> (unit, meaning, plausible range). ``J0``'s unit depends on the kind (see below).
FIELD_DOCS = {
    "a": ("m", "linkage: joint to the cylinder's base pivot", "0.1 .. 5"),
    "b": ("m", "linkage: joint to the cylinder's rod-end pivot on the arm", "0.05 .. 2"),
    "L0": ("m", "pin-to-pin length of the cylinder fully retracted (x = 0)",
           "|a - b| < L0, L0 + stroke < a + b"),
    "stroke": ("m", "the cylinder's stroke (datasheet)", "0.05 .. 2"),
    "J0": ("kg m^2", "the arm's inertia about the joint without payload", "1 .. 1e5"),
    "payload_kg": ("kg", "payload mass of the nominal plant (the controller treats it as "
                   "unknown; commands set it per scenario)", "0 .. 45 (the rated range)"),
    "A1": ("m^2", "piston (cap-side) area: pi bore^2 / 4", "1e-4 .. 0.05"),
    "A2": ("m^2", "annulus (rod-side) area: pi (bore^2 - rod^2) / 4; smaller than A1",
           "0.3 .. 0.9 x A1"),
    "Vh1": ("m^3", "cap-side oil volume at x = 0: hoses, manifold, cushion (dead volume)",
            "0.02 .. 20 x A1 stroke"),
    "Vh2": ("m^3", "rod-side oil volume at x = 0: swept volume A2 stroke plus dead volume",
            "A2 stroke + 0.02 .. 20 x A2 stroke"),
    "beta_e": ("Pa", "effective bulk modulus of oil, hoses and entrained air",
               "1e8 .. 1.2e9 (mineral oil 1.4e9 without air)"),
    "Ps": ("Pa", "supply pressure, gauge", "0.5e6 .. 42e6"),
    "Pr": ("Pa", "return (tank) pressure, gauge", "0 .. 0.3 x Ps"),
    "Ctm": ("m^3/(s Pa)", "internal leakage across the piston", "0 .. 1e-11"),
    "Cem1": ("m^3/(s Pa)", "external leakage of the cap side", "0 .. 1e-11"),
    "Cem2": ("m^3/(s Pa)", "external leakage of the rod side", "0 .. 1e-11"),
    "kq1": ("m^3/(s sqrt(Pa) V)", "valve flow gain to/from the cap side: rated flow / (u_max "
            "sqrt(rated drop per land)); identified from logs", "1e-9 .. 1e-6"),
    "kq2": ("m^3/(s sqrt(Pa) V)", "valve flow gain to/from the rod side", "1e-9 .. 1e-6"),
    "u_max": ("V", "valve command saturation", "10 (a +-10 V valve)"),
    "valve_hz": ("Hz", "valve bandwidth (-3 dB or 90 deg phase, datasheet at the operating "
                 "amplitude)", "above the hydraulic natural frequency; 5 .. 200"),
    "valve_zeta": ("-", "valve damping (second-order valve model only)", "0.5 .. 1"),
    "valve_offset": ("V", "spool null offset (identification fits it)", "-0.5 .. 0.5"),
    "dp_laminar": ("Pa", "width of the smoothed orifice law near zero drop (numerics)",
                   "1e4 .. 5e4"),
    "Fc": ("N", "Coulomb friction", "0 .. 0.05 x A1 Ps"),
    "Fs": ("N", "static (breakaway) friction, >= Fc", "Fc .. 2 Fc"),
    "vs": ("m/s", "Stribeck velocity", "0.001 .. 0.05"),
    "b_v": ("N s/m", "viscous friction", "0 .. 1e5"),
    "eps_v": ("m/s", "velocity that smooths the friction's sign (numerics)", "1e-5 .. 1e-3"),
    "f_dist": ("N", "constant external force on the rod (positive pushes it out)",
               "|f_dist| < 0.8 x A2 (Ps - Pr)"),
    "stop_k": ("N/m", "end-stop stiffness (acts only past 0 and stroke)", "1e7 .. 1e9"),
    "stop_c": ("N s/m", "end-stop damping", "1e4 .. 1e6"),
}
#: What J0 means on a linear axis.
LINEAR_J0_DOC = ("kg", "the moving mass without payload: rod, piston, slide, tooling",
                 "1 .. 1e5")

GEOMETRY_DOCS = {
    "swing_arm": {
        "kind": "swing_arm: the cylinder swings an arm about a joint through the triangle "
                "(a, b, L0 + x); q(x) = phi(L0 + x) - phi(L0)",
        "payload_arm": "m: the payload's distance from the joint (J1 = payload_kg "
                       "payload_arm^2; gravity acts there too); leave it out for the paper's "
                       "sqrt(3.2) = 1.789 m; plausible 0.1 .. 5",
    },
    "linear": {
        "kind": "linear: the rod drives the load directly (a press, a slide, a lift): q = x; "
                "params.J0 is the moving mass in kg and the payload adds its mass; the "
                "triangle a, b, L0 is not used",
    },
    "table": {
        "kind": "table: a measured lever curve, the joint angle against the rod position, "
                "interpolated by a C2 cubic spline (not-a-knot ends); it must cover 0 .. "
                "stroke and its slope must not vanish there",
        "x": "m: rod positions, strictly increasing, at least 3 (from 4 on: not-a-knot ends)",
        "q": "rad: the joint angle at each x (or give 'q_deg' in degrees instead)",
        "payload_arm": "m: the payload's distance from the joint (as for swing_arm)",
    },
}

GRAVITY_DOC = {
    "_what": "gravity in the plane of motion. Leave the block out, or write \"gravity\": "
             "\"horizontal\", for an arm that swings in a horizontal plane (the paper's).",
    "angle0_deg": "deg: the arm's elevation above the horizontal at q = 0 (x = 0 for the "
                  "swing arm); a linear axis: its incline, 90 = vertical with the rod "
                  "extending upwards",
    "arm_mass_kg": "kg: the arm's own mass (rotary kinds; the controller knows it and "
                   "compensates its weight; the payload's weight is left to the adaptation)",
    "arm_com_m": "m: the arm's centre of mass from the joint",
    "g": "m/s^2: gravitational acceleration (default 9.80665)",
    "sense": "+1 if extending the rod raises the arm, -1 if it lowers it",
}


def _numeric_block(params: PlantParams, kind: str) -> dict:
    skip = ("a", "b", "L0") if kind != "swing_arm" else ()
    vals = {k: float(getattr(params, k)) for k in NUMERIC_FIELDS if k not in skip}
    docs = {}
    for k in vals:
        unit, meaning, rng = LINEAR_J0_DOC if (k == "J0" and kind == "linear") else FIELD_DOCS[k]
        docs[k] = f"{unit}: {meaning}; plausible {rng}"
    return {"_doc": docs, **vals}


def template_params(kind: str) -> PlantParams:
    """The template's plant for ``kind`` (numbers that simulate with the bundled gains)."""
    if kind == "swing_arm":
        return PlantParams()
    if kind == "linear":
        # A heavy slide: 3000 kg keeps the hydraulic resonance (about 4 Hz) in the paper
        # arm's range, so the bundled gains and moves run on it unchanged.
        return PlantParams(J0=3000.0, axis=Axis(kind="linear"))
    if kind == "table":
        # The paper's arm measured every 10 mm: the curve a user would bring from CAD or a
        # protractor, with its J0.
        from .plausibility import _lever

        arm = PlantParams()
        xs = [round(-0.01 + 0.01 * i, 4) for i in range(31)]
        qs, _ = _lever(arm, xs)
        return arm._replace(axis=Axis(kind="table", table_x=tuple(xs),
                                      table_q=tuple(round(float(q), 6) for q in qs)))
    raise ValueError(f"unknown template kind {kind!r}; valid: {', '.join(TEMPLATE_KINDS)}")


def params_template(kind: str) -> dict:
    """The complete, documented params document of a ``kind`` axis (see the module note)."""
    from .plant_files import PARAMS_FORMAT, axis_document

    p = template_params(kind)
    blocks = axis_document(p.axis)
    geo = blocks.get("geometry", {"kind": kind})
    geo = {"_doc": GEOMETRY_DOCS[kind], **geo}
    if kind == "table":
        geo["q_deg"] = [round(math.degrees(q), 4) for q in geo.pop("q")]
    return {
        "format": PARAMS_FORMAT, "version": 1, "units": "SI",
        "_doc": {
            "what": f"a {kind} axis for hydroarc; every value is SI; edit the numbers, then run "
                    "`hydroarc params check FILE`. Keys starting with '_' are help and ignored.",
            "gravity": GRAVITY_DOC,
            "gravity_example": {"angle0_deg": -30.0, "arm_mass_kg": 50.0, "arm_com_m": 0.8}
            if kind != "linear" else {"angle0_deg": 90.0},
            "docs": "docs/your_machine.md walks from a datasheet to these numbers",
        },
        "geometry": geo,
        "gravity": "horizontal",
        "params": _numeric_block(p, kind),
    }


def gravity_of(angle0_deg: float, arm_mass_kg: float = 0.0, arm_com_m: float = 0.0,
               g: float = 9.80665, sense: float = 1.0) -> Gravity:
    """A :class:`~hydroarc_jax.axis.Gravity` from the file's units (degrees)."""
    return Gravity(math.radians(angle0_deg), arm_mass_kg, arm_com_m, g, sense)
