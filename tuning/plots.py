"""Figures of a tuning run (matplotlib, Agg backend; outside traced code)."""

from __future__ import annotations

import io as _io

import numpy as np


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def tuning_figure_png(result) -> bytes:
    """Loss (and best loss) against iteration, and each tuned gain relative to its start."""
    plt = _figure()
    h = result.history
    it = np.array([r["iteration"] for r in h])
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7.5, 6.5), sharex=True)
    ax1.plot(it, [r["loss"] for r in h], label="loss")
    ax1.plot(it, [r["best_loss"] for r in h], "--", label="best loss")
    skipped = [r["iteration"] for i, r in enumerate(h)
               if r["skipped"] > (h[i - 1]["skipped"] if i else 0)]
    if skipped:
        ax1.plot(skipped, [h[list(it).index(s)]["best_loss"] for s in skipped], "rx",
                 label="skipped (non-finite gradient)")
    ax1.set_ylabel("batch loss")
    finite = [r["loss"] for r in h if np.isfinite(r["loss"])]
    if finite and min(finite) > 0 and max(finite) / min(finite) > 10:
        ax1.set_yscale("log")
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend()
    ax1.set_title(f"hydroarc tune: {result.controller}, validated={result.validated}")
    for name, v0 in result.initial.items():
        ax2.plot(it, [r[name] / v0 for r in h], label=f"{name} (start {v0:.3g})")
    ax2.set_yscale("log")
    ax2.set_ylabel("gain / initial gain")
    ax2.set_xlabel("iteration")
    ax2.grid(True, which="both", alpha=0.3)
    ax2.legend(fontsize=8)
    fig.tight_layout()
    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()
