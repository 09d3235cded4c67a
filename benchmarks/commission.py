"""Commissioning from the gains the machine runs: methods x plants x starts x seeds.

Each cell is one tuning + acceptance gate as ``hydroarc pipeline`` runs it
(:func:`hydroarc.pipeline.tune_stage`), in a fresh process with 2 CPU devices (so every run
pays its own imports and compiles, as a user's run does), on a plant given as a params file:

- ``bundled``: the plant identified from the bundled logs (``identify`` once, cached);
- synthesised truths around the bundled logs' truth (``data/logs/truth.json``):
  ``beta+30``/``beta-30`` (beta_e x1.3 / x0.7), ``kq+15``/``kq-15`` (kq1 and kq2),
  ``friction1.5`` (Fc, Fs, b_v x1.5), ``valve7``/``valve14`` (valve bandwidth 7 / 14 Hz).
  They are tuned on as their truth (identification of such plants is benchmarked in
  benchmarks/identify*.py), first-order valve.

Starts: ``paper`` (the paper's gains), ``x0.5`` / ``x2`` (kp, k2s, k3s, Gamma1, Gamma2 of the
paper's gains halved / doubled). The reference is the start (what the machine runs).

Per run (a JSON line in OUT/runs.jsonl): validated, failed criteria, held-out objective of
the reference and of the result, the fast-p2p mean settled max error change against the
reference, wall seconds (the whole process: imports, compiles, search, gate). The summary
(``--summary``) prints per method the share of validated runs and the held-out objective
bought per wall-second, ``(reference - result) / wall``, averaged over the runs.

    PYTHONPATH=. python benchmarks/commission.py --methods gate-grid --plants bundled \\
        --starts paper --seeds 1,2,3 --out bench_out/commission
    PYTHONPATH=. python benchmarks/commission.py --summary bench_out/commission/runs.jsonl
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

#: Methods: overrides of the pipeline's config (hydroarc/pipeline_config.py).
METHODS = {
    # the recipe the issue measured (README before this release): the default training
    # batch, no schedule candidate, 40 generations
    "issue-recipe": dict(payloads_kg=(0.0, 15.0, 30.0, 45.0), schedule_start=False,
                         iterations=40),
    # the gate's payload grid in training, the schedule candidate
    "gate-grid": dict(payloads_kg=(), schedule_start=True, iterations=30),
    "gate-grid-40": dict(payloads_kg=(), schedule_start=True, iterations=40),
    "gate-grid-noschedule": dict(payloads_kg=(), schedule_start=False, iterations=30),
    "old-grid-schedule": dict(payloads_kg=(0.0, 15.0, 30.0, 45.0), schedule_start=True,
                              iterations=30),
}

PLANTS = {
    "bundled": None,
    "beta+30": {"beta_e": 1.3}, "beta-30": {"beta_e": 0.7},
    "kq+15": {"kq1": 1.15, "kq2": 1.15}, "kq-15": {"kq1": 0.85, "kq2": 0.85},
    "friction1.5": {"Fc": 1.5, "Fs": 1.5, "b_v": 1.5},
    "valve7": {"valve_hz": "=7"}, "valve14": {"valve_hz": "=14"},
}

STARTS = {"paper": 1.0, "x0.5": 0.5, "x2": 2.0}
SCALED = ("kp", "k2s", "k3s", "gamma1", "gamma2")


def plant_file(name: str, cache: Path) -> Path:
    from hydroarc_jax import jsonfiles, plant_files

    path = cache / f"plant_{name}.json"
    if path.is_file():
        return path
    cache.mkdir(parents=True, exist_ok=True)
    if PLANTS[name] is None:
        from identification import identify

        identify([jsonfiles.data_dir() / "logs"]).save(path)
        return path
    truth = plant_files.load_params(jsonfiles.data_dir() / "logs" / "truth.json")
    change = {}
    for k, v in PLANTS[name].items():
        change[k] = float(v[1:]) if isinstance(v, str) else getattr(truth, k) * v
    plant_files.save_params(path, truth._replace(**change))
    return path


def start_file(name: str, cache: Path) -> Path:
    from hydroarc_jax import gains_files, jsonfiles
    from hydroarc_jax.controllers.registry import get_gain, set_gains

    path = cache / f"start_{name}.json"
    if path.is_file():
        return path
    cache.mkdir(parents=True, exist_ok=True)
    paper = gains_files.load_gains(jsonfiles.data_path("gains_arc_paper.json"), "arc1")[1]
    k = STARTS[name]
    g = set_gains(paper, {n: float(get_gain(paper, n)) * k for n in SCALED})
    g = type(g)(*(__import__("numpy").asarray(v, dtype=float) for v in g))
    gains_files.save_gains(path, "arc1", g,
                           provenance={"source": f"the paper's gains, {SCALED} x{k:g}"})
    return path


def run_one(method: str, plant: str, start: str, seed: int, cache: Path) -> dict:
    """One cell, in this process (the driver calls it in a fresh one)."""
    t0 = time.perf_counter()
    from hydroarc_jax.parallel import configure_cpu_devices

    configure_cpu_devices(2)
    from hydroarc.pipeline import tune_stage
    from hydroarc.pipeline_config import PipelineConfig

    params = plant_file(plant, cache)
    init = str(start_file(start, cache))
    cfg = dataclasses.replace(PipelineConfig(), init=init, reference=init, cma_seed=seed,
                              **METHODS[method])
    r = tune_stage(cfg, str(params), None, progress=False)
    wall = time.perf_counter() - t0
    v = r.validation
    key = "mean_max_error_settled_m"
    fp = v.change.get("fast-p2p", {}).get(key, float("nan"))
    crit = v.acceptance.get("criteria", [])
    failed = v.acceptance.get("failed", [])
    # the target: fast-p2p's mean settled max error over the feasible payloads
    fpc = [c for c in crit if c["kind"] == "max_error" and c["experiment"] == "fast-p2p"
           and c["judged"] and c.get("reference")]
    fp_feas = (sum(c["value"] for c in fpc) / sum(c["reference"] for c in fpc) - 1.0
               if fpc else float("nan"))
    return {"method": method, "plant": plant, "start": start, "seed": seed,
            "validated": v.validated, "n_failed": len(failed),
            "failed": failed[:8], "fast_p2p_feasible_change": fp_feas,
            "fast_p2p_feasible_payloads": [c["payload_kg"] for c in fpc],
            "heldout_reference": v.loss_initial, "heldout_tuned": v.loss_tuned,
            "fast_p2p_change": fp, "train_feasible": r.feasible,
            "train_max_g": max(r.constraints.values()), "search_start": r.search_start,
            "kept_start": r.kept_start, "wall_s": wall,
            # CPU seconds of the whole process: on a shared machine the wall clock measures
            # the others' load; this is what a quiet machine would spend (over its cores)
            "cpu_s": sum(resource.getrusage(resource.RUSAGE_SELF)[:2]),
            "loadavg": os.getloadavg()}


def summary(rows: list) -> str:
    by = {}
    for r in rows:
        by.setdefault(r["method"], []).append(r)
    out = ["| method | runs | validated | fast-p2p error change (mean; best, worst) | "
           "held-out objective change (mean) | wall s (mean; max) | held-out objective "
           "per wall-second | per CPU-second | load average (1 min, mean) |",
           "|---|---|---|---|---|---|---|---|---|"]
    for m, rs in by.items():
        n = len(rs)
        val = sum(r["validated"] for r in rs)
        fp = [r["fast_p2p_change"] * 100 for r in rs]
        obj = [(r["heldout_tuned"] / r["heldout_reference"] - 1) * 100 for r in rs]
        walls = [r["wall_s"] for r in rs]
        per_s = [(r["heldout_reference"] - r["heldout_tuned"]) / r["wall_s"] for r in rs]
        per_cpu = [(r["heldout_reference"] - r["heldout_tuned"]) / r["cpu_s"] for r in rs]
        load = sum(r["loadavg"][0] for r in rs) / n
        out.append(f"| {m} | {n} | {val}/{n} ({100 * val / n:.0f} %) | "
                   f"{sum(fp) / n:+.1f} % ({min(fp):+.1f}, {max(fp):+.1f}) | "
                   f"{sum(obj) / n:+.1f} % | {sum(walls) / n:.0f}; {max(walls):.0f} | "
                   f"{sum(per_s) / n:.5f} | {sum(per_cpu) / n:.5f} | {load:.1f} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--methods", default="gate-grid")
    ap.add_argument("--plants", default="bundled")
    ap.add_argument("--starts", default="paper")
    ap.add_argument("--seeds", default="1")
    ap.add_argument("--out", default="bench_out/commission")
    ap.add_argument("--cells", metavar="M:P:S:SEED,...",
                    help="run these cells instead of the product of the lists above")
    ap.add_argument("--summary", metavar="RUNS_JSONL")
    ap.add_argument("--one", nargs=4, metavar=("METHOD", "PLANT", "START", "SEED"),
                    help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    out = Path(a.out)
    cache = out / "cache"
    if a.summary:
        rows = [json.loads(line) for line in Path(a.summary).read_text().splitlines() if line]
        print(summary(rows))
        return 0
    if a.one:
        m, p, s, seed = a.one
        print("RESULT " + json.dumps(run_one(m, p, s, int(seed), cache)), flush=True)
        return 0
    out.mkdir(parents=True, exist_ok=True)
    runs = out / "runs.jsonl"
    names = lambda t, valid: [x for x in t.split(",") if x and (x in valid or sys.exit(
        f"unknown {x!r}; valid: {', '.join(valid)}"))]
    if a.cells:
        cells = [tuple(c.split(":")) for c in a.cells.split(",") if c]
        for m, p, s, _ in cells:
            names(m, METHODS), names(p, PLANTS), names(s, STARTS)
    else:
        cells = [(m, p, s, seed) for m in names(a.methods, METHODS)
                 for p in names(a.plants, PLANTS) for s in names(a.starts, STARTS)
                 for seed in a.seeds.split(",")]
    for m, p, s, seed in cells:
        seed = int(seed)
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, __file__, "--one", m, p, s,
                               str(seed), "--out", str(out)], env=env,
                              capture_output=True, text=True)
        line = next((x for x in proc.stdout.splitlines()
                     if x.startswith("RESULT ")), None)
        if line is None:
            print(f"{m} {p} {s} {seed}: failed\n{proc.stderr[-2000:]}",
                  file=sys.stderr)
            continue
        row = json.loads(line[7:])
        row["process_wall_s"] = time.perf_counter() - t0
        with runs.open("a") as f:
            f.write(json.dumps(row) + "\n")
        print(f"{m} {p} {s} seed {seed}: validated {row['validated']} "
              f"({row['n_failed']} failed), fast-p2p {row['fast_p2p_change']:+.1%}, "
              f"held-out {row['heldout_reference']:.4g} -> "
              f"{row['heldout_tuned']:.4g}, {row['wall_s']:.0f} s, load "
              f"{row['loadavg'][0]:.1f}", flush=True)
    if runs.is_file():
        print(summary([json.loads(x) for x in runs.read_text().splitlines() if x]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
