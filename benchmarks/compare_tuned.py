"""ARC1, ARC1-V and PID+FF, each as shipped and as tuned by the project's tuner (CMA-ES, the
acceptance constraints), on the acceptance gate's held-out scenarios (payloads 0/7.5/22.5/
37.5/45 kg, seeds 1000/1001, the valve at x0.7/1/1.3, full-length experiments).

    python -m benchmarks.compare_tuned [--pid-tuned DIR/gains.json] [--out benchmarks/results/compare_tuned.json]

Prints one table (mean settled max error per experiment, fast-p2p per feasible payload,
chatter, worst standstill command std and p2 peak to peak, largest standstill tone) and writes
the numbers as JSON. The same noise for every controller (common random numbers).
"""
from __future__ import annotations

import argparse
import importlib
import json
from pathlib import Path

import numpy as np

from hydroarc_jax import gains_files, jsonfiles, plant_files

V = importlib.import_module("tuning.validate")

EXPS = ("fast-p2p", "slow-p2p", "sine")


def entries(pid_tuned):
    data = jsonfiles.data_path
    out = [("ARC1, paper gains", "arc1", data("gains_arc_paper.json")),
           ("ARC1, tuned (data/gains_arc1_tuned.json)", "arc1", data("gains_arc1_tuned.json")),
           ("ARC1-V, tuned (data/gains_arc1v.json)", "arc1v", data("gains_arc1v.json")),
           ("PID+FF, classical", "pid", data("gains_pid.json"))]
    if pid_tuned:
        out.append(("PID+FF, tuned", "pid", Path(pid_tuned)))
    return out


def evaluate(controller, path, spec):
    sc = spec.scenarios
    gains = gains_files.load_gains(path, controller)[1]
    rows = []
    summ = V.evaluate(controller, gains, plant_files.load_params(), list(EXPS),
                      sorted(float(p) for p in sc.payloads_kg), [int(s) for s in sc.seeds],
                      sc.duration_s, perturbations=sc.perturbation_dicts(), rows=rows)
    fast = {}
    for r in rows:
        if r["experiment"] == "fast-p2p":
            fast.setdefault(r["payload_kg"], []).append(r["max_error_settled"])
    return {"per_experiment": summ,
            "fast_p2p_max_error_by_payload_mm": {p: 1e3 * float(np.mean(v)) for p, v in sorted(fast.items())}}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pid-tuned", help="a tuned PID gains.json (hydroarc tune --controller pid)")
    ap.add_argument("--out", default="benchmarks/results/compare_tuned.json")
    a = ap.parse_args(argv)
    spec = V.resolve_acceptance(None)
    res = {}
    for label, ctrl, path in entries(a.pid_tuned):
        res[label] = {"controller": ctrl, "gains": str(path), **evaluate(ctrl, path, spec)}
    ref = res["ARC1, paper gains"]["per_experiment"]
    print("| gains | fast-p2p / slow-p2p / sine mean settled max error (mm) | fast-p2p at 0 / 7.5 / 22.5 kg (mm) "
          "| chatter vs paper ARC1 (fast / slow / sine) | worst standstill std (V) | worst p2 p-p (MPa) | largest tone (V) |")
    print("|---|---|---|---|---|---|---|")
    for label, r in res.items():
        pe = r["per_experiment"]
        err = " / ".join(f"{pe[e]['mean_max_error_settled_m'] * 1e3:.3f}" for e in EXPS)
        fp = r["fast_p2p_max_error_by_payload_mm"]
        fps = " / ".join(f"{fp[p]:.2f}" for p in (0.0, 7.5, 22.5))
        ch = " / ".join(f"{pe[e]['mean_du_rms_V'] / ref[e]['mean_du_rms_V']:.2f}" for e in EXPS)
        std = max(pe[e]["worst_hold_u_std_V"] for e in ("fast-p2p", "slow-p2p"))
        pp = max(pe[e]["worst_hold_p2_pp_Pa"] for e in ("fast-p2p", "slow-p2p")) / 1e6
        osc = max(pe[e]["worst_hold_osc_amp_V"] for e in ("fast-p2p", "slow-p2p"))
        print(f"| {label} | {err} | {fps} | {ch} | {std:.2f} | {pp:.2f} | {osc:.3f} |")
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=1, default=float) + "\n")
    print("wrote", a.out)


if __name__ == "__main__":
    main()
