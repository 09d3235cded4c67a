"""Detection of the steady constant-velocity windows of a log.

The velocity is the slope of a local straight-line fit of the measured position over
``smooth_s`` (a first-order Savitzky-Golay derivative): with 0.3 mm position noise at 1 kHz a
0.2 s window gives about 1 mm/s of velocity noise, small against the slowest test speed. A
steady window is a stretch of one moving run where that velocity stays within a tolerance of
its own median; the acceleration and deceleration transients, and a settling margin after
them, are left out. A run holding several speeds gives several windows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .logs import Log


@dataclass(frozen=True)
class WindowOptions:
    smooth_s: float = 0.2  # span of the local slope fit, s
    v_min: float = 0.004  # below this |v| (m/s) the cylinder counts as at rest
    tol_rel: float = 0.10  # a steady window keeps |v - median| <= tol_rel |median| + tol_abs
    tol_abs: float = 0.002
    settle_s: float = 0.1  # dropped after the end of each transient (valve lag, loop settling)
    min_window_s: float = 0.25  # shorter steady stretches are not used


@dataclass(frozen=True)
class SteadyWindow:
    """Samples [i0, i1) of log ``log_index`` at a constant velocity ``v`` (m/s)."""

    log_index: int
    i0: int
    i1: int
    v: float  # slope of a straight-line fit of x over the window
    v_se: float  # its standard error (from the fit residuals)

    @property
    def n(self) -> int:
        return self.i1 - self.i0


def local_slope(y, Ts, n):
    """Slope of a centred least-squares line over ``n`` (odd) samples; NaN near the ends."""
    n = max(3, int(n) | 1)
    h = n // 2
    j = np.arange(-h, h + 1, dtype=float)
    kernel = j / (np.sum(j * j) * Ts)
    out = np.full(y.shape, np.nan)
    if y.shape[0] >= n:
        out[h:-h] = np.convolve(y, kernel[::-1], mode="valid")
    return out


def line_fit(t, y):
    """(slope, its standard error) of a least-squares straight line."""
    tc = t - t.mean()
    sxx = float(np.sum(tc * tc))
    slope = float(np.sum(tc * (y - y.mean())) / sxx)
    resid = y - y.mean() - slope * tc
    dof = max(1, t.shape[0] - 2)
    return slope, float(np.sqrt(np.sum(resid * resid) / dof / sxx))


def _runs(mask):
    """[start, stop) of the True runs of a boolean array."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]))


def _plateaus(vs, lo, hi, opt: WindowOptions, min_len, out):
    """Append the steady stretches of vs[lo:hi] (one moving run) to ``out``, recursively."""
    if hi - lo < min_len:
        return
    seg = vs[lo:hi]
    ref = float(np.median(seg))
    best = None
    for _ in range(4):  # fixed point: the median of the longest stretch near the median
        ok = np.abs(seg - ref) <= opt.tol_rel * abs(ref) + opt.tol_abs
        runs = _runs(ok)
        if not runs:
            return
        a, b = max(runs, key=lambda r: r[1] - r[0])
        new_ref = float(np.median(seg[a:b]))
        best = (a, b)
        if new_ref == ref:
            break
        ref = new_ref
    a, b = best
    if b - a >= min_len:
        out.append((lo + a, lo + b))
    _plateaus(vs, lo, lo + a, opt, min_len, out)
    _plateaus(vs, lo + b, hi, opt, min_len, out)


def find_windows(log: Log, log_index: int = 0, options: WindowOptions = WindowOptions()):
    """The steady constant-velocity windows of one log, in time order."""
    Ts = log.Ts
    n_smooth = int(round(options.smooth_s / Ts))
    vs = local_slope(log.x, Ts, n_smooth)
    # The slope at i sees samples i +- n_smooth/2: trim that much (plus settling) at each edge
    # of a stretch so that no transient sample is inside a window.
    trim = n_smooth // 2 + int(round(options.settle_s / Ts))
    min_len = int(round(options.min_window_s / Ts))
    moving = np.abs(np.nan_to_num(vs)) > options.v_min
    windows = []
    for sign in (1.0, -1.0):
        for lo, hi in _runs(moving & (np.sign(np.nan_to_num(vs)) == sign)):
            found = []
            _plateaus(vs, lo, hi, options, min_len + 2 * trim, found)
            for a, b in found:
                a, b = a + trim, b - trim
                if b - a < min_len:
                    continue
                v, v_se = line_fit(log.t[a:b], log.x[a:b])
                # The command must push the same way (a log with a sign-inverted valve or a
                # run driven by an external load is not a steady valve-driven window).
                if np.sign(np.mean(log.u[a:b])) != np.sign(v):
                    continue
                windows.append(SteadyWindow(log_index, int(a), int(b), v, v_se))
    return sorted(windows, key=lambda w: w.i0)
