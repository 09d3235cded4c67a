"""Which gains are tuned, and the log parametrisation that keeps them positive.

The optimiser works on ``theta = log(g)`` for the tuned gains ``g`` (all positive), so a step
changes a gain by a factor, gains of very different scales (kp ~ 20, Gamma_1 ~ 0.01) share one
learning rate, and a gain can never cross zero. User bounds ``[lo, hi]`` are a box in log space:
after every step theta is clipped into it (a projected gradient step), which is exact and
reproducible on resume.

Names: ARC ``kp, k2s, k3s, gamma1 .. gamma6, w2, w3, wf`` (``gamma<i>`` is the adaptation rate
of theta<i>, entry i-1 of ``ArcGains.gamma``); PID ``Kp, Ki, Kd, Kvff, Kaff, wf``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# jax.numpy is imported where the gains are built (traced code), not here: the CLI reads the
# default tuned sets without starting JAX.

from hydroarc_jax.controllers.registry import (
    CONTROLLER_NAMES, controller_spec, gain_names, gain_specs, get_gain, is_arc, set_gains,
)

#: Default tuned sets (the registry's): the feedback gains and the two adaptation rates the
#: paper uses (ARC); the gains the classical PID+FF design sets (PID).
DEFAULT_TUNED = {name: controller_spec(name).default_tuned for name in CONTROLLER_NAMES}


def tunable_names(controller: str) -> tuple:
    return gain_names(controller)


def default_bounds(controller: str) -> dict:
    """{name: (lo, hi)}: the registry's default search box of every gain."""
    return {n: g.bounds for n, g in gain_specs(controller).items()}


@dataclass(frozen=True)
class GainSpace:
    """The map between a vector theta (log of the tuned gains) and a full gains pytree."""

    controller: str
    base: object  # ArcGains or PidGains: the untuned values
    names: tuple
    lo: tuple  # bounds of the gains (not of the logs)
    hi: tuple

    @staticmethod
    def create(controller: str, base, names=None, bounds: dict | None = None) -> "GainSpace":
        """Raise ValueError for an unknown name, a bad bound, or a start outside (0, inf)."""
        names = tuple(names) if names else controller_spec(controller).default_tuned
        valid = tunable_names(controller)
        unknown = [n for n in names if n not in valid]
        if unknown:
            raise ValueError(f"unknown gain(s) {unknown} for {controller}; valid: {', '.join(valid)}")
        if len(set(names)) != len(names):
            raise ValueError(f"gain names repeated in {list(names)}")
        bounds = dict(bounds or {})
        bad = [n for n in bounds if n not in names]
        if bad:
            raise ValueError(f"bounds given for gain(s) {bad} that are not tuned; tuned: "
                             f"{', '.join(names)}")
        lo, hi = [], []
        for n in names:
            a, b = bounds.get(n, gain_specs(controller)[n].bounds)
            if not (np.isfinite(a) and np.isfinite(b) and 0 < a < b):
                raise ValueError(f"bounds of {n} must satisfy 0 < lo < hi, got {a}:{b}")
            v = get_gain(base, n)
            if not v > 0:
                raise ValueError(f"initial {n} = {v} must be > 0 to be tuned in log space "
                                 f"(give a positive start with --init)")
            if not a <= v <= b:
                raise ValueError(f"initial {n} = {v} is outside its bounds [{a}, {b}]")
            lo.append(float(a))
            hi.append(float(b))
        base = type(base)(*(np.asarray(v, dtype=float) for v in base))
        return GainSpace(controller, base, names, tuple(lo), tuple(hi))

    @property
    def size(self) -> int:
        return len(self.names)

    def initial_theta(self) -> np.ndarray:
        return np.log(np.array([get_gain(self.base, n) for n in self.names]))

    def log_bounds(self):
        return np.log(np.array(self.lo)), np.log(np.array(self.hi))

    def clip(self, theta):
        lo, hi = self.log_bounds()
        return np.clip(np.asarray(theta, dtype=float), lo, hi)

    def to_gains(self, theta):
        """Gains pytree (jnp leaves) with the tuned entries exp(theta); traceable."""
        return gains_from_theta(theta, self.base, self.names)

    def values(self, theta) -> dict:
        """{name: gain} for reporting (plain floats)."""
        return {n: float(np.exp(t)) for n, t in zip(self.names, np.asarray(theta))}

    def start_values(self) -> dict:
        """{name: initial gain}, exactly as given."""
        return {n: get_gain(self.base, n) for n in self.names}

    def gains_numpy(self, theta):
        """Gains with plain numpy/float leaves, ready for ``gains_files.save_gains``."""
        import jax.numpy as jnp

        g = self.to_gains(jnp.asarray(theta))
        return type(g)(*(np.asarray(v, dtype=float) for v in g))


def gains_from_theta(theta, base, names):
    """``base`` with the gains ``names`` replaced by exp(theta) (traceable in theta and base;
    ``names`` is static)."""
    import jax.numpy as jnp

    return set_gains(base, {n: jnp.exp(theta[i]) for i, n in enumerate(names)})


__all__ = ["GainSpace", "DEFAULT_TUNED", "default_bounds", "tunable_names", "gains_from_theta",
           "is_arc"]
