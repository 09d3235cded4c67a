"""PID + feed-forward: the industrial "Motion Controller" baseline (spec section 3).

u_V = Kp e + Ki int(e) + Kd de/dt + Kvff x1d' + Kaff x1d'',  e = x1d - x,
on the same filtered reference x1d as the ARC. de/dt uses the measured velocity.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..geometry import effective_mass
from ..params import PidGains, PlantParams


class PidState(NamedTuple):
    integral: jnp.ndarray  # int(e) dt, m s


@functools.partial(
    jax.tree_util.register_dataclass, data_fields=["gains", "model"], meta_fields=["Ts"]
)
@dataclasses.dataclass(frozen=True)
class PidController:
    gains: PidGains
    model: PlantParams
    Ts: float = 1e-3

    def init(self, y0) -> PidState:
        return PidState(integral=jnp.zeros_like(y0[0]))

    def reference_init(self, state: PidState, y0):
        """Start the reference filter at rest on the measured position (no Lemma 2 needed)."""
        return jnp.stack([y0[0], y0[1], jnp.zeros_like(y0[0])])

    def step(self, state: PidState, y, ref):
        g = self.gains
        e = ref[0] - y[0]
        e_dot = ref[1] - y[1]
        integral = state.integral + self.Ts * e
        u = g.Kp * e + g.Ki * integral + g.Kd * e_dot + g.Kvff * ref[1] + g.Kaff * ref[2]
        u_V = jnp.clip(u, -self.model.u_max, self.model.u_max)
        # Anti-windup by conditional integration: keep the old integral while saturated.
        integral = jnp.where(jnp.abs(u) > self.model.u_max, state.integral, integral)
        return u_V, PidState(integral=integral), {"e": e}

    def estimates(self, state: PidState):
        return jnp.zeros(2)


def classical_pid_gains(model: PlantParams, payload_kg: float = 45.0, x_mid: float = 0.14,
                        v_test: float = 0.1, wf: float = 50.0) -> PidGains:
    """The documented classical procedure behind the PID+FF defaults.

    1. Velocity feed-forward: the steady valve voltage per m/s extending at ``v_test``
       (orifice law with the load pressure balanced, leakage neglected).
    2. The position loop is then an integrator of gain 1/Kvff (m/s per V); its crossover is
       put at a third of the lowest hydraulic natural frequency (heaviest payload, mid
       stroke) so the unmodelled hydraulic resonance and the 10 Hz valve stay out of the loop:
       Kp = wc Kvff.
    3. Integral action a decade below crossover (Ki = Kp wc / 10), no derivative (velocity
       noise), no acceleration feed-forward.
    """
    p = model._replace(payload_kg=payload_kg)
    # Steady extension: A1 v = kq1 u sqrt(Ps - p1), A2 v = kq2 u sqrt(p2), p1 A1 = p2 A2.
    # Eliminating p2: p1 from A2^2/kq2^2 * A1/A2 ... solved numerically on a fine grid.
    p1 = jnp.linspace(0.0, p.Ps, 200001)
    r1 = p.A1 / (p.kq1 * jnp.sqrt(p.Ps - p1 + 1e-9))
    r2 = p.A2 / (p.kq2 * jnp.sqrt(p1 * p.A1 / p.A2 + 1e-9))
    p1_star = p1[jnp.argmin(jnp.abs(r1 - r2))]
    volts_per_mps = float(p.A1 / (p.kq1 * jnp.sqrt(p.Ps - p1_star)))
    x = jnp.asarray(x_mid)
    m = float(effective_mass(x, p))
    V1 = p.Vh1 + p.A1 * x_mid
    V2 = p.Vh2 - p.A2 * x_mid
    k_h = p.beta_e * (p.A1**2 / V1 + p.A2**2 / V2)
    w_h = float(jnp.sqrt(k_h / m))
    wc = w_h / 3.0
    Kp = wc * volts_per_mps
    return PidGains(Kp=Kp, Ki=Kp * wc / 10.0, Kd=0.0, Kvff=volts_per_mps, Kaff=0.0, wf=wf)
