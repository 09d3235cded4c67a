"""Files of a finished sweep: ``sweep.csv``, ``sweep.json`` and heatmaps of 2-D slices.

Everything is rendered in memory first and written with ``jsonfiles.write_atomic`` at the end, so an
error while plotting leaves no half-written output behind.
"""

from __future__ import annotations

import csv
import datetime as _dt
import io as _stdio
import itertools
from pathlib import Path

import numpy as np

from hydroarc_jax import __version__, gains_files, jsonfiles

from .sweep import SweepResult

#: Panels of each heatmap figure: (metric, title, scale to display units, unit).
HEATMAP_PANELS = (
    ("mean_max_error_m", "mean of max |x - x1d|", 1e3, "mm"),
    ("mean_rms_error_m", "mean RMS error", 1e3, "mm"),
    ("mean_saturation_fraction", "saturated share of samples", 1.0, ""),
)
#: At most this many axis pairs get a heatmap (a 5-D grid has 10 pairs).
MAX_HEATMAPS = 10


def csv_text(res: SweepResult) -> str:
    """One row per grid point: grid values, fixed values, aggregated metrics (repr floats)."""
    buf = _stdio.StringIO()
    rows = [res.row(i) for i in range(len(next(iter(res.points.values()))))]
    w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: repr(float(v)) for k, v in r.items()})
    return buf.getvalue()


def json_document(res: SweepResult, params_file=None) -> dict:
    G = len(next(iter(res.points.values())))
    best = res.best_index
    ref = res.reference_metrics
    ratio = None
    if ref.get(res.rank_by, 0) > 0:
        ratio = float(res.metrics[res.rank_by][best]) / ref[res.rank_by]
    gains_doc = gains_files.gains_document(res.controller, res.best_gains())
    doc = {
        "format": "hydroarc.sweep", "version": 1,
        "controller": res.controller,
        "grid": {k: [float(v) for v in a] for k, a in res.grid.items()},
        "grid_shape": list(res.shape),
        "grid_order": "C: the last grid axis varies fastest along 'points'",
        "fixed": {k: float(v) for k, v in res.fixed.items()},
        "scenarios": {"payloads_kg": res.payloads_kg, "experiments": res.experiments,
                      "seeds": res.seeds},
        "plant": {"params_file": str(params_file) if params_file else None,
                  **res.settings},
        "rank_by": res.rank_by,
        "best": {"index": best, "values": res.best_point(),
                 "metrics": {k: float(v[best]) for k, v in res.metrics.items()},
                 "gains": gains_doc["gains"],
                 "any_point_without_divergence": bool(
                     (np.asarray(res.metrics["diverged_fraction"]) == 0).any())},
        "reference": {"label": reference_label(res.controller) + " gains (bundled defaults)",
                      "values": res.reference_values, "metrics": ref},
        "best_over_reference": {res.rank_by: ratio},
        "timing": res.timing,
        "hydroarc_version": __version__,
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "points": [res.row(i) for i in range(G)],
    }
    return jsonfiles.to_jsonable(doc, nonfinite_as_null=True)


def reference_label(controller: str) -> str:
    """What the reference point is: the paper's gains for the ARC, the bundled classical
    PID+FF gains for the PID."""
    return "paper" if controller in ("arc1", "arc2") else "default PID"


def _edges(axis: np.ndarray) -> np.ndarray:
    mid = 0.5 * (axis[1:] + axis[:-1])
    return np.concatenate([[axis[0] - (mid[0] - axis[0])], mid, [axis[-1] + (axis[-1] - mid[-1])]])


