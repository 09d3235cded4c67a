"""The paper's comparison (Section IV.4): ARC1, ARC2 and PID+FF on its four experiments,
and the valve-aware ARC1-V (``arc1v``, issue 14) beside them.

:func:`run_comparison` simulates every (experiment, payload) case of the paper for each
controller on the truth plant and returns the summary records;
:func:`comparison_markdown` puts our numbers beside the paper's statements, a summary table
of every controller over every case, checks the paper's ordering ARC1 <= ARC2 < PID and
gives ARC1-V's errors against ARC1's, without adjusting anything.
"""

from __future__ import annotations

import numpy as np

from .experiments import get_experiment
from .params import SensorParams

# The simulation (JAX) is imported by the functions that run it, so that the CLI's parser can
# read the names below without starting JAX.

#: The paper's experiments: (experiment, payload kg).
PAPER_CASES = (("slow-p2p", 0.0), ("slow-p2p", 45.0), ("fast-p2p", 0.0), ("sine", 45.0))
#: The compared controllers, by default (``hydroarc compare --controllers``).
CONTROLLERS = ("arc1", "arc1v", "arc2", "pid")
#: The paper's three, whose ordering ARC1 <= ARC2 < PID the report checks.
PAPER_CONTROLLERS = ("arc1", "arc2", "pid")
#: How the report names a controller.
LABELS = {"arc1": "ARC1", "arc2": "ARC2", "pid": "PID+FF", "arc1v": "ARC1-V", "arc2v": "ARC2-V"}


def check_controllers(controllers) -> tuple:
    """``controllers`` as a tuple of registry names, in the given order, without repeats;
    ValueError naming the unknown one (and the valid names) or an empty list."""
    from .controllers import CONTROLLER_NAMES

    out = tuple(dict.fromkeys(str(c).strip() for c in controllers))
    if not out or "" in out:
        raise ValueError("at least one controller is needed (an empty name was given)")
    bad = [c for c in out if c not in CONTROLLER_NAMES]
    if bad:
        raise ValueError(f"unknown controller {bad[0]!r}; valid: {', '.join(CONTROLLER_NAMES)}")
    return out


def periodicity_MPa(series: dict, period_s: float, Ts: float = 1e-3) -> float:
    """max |p(t) - p(t - period)| over the last period, both chambers (MPa): how close the
    pressures are to a periodic orbit at the end of a periodic experiment."""
    n = int(round(period_s / Ts))
    worst = 0.0
    for ch in ("p1", "p2"):
        p = series[ch]
        if p.shape[0] >= 2 * n:
            worst = max(worst, float(np.max(np.abs(p[-n:] - p[-2 * n:-n]))))
    return worst / 1e6


def run_comparison(params=None, gains: dict | None = None, seed: int = 0,
                   duration: float | None = None, cases=PAPER_CASES, progress=None,
                   controllers=CONTROLLERS, config=None):
    """Simulate each case for each controller of ``controllers`` (registry names, default
    :data:`CONTROLLERS`). ``gains`` maps controller -> gains (missing: its bundled defaults,
    ``data/gains_arc1v.json`` for arc1v). ``config``: the truth plant's structure (for a
    params.json, ``plant_files.plant_config_from_params(path)``: its model block; None: the
    default first-order valve). Returns (records, series) with
    series[(experiment, payload)][ctrl]."""
    from .plant import PlantConfig
    from .simulate import simulate

    config = config if config is not None else PlantConfig()

    controllers = check_controllers(controllers)
    gains = gains or {}
    records, series = [], {}
    for exp, payload in cases:
        for ctrl in controllers:
            res = simulate(ctrl, exp, payload, params=params, gains=gains.get(ctrl), seed=seed,
                           duration=duration, config=config)
            rec = dict(res.summary)
            if exp == "sine":
                rec["pressure_periodicity_MPa"] = periodicity_MPa(res.series, 4.0)
            records.append(rec)
            series.setdefault((exp, payload), {})[ctrl] = res.series
            if progress is not None:
                progress(rec)
    return records, series


def _cases(records) -> list:
    cases = []
    for r in records:
        key = (r["experiment"], r["payload_kg"])
        if key not in cases:
            cases.append(key)
    return cases


def _controllers(records) -> list:
    return list(dict.fromkeys(r["controller"] for r in records))


