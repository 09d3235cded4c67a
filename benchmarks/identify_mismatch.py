"""Interval coverage of ``identify`` on logs that are not an inverse crime.

Two test sets per seed, from the same random truth and the same noise seed:

* **matched**: the closed loop (ARC1, the core's ``rollout``) on a truth plant of the fit's
  own structure (first-order valve, no leakage, exact sampling), but with kq1, kq2, beta_e,
  friction, valve bandwidth and payload drawn at random per seed;
* **mismatched**: the same truth with structure the fit does not have: a second-order valve
  (random damping) whose bandwidth is not 10 Hz, one sample of sensor delay on x, p1, p2, the
  position quantised (0.1-0.5 mm steps), and a cross-port leakage Ctm that the fit holds at 0.

Each set is identified with the default settings; the share of seeds whose 95 % interval
holds the truth is reported per parameter (valve_hz: on the mismatched set the truth is the
second-order valve's natural frequency, which the fitted first-order bandwidth is not the same
quantity as, so that row says how far the equivalent bandwidth lies from it).

    PYTHONPATH=. .venv/bin/python benchmarks/identify_mismatch.py --seeds 20
    PYTHONPATH=. .venv/bin/python benchmarks/identify_mismatch.py --seeds 2 --short   # quick
    PYTHONPATH=. .venv/bin/python benchmarks/identify_mismatch.py --sets mismatched --no-search

Results: benchmarks/results/identify_mismatch.json (every run, every covariance variant).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import hydroarc_jax  # noqa: E402,F401
from hydroarc_jax import plant_files  # noqa: E402
from hydroarc_jax.params import SensorParams  # noqa: E402
from hydroarc_jax.plant import PlantConfig  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
COVERED = ("kq1", "kq2", "beta_e", "Fc", "Fs", "vs", "b_v", "valve_hz")
VARIANTS = ("gauss-newton", "segments", "logs")


def _synth():
    from hydroarc import synth_logs as s

    return s


def draw_truth(seed: int):
    """A random truth around the bundled plant, and the mismatch settings of the seed."""
    rng = np.random.default_rng(10_000 + seed)
    base = plant_files.load_params()
    Fc = rng.uniform(150.0, 320.0)
    truth = base._replace(
        kq1=base.kq1 * rng.uniform(0.88, 1.12), kq2=base.kq2 * rng.uniform(0.88, 1.12),
        beta_e=float(np.exp(rng.uniform(np.log(1.6e8), np.log(3.6e8)))),
        Fc=Fc, Fs=Fc * rng.uniform(1.2, 1.6), vs=rng.uniform(0.007, 0.018),
        b_v=rng.uniform(600.0, 2000.0), valve_hz=rng.uniform(7.0, 15.0),
        payload_kg=float(rng.choice([0.0, 10.0, 20.0, 45.0])))
    mismatch = {"valve_zeta": float(rng.uniform(0.6, 1.0)), "delay_samples": 1,
                "x_quantum_m": float(rng.uniform(1e-4, 5e-4)),
                "Ctm": float(rng.uniform(0.5e-13, 2.0e-13))}
    return truth, mismatch


MISMATCHES = ("valve2", "delay", "quantise", "leakage")


def make_logs(seed: int, mismatched: bool, speeds=None, hold_s: float = 1.5, parts=MISMATCHES):
    """(logs, truth PlantParams, description) of one seed's matched or mismatched set
    (``parts``: which of the mismatches to apply, for looking at one at a time)."""
    s = _synth()
    truth, mm = draw_truth(seed)
    config = PlantConfig()
    parts = tuple(parts) if mismatched else ()
    if "valve2" in parts:
        truth = truth._replace(valve_zeta=mm["valve_zeta"])
        config = PlantConfig(valve_order=2)
    if "leakage" in parts:
        truth = truth._replace(Ctm=mm["Ctm"])
    runs = s.plan_runs(speeds or s.DEFAULT_SPEEDS, stroke=truth.stroke, hold_s=hold_s)
    logs = s.simulate_runs(truth, runs, seed=seed, sensor_params=SensorParams(), config=config)
    d, q = mm["delay_samples"], mm["x_quantum_m"]
    for lg in logs:
        if "delay" in parts:
            for name in ("x", "p1", "p2"):
                a = getattr(lg, name)
                setattr(lg, name, np.concatenate([np.repeat(a[:1], d), a[:-d]]))
        if "quantise" in parts:
            lg.x = np.round(lg.x / q) * q
    if mismatched:
        mm = {**mm, "parts": list(parts)}
    desc = {"seed": seed, "mismatched": mismatched, "truth": {k: float(getattr(truth, k)) for k in
            COVERED + ("payload_kg", "Ctm", "valve_zeta")},
            "valve_order": config.valve_order, **({"mismatch": mm} if mismatched else {})}
    return logs, truth, desc


def run_one(seed: int, mismatched: bool, speeds=None, hold_s: float = 1.5, parts=MISMATCHES,
            **identify_options):
    """Identify one set; per parameter the error, the reported interval, the variants."""
    from identification import IdentifyConfig, identify

    t0 = time.perf_counter()
    logs, truth, desc = make_logs(seed, mismatched, speeds, hold_s, parts)
    t1 = time.perf_counter()
    res = identify(logs, IdentifyConfig(**identify_options))
    t2 = time.perf_counter()
    dyn = res.fit["dynamic"]
    var = dyn.get("std_error_variants", {})
    row = {**desc, "status": res.status, "reasons": res.reasons, "synth_s": t1 - t0,
           "identify_s": t2 - t1, "residual_variance": dyn.get("residual_variance"),
           "residual_ratio": res.fit.get("residual_ratio", {}).get("all"),
           "whiteness_failing": (res.fit.get("whiteness") or {}).get("failing"),
           "held": sorted(res.held), "model": res.fit.get("model"),
           "model_selection": (res.fit.get("model_selection") or {}).get("tried"), "params": {}}
    for k in COVERED:
        t = float(getattr(truth, k))
        v = float(getattr(res.params, k))
        r = {"value": v, "truth": t, "rel_error": v / t - 1.0}
        if k in res.intervals:
            lo, hi = res.intervals[k]
            r.update(interval=[lo, hi], covered=bool(lo <= t <= hi), rel_half_width=(hi - lo) / 2 / abs(v),
                     z=(v - t) / res.std_errors[k] if res.std_errors.get(k) else None)
            for m in VARIANTS:
                se = var.get(m, {}).get(k)
                qv = var.get("quantiles", {}).get(m)
                if se is not None and qv is not None:
                    r[f"covered_{m}"] = bool(abs(v - t) <= qv * se)
                    r[f"half_{m}"] = qv * se / abs(v)
        row["params"][k] = r
    return row


def summarise(rows) -> dict:
    out = {}
    for name, sel in (("matched", False), ("mismatched", True)):
        rs = [r for r in rows if r["mismatched"] == sel]
        if not rs:
            continue
        d = {"seeds": len(rs), "status": {s: sum(r["status"] == s for r in rs)
                                          for s in ("ok", "warning", "failed")}, "params": {}}
        for k in COVERED:
            got = [r["params"][k] for r in rs if "covered" in r["params"][k]]
            if not got:
                d["params"][k] = {"reported": 0}
                continue
            e = {"reported": len(got), "coverage": float(np.mean([g["covered"] for g in got])),
                 "median_rel_half_width": float(np.median([g["rel_half_width"] for g in got])),
                 "max_rel_half_width": float(np.max([g["rel_half_width"] for g in got])),
                 "max_abs_rel_error": float(np.max([abs(g["rel_error"]) for g in got])),
                 "rms_z": float(np.sqrt(np.mean([g["z"] ** 2 for g in got if g["z"] is not None])))}
            for m in VARIANTS:
                c = [g[f"covered_{m}"] for g in got if f"covered_{m}" in g]
                if c:
                    e[f"coverage_{m}"] = float(np.mean(c))
            d["params"][k] = e
        out[name] = d
    return out


def print_summary(summ):
    for name, d in summ.items():
        print(f"\n{name} set, {d['seeds']} seeds, status {d['status']}")
        print(f"{'param':9s} {'n':>3s} {'cover':>6s} " + " ".join(f"{m[:8]:>8s}" for m in VARIANTS)
              + f" {'med.hw':>8s} {'max.hw':>8s} {'max.err':>8s} {'rms z':>6s}")
        for k, e in d["params"].items():
            if not e.get("reported"):
                print(f"{k:9s}   0  (not reported: held)")
                continue
            print(f"{k:9s} {e['reported']:3d} {e['coverage']:6.0%} "
                  + " ".join(f"{e.get('coverage_' + m, float('nan')):8.0%}" for m in VARIANTS)
                  + f" {e['median_rel_half_width']:8.3%} {e['max_rel_half_width']:8.3%} "
                  f"{e['max_abs_rel_error']:8.3%} {e['rms_z']:6.2f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--sets", default="matched,mismatched")
    ap.add_argument("--short", action="store_true", help="three speeds, 0.8 s holds (a quick look)")
    ap.add_argument("--parts", default=",".join(MISMATCHES),
                    help=f"mismatches of the mismatched set (default all: {','.join(MISMATCHES)})")
    ap.add_argument("--no-search", action="store_true",
                    help="identify without the structure search (first-order valve, no delay, "
                    "leakage held): what the robust intervals and the verdict do on their own")
    ap.add_argument("--out", default=str(RESULTS / "identify_mismatch.json"))
    a = ap.parse_args(argv)
    sets = [s.strip() for s in a.sets.split(",")]
    speeds, hold = ((0.02, 0.08, 0.25), 0.8) if a.short else (None, 1.5)
    rows = []
    for seed in range(a.first_seed, a.first_seed + a.seeds):
        for name in sets:
            opts = ({"valve_model": "config", "delay_samples": 0, "leakage_search": False}
                    if a.no_search else {})
            row = run_one(seed, name == "mismatched", speeds, hold,
                          tuple(p for p in a.parts.split(",") if p), **opts)
            rows.append(row)
            p = row["params"]
            print(f"seed {seed} {name:10s} {row['status']:7s} s2 {row['residual_variance'] or float('nan'):.3f} "
                  + " ".join(f"{k} {p[k]['rel_error'] * 100:+.2f}%" + ("" if p[k].get("covered", True) else "!")
                             + (f"({p[k]['z']:+.1f})" if p[k].get("z") is not None else "(held)")
                             for k in COVERED)
                  + f"  [{row['synth_s']:.0f}+{row['identify_s']:.0f} s]", flush=True)
            summ = summarise(rows)
            Path(a.out).parent.mkdir(parents=True, exist_ok=True)
            Path(a.out).write_text(json.dumps({
                "seeds": a.seeds, "first_seed": a.first_seed, "short": a.short,
                "no_search": a.no_search, "summary": summ,
                "runs": rows, "machine": {"python": platform.python_version(),
                                          "cpu_count": os.cpu_count()}}, indent=1) + "\n")
    print_summary(summarise(rows))


if __name__ == "__main__":
    main()