def heatmaps(res: SweepResult) -> dict:
    """PNG bytes per file name: one figure per pair of grid axes (other axes held at the
    best point), panels of :data:`HEATMAP_PANELS`; for a 1-D grid one line plot. Points
    where any scenario diverged are hatched grey. The best point is a star, the paper's
    point (its value on each of the two axes) a white circle when it lies inside the grid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm, Normalize
    from matplotlib.patches import Patch

    names = list(res.grid)
    shape = res.shape
    best_idx = np.unravel_index(res.best_index, shape)
    diverged = np.asarray(res.metrics["diverged_fraction"]).reshape(shape) > 0
    out = {}
    if len(names) == 1:
        n = names[0]
        ax_vals = res.grid[n]
        fig, axs = plt.subplots(1, len(HEATMAP_PANELS), figsize=(4.2 * len(HEATMAP_PANELS), 3.4))
        for ax, (key, title, scale, unit) in zip(axs, HEATMAP_PANELS):
            y = np.asarray(res.metrics[key]) * scale
            ax.plot(ax_vals, y, "o-", ms=3)
            ax.plot(ax_vals[diverged], y[diverged], "x", color="red", label="diverged")
            ax.plot(ax_vals[best_idx[0]], y[best_idx[0]], "*", ms=14, color="gold",
                    mec="k", label="best")
            ax.axvline(res.reference_values[n], color="grey", ls="--",
                       label=reference_label(res.controller))
            ax.set_xlabel(n)
            ax.set_title(f"{title}" + (f" [{unit}]" if unit else ""), fontsize=9)
        axs[0].legend(fontsize=7)
        fig.suptitle(f"{res.controller} sweep over {n}; scenarios: {', '.join(res.experiments)},"
                     f" payloads {res.payloads_kg} kg", fontsize=9)
        fig.tight_layout()
        out[f"sweep_{n}.png"] = _png(fig, plt)
        return out

    for i, j in list(itertools.combinations(range(len(names)), 2))[:MAX_HEATMAPS]:
        ni, nj = names[i], names[j]
        index = tuple(slice(None) if k in (i, j) else best_idx[k] for k in range(len(names)))
        held = {names[k]: float(res.grid[names[k]][best_idx[k]])
                for k in range(len(names)) if k not in (i, j)}
        xi, xj = res.grid[ni], res.grid[nj]
        fig, axs = plt.subplots(1, len(HEATMAP_PANELS), figsize=(4.6 * len(HEATMAP_PANELS), 3.9))
        for ax, (key, title, scale, unit) in zip(axs, HEATMAP_PANELS):
            z = np.asarray(res.metrics[key]).reshape(shape)[index] * scale
            div = diverged[index]  # (len of axis i, len of axis j): rows are y = axis i
            zmask = np.ma.masked_where(div, z)
            pos = zmask.compressed()
            pos = pos[pos > 0]
            if unit and pos.size and pos.max() / pos.min() > 20:
                norm = LogNorm(vmin=pos.min(), vmax=pos.max())
            else:
                norm = Normalize(vmin=float(zmask.min()) if zmask.count() else 0.0,
                                 vmax=float(zmask.max()) if zmask.count() else 1.0)
            ax.set_facecolor("0.8")
            pcm = ax.pcolormesh(_edges(xj), _edges(xi), zmask, norm=norm, cmap="viridis",
                                shading="flat")
            if div.any():  # diverged cells: masked above, shown in grey
                ax.pcolormesh(_edges(xj), _edges(xi), np.ma.masked_where(~div, np.ones_like(z)),
                              cmap="Greys", vmin=0, vmax=2, shading="flat")

            fig.colorbar(pcm, ax=ax, label=unit or None)
            ax.plot(xj[best_idx[j]], xi[best_idx[i]], "*", ms=16, color="gold", mec="k",
                    label="best")
            rj, ri = res.reference_values[nj], res.reference_values[ni]
            inside = xj[0] <= rj <= xj[-1] and xi[0] <= ri <= xi[-1]
            if inside:
                ax.plot(rj, ri, "o", ms=9, mfc="white", mec="k",
                        label=f"{reference_label(res.controller)} ({ri:g}, {rj:g})")
            ax.set_xlabel(nj)
            ax.set_ylabel(ni)
            ax.set_title(title + ("" if inside else
                                  f" ({reference_label(res.controller)} point outside)"),
                         fontsize=9)
        handles, labels = axs[0].get_legend_handles_labels()
        if diverged[index].any():
            handles.append(Patch(color=plt.get_cmap("Greys")(0.5)))
            labels.append("diverged")
        fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8,
                   frameon=False)
        sup = f"{res.controller} sweep: {ni} x {nj}"
        if held:
            sup += "  (held at best: " + ", ".join(f"{k}={v:g}" for k, v in held.items()) + ")"
        sup += f"; scenarios: {', '.join(res.experiments)}, payloads {res.payloads_kg} kg"
        fig.suptitle(sup, fontsize=9)
        fig.tight_layout(rect=(0, 0.06, 1, 1))  # room for the legend below
        out[f"heatmap_{ni}_{nj}.png"] = _png(fig, plt)
    return out


def _png(fig, plt) -> bytes:
    buf = _stdio.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def write_sweep_outputs(res: SweepResult, out_dir, params_file=None, plots: bool = True) -> list:
    """Write ``sweep.csv``, ``sweep.json``, ``best_gains.json`` (the best point as a gains
    file, ``validated: false``) and the heatmaps into ``out_dir`` (each atomically, after
    everything has been rendered). Returns the paths written."""
    out_dir = Path(out_dir)
    doc = json_document(res, params_file)
    best_gains = gains_files.gains_document(
        res.controller, res.best_gains(), validated=False,
        provenance={"source": "hydroarc sweep: best grid point by " + res.rank_by,
                    "params_file": str(params_file) if params_file else None,
                    "scenarios": doc["scenarios"], "metrics": doc["best"]["metrics"],
                    "note": "a sweep is not the validation gate: validate before export",
                    "hydroarc_version": __version__, "date": doc["date"]})
    files = {"sweep.csv": csv_text(res), "sweep.json": jsonfiles.dumps(doc),
             "best_gains.json": jsonfiles.dumps(best_gains)}
    if plots:
        files.update(heatmaps(res))
    paths = []
    for name, data in files.items():
        jsonfiles.write_atomic(out_dir / name, data)
        paths.append(out_dir / name)
    return paths
