"""The paper's scaled state space (spec section 2): the scalings Sc3, Sc4 and the constants
of (6)-(8) the ARC computes from its nominal plant.

Plain arithmetic and no JAX import: the same function serves the controller inside traced
code (its leaves are tracers there) and the export, which writes these constants for a
real-time target without starting JAX.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from ..params import PlantParams

#: Scaling of pressure (Pa) and valve command (V) in the paper's state space (spec 2).
SC3 = 2.8085e6
SC4 = 0.08588


class ScaledModel(NamedTuple):
    """The constants of (6)-(8) the controller uses, derived from the nominal plant."""

    Ac: object
    kqc: object
    kv: object
    Ah1: object
    Ah2: object
    A1b: object
    A2b: object
    Psb: object
    Prb: object


def scaled_model(p: PlantParams) -> ScaledModel:
    # sqrt(Sc3) of a constant: math.sqrt rounds exactly as jnp.sqrt does (IEEE sqrt).
    k = p.kq1 * SC4 * math.sqrt(SC3)
    return ScaledModel(
        Ac=p.A2 / p.A1, kqc=p.kq2 / p.kq1, kv=p.Vh2 / p.Vh1, Ah1=p.A1 / p.Vh1,
        Ah2=p.A2 / p.Vh1, A1b=p.A1 / k, A2b=p.A2 / k, Psb=p.Ps / SC3, Prb=p.Pr / SC3,
    )
