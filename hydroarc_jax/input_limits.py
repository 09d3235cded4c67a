"""Every limit on user input, in one place, each with its reason, and the checks of flags
against them.

The CLI and the file readers check inputs against these bounds *before* any computation, and
raise :class:`hydroarc_jax.errors.InputError` (exit code 2) naming the flag or the file and
field.
The bounds are wide: they reject values that no real swing arm, valve or test rig has and that
would make the numerics overflow, divide by zero or allocate without bound, not values that are
merely unusual (a stiff oil that makes RK4 diverge is still accepted, and reported as a
divergence with exit code 1).

The README's "Exit codes and failure guarantees" section lists them; ``tests/test_failures*``
check them.
"""

from __future__ import annotations

import math

from .errors import InputError, shown
from .params import PAYLOAD_RANGE_KG

# -- time -----------------------------------------------------------------------------------

#: Shortest simulated duration, s: ten 1 ms control periods. Below that the rollout has no
#: sample to measure (``--duration 1e-4`` gave an empty scan) and the velocity estimator's
#: 10 ms backward-difference window is not filled.
MIN_DURATION_S = 0.01
#: Longest simulated duration, s: ten minutes at 1 kHz is 600 000 steps; the recorded series
#: alone is then 58 MB per rollout, and the longest experiment of the paper is 16 s.
MAX_DURATION_S = 600.0
#: Control period Ts of an export, s: from 10 us (100 kHz, beyond any servo-valve drive) to
#: 0.1 s (a 10 Hz valve is not controlled at 10 Hz); outside it the reference filter's
#: zero-order-hold discretisation underflows or is meaningless.
TS_RANGE_S = (1e-5, 0.1)

# -- randomness -----------------------------------------------------------------------------

#: Noise seeds are 0 .. 2**32 - 1: every generator the package uses (JAX keys, NumPy) takes
#: a 32-bit seed without wrapping or overflowing (2**63 overflowed a C long).
SEED_RANGE = (0, 2**32 - 1)
#: Largest number of noise seeds per scenario (--seeds, --heldout-seeds): each seed is one
#: more rollout per scenario and grid point; 1000 already gives a 3 % Monte-Carlo spread.
MAX_SEEDS = 1000

# -- payload --------------------------------------------------------------------------------

#: Absolute payload bounds, kg, even with --allow-payload-outside: 10x the arm's 45 kg rating.
#: Beyond that the point-mass inertia model (J1 = 3.2 kg m^2 per kg) describes no real load.
PAYLOAD_HARD_RANGE_KG = (0.0, 450.0)

# -- sizes ----------------------------------------------------------------------------------

#: Largest JSON input (parameters, gains, checkpoints), bytes. A parameter or gains file is
#: about 2 kB, a checkpoint of 10 000 iterations about 3 MB.
MAX_JSON_BYTES = 32 * 1024 * 1024
#: Deepest nesting of a JSON input. The files of this package nest 4 levels; 100 000 levels
#: made the decoder recurse out of the stack.
MAX_JSON_DEPTH = 64
#: Longest integer literal in a JSON input, digits: a float64 holds at most 309 integer
#: digits (a 400-digit integer overflowed float(), 5000 digits Python's int parser).
MAX_JSON_INT_DIGITS = 300
#: Largest gain grid of a sweep (points, product of the COUNTs) and largest number of
#: rollouts (points x payloads x experiments x seeds): about 2 hours of 4 s rollouts on 2
#: CPU cores; larger grids are split into several sweeps.
MAX_GRID_POINTS = 100_000
MAX_SWEEP_ROLLOUTS = 1_000_000
#: Grid points per device per vmapped call (--chunk-size): memory grows linearly with it.
MAX_CHUNK_SIZE = 4096

# -- plant parameters (SI) ------------------------------------------------------------------