def summary_table(records) -> list:
    """Markdown lines: one row per controller, max / RMS error (mm) per case, and the
    saturated share; every number straight from the records."""
    cases, ctrls = _cases(records), _controllers(records)
    by = {(r["controller"], r["experiment"], r["payload_kg"]): r for r in records}
    head = "| controller | " + " | ".join(f"{e} {p:g} kg max / RMS (mm)" for e, p in cases) \
        + " | saturated (max over cases) |"
    lines = [head, "|---|" + "---|" * len(cases) + "---|"]
    for c in ctrls:
        cells, sat = [], 0.0
        for e, p in cases:
            r = by.get((c, e, p))
            if r is None:
                cells.append("-")
                continue
            cells.append(f"{r['max_error_m'] * 1e3:.2f} / {r['rms_error_m'] * 1e3:.2f}"
                         + (" (diverged)" if r["diverged"] else ""))
            sat = max(sat, r["saturation_fraction"])
        lines.append(f"| {LABELS.get(c, c)} | " + " | ".join(cells) + f" | {100 * sat:.1f} % |")
    return lines


def _ordering(vals: dict) -> str:
    a1, a2, pid = vals["arc1"], vals["arc2"], vals["pid"]
    ok = a1 <= a2 < pid
    return f"{'holds' if ok else 'does NOT hold'} ({a1:.3f} / {a2:.3f} / {pid:.3f} mm)"


def comparison_markdown(records, gains_note: str = "", params=None) -> str:
    """Our numbers beside the paper's statements, per experiment. ``params`` is the plant
    the records were simulated on (None: the bundled one), described from its values."""
    from . import plant_files
    from .plant import PlantConfig
    from .simulate import describe_setup

    params = params if params is not None else plant_files.load_params()
    ctrls = _controllers(records)
    names = [LABELS.get(c, c) for c in ctrls]
    title = ", ".join(names[:-1]) + " and " + names[-1] if len(names) > 1 else names[0]
    lines = [f"# {title} on the paper's experiments", "",
             f"Truth plant: {describe_setup(params, PlantConfig(), SensorParams())} (the valve "
             "is ignored by the ARC design). Errors are x - x1d on the true position (x1d: the "
             "(s+wf)^3-filtered reference). Nothing here is tuned to match the paper.", ""]
    if gains_note:
        lines += [gains_note, ""]
    lines += ["## Summary", ""] + summary_table(records) + [""]
    for exp, payload in _cases(records):
        rows = [r for r in records if (r["experiment"], r["payload_kg"]) == (exp, payload)]
        by = {r["controller"]: r for r in rows}
        lines += [f"## {exp}, payload {payload:g} kg", "",
                  *([f"Paper: {get_experiment(exp).paper_result}.", ""]
                    if get_experiment(exp).paper_result else []),
                  "| controller | max error (mm) | RMS error (mm) | final error (mm) | max abs u (V) "
                  "| saturated | p1 range (MPa) | p2 range (MPa) | diverged |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            lines.append(
                f"| {r['controller']} | {r['max_error_m']*1e3:.3f} | {r['rms_error_m']*1e3:.3f} "
                f"| {r['final_error_m']*1e3:.3f} | {r['max_abs_u_V']:.2f} "
                f"| {100*r['saturation_fraction']:.1f} % "
                f"| {r['p1_min_Pa']/1e6:.2f} .. {r['p1_max_Pa']/1e6:.2f} "
                f"| {r['p2_min_Pa']/1e6:.2f} .. {r['p2_max_Pa']/1e6:.2f} "
                f"| {'yes, step ' + str(r['diverged_step']) if r['diverged'] else 'no'} |")
        lines.append("")
        if all(c in by for c in PAPER_CONTROLLERS):
            mx = {c: by[c]["max_error_m"] * 1e3 for c in PAPER_CONTROLLERS}
            rms = {c: by[c]["rms_error_m"] * 1e3 for c in PAPER_CONTROLLERS}
            lines.append(f"- ARC1 <= ARC2 < PID on max error: {_ordering(mx)}")
            lines.append(f"- ARC1 <= ARC2 < PID on RMS error: {_ordering(rms)}")
            lines.append(f"- PID / ARC1 ratio: max {mx['pid']/mx['arc1']:.1f}x, "
                         f"RMS {rms['pid']/rms['arc1']:.1f}x (paper headline: more than 10x)")
        for v, base in (("arc1v", "arc1"), ("arc2v", "arc2")):
            if v in by and base in by:
                a, b = by[v], by[base]
                lines.append(
                    f"- {LABELS[v]} against {LABELS[base]}: max error "
                    f"{a['max_error_m'] * 1e3:.3f} / {b['max_error_m'] * 1e3:.3f} mm "
                    f"({a['max_error_m'] / b['max_error_m']:.2f}x), RMS "
                    f"{a['rms_error_m'] * 1e3:.3f} / {b['rms_error_m'] * 1e3:.3f} mm "
                    f"({a['rms_error_m'] / b['rms_error_m']:.2f}x)")
        if exp == "sine":
            per = ", ".join(f"{r['controller']} {r.get('pressure_periodicity_MPa', float('nan')):.3f}"
                            for r in rows)
            lines.append(f"- pressure periodicity, max |p(t) - p(t - 4 s)| over the last period "
                         f"(MPa): {per}")
        lines.append("")
    return "\n".join(lines)
