"""Cutting logs into the fixed-length segments of the multiple-shooting fit.

Each segment restarts the simulation from a measured state: position and velocity from a
local straight-line fit of the measured position, pressures from a short local mean. The
valve spool state is not measured; it is rebuilt by running the valve dynamics alone over a
``prefix`` of logged commands before the segment (exact: the spool does not depend on the
rest of the plant), so segments start no earlier than ``prefix`` samples into a log. The
warm-up starts at rest on the first prefix command; that guess is forgotten as
exp(-2 pi f_v T_prefix): 7e-9 of the command's swing for 0.3 s at 10 Hz.
All segments of all logs are stacked into arrays of one shape, so one vmapped function
simulates them all; a short last segment is padded and masked.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

from hydroarc_jax.params import PlantParams

from .logs import Log


class Segments(NamedTuple):
    """Stacked segments (S of them, L samples each, P prefix commands)."""

    u: np.ndarray  # (S, L) command held over each sample
    u_pre: np.ndarray  # (S, P) the commands before the segment (spool warm-up)
    meas: np.ndarray  # (S, L, 3) measured x, p1, p2
    mask: np.ndarray  # (S, L) 1 where a sample is real, 0 for padding
    state0: np.ndarray  # (S, 4) measured x, v, p1, p2 at the first sample
    payload_kg: np.ndarray  # (S,)
    Ps: np.ndarray  # (S,)
    Pr: np.ndarray  # (S,)
    log_index: np.ndarray  # (S,) which log
    start: np.ndarray  # (S,) first sample index in its log


def measured_state(log: Log, k: int, half: int = 20, p_half: int = 2):
    """(x, v, p1, p2) at sample k from local fits (x, v: a line over +-half samples)."""
    n = len(log)
    a, b = max(0, k - half), min(n, k + half + 1)
    t = log.t[a:b] - log.t[k]
    A = np.stack([np.ones_like(t), t], axis=1)
    (x0, v0), *_ = np.linalg.lstsq(A, log.x[a:b], rcond=None)
    pa, pb = max(0, k - p_half), min(n, k + p_half + 1)
    return np.array([x0, v0, log.p1[pa:pb].mean(), log.p2[pa:pb].mean()])


def make_segments(logs, contexts, length: int = 250, prefix: int = 300,
                  min_length: int = 50) -> Segments:
    """Non-overlapping segments of ``length`` samples covering each log after ``prefix``."""
    rows = {k: [] for k in Segments._fields}
    for li, (lg, ctx) in enumerate(zip(logs, contexts)):
        n = len(lg)
        for k0 in range(prefix, n - min_length + 1, length):
            k1 = min(n, k0 + length)
            m = k1 - k0
            pad = length - m
            rows["u"].append(np.concatenate([lg.u[k0:k1], np.full(pad, lg.u[k1 - 1])]))
            rows["u_pre"].append(lg.u[k0 - prefix:k0])
            meas = np.stack([lg.x[k0:k1], lg.p1[k0:k1], lg.p2[k0:k1]], axis=1)
            rows["meas"].append(np.concatenate([meas, np.repeat(meas[-1:], pad, axis=0)]))
            rows["mask"].append(np.concatenate([np.ones(m), np.zeros(pad)]))
            rows["state0"].append(measured_state(lg, k0))
            rows["payload_kg"].append(ctx["payload_kg"])
            rows["Ps"].append(ctx["Ps"])
            rows["Pr"].append(ctx["Pr"])
            rows["log_index"].append(li)
            rows["start"].append(k0)
    if not rows["u"]:
        raise ValueError("no log is long enough for one fit segment")
    return Segments(**{k: np.asarray(v, dtype=int if k in ("log_index", "start") else float)
                       for k, v in rows.items()})


def noise_std(logs) -> np.ndarray:
    """Per-channel (x, p1, p2) measurement noise, from the second differences of the logs.

    For white noise of std s the second difference has std sqrt(6) s, while a smooth signal's
    is tiny at 1 kHz; the median absolute deviation ignores the few sharp transients.
    """
    out = []
    for name in ("x", "p1", "p2"):
        d2 = np.concatenate([np.diff(getattr(lg, name), 2) for lg in logs])
        mad = np.median(np.abs(d2 - np.median(d2)))
        out.append(mad / 0.6744897501960817 / np.sqrt(6.0))
    return np.asarray(out)


def segment_logs(logs: Sequence[Log], params: PlantParams, segment_s: float = 0.5,
                 prefix_s: float = 0.3) -> Segments:
    """Cut logs into the fit's multiple-shooting segments (start states measured, payload and
    supply per log from its metadata, else ``params``); feed them to :func:`predict`."""
    Ts = logs[0].Ts
    L = max(20, int(round(segment_s / Ts)))
    prefix = max(1, int(round(prefix_s / Ts)))
    return make_segments(logs, [lg.context(params) for lg in logs], length=L, prefix=prefix)