#: Field -> (low, high, reason). Values outside are refused when a parameter file is read.
PLANT_RANGES = {
    "a": (1e-3, 100.0, "a linkage arm between 1 mm and 100 m"),
    "b": (1e-3, 100.0, "a linkage arm between 1 mm and 100 m"),
    "L0": (1e-3, 100.0, "a pin-to-pin length between 1 mm and 100 m"),
    "stroke": (1e-3, 100.0, "a stroke between 1 mm and 100 m"),
    "J0": (1e-6, 1e7, "an arm inertia up to 1e7 kg m^2"),
    "payload_kg": (*PAYLOAD_HARD_RANGE_KG, "10x the arm's rating"),
    "A1": (1e-7, 1.0, "a piston area between 0.1 mm^2 and 1 m^2"),
    "A2": (1e-7, 1.0, "an annulus area between 0.1 mm^2 and 1 m^2"),
    "Vh1": (1e-9, 10.0, "a chamber volume between 1 mm^3 and 10 m^3"),
    "Vh2": (1e-9, 10.0, "a chamber volume between 1 mm^3 and 10 m^3"),
    "beta_e": (1e6, 1e12, "a bulk modulus between 1 MPa (mostly air) and 1e12 Pa (6x steel)"),
    "Ps": (1e3, 1e9, "a supply pressure up to 1000 MPa (10x the highest industrial "
                     "hydraulics)"),
    "Pr": (0.0, 1e9, "a return pressure below the supply's limit"),
    "Ctm": (0.0, 1e-8, "a leakage of at most 1e-8 m^3/(s Pa) (70 l/s at 7 MPa)"),
    "Cem1": (0.0, 1e-8, "a leakage of at most 1e-8 m^3/(s Pa) (70 l/s at 7 MPa)"),
    "Cem2": (0.0, 1e-8, "a leakage of at most 1e-8 m^3/(s Pa) (70 l/s at 7 MPa)"),
    "kq1": (1e-12, 1e-4, "a flow gain between 1e-12 and 1e-4 m^3/(s sqrt(Pa) V) (the "
                         "model divides by it)"),
    "kq2": (1e-12, 1e-4, "a flow gain between 1e-12 and 1e-4 m^3/(s sqrt(Pa) V) (the "
                         "model divides by it)"),
    "u_max": (1e-3, 1e3, "a valve command limit between 1 mV and 1 kV"),
    "valve_hz": (1e-2, 1e5, "a valve bandwidth between 0.01 Hz and 100 kHz"),
    "valve_zeta": (1e-3, 1e3, "a valve damping ratio between 0.001 and 1000"),
    "valve_offset": (-1e3, 1e3, "a null offset within the largest valve command limit"),
    "dp_laminar": (1.0, 1e9, "a laminar band between 1 Pa and the supply's limit"),
    "Fc": (0.0, 1e8, "a friction force up to 1e8 N"),
    "Fs": (0.0, 1e8, "a friction force up to 1e8 N"),
    "vs": (1e-7, 10.0, "a Stribeck velocity between 0.1 um/s and 10 m/s"),
    "b_v": (0.0, 1e9, "a viscous coefficient up to 1e9 N s/m"),
    "eps_v": (1e-10, 1.0, "a sign-smoothing velocity between 1e-10 and 1 m/s"),
    "f_dist": (-1e8, 1e8, "an external force within 1e8 N"),
    "stop_k": (1.0, 1e13, "an end-stop stiffness between 1 N/m and 1e13 N/m"),
    "stop_c": (1.0, 1e10, "an end-stop damping between 1 and 1e10 N s/m"),
}
#: The linkage triangle (a, b, L0 + x) must stay this far from folding flat over the stroke:
#: |cos(phi)| <= this at x = 0 and x = stroke (at 1 the joint angle's derivative, and the
#: effective mass the rod sees, are infinite or zero).
MAX_ABS_LINKAGE_COSINE = 0.999

# -- gains ----------------------------------------------------------------------------------

#: Reference-filter bandwidth wf, rad/s: (s + wf)^3 with wf above 1e4 rad/s (1.6 kHz, past the
#: 1 kHz sampling) is no filter, and wf = 1e300 overflowed its coefficients wf^3 to inf.
WF_RANGE = (1e-3, 1e4)


def check_range(value: float, lo: float, hi: float, what: str, reason: str = ""):
    """None if lo <= value <= hi (finite), else the text of the refusal."""
    if not (isinstance(value, (int, float)) and math.isfinite(value)):
        return f"must be a finite number, got {value!r}"
    if lo <= value <= hi:
        return None
    why = f" ({reason})" if reason else ""
    return f"{what} = {value!r} is outside {lo:g} .. {hi:g}{why}"


