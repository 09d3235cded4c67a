"""The tuning objective's settings: the per-scenario loss weights (:class:`LossWeights`) and
the batch objective's name (:func:`parse_objective`: mean, worst case or CVaR).

No JAX import: the CLI parses ``--objective`` and shows the defaults without starting JAX.
The loss itself is :mod:`tuning.loss`.
"""

from __future__ import annotations

from typing import NamedTuple


class LossWeights(NamedTuple):
    """Weights of the per-scenario loss terms (see the module docstring for the formula)."""

    rms: float = 1.0  # per mm RMS tracking error
    max: float = 1.0  # per mm max tracking error
    chatter: float = 0.2  # per V RMS of the command increments
    saturation: float = 2.0  # per unit share of samples at the valve limit
    pressure: float = 1.0  # per MPa below the floor or above supply
    diverged: float = 10.0  # per diverged scenario
    ref_rms: float = 0.0  # per mm RMS error against the unfiltered xLd (set it when tuning wf)
    p_floor: float = 1.0e5  # Pa: pressures below this count as cavitation risk
    #: measure tracking from the rollout's settle window on (``max_error_settled``,
    #: ``rms_error_settled``: sample 0's position noise is not a tracking error); False: the
    #: raw whole-run errors of earlier releases
    settled: bool = True


def parse_objective(text: str):
    """'mean' | 'worst' | 'cvar:ALPHA' (0 < ALPHA <= 1) -> (kind, alpha). ValueError if bad."""
    text = text.strip().lower()
    if text in ("mean", "worst"):
        return (text, 1.0)
    if text.startswith("cvar:"):
        try:
            alpha = float(text[5:])
        except ValueError:
            alpha = float("nan")
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f"cvar level must be in (0, 1], got {text[5:]!r}")
        return ("cvar", alpha)
    raise ValueError(f"unknown objective {text!r}; valid: mean, worst, cvar:ALPHA")
