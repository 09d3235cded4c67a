"""Is a plant file plausible? Checks a user's numbers against each other before anything runs.

Loading a file (:func:`hydroarc_jax.plant_files.load_params`) refuses what is impossible (a negative
area, a triangle that cannot close, a lever table that misses the stroke). This module says
what is *implausible*: numbers that load but describe no machine a servo-hydraulic axis is,
or one the tools' design assumptions do not fit. Each finding names its field and says why.

Numpy only (no JAX): ``hydroarc params check`` stays fast.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import PAYLOAD_RANGE_KG, PlantParams

#: Dead volume (hoses, manifold, cushions) against the swept volume of its chamber: below
#: this the chamber would be stiffer than any real piping allows, above it the hoses would
#: be many times the cylinder (the paper's arm: 0.88 and 2.0).
DEAD_VOLUME_RATIO = (0.02, 20.0)
#: The return line's pressure as a share of the supply's, at most.
MAX_RETURN_SHARE = 0.3
#: Supply pressures of industrial servo-hydraulics, Pa (0.5 .. 42 MPa).
SUPPLY_RANGE_PA = (0.5e6, 42e6)
#: The valve must be at least this much faster than the hydraulic resonance: the ARC's
#: design model neglects the valve dynamics (the paper: 10 Hz against 2.6 .. 4.6 Hz).
MIN_VALVE_TO_HYDRAULIC = 1.0
#: The hydraulic resonance must stay below this share of the sampling rate (1 ms: 100 Hz).
MAX_HYDRAULIC_TO_SAMPLING = 0.1
#: The effective mass may vary at most this much over the stroke (a linkage near folding flat
#: has a transmission angle near 0 and a mass that explodes).
MAX_MASS_RATIO = 100.0
#: The static load (gravity, f_dist) may use at most this share of the stall force.
MAX_LOAD_SHARE = 0.8


@dataclass(frozen=True)
class Finding:
    """One implausible thing: the field to look at and why."""

    field: str
    message: str

    def __str__(self) -> str:
        return f"{self.field}: {self.message}"


def _lever(params: PlantParams, x):
    """(q, dq/dx) at positions ``x`` by numpy (central differences of q, which is smooth:
    well below the percent level these checks judge at)."""
    axis = params.axis
    x = np.asarray(x, dtype=float)
    if axis.kind == "linear":
        return x.copy(), np.ones_like(x)
    if axis.kind == "swing_arm":
        a, b = params.a, params.b

        def q(xx):
            phi = lambda L: np.arccos(np.clip((a * a + b * b - L * L) / (2 * a * b), -1.0, 1.0))
            return phi(params.L0 + xx) - phi(params.L0)
    elif axis.kind == "table":
        s = axis.spline()

        def q(xx):
            u = (xx - s.x0) / s.span
            out = s.c[0] + u * (s.c[1] + u * (s.c[2] + u * s.c[3]))
            for k, d in zip(s.knots, s.d):
                out = out + d * np.maximum(u - k, 0.0) ** 3
            return out
    else:
        import jax.numpy as jnp

        def q(xx):
            return np.asarray(axis.fn(jnp.asarray(xx), params))
    h = 1e-6
    return q(x), (q(x + h) - q(x - h)) / (2 * h)


def hydraulic_frequency_hz(params: PlantParams, x, payload_kg: float) -> float:
    """The hydraulic natural frequency at rod position ``x``: the oil columns' stiffness
    beta_e (A1^2 / V1 + A2^2 / V2) against the effective mass (J0 + J1) (dq/dx)^2."""
    p = params._replace(payload_kg=float(payload_kg))
    _, dq = _lever(p, np.array([x]))
    m = (p.J0 + p.J1) * float(dq[0]) ** 2
    V1 = p.Vh1 + p.A1 * x
    V2 = p.Vh2 - p.A2 * x
    k = p.beta_e * (p.A1**2 / V1 + p.A2**2 / V2)
    return math.sqrt(k / m) / (2 * math.pi)


def check_plausibility(params: PlantParams, Ts: float = 1e-3) -> list[Finding]:
    """The implausible things in ``params`` (an empty list: plausible)."""
    p = params
    out: list[Finding] = []
    swept1, swept2 = p.A1 * p.stroke, p.A2 * p.stroke
    # -- cylinder and volumes --------------------------------------------------------------
    if p.A2 >= p.A1:
        out.append(Finding("A2", f"the annulus area A2 = {p.A2:.4g} m^2 is not smaller than the "
                                 f"piston area A1 = {p.A1:.4g} m^2: a single-rod cylinder has "
                                 "A2 = A1 - rod area (swap them, or check the units)"))
    dead2 = p.Vh2 - swept2
    if dead2 <= 0:
        out.append(Finding("Vh2", f"Vh2 = {p.Vh2:.4g} m^3 is not more than the rod side's swept "
                                  f"volume A2 stroke = {swept2:.4g} m^3: the rod-side chamber "
                                  "would vanish before the end of the stroke (Vh2 is the rod "
                                  "side's volume at x = 0: swept volume plus dead volume)"))
    lo, hi = DEAD_VOLUME_RATIO
    for name, dead, swept in (("Vh1", p.Vh1, swept1), ("Vh2", dead2, swept2)):
        if dead > 0 and not lo <= dead / swept <= hi:
            out.append(Finding(name, f"the dead volume {dead:.4g} m^3 is {dead / swept:.3g} x "
                                     f"the chamber's swept volume {swept:.4g} m^3 (plausible: "
                                     f"{lo:g} .. {hi:g} x; hoses, manifold, cushions)"))
    # -- pressures -----------------------------------------------------------------------------
    if not SUPPLY_RANGE_PA[0] <= p.Ps <= SUPPLY_RANGE_PA[1]:
        out.append(Finding("Ps", f"supply {p.Ps / 1e6:.4g} MPa is outside the "
                                 f"{SUPPLY_RANGE_PA[0] / 1e6:g} .. {SUPPLY_RANGE_PA[1] / 1e6:g} "
                                 "MPa of industrial servo-hydraulics (Ps is in Pa, gauge)"))
    if p.Pr > MAX_RETURN_SHARE * p.Ps:
        out.append(Finding("Pr", f"the return (tank) pressure {p.Pr / 1e6:.4g} MPa is more "
                                 f"than {MAX_RETURN_SHARE:.0%} of the supply {p.Ps / 1e6:.4g} "
                                 "MPa: the valve would have little pressure drop left"))
    # -- linkage -----------------------------------------------------------------------------
    xs = np.linspace(0.0, p.stroke, 201)
    _, dq = _lever(p, xs)
    m = (p.J0 + p.J1) * dq * dq
    if np.min(m) > 0 and np.max(m) / np.min(m) > MAX_MASS_RATIO:
        field = {"swing_arm": "L0", "table": "geometry.q"}.get(p.axis.kind, "stroke")
        out.append(Finding(field, f"the effective mass varies {np.max(m) / np.min(m):.3g} x "
                                  f"over the stroke (at most {MAX_MASS_RATIO:g} x is plausible): "
                                  "the linkage comes close to folding flat (its transmission "
                                  "angle nears 0), or the stroke runs beyond the linkage"))
    # -- dynamics: valve against the hydraulics, hydraulics against the sampling ------------
    x_mid = 0.5 * p.stroke
    f_light = hydraulic_frequency_hz(p, x_mid, PAYLOAD_RANGE_KG[0])
    f_heavy = hydraulic_frequency_hz(p, x_mid, PAYLOAD_RANGE_KG[1])
    f_max = max(f_light, f_heavy)
    if p.valve_hz < MIN_VALVE_TO_HYDRAULIC * f_max:
        out.append(Finding("valve_hz", f"the valve's bandwidth {p.valve_hz:.3g} Hz is below the "
                                       f"hydraulic natural frequency {f_max:.3g} Hz (mid stroke, "
                                       "lightest payload): the ARC's design neglects the valve, "
                                       "which then dominates the loop (use arc1v, or check "
                                       "valve_hz, J0, the areas and beta_e)"))
    if f_max > MAX_HYDRAULIC_TO_SAMPLING / Ts:
        out.append(Finding("beta_e", f"the hydraulic natural frequency {f_max:.3g} Hz is above "
                                     f"{MAX_HYDRAULIC_TO_SAMPLING:g} of the {1 / Ts:g} Hz "
                                     "sampling: a 1 ms controller cannot damp it (check J0, "
                                     "the volumes and beta_e; J0 of a linear axis is in kg)"))
    # -- static load against the cylinder's force -----------------------------------------
    # the load pushing the rod in must be held by the cap side, the one pulling it out by the
    # rod side: the share of the stall force of the side that holds, at full payload
    dP = p.Ps - p.Pr
    load = p.f_dist + _gravity_load(p, xs)
    share = np.where(load < 0, -load / (p.A1 * dP), load / (p.A2 * dP))
    worst = int(np.argmax(share))
    if share[worst] > MAX_LOAD_SHARE:
        field = "gravity" if p.axis.gravity is not None else "f_dist"
        side = "cap side A1" if load[worst] < 0 else "rod side A2"
        out.append(Finding(field, f"the static load reaches {abs(load[worst]):.4g} N at x = "
                                  f"{xs[worst]:.3g} m (full payload), {share[worst]:.0%} of "
                                  f"what the {side} can hold at Ps - Pr: the axis could "
                                  "barely hold it, let alone move it (check the masses, the "
                                  "lever arms, angle0_deg and Ps)"))
    return out


def _gravity_load(p: PlantParams, xs) -> np.ndarray:
    """The gravity force on the rod over ``xs`` at full payload, N (positive pushes out)."""
    grav = p.axis.gravity
    if grav is None:
        return np.zeros_like(xs)
    full = p._replace(payload_kg=PAYLOAD_RANGE_KG[1])
    q, dq = _lever(full, xs)
    if p.axis.kind == "linear":
        return np.full_like(xs, -grav.g * math.sin(grav.angle0) * (full.J0 + full.J1))
    moment = grav.arm_mass * grav.arm_com + full.payload_kg * p.axis.lever
    return -grav.g * moment * np.cos(grav.angle0 + grav.sense * q) * grav.sense * dq
