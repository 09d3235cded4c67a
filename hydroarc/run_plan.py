"""The synthetic test program: which constant-velocity runs synth-logs simulates
(:func:`plan_runs`, the bundled speeds) and on which truth plant (:func:`default_truth`).

No JAX import: ``hydroarc synth-logs --help`` shows the speeds without starting JAX. The
simulation of the runs is :mod:`hydroarc.synth_logs`.
"""

from __future__ import annotations

from dataclasses import dataclass

from hydroarc_jax import plant_files
from hydroarc_jax.params import PlantParams

#: Speeds (m/s) of the bundled set, per direction: log-spaced over the issue's 0.01 .. 0.25.
DEFAULT_SPEEDS = (0.01, 0.02, 0.04, 0.08, 0.15, 0.25)


def default_truth() -> PlantParams:
    """The synthetic truth: the bundled plant with the identified fields moved off their
    defaults (so a fit that returns its initial values fails the tests) and a 10 kg payload."""
    base = plant_files.load_params()
    return base._replace(kq1=base.kq1 * 1.05, kq2=base.kq2 * 0.96, beta_e=2.3e8, Fc=240.0,
                         Fs=330.0, vs=0.012, b_v=1300.0, payload_kg=10.0)


@dataclass(frozen=True)
class RunPlan:
    """One constant-velocity run: from x_start to x_end holding |v| = speed."""

    speed: float
    direction: str  # "ext" or "ret"
    x_start: float
    x_end: float
    accel: float
    t_start: float
    duration: float

    @property
    def name(self) -> str:
        return f"{self.direction}_v{self.speed * 1000:06.2f}mmps".replace(".", "p")


def plan_runs(speeds=DEFAULT_SPEEDS, stroke=0.279, hold_s=1.5, accel=1.5, rest_s=0.4,
              x_low=0.02, margin=0.019) -> list[RunPlan]:
    """Extension and retraction runs per speed; each holds its speed for about ``hold_s``
    (less where the stroke is too short), with ``rest_s`` at rest before and after."""
    runs = []
    for v in speeds:
        if not 0.0 < v <= 1.0:
            raise ValueError(f"speed {v} m/s outside (0, 1]")
        d = min(stroke - margin - x_low, v * hold_s + v * v / accel)
        move = d / v + v / accel
        duration = round(rest_s + move + rest_s, 3)
        x_high = x_low + d
        runs.append(RunPlan(v, "ext", x_low, x_high, accel, rest_s, duration))
        runs.append(RunPlan(v, "ret", x_high, x_low, accel, rest_s, duration))
    return runs
