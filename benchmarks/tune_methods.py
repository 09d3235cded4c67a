"""Validated objective per wall-clock second: adam vs cma vs hybrid on the same batch.

Each method runs :func:`tuning.tune.run_tuning` in a fresh process (so every method pays its
own compile, as a user's run does) with N CPU devices, on the same training batch, from the
same start (the paper's gains), and its result goes through the same acceptance gate
(held-out payloads 0-45 kg, unseen seeds, full-length experiments, valve bandwidth -30/0/+30
%). Reported per method:

- ``wall_s``: the tuning's wall clock (batch build, compiles, the search), without the gate;
- ``heldout_objective``: the gate's held-out objective of the result (the tuning loss
  formula) and of the initial gains;
- ``validated`` and the failed criteria by kind;
- ``per_second``: (initial held-out objective - result's) / wall_s, the improvement bought
  per second; the default method is the validated one with the largest figure (or, when none
  validates, the largest figure, with that said).

    PYTHONPATH=. .venv/bin/python benchmarks/tune_methods.py --out bench_out/tune_methods
    (--quick: a small smoke run; --methods cma,adam to choose)

Writes OUT/tune_methods.json and OUT/tune_methods.md.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

JOB = r"""
import json, sys, time
sys.path.insert(0, {root!r})
t_import = time.perf_counter()
import hydroarc_jax
from hydroarc_jax.parallel import configure_cpu_devices
configure_cpu_devices({devices})
import dataclasses
from tuning.config import *
from tuning.tune import run_tuning, validate_gains
cfg = json.loads({cfg!r})
scen = ScenarioConfig(**cfg["scenarios"])
opt = OptimiserConfig(**cfg["optimiser"])
t0 = time.perf_counter()
r = run_tuning("arc1", None, None, scen, opt, CheckpointConfig(None),
               ValidationConfig(enabled=False), progress=False)
wall = time.perf_counter() - t0
t1 = time.perf_counter()
v = validate_gains("arc1", r.gains, r.initial_gains, hydroarc_jax.plant_files.load_params(),
                   dataclasses.replace(ValidationConfig(), experiments=scen.experiments),
                   opt.weights, opt.objective)
gate = time.perf_counter() - t1
acc = v.acceptance
failed = {{k: s["failed"] for k, s in acc["summary"].items() if s["failed"]}}
print("RESULT " + json.dumps({{
    "method": opt.method, "iterations": opt.iterations, "wall_s": wall, "gate_s": gate,
    "train_objective": [r.initial_loss, r.final_loss], "train_feasible": r.feasible,
    "heldout_objective": [v.loss_initial, v.loss_tuned], "validated": v.validated,
    "failed": failed, "reasons": v.reasons[:8], "tuned": r.tuned,
    "per_experiment": {{e: {{"max_error_settled_mm": [1e3 * v.initial[e]["mean_max_error_settled_m"],
                                                     1e3 * v.tuned[e]["mean_max_error_settled_m"]],
                             "du_rms_V": [v.initial[e]["mean_du_rms_V"], v.tuned[e]["mean_du_rms_V"]]}}
                       for e in v.tuned}},
    "devices": {devices}}}), flush=True)
"""

BUDGETS = {  # a comparable budget: about the same number of forward-rollout equivalents
    "cma": {"method": "cma", "iterations": 30},
    "adam": {"method": "adam", "iterations": 30},
    "hybrid": {"method": "hybrid", "iterations": 20, "polish_iterations": 10},
}


def run_method(name, scen, devices, quick, cores=None):
    opt = dict(BUDGETS[name])
    if quick:
        opt["iterations"] = 2
        opt.pop("polish_iterations", None) if name != "hybrid" else opt.update(polish_iterations=1)
    cfg = {"scenarios": scen, "optimiser": opt}
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    cmd = [sys.executable, "-c", JOB.format(root=str(ROOT), devices=devices, cfg=json.dumps(cfg))]
    if cores:
        cmd = ["taskset", "-c", cores] + cmd
    t = time.perf_counter()
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    total = time.perf_counter() - t
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    lines = [l for l in p.stdout.splitlines() if l.startswith("RESULT ")]
    if not lines:
        return {"method": name, "error": (p.stdout + p.stderr)[-3000:]}
    res = json.loads(lines[-1][7:])
    res["process_s"] = total
    res["process_cpu_s"] = cpu  # CPU seconds of the whole process (tuning + gate + start-up)
    res["failed_count"] = sum(res["failed"].values())
    ho = res["heldout_objective"]
    res["improvement"] = ho[0] - ho[1]
    res["per_second"] = res["improvement"] / res["wall_s"]
    return res


def table(results) -> str:
    lines = ["| method | budget | validated | held-out objective initial -> result | wall s "
             "(tuning) | improvement per s | CPU s (process) | fast-p2p max err (mm) | "
             "failed criteria |", "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        if "error" in r:
            lines.append(f"| {r['method']} | error | | | | | | | |")
            continue
        fp = r["per_experiment"].get("fast-p2p", {}).get("max_error_settled_mm", [float("nan")] * 2)
        budget = f"{r['iterations']} " + ("steps" if r["method"] == "adam" else "generations")
        lines.append(f"| {r['method']} | {budget} | {'yes' if r['validated'] else 'no'} | "
                     f"{r['heldout_objective'][0]:.4f} -> {r['heldout_objective'][1]:.4f} | "
                     f"{r['wall_s']:.1f} | {r['per_second']:.4f} | "
                     f"{r.get('process_cpu_s', float('nan')):.0f} | {fp[0]:.3f} -> {fp[1]:.3f} | "
                     f"{', '.join(f'{k} {v}' for k, v in r['failed'].items()) or '-'} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--methods", default="cma,adam,hybrid")
    ap.add_argument("--devices", type=int, default=2)
    ap.add_argument("--cores", default=None, help="taskset core list (e.g. 0,1)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default="bench_out/tune_methods")
    a = ap.parse_args(argv)
    scen = {}
    if a.quick:
        scen = {"experiments": ["fast-p2p"], "payloads_kg": [0.0, 45.0], "horizon_s": 2.2,
                "perturbations": [{}]}
    results = []
    for m in a.methods.split(","):
        r = run_method(m.strip(), scen, a.devices, a.quick, a.cores)
        results.append(r)
        print(json.dumps({k: r.get(k) for k in ("method", "wall_s", "validated",
                                                 "heldout_objective", "per_second", "failed",
                                                 "error")}), flush=True)
    ok = [r for r in results if "error" not in r]
    valid = [r for r in ok if r["validated"]]
    # validated first (by the figure); when none validates, the fewest failed acceptance
    # criteria, then the figure: an objective bought by breaking limits is not a win
    rank = lambda r: (r["validated"], -r["failed_count"], r["per_second"])
    winner = max(ok, key=rank)["method"] if ok else None
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {"results": results, "winner": winner, "winner_validated": bool(valid),
           "scenarios": scen or "defaults (tuning.config.ScenarioConfig())",
           "devices": a.devices, "cores": a.cores, "machine": os.uname().nodename,
           "load_average": os.getloadavg()}
    (out / "tune_methods.json").write_text(json.dumps(doc, indent=1))
    md = table(results) + (f"\nWinner: **{winner}**" + ("" if valid else
                           " (no method validated: ranked by the number of failed acceptance "
                           "criteria, then by improvement per second)") + "\n")
    (out / "tune_methods.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
