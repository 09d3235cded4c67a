"""The Pareto fronts of ARC1 and ARC1-V (arc1v): held-out tracking error against valve
activity, each from ``tuning.pareto.pareto_front`` with the same method (K CMA-ES searches in
one batch, seed 1, popsize 12), the same limits (the default training Limits, the chatter
limit swept), the same training batch (the default ScenarioConfig: fast-p2p, sine, slow-p2p,
4 s, 0/15/30/45 kg, valve 1x/0.7x/1.3x, seed 0) and the same held-out gate (the bundled
acceptance spec). Each controller starts from its bundled gains (arc1: the paper's; arc1v:
data/gains_arc1v.json) and tunes its registry's default gain set.

    nice -n 15 .venv/bin/python benchmarks/pareto_arc1v.py            # the run (long)
    .venv/bin/python benchmarks/pareto_arc1v.py --plot-only           # figure from the JSON

Writes benchmarks/results/pareto_arc1v/<controller>/ (tuning.pareto.write_pareto_outputs:
pareto.json/csv/md/png, every point's gains and validation), the summary
benchmarks/results/pareto_arc1_arc1v.json and the figure docs/figures/pareto_arc1_arc1v.png
(the repository keeps pareto.json/csv/md of each controller, the summary and the figure;
the points' gains.json and validation.json, 1.2 MB, are not committed).

Measured (2026-12-15, 30 generations, limits 1.0/1.2/1.5, 2 CPU devices, the shared 2-core
machine at load average 6-7): arc1 484 s wall (145 s CPU), arc1v 314 s wall (185 s CPU).

The chatter ratio of each search's limit is relative to *that* controller's initial gains
(how the tuner defines it). The figure puts both fronts on one axis: held-out mean du_rms
relative to the paper gains' ARC1 on the same held-out cells (arc1's initial), i.e. for each
point the mean over the experiments of du_rms / du_rms(paper ARC1).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import hydroarc_jax  # noqa: E402,F401

RESULTS = ROOT / "benchmarks" / "results"
OUT_DIR = RESULTS / "pareto_arc1v"
SUMMARY = RESULTS / "pareto_arc1_arc1v.json"
FIGURE = ROOT / "docs" / "figures" / "pareto_arc1_arc1v.png"
LABELS = {"arc1": "ARC1", "arc1v": "ARC1-V (arc1v)", "arc2": "ARC2", "arc2v": "ARC2-V"}


def _run(controller: str, limits, iterations: int, devices: int | None) -> dict:
    from tuning.config import OptimiserConfig, ScenarioConfig, ValidationConfig
    from tuning.pareto import pareto_front, write_pareto_outputs

    t0 = time.perf_counter()
    c0 = time.process_time()
    res = pareto_front(controller, None, None, ScenarioConfig(),
                       OptimiserConfig(method="cma", iterations=iterations),
                       ("chatter", tuple(limits)), validation=ValidationConfig(),
                       progress=True)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    write_pareto_outputs(res, OUT_DIR / controller, None, plot=True)
    pts = []
    for p in res.points:
        fails = [] if p.validation is None else list(p.validation.reasons)
        pts.append({"index": p.index, "chatter_limit": p.limit, "validated": p.validated,
                    "on_front": p.on_front, "error_mm": p.error_mm,
                    "chatter_ratio_own": p.chatter_ratio, "tuned": p.tuned,
                    "per_experiment": p.per_experiment, "train_objective": p.train_objective,
                    "train_violation": p.train_violation, "failed_reasons": fails})
    return {"controller": controller, "initial": res.initial, "points": pts,
            "wall_s": wall, "cpu_s": cpu, "load_avg_end": os.getloadavg(),
            "generations": iterations, "chatter_limits": list(limits),
            "evaluations": res.provenance.get("evaluations"),
            "devices": res.provenance.get("devices")}


def _ratio_to(per: dict, ref: dict) -> float:
    exps = [e for e in per if e in ref]
    return sum(per[e]["du_rms_V"] / ref[e]["du_rms_V"] for e in exps) / len(exps)


def add_paper_axis(doc: dict) -> None:
    """Chatter of every point (and each initial set) relative to the paper gains' ARC1
    (arc1's initial held-out per-experiment du_rms)."""
    runs = doc["runs"]
    if "arc1" not in runs or not runs["arc1"].get("initial"):
        return
    ref = runs["arc1"]["initial"]["per_experiment"]
    for r in runs.values():
        ini = r.get("initial") or {}
        if ini:
            ini["chatter_vs_paper"] = _ratio_to(ini["per_experiment"], ref)
        for p in r["points"]:
            if p["per_experiment"]:
                p["chatter_vs_paper"] = _ratio_to(p["per_experiment"], ref)


def _non_dominated(pts) -> list:
    """The points no other point beats on both axes (validated or not)."""
    return [p for p in pts if not any(
        q["error_mm"] <= p["error_mm"] and q["chatter_vs_paper"] <= p["chatter_vs_paper"]
        and (q["error_mm"] < p["error_mm"] or q["chatter_vs_paper"] < p["chatter_vs_paper"])
        for q in pts)]


def figure(doc: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 6.4))
    for i, (name, r) in enumerate(doc["runs"].items()):
        col = f"C{i}"
        pts = [p for p in r["points"] if "chatter_vs_paper" in p]
        for p in pts:
            ax.plot(p["chatter_vs_paper"], p["error_mm"], "o", ms=8,
                    mfc=col if p["validated"] else "none", mec=col)
            ax.annotate(f"<= {p['chatter_limit']:g}", (p["chatter_vs_paper"], p["error_mm"]),
                        textcoords="offset points", xytext=(6, 4), fontsize=7, color=col)
        front = sorted([p for p in pts if p["on_front"]], key=lambda p: p["chatter_vs_paper"])
        if front:  # the tuner's frontier: validated and non-dominated
            ax.plot([p["chatter_vs_paper"] for p in front], [p["error_mm"] for p in front],
                    "-", color=col, lw=2)
        nd = sorted(_non_dominated(pts), key=lambda p: p["chatter_vs_paper"])
        if len(nd) > 1:  # every search's point, validated or not
            ax.plot([p["chatter_vs_paper"] for p in nd], [p["error_mm"] for p in nd],
                    ":", color=col, lw=1)
        ini = r.get("initial") or {}
        if "chatter_vs_paper" in ini:
            ax.plot(ini["chatter_vs_paper"], ini["error_mm"], "s", color=col, ms=9)
        ax.plot([], [], "o:", color=col, label=f"{LABELS.get(name, name)}: searches "
                "(dotted: non-dominated; solid: validated front)")
        ax.plot([], [], "s", color=col,
                label=f"{LABELS.get(name, name)}: initial (bundled) gains")
    ax.plot([], [], "o", mfc="k", mec="k", label="validated by the gate")
    ax.plot([], [], "o", mfc="none", mec="k", label="refused by the gate")
    ax.set_xlabel("valve activity: held-out mean du_rms / the paper gains' ARC1")
    ax.set_ylabel("held-out mean settled max error (mm), fast-p2p / sine / slow-p2p")
    g = {r["generations"] for r in doc["runs"].values()}
    ax.set_title("Pareto fronts, ARC1 vs ARC1-V (CMA-ES, %s generations, chatter limits %s)"
                 % ("/".join(map(str, sorted(g))),
                    ", ".join(f"{v:g}" for v in doc["chatter_limits"])), fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--controllers", default="arc1,arc1v")
    ap.add_argument("--limits", default="1.0,1.2,1.5", help="chatter limits (x initial)")
    ap.add_argument("--iterations", type=int, default=15, help="CMA-ES generations")
    ap.add_argument("--devices", type=int, default=None, help="CPU devices (default: cores)")
    ap.add_argument("--plot-only", action="store_true", help="redraw the figure from the JSON")
    args = ap.parse_args(argv)
    if args.plot_only:
        doc = json.loads(SUMMARY.read_text())
        add_paper_axis(doc)
        figure(doc, FIGURE)
        print(f"wrote {FIGURE}")
        return 0
    from hydroarc_jax.parallel import configure_cpu_devices

    configure_cpu_devices(args.devices)
    limits = [float(v) for v in args.limits.split(",")]
    doc = {"benchmark": "pareto_arc1v", "chatter_limits": limits,
           "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "version": hydroarc_jax.__version__, "runs": {}}
    if SUMMARY.exists():  # keep a finished controller's run when rerunning another
        old = json.loads(SUMMARY.read_text())
        if old.get("chatter_limits") == limits:
            doc["runs"] = old.get("runs", {})
    for c in args.controllers.split(","):
        print(f"== {c}: {len(limits)} searches x {args.iterations} generations", flush=True)
        doc["runs"][c] = _run(c, limits, args.iterations, args.devices)
        add_paper_axis(doc)
        RESULTS.mkdir(parents=True, exist_ok=True)
        SUMMARY.write_text(json.dumps(doc, indent=1, default=float) + "\n")
        r = doc["runs"][c]
        print(f"{c}: {r['wall_s']:.0f} s wall, {r['cpu_s']:.0f} s CPU; initial "
              f"{r['initial'].get('error_mm', float('nan')):.3f} mm", flush=True)
        for p in r["points"]:
            print(f"  limit {p['chatter_limit']:g}: validated={p['validated']} "
                  f"front={p['on_front']} error {p['error_mm']:.3f} mm chatter "
                  f"{p['chatter_ratio_own']:.3f} (own) "
                  f"{p.get('chatter_vs_paper', float('nan')):.3f} (paper)", flush=True)
    figure(doc, FIGURE)
    print(f"wrote {SUMMARY}, {FIGURE}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