# -- scenario inputs -----------------------------------------------------------------------

def check_payloads(values, allow_outside: bool = False, field: str = "--payloads-kg") -> list:
    """Payloads in kg, checked against the arm's rating :data:`PAYLOAD_RANGE_KG`.

    Negative or non-finite payloads are always an error; payloads outside the rating are an
    error unless ``allow_outside`` (the caller then warns). Returns a list of floats.
    """
    vals = [float(v) for v in values]
    if not vals:
        raise InputError("no payloads given", field=field)
    # a repeated payload would weigh its scenarios twice in every mean, silently
    check_distinct([v for v in vals if math.isfinite(v)], field, " kg")
    lo, hi = PAYLOAD_RANGE_KG
    hard_lo, hard_hi = PAYLOAD_HARD_RANGE_KG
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


# -- checks of flags against these limits, before any computation ------------------------

def list_items(text, field: str) -> list:
    """The items of a comma-separated flag value (``"fast-p2p,sine"``), stripped. An empty
    item (``0,,45``, a trailing comma) or one given twice (``0,0,0,45``: a repeated payload
    would weigh its scenarios twice, silently) is an :class:`InputError` naming the flag."""
    items = [t.strip() for t in str(text).split(",")]
    if not any(items):
        raise InputError("nothing given", field=field)
    if "" in items:
        raise InputError(f"an empty item in {shown(text)} (two commas, or one at an end)",
                         field=field)
    seen = set()
    for t in items:
        if t in seen:
            raise InputError(f"{t!r} is given {items.count(t)} times in {shown(text)}; give "
                             f"each item once", field=field)
        seen.add(t)
    return items


def check_distinct(values, field: str, unit: str = "") -> list:
    """``values`` (numbers) with none given twice (``0, 0.0``), else :class:`InputError`."""
    vals = [float(v) for v in values]
    for i, v in enumerate(vals):
        if v in vals[:i]:
            raise InputError(f"{v:g}{unit} is given {vals.count(v)} times; give each value "
                             f"once", field=field)
    return vals


def check_duration(value, field: str = "--duration", allow_none: bool = True):
    """A simulated duration in s within :data:`MIN_DURATION_S` ..
    :data:`MAX_DURATION_S`; returns it as a float (or None when allowed)."""
    if value is None and allow_none:
        return None
    lo, hi = MIN_DURATION_S, MAX_DURATION_S
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"expected a duration in seconds, got {shown(value)}", field=field) from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise InputError(f"must be {lo:g} .. {hi:g} s, got {shown(value)} (at least ten 1 ms "
                         f"control periods; at most ten minutes at 1 kHz)", field=field)
    return v


def check_seed(value, field: str = "--seed") -> int:
    """A noise seed within :data:`SEED_RANGE` (32 bits: every generator takes it)."""
    lo, hi = SEED_RANGE
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise InputError(f"must be an integer {lo} .. {hi} (a 32-bit seed), got "
                         f"{shown(value)}", field=field)
    return value


def check_count(value, field: str, hi: int, lo: int = 1, reason: str = "") -> int:
    """An integer count lo .. hi (seeds, iterations, grid points, chunk sizes)."""
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        why = f" ({reason})" if reason else ""
        raise InputError(f"must be an integer {lo} .. {hi}{why}, got {shown(value)}",
                         field=field)
    return value


def check_control_period(value, path=None, field: str = "--ts") -> float:
    """A control period Ts in s within :data:`TS_RANGE_S`."""
    lo, hi = TS_RANGE_S
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"expected a number of seconds, got {shown(value)}", path, field)
    try:
        v = float(value)
    except OverflowError:
        v = math.inf
    if not (math.isfinite(v) and lo <= v <= hi):
        raise InputError(f"the control period must be {lo:g} .. {hi:g} s, got {shown(value)} "
                         f"(beyond, the reference filter's discretisation underflows or is "
                         f"meaningless)", path, field)
    return v
