"""Gradient tuning against CMA-ES and random search on the same loss and the same budget.

The budget is counted in forward-rollout equivalents: one evaluation of the batch loss (all
scenarios, forward only) is 1; one gradient (value_and_grad through the checkpointed scan) is
R, where R is *measured* here as the ratio of their wall times on this machine. The gradient
tuner gets N iterations (N R equivalents); CMA-ES (pycma) and random search get N R forward
evaluations of the same loss on the same scenarios (same noise seeds). All three start from
the same gains and search the same log-gain box. The best point of each is also scored on the
held-out validation scenarios.

    PYTHONPATH=. .venv/bin/python benchmarks/tune_baselines.py --out bench_out/tune_baselines
    (add --quick for a small smoke run)

Writes OUT/baselines.csv (loss against rollouts, per method), OUT/baselines.md (the table),
OUT/baselines.json and OUT/baselines.png.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import hydroarc_jax  # noqa: E402,F401
from hydroarc_jax import gains_files, plant_files  # noqa: E402
from hydroarc_jax.params import SensorParams  # noqa: E402
from tuning.gain_space import GainSpace, gains_from_theta  # noqa: E402
from tuning.loss import (TRUTH_CONFIG, LossWeights, batch_loss, make_batch,  # noqa: E402
                         perturbation_set)
from tuning.tune import DEFAULT_PAYLOADS_KG, _value_and_grad, optimise  # noqa: E402
from tuning.validate import DEFAULT_EXPERIMENTS, HELDOUT_PAYLOADS_KG, heldout_seeds  # noqa: E402
from tuning.validate import evaluate  # noqa: E402


@partial(jax.jit, static_argnames=("controller", "names"))
def _forward(theta, base, batch, model, *, controller, names):
    return batch_loss(controller, gains_from_theta(theta, base, names), model, batch,
                      LossWeights(), ("mean", 1.0), SensorParams(), TRUTH_CONFIG,
                      checkpoint=False)[0]


def _median_time(f, reps):
    jax.block_until_ready(f())  # compile
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(f())
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--controller", default="arc1")
    ap.add_argument("--iterations", type=int, default=40, help="gradient iterations (budget)")
    ap.add_argument("--horizon", type=float, default=2.0)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--box", type=float, default=1.0,
                    help="search box half-width in log-gain (1.0 = a factor e either way)")
    ap.add_argument("--quick", action="store_true", help="tiny smoke run")
    ap.add_argument("--seed", type=int, default=0, help="seed of CMA-ES and random search")
    ap.add_argument("--out", default="bench_out/tune_baselines")
    a = ap.parse_args(argv)
    out = Path(a.out)
    params = plant_files.load_params()
    _, init, _ = gains_files.load_gains(None, a.controller)
    payloads, experiments, perts = DEFAULT_PAYLOADS_KG, DEFAULT_EXPERIMENTS, perturbation_set(None)
    if a.quick:
        a.iterations, a.horizon, payloads, perts = 4, 0.3, (0.0, 45.0), [{}]
    batch, labels = make_batch(params, experiments, payloads, list(range(a.seeds)), perts,
                               a.horizon)
    space0 = GainSpace.create(a.controller, init)
    theta0 = space0.initial_theta()
    lo0, hi0 = space0.log_bounds()
    lo, hi = np.maximum(theta0 - a.box, lo0), np.minimum(theta0 + a.box, hi0)
    clip = lambda t: np.clip(t, lo, hi)
    base = type(space0.base)(*(jnp.asarray(v) for v in space0.base))
    names = space0.names

    def fwd(theta):
        return float(_forward(jnp.asarray(theta), base, batch, params, controller=a.controller,
                              names=names))

    def vg(theta):
        return _value_and_grad(jnp.asarray(theta), base, batch, params, SensorParams(),
                               controller=a.controller, names=names, weights=LossWeights(),
                               objective=("mean", 1.0), config=TRUTH_CONFIG, checkpoint=True,
                               Ts=1e-3)

    # -- cost of one gradient in forward rollouts ---------------------------------------
    reps = 2 if a.quick else 5
    t_f = _median_time(lambda: _forward(jnp.asarray(theta0), base, batch, params,
                                        controller=a.controller, names=names), reps)
    t_g = _median_time(lambda: vg(theta0), reps)
    ratio = t_g / t_f
    budget = int(round(a.iterations * ratio))
    print(f"scenarios {len(labels)} x {batch.x_ref.shape[1]} steps: forward {t_f * 1e3:.1f} ms, "
          f"gradient {t_g * 1e3:.1f} ms -> one gradient = {ratio:.2f} forward rollouts; "
          f"budget {a.iterations} gradients = {budget} forward evaluations", flush=True)

    curves = {}
    # -- gradient (Adam, as hydroarc tune) ---------------------------------------------
    t = time.perf_counter()
    res = optimise(vg, theta0, clip, a.iterations, 0.05, 1.0)
    wall_grad = time.perf_counter() - t
    curves["gradient (Adam)"] = [((i + 1) * ratio, r["best_loss"]) for i, r in enumerate(res.history)]
    best = {"gradient (Adam)": res.best_theta}
    print(f"gradient: best {res.best_loss:.4f} in {wall_grad:.0f} s", flush=True)

    # -- CMA-ES (pycma) ------------------------------------------------------------------
    import cma

    t = time.perf_counter()
    es = cma.CMAEvolutionStrategy(list(theta0), a.box / 2.0,
                                  {"bounds": [list(lo), list(hi)], "seed": a.seed + 1,
                                   "verbose": -9, "maxfevals": budget})
    n_eval, best_v, best_x, curve = 0, np.inf, theta0, []
    while n_eval < budget and not es.stop():
        xs = es.ask()
        xs = xs[: budget - n_eval]
        vs = [fwd(x) for x in xs]
        for x, v in zip(xs, vs):
            n_eval += 1
            if v < best_v:
                best_v, best_x = v, np.asarray(x)
            curve.append((n_eval, best_v))
        if len(xs) == es.popsize:
            es.tell(xs, vs)
    curves["CMA-ES"], best["CMA-ES"] = curve, best_x
    print(f"CMA-ES: best {best_v:.4f} after {n_eval} evaluations in "
          f"{time.perf_counter() - t:.0f} s", flush=True)

    # -- random search (uniform in the log box) -----------------------------------------
    rng = np.random.default_rng(a.seed)
    t = time.perf_counter()
    best_v, best_x, curve = fwd(theta0), theta0, [(1, None)]
    curve = [(1, best_v)]
    for i in range(1, budget):
        x = rng.uniform(lo, hi)
        v = fwd(x)
        if v < best_v:
            best_v, best_x = v, x
        curve.append((i + 1, best_v))
    curves["random search"], best["random search"] = curve, best_x
    print(f"random: best {best_v:.4f} in {time.perf_counter() - t:.0f} s", flush=True)

    # -- held-out scores of each method's best ------------------------------------------
    held = {}
    for name, th in [("initial", theta0)] + list(best.items()):
        gains = space0.gains_numpy(th)
        ev = evaluate(a.controller, gains, params, experiments, HELDOUT_PAYLOADS_KG,
                      heldout_seeds(2), 1.0 if a.quick else None)
        held[name] = {"gains": space0.values(th),
                      "heldout_loss": float(np.mean([ev[e]["loss"] for e in experiments])),
                      **{f"{e}_mean_max_error_mm": ev[e]["mean_max_error_m"] * 1e3
                         for e in experiments}}

    # -- table, csv, plot ---------------------------------------------------------------
    out.mkdir(parents=True, exist_ok=True)
    marks = [0.25, 0.5, 1.0]
    lines = [f"Budget: {a.iterations} gradients = {budget} forward rollouts of the batch "
             f"({len(labels)} scenarios x {batch.x_ref.shape[1]} steps); one gradient = "
             f"{ratio:.2f} forward (forward {t_f * 1e3:.1f} ms, gradient {t_g * 1e3:.1f} ms).", "",
             "| method | " + " | ".join(f"best loss @ {int(m * 100)} % budget" for m in marks)
             + " | held-out loss | " + " | ".join(f"{e} mean max err (mm)" for e in experiments)
             + " |", "|" + "---|" * (2 + len(marks) + len(experiments))]

    def at(curve, x):
        vals = [v for c, v in curve if c <= x + 1e-9]
        return vals[-1] if vals else float("nan")

    for name, curve in curves.items():
        h = held[name]
        lines.append(f"| {name} | " + " | ".join((f"{at(curve, m * budget):.4f}" if np.isfinite(at(curve, m * budget)) else "-") for m in marks)
                     + f" | {h['heldout_loss']:.4f} | "
                     + " | ".join(f"{h[f'{e}_mean_max_error_mm']:.3f}" for e in experiments) + " |")
    h = held["initial"]
    lines.append(f"| initial gains | {fwd(theta0):.4f} | | | {h['heldout_loss']:.4f} | "
                 + " | ".join(f"{h[f'{e}_mean_max_error_mm']:.3f}" for e in experiments) + " |")
    table = "\n".join(lines) + "\n"
    print(table)
    (out / "baselines.md").write_text(table)
    rows = ["method,rollouts,best_loss"] + [f"{n},{c:.3f},{v!r}" for n, cur in curves.items()
                                            for c, v in cur]
    (out / "baselines.csv").write_text("\n".join(rows) + "\n")
    (out / "baselines.json").write_text(json.dumps({
        "forward_s": t_f, "gradient_s": t_g, "gradient_in_forward_rollouts": ratio,
        "budget_rollouts": budget, "iterations": a.iterations, "scenarios": len(labels),
        "steps": int(batch.x_ref.shape[1]), "heldout": held,
        "final_best_loss": {n: c[-1][1] for n, c in curves.items()}}, indent=2))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, curve in curves.items():
        c = np.array(curve, dtype=float)
        ax.step(c[:, 0], c[:, 1], where="post", label=name)
    ax.set_xlabel("forward-rollout equivalents of the scenario batch")
    ax.set_ylabel("best batch loss so far")
    ax.set_title(f"{a.controller}: gradient vs CMA-ES vs random search (1 grad = {ratio:.1f} fwd)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "baselines.png", dpi=110)
    print(f"wrote {out}/baselines.{{md,csv,json,png}}")


if __name__ == "__main__":
    main()
