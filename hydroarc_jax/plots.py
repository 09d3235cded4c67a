"""Figures of rollouts (outside traced code; plain matplotlib, Agg backend)."""

from __future__ import annotations

import io as _io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .jsonfiles import write_atomic  # noqa: E402


def save_figure(fig, path) -> None:
    """Render to memory, then write atomically (no half-written PNG on interrupt)."""
    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    write_atomic(path, buf.getvalue())


def tracking_figure(runs: dict, title: str):
    """The paper's Figs 7-13 layout: tracking error, pressures, valve command, estimates.

    ``runs`` maps a label (controller name) to its series dict (see RECORD_COLUMNS).
    """
    fig, axes = plt.subplots(5, 1, figsize=(9, 12), sharex=True)
    for label, s in runs.items():
        t = s["t"]
        axes[0].plot(t, s["x"] * 1e3, label=f"{label} x")
        axes[1].plot(t, (s["x"] - s["x1d"]) * 1e3, label=label, lw=0.8)
        axes[2].plot(t, s["p1"] / 1e6, label=f"{label} p1", lw=0.8)
        axes[2].plot(t, s["p2"] / 1e6, "--", label=f"{label} p2", lw=0.8)
        axes[3].plot(t, s["u_V"], label=label, lw=0.6)
        if label != "pid":
            axes[4].plot(t, s["theta1_hat"], label=f"{label} theta1^")
            axes[4].plot(t, s["theta2_hat"], "--", label=f"{label} theta2^")
    first = next(iter(runs.values()))
    axes[0].plot(first["t"], first["xLd"] * 1e3, "k:", label="xLd")
    axes[0].set_ylabel("position (mm)")
    axes[1].set_ylabel("x - x1d (mm)")
    axes[2].set_ylabel("pressure (MPa)")
    axes[3].set_ylabel("valve command (V)")
    axes[4].set_ylabel("estimates (scaled)")
    axes[4].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper right", ncol=3)
    axes[0].set_title(title)
    fig.tight_layout()
    return fig


def series_to_csv(series: dict) -> str:
    cols = list(series)
    data = np.column_stack([series[c] for c in cols])
    buf = _io.StringIO()
    np.savetxt(buf, data, delimiter=",", header=",".join(cols), comments="", fmt="%.10g")
    return buf.getvalue()
