"""Figures of a tuning run and of a Pareto front (matplotlib, Agg backend; outside traced
code)."""

from __future__ import annotations

import io as _io
import math

import numpy as np


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png(fig, plt) -> bytes:
    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def _num(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def tuning_figure_png(result) -> bytes:
    """Objective (and best feasible objective) against iteration/generation, the largest
    constraint violation, and each tuned gain relative to its start."""
    plt = _figure()
    h = [r for r in result.history if r.get("search", 0) == 0]
    it = np.array([r["iteration"] for r in h])
    fig, (ax1, ax2, ax3) = plt.subplots(3, 1, figsize=(7.5, 8.5), sharex=True)
    obj = [_num(r.get("objective", r.get("loss"))) for r in h]
    ax1.plot(it, obj, label="objective (Adam) / population best (CMA-ES)")
    ax1.plot(it, [_num(r.get("best_loss")) for r in h], "--", label="best point so far")
    skipped = [r["iteration"] for i, r in enumerate(h)
               if r.get("skipped", 0) > (h[i - 1].get("skipped", 0) if i else 0)]
    if skipped:
        best = {r["iteration"]: _num(r.get("best_loss")) for r in h}
        ax1.plot(skipped, [best[s] for s in skipped], "rx", label="skipped (non-finite gradient)")
    phases = [r.get("phase") for r in h]
    if "polish" in phases:
        ax1.axvline(it[phases.index("polish")], color="k", lw=0.8, ls=":")
    ax1.set_ylabel("training objective")
    finite = [v for v in obj if math.isfinite(v)]
    if finite and min(finite) > 0 and max(finite) / min(finite) > 10:
        ax1.set_yscale("log")
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend(fontsize=8)
    ax1.set_title(f"hydroarc tune --method {getattr(result, 'method', 'adam')}: "
                  f"{result.controller}, validated={result.validated}")
    viol = [_num(r.get("violation", r.get("min_violation"))) for r in h]
    bviol = [_num(r.get("best_violation")) for r in h]
    ax2.plot(it, viol, label="violation of the step (Adam) / least violated (CMA-ES)")
    ax2.plot(it, bviol, "--", label="violation of the best point")
    ax2.set_ylabel("largest g (0 = at the limit)")
    ax2.axhline(0.0, color="k", lw=0.6)
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=8)
    for name, v0 in result.initial.items():
        ax3.plot(it, [_num(r.get(name)) / v0 for r in h], label=f"{name} (start {v0:.3g})")
    ax3.set_yscale("log")
    ax3.set_ylabel("gain / initial gain")
    ax3.set_xlabel("iteration / generation")
    ax3.grid(True, which="both", alpha=0.3)
    ax3.legend(fontsize=8)
    fig.tight_layout()
    return _png(fig, plt)


def pareto_figure_png(result, picked=None) -> bytes:
    """Held-out tracking error against valve activity: every point (validated filled,
    failed hollow), the frontier as a line, the initial gains and the picked point."""
    plt = _figure()
    fig, ax = plt.subplots(figsize=(7.0, 5.0))
    pts = result.points
    for i, p in enumerate(pts):
        ax.plot(p.chatter_ratio, p.error_mm, "o", ms=8,
                mfc="C0" if p.validated else "none", mec="C0")
        # alternate the label above / below its point: neighbouring limits often land close
        ax.annotate(f"{p.sweep} <= {p.limit:g}", (p.chatter_ratio, p.error_mm),
                    textcoords="offset points", xytext=(6, 4 if i % 2 == 0 else -11),
                    fontsize=8)
    front = sorted([p for p in pts if p.on_front], key=lambda p: p.chatter_ratio)
    if front:
        ax.plot([p.chatter_ratio for p in front], [p.error_mm for p in front], "-", color="C0",
                label="frontier (validated, non-dominated)")
    if result.initial:
        ax.plot(1.0, result.initial["error_mm"], "s", color="C3", ms=8, label="initial gains")
    if picked is not None:
        ax.plot(picked.chatter_ratio, picked.error_mm, "*", color="C2", ms=16,
                label=f"picked (point {picked.index})")
    ax.plot([], [], "o", mfc="C0", mec="C0", label="validated")
    ax.plot([], [], "o", mfc="none", mec="C0", label="failed the gate")
    ax.set_xlabel("valve activity: held-out du_rms / initial gains'")
    ax.set_ylabel("held-out mean settled max error (mm)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"hydroarc tune --pareto: {result.controller}")
    fig.tight_layout()
    return _png(fig, plt)
