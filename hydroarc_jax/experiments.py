"""The paper's experiments (spec section 4) as reference trajectories."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .reference import trapezoid


@dataclass(frozen=True)
class Experiment:
    """A desired trajectory xLd(t), its duration and the start position."""

    name: str
    duration: float
    x0: float
    kind: str  # "p2p" or "sine"
    v_max: float = 0.0
    a_max: float = 0.0
    x_end: float = 0.0
    t_start: float = 0.2
    paper_payloads_kg: tuple = ()
    paper_result: str = ""

    def x_ref(self, Ts: float = 1e-3, duration: float | None = None) -> np.ndarray:
        """xLd at the samples k Ts, k = 0 .. N-1 (N = duration / Ts)."""
        n = int(round((duration if duration is not None else self.duration) / Ts))
        t = np.arange(n) * Ts
        if self.kind == "p2p":
            return trapezoid(t, self.x0, self.x_end, self.v_max, self.a_max, self.t_start)
        return 0.15 + 0.08 * np.sin(np.pi * t / 2.0)


EXPERIMENTS = {
    "slow-p2p": Experiment(
        "slow-p2p", 4.0, 0.05, "p2p", v_max=0.1, a_max=0.2, x_end=0.25,
        paper_payloads_kg=(0.0, 45.0),
        paper_result="ARC1 near the 1 mm noise level throughout; ARC2 a small transient at "
        "the start of travel; both beat PID",
    ),
    "fast-p2p": Experiment(
        "fast-p2p", 4.0, 0.05, "p2p", v_max=0.3, a_max=1.5, x_end=0.25,
        paper_payloads_kg=(0.0,),
        paper_result="PID about 15 mm during the constant-velocity part; ARC1 within 3 mm, "
        "back to about 1 mm quickly after accelerating",
    ),
    "sine": Experiment(
        "sine", 16.0, 0.15, "sine", paper_payloads_kg=(45.0,),
        paper_result="ARC1 better than ARC2; pressures bounded and converge to a periodic orbit",
    ),
}
EXPERIMENT_NAMES = tuple(EXPERIMENTS)


def get_experiment(name: str) -> Experiment:
    try:
        return EXPERIMENTS[name]
    except KeyError:
        raise ValueError(
            f"unknown experiment {name!r}; valid: {', '.join(EXPERIMENT_NAMES)}"
        ) from None
