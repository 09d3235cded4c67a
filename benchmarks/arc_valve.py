"""The valve-aware ARC (arc1v) against the paper's ARC1 on fast-p2p, with the commissioning
numbers: tracking, chatter, standstill, at the nominal valve and at 0.7x / 1.3x of the
bandwidth the controller assumes.

Default plant (data/plant_params.json: 10 Hz first-order valve, friction), spec sensor noise,
fast-p2p full length (4 s; the hold window is 1.57 .. 4 s), payloads 0, 15, 22.5, 30, 45 kg,
noise seeds 1000 and 1001 (the acceptance gate's held-out seeds), the real valve at 1.0x,
0.7x and 1.3x the plant file's valve_hz (the controller always assumes the plant file's).

    PYTHONPATH=. .venv/bin/python benchmarks/arc_valve.py --out benchmarks/results/arc_valve.json
    (--extra NAME=GAINS.json adds a gains file, e.g. a tuned one; --quick: one seed, nominal valve)

Every number is a mean over the seeds; "max error" is the settled max |x - x1d| (from 0.2 s,
the start of the move; rollout.SETTLE_S). The ratios are against the paper gains' ARC1 on the
same scenarios: mean max error over 0/15/30/45 kg, and chatter (du_rms) averaged the same way.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from functools import partial
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import hydroarc_jax  # noqa: E402,F401
from hydroarc_jax import gains_files, jsonfiles, plant_files  # noqa: E402
from hydroarc_jax.controllers import make_controller  # noqa: E402
from hydroarc_jax.params import ArcValveGains, SensorParams  # noqa: E402
from hydroarc_jax.plant import PlantConfig  # noqa: E402
from hydroarc_jax.rollout import rollout  # noqa: E402
from hydroarc_jax.scenarios import make_batch  # noqa: E402

PAYLOADS = (0.0, 15.0, 22.5, 30.0, 45.0)
RATIO_PAYLOADS = (0.0, 15.0, 30.0, 45.0)  # the mean
VALVES = (1.0, 0.7, 1.3)
SEEDS = (1000, 1001)
FIELDS = ("max_error_settled", "du_rms", "hold_u_std", "hold_p2_pp", "hold_osc_amp",
          "hold_osc_hz", "saturation_fraction", "diverged")


@partial(jax.jit, static_argnames=("controller", "opts"))
def _metrics(controller, gains, model, batch, opts=(), sp=SensorParams()):
    ctrl = make_controller(controller, gains, model, **dict(opts))

    def one(truth, s0, x_ref, noise):
        return rollout(ctrl, truth, s0, x_ref, noise, sp, PlantConfig(), record=False)[1]

    return jax.vmap(one)(batch.truth, batch.state0, batch.x_ref, batch.noise)


def gain_sets(extra=()):
    """(label, controller, gains, options) of every compared set."""
    paper = gains_files.load_gains(None, "arc1")[1]
    v = gains_files.load_gains(None, "arc1v")[1]
    high = v._replace(kp=50.0, k2s=50.0, k3s=50.0)
    # the tuner's starting point: the best point of a grid under the same limits
    grid = v._replace(kp=30.0, k2s=30.0, k3s=30.0, k4=16.0, deriv_hz=15.0,
                      gamma=(0.01, 0.003) + tuple(v.gamma[2:]))
    step_at_paper = ArcValveGains(**paper._asdict(), k4=62.83, deriv_hz=v.deriv_hz)
    sets = [
        ("ARC1, paper gains", "arc1", paper, ()),
        ("ARC1, paper gains, gamma2 0.003", "arc1", paper._replace(
            gamma=(paper.gamma[0], 0.003) + tuple(paper.gamma[2:])), ()),
        ("arc1v, paper gains + step (k4 = w_v)", "arc1v", step_at_paper, ()),
        ("arc1v, grid point 30/30/30, k4 16, 15 Hz", "arc1v", grid, ()),
        ("arc1v, bundled default (CMA-ES tuned)", "arc1v", v, ()),
        ("arc1v, default, noise=raw", "arc1v", v, (("noise", "raw"),)),
        ("arc1v, default, noise=lowpass", "arc1v", v, (("noise", "lowpass"),)),
        ("arc1v, default at 50/50/50", "arc1v", high, ()),
        ("ARC2, paper gains", "arc2", paper, ()),
        ("arc2v, the arc1v default gains", "arc2v", v, ()),
    ]
    for spec in extra:
        label, _, path = spec.partition("=")
        name, g, _ = gains_files.load_gains(path, "arc1v")
        sets.append((label, name, g, ()))
    return sets


def exact_sensor_sets():
    """The issue's first experiment: kp = k2s = k3s = 50 (paper adaptation rates), exact
    sensors; the plain ARC1 against the valve step (k4 = 100), and the step without du_d/dt."""
    paper = gains_files.load_gains(None, "arc1")[1]
    high = paper._replace(kp=50.0, k2s=50.0, k3s=50.0)
    v = gains_files.load_gains(None, "arc1v")[1]
    vhigh = ArcValveGains(**high._asdict(), k4=100.0, deriv_hz=v.deriv_hz)
    return [
        ("exact sensors: ARC1, paper gains", "arc1", paper, ()),
        ("exact sensors: ARC1, 50/50/50", "arc1", high, ()),
        ("exact sensors: arc1v, 50/50/50, k4 100", "arc1v", vhigh, ()),
        ("exact sensors: arc1v, 50/50/50, k4 100, du_d/dt dropped", "arc1v", vhigh,
         (("ablate", ("du_d",)),)),
    ]


def run_exact():
    params = plant_files.load_params()
    batch, labels = make_batch(params, ["fast-p2p"], PAYLOADS, (1,), [{}])
    rows = []
    for label, controller, gains, opts in exact_sensor_sets():
        m = _metrics(controller, gains.as_arrays(), params, batch, opts, SensorParams.ideal())
        rec = {"set": label, "controller": controller, "options": dict(opts), "valve_x": 1.0}
        for f in FIELDS:
            rec[f] = [float(x) for x in np.asarray(getattr(m, f), dtype=float)]
        rows.append(rec)
    return rows


def markdown_exact(rows) -> str:
    head = ("| gain set | max error (mm) 0 / 15 / 22.5 / 30 / 45 kg | saturation % | "
            "hold std (V) |")
    out = [head, "|---|---|---|---|"]
    for r in rows:
        f = lambda k, s, fmt: " / ".join(fmt.format(s * v) for v in r[k])
        out.append(f"| {r['set']} | {f('max_error_settled', 1e3, '{:.2f}')} | "
                   f"{f('saturation_fraction', 100, '{:.1f}')} | {f('hold_u_std', 1, '{:.2f}')} |")
    return "\n".join(out)


def run(seeds=SEEDS, valves=VALVES, extra=()):
    params = plant_files.load_params()
    perts = [{} if m == 1.0 else {"valve_hz": m} for m in valves]
    batch, labels = make_batch(params, ["fast-p2p"], PAYLOADS, seeds, perts)
    rows = []
    for label, controller, gains, opts in gain_sets(extra):
        t = time.perf_counter()
        m = _metrics(controller, gains.as_arrays(), params, batch, opts)
        m = {f: np.asarray(getattr(m, f), dtype=float) for f in FIELDS}
        wall = time.perf_counter() - t
        for vi, mult in enumerate(valves):
            rec = {"set": label, "controller": controller, "options": dict(opts),
                   "valve_x": mult, "gains": gains_files.gains_document(controller, gains)["gains"]}
            for f in FIELDS:
                per = []
                for p in PAYLOADS:
                    idx = [i for i, lab in enumerate(labels) if lab["payload_kg"] == p
                           and lab["perturbation"] == perts[vi]]
                    per.append(float(np.mean(m[f][idx])) if f != "diverged"
                               else float(np.max(m[f][idx])))
                rec[f] = per
            rows.append(rec)
        print(f"{label}: {wall:.1f} s", flush=True)
    paper = {r["valve_x"]: r for r in rows if r["set"] == "ARC1, paper gains"}
    sel = [PAYLOADS.index(p) for p in RATIO_PAYLOADS]
    for r in rows:
        ref = paper[1.0]  # the paper gains at the nominal valve
        mean = lambda rec, f: float(np.mean([rec[f][i] for i in sel]))
        r["mean_max_error"] = mean(r, "max_error_settled")
        r["error_ratio"] = r["mean_max_error"] / mean(ref, "max_error_settled")
        r["chatter_ratio"] = mean(r, "du_rms") / mean(ref, "du_rms")
        r["hold_u_std_worst"] = max(r["hold_u_std"])
    return rows


def markdown(rows) -> str:
    head = ("| gain set | valve | max error (mm) 0 / 15 / 22.5 / 30 / 45 kg | mean 0-45 | "
            "ratio | du_rms (V) | chatter ratio | hold std (V) | osc amp (V) @ Hz | "
            "hold p2 pp (MPa) | sat % |")
    out = [head, "|" + "---|" * 11]
    for r in rows:
        e = " / ".join(f"{1e3 * v:.2f}" for v in r["max_error_settled"])
        du = " / ".join(f"{v:.2f}" for v in r["du_rms"])
        hs = " / ".join(f"{v:.2f}" for v in r["hold_u_std"])
        osc = " / ".join(f"{a:.2f}@{h:.0f}" for a, h in zip(r["hold_osc_amp"], r["hold_osc_hz"]))
        pp = " / ".join(f"{v / 1e6:.2f}" for v in r["hold_p2_pp"])
        sat = " / ".join(f"{100 * v:.1f}" for v in r["saturation_fraction"])
        div = " **diverged**" if max(r["diverged"]) else ""
        out.append(f"| {r['set']}{div} | {r['valve_x']:g}x | {e} | {1e3 * r['mean_max_error']:.2f}"
                   f" | {r['error_ratio']:.2f} | {du} | {r['chatter_ratio']:.2f} | {hs} | {osc}"
                   f" | {pp} | {sat} |")
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="write the rows as JSON here")
    ap.add_argument("--extra", action="append", default=[], metavar="LABEL=GAINS.json")
    ap.add_argument("--quick", action="store_true", help="one seed, nominal valve only")
    a = ap.parse_args(argv)
    t = time.perf_counter()
    rows = run(seeds=SEEDS[:1] if a.quick else SEEDS, valves=(1.0,) if a.quick else VALVES,
               extra=a.extra)
    text = markdown(rows)
    print(text)
    exact = run_exact()
    text_exact = markdown_exact(exact)
    print(text_exact)
    print(f"total {time.perf_counter() - t:.0f} s")
    if a.out:
        doc = {"what": __doc__.splitlines()[0], "payloads_kg": PAYLOADS,
               "seeds": SEEDS[:1] if a.quick else SEEDS, "rows": rows, "table": text,
               "exact_sensor_rows": exact, "exact_sensor_table": text_exact}
        jsonfiles.write_atomic(a.out, jsonfiles.dumps(doc))


if __name__ == "__main__":
    main()
