"""Time ``hydroarc sweep`` on the issue's case: a 16 x 16 (kp, k2s) grid over 4 payloads on
fast-p2p, full truth plant (10 Hz valve, friction, noise), k3s = 19, one noise seed.

    PYTHONPATH=. .venv/bin/python benchmarks/sweep_timing.py [--chunk-size 32] [--n 16]

Prints the wall time (one compile included), the compile estimate (first chunk minus a
steady chunk), rollouts per second, the device count and the machine's load average (the
2-core machine is shared, so the load says how many cores the sweep really had).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import hydroarc_jax  # noqa: F401
from tuning.sweep import evaluate_points, grid_points, linspace_axis, sweep_grid  # noqa: F401


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=16)
    ap.add_argument("--chunk-size", type=int, default=32)
    ap.add_argument("--out", default=None, help="also write the sweep files here")
    a = ap.parse_args()
    grid = {"kp": linspace_axis(5, 40, a.n), "k2s": linspace_axis(5, 40, a.n)}
    stamps = []
    load0 = os.getloadavg()
    import tuning.sweep as sw

    orig = sw.evaluate_points

    def timed(*args, **kw):  # record the time of every finished chunk
        kw["progress"] = lambda n: stamps.append((time.perf_counter(), n))
        return orig(*args, **kw)

    sw.evaluate_points = timed
    t0 = time.perf_counter()
    res = sweep_grid("arc1", grid, {"k3s": 19.0}, payloads_kg=[0, 15, 30, 45],
                     experiments=["fast-p2p"], chunk_size=a.chunk_size)
    wall = time.perf_counter() - t0
    load1 = os.getloadavg()
    times = [t for t, _ in stamps]
    chunks = [b - a_ for a_, b in zip([t0] + times[:-1], times)]
    steady = sorted(chunks[1:-1])[len(chunks[1:-1]) // 2] if len(chunks) > 2 else float("nan")
    report = {
        "grid": f"{a.n}x{a.n}", "payloads": 4, "experiment": "fast-p2p (4 s, 4000 steps)",
        "rollouts": res.timing["n_rollouts"], "wall_s": round(wall, 1),
        "first_chunk_s": round(chunks[0], 1), "steady_chunk_s": round(steady, 2),
        "compile_estimate_s": round(chunks[0] - steady, 1),
        "points_per_chunk": stamps[0][1], "n_chunks": len(chunks),
        "rollouts_per_s": round(res.timing["n_rollouts"] / wall, 1),
        "n_devices": res.timing["n_devices"], "cpu_count": os.cpu_count(),
        "loadavg_before": [round(x, 2) for x in load0], "loadavg_after": [round(x, 2) for x in load1],
        "best": res.best_point(), "best_mean_max_error_mm": round(
            1e3 * float(res.metrics["mean_max_error_m"][res.best_index]), 3),
        "paper_mean_max_error_mm": round(1e3 * res.reference_metrics["mean_max_error_m"], 3),
    }
    print(json.dumps(report, indent=2))
    if a.out:
        from tuning.sweep_report import write_sweep_outputs

        write_sweep_outputs(res, a.out)


if __name__ == "__main__":
    main()
