"""Adaptive robust controller (ARC1 and ARC2) of Bu & Yao, spec sections 2-3.

Computed in the paper's scaled units (x3 = p1/Sc3, u = xv/Sc4) so that its gains
(kp = k2s = k3s = 19, Gamma = diag(0.01, 0.15)) mean what they meant in the paper.

The derivative terms of the backstepping design are never written by hand:
``alpha2dot_c`` (the part of d(alpha2)/dt computable from measurements) is one forward-mode
``jax.jvp`` of ``alpha2`` along (x2, x2hat', x1d', x1d'', x1d'''), and d(alpha2)/dx2 is a
second jvp with a unit tangent in x2. A user geometry therefore changes the controller
consistently with the plant.

Modelled friction compensation (bb, Ffb) is zero, as in the paper's experiments: the friction
of the truth plant is left to the adaptation of theta2 and to the robust feedback.

Gravity (an axis with a gravity block): the known part of the load, the arm's own weight
(or a linear axis's moving mass) from the nominal model, is compensated like a known force
on the rod, Fgb(x1) = F_g,arm(x1) / (Sc3 A1) added to the load pressure wherever PL drives
the motion (x2' = theta1/m0b (PL + Fgb) - pq x2^2 + theta2/m0b). The payload's weight is
unknown, as its mass is: it is left to theta2 and to the robust feedback.

theta2 is written over the scaled m0b (a scaled force: an equivalent load pressure), as the
spec allows; this keeps Gamma_2 = 0.15 meaningful.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp

from ..geometry import gravity_force, has_gravity, kinematics
from ..numerics import safe_div, safe_sqrt
from ..params import ArcGains, PlantParams
from .nominal import theta_box
from .scaling import SC3, SC4, ScaledModel, scaled_model  # noqa: F401  (re-exported)


class ArcState(NamedTuple):
    """theta_hat (6,) and the inertia constant ARC2 freezes (m0b at the start position)."""

    theta: jnp.ndarray
    m0b_fixed: jnp.ndarray


def flow_gains(x3, x4, sign_positive, sm: ScaledModel):
    """(g3, g4) of (6): the orifice square roots for the flow direction chosen by the sign.

    Guarded square roots: a measured pressure above supply (intensification, noise) gives a
    zero flow gain instead of a NaN.
    """
    g3 = jnp.where(sign_positive, safe_sqrt(sm.Psb - x3), safe_sqrt(x3 - sm.Prb))
    g4 = sm.kqc * jnp.where(sign_positive, safe_sqrt(x4 - sm.Prb), safe_sqrt(sm.Psb - x4))
    return g3, g4


def invert_load_flow(QL, x1, x3, x4, sm: ScaledModel):
    """Equation (33): the scaled valve command u that produces load flow QL, i.e. solves (32)
    QL = (h1 g3(x3, sign u) + Ac h2 g4(x4, sign u)) u. The flow direction is the sign of QL."""
    h1 = 1.0 / (1.0 + sm.Ah1 * x1)
    h2 = 1.0 / (sm.kv - sm.Ah2 * x1)
    g3, g4 = flow_gains(x3, x4, QL >= 0, sm)
    return safe_div(QL, h1 * g3 + sm.Ac * h2 * g4, eps=1e-6)


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["gains", "model"],
    meta_fields=["variant", "Ts", "geometry", "ablate"],
)
@dataclasses.dataclass(frozen=True)
class ArcController:
    """ARC1 (``variant="arc1"``: inertia m0(x1) and pq(x1) along the stroke) or ARC2
    (``variant="arc2"``: m0b frozen at its start value, pq = 0; the paper's [16]).

    ``gains`` are differentiable leaves; ``model`` is the nominal plant the design uses
    (J0, areas, volumes, flow gains, supply; the payload is the unknown theta1). Entries of
    theta0 / theta_min / theta_max for theta3..6 that the gains leave to the plant (NaN)
    are this model's nominal values (:mod:`.nominal`).
    """

    gains: ArcGains
    model: PlantParams
    variant: str = "arc1"
    Ts: float = 1e-3
    geometry: Optional[Callable] = None  # None: the kind the model's axis names
    #: Terms to remove, for studying the law (and for tests proving each term matters):
    #: "alpha2dot_c" drops the compensation of d(alpha2)/dt, "adaptation_sign" flips tau.
    ablate: tuple = ()

    # -- model pieces ---------------------------------------------------------------------
    def _m0b(self, x1):
        _, dq, _ = kinematics(x1, self.model, self.geometry)
        return self.model.J0 * dq * dq / (SC3 * self.model.A1)

    def _gravity_b(self, x1):
        """The known gravity load as a scaled load pressure (None: no gravity block)."""
        if not has_gravity(self.model):
            return None
        q, dq, _ = kinematics(x1, self.model, self.geometry)
        return gravity_force(q, dq, self.model, payload=False) / (SC3 * self.model.A1)

    def _driving(self, PL, x1):
        """The scaled force that accelerates the load: PL plus the known gravity load."""
        fg = self._gravity_b(x1)
        return PL if fg is None else PL + fg

    def _inertia(self, x1, m0b_fixed):
        """(m0b, pq) at x1; ARC2 uses its frozen constant and no centripetal term."""
        if self.variant == "arc2":
            return m0b_fixed, jnp.zeros_like(x1)
        _, dq, d2q = kinematics(x1, self.model, self.geometry)
        return self.model.J0 * dq * dq / (SC3 * self.model.A1), d2q / dq

    def _alpha2(self, x1, x2, xd, xd1, xd2, theta, m0b_fixed):
        """Virtual control (14)-(18) and the pieces the rest of the law needs."""
        g = self.gains
        m0b, pq = self._inertia(x1, m0b_fixed)
        z1 = x1 - xd
        x2eq = xd1 - g.kp * z1
        z2 = x2 - x2eq
        x2eq_dot = xd2 - g.kp * (x2 - xd1)
        alpha2a = m0b / theta[0] * (x2eq_dot + pq * x2 * x2 - theta[1] / m0b)
        fg = self._gravity_b(x1)
        if fg is not None:
            alpha2a = alpha2a - fg
        alpha2 = alpha2a - g.k2s * z2
        return alpha2, (alpha2a, z1, z2, m0b, pq)

    # -- interface ------------------------------------------------------------------------
    def init(self, y0) -> ArcState:
        theta0, _, _ = theta_box(self.gains, self.model, jnp)
        return ArcState(theta=theta0, m0b_fixed=self._m0b(y0[0]))

    def reference_init(self, state: ArcState, y0):
        """Lemma 2 / (37): x1d(0) = x1, x1d'(0) = x2, x1d''(0) = x2hat'(0) so z1 = z2 = z3 = 0."""
        x1, x2 = y0[0], y0[1]
        x3, x4 = y0[2] / SC3, y0[3] / SC3
        sm = scaled_model(self.model)
        m0b, pq = self._inertia(x1, state.m0b_fixed)
        th = state.theta
        PL = x3 - sm.Ac * x4
        x2hat_dot = th[0] / m0b * self._driving(PL, x1) - pq * x2 * x2 + th[1] / m0b
        return jnp.stack([x1, x2, x2hat_dot])

    def step(self, state: ArcState, y, ref):
        """One control period. ``y`` = measured [x, v, p1, p2] (SI), ``ref`` = [x1d, x1d',
        x1d'', x1d''']. Returns (u_V in volts, saturated; new state; diagnostics dict)."""
        g = self.gains
        sm = scaled_model(self.model)
        x1, x2 = y[0], y[1]
        x3, x4 = y[2] / SC3, y[3] / SC3
        xd, xd1, xd2, xd3 = ref[0], ref[1], ref[2], ref[3]
        th = state.theta
        h1 = 1.0 / (1.0 + sm.Ah1 * x1)
        h2 = 1.0 / (sm.kv - sm.Ah2 * x1)
        PL = x3 - sm.Ac * x4

        m0b, pq = self._inertia(x1, state.m0b_fixed)
        PLg = self._driving(PL, x1)  # PL, plus the known gravity load if any
        x2hat_dot = th[0] / m0b * PLg - pq * x2 * x2 + th[1] / m0b  # (13)

        f = lambda a, b, c, d, e: self._alpha2(a, b, c, d, e, th, state.m0b_fixed)
        primals = (x1, x2, xd, xd1, xd2)
        zero = jnp.zeros_like(x1)
        # alpha2dot_c: the measurable part of d(alpha2)/dt, one forward-mode pass.
        (alpha2, (alpha2a, z1, z2, _, _)), (alpha2dot_c, _) = jax.jvp(
            f, primals, (x2, x2hat_dot, xd1, xd2, xd3)
        )
        _, (da2_dx2, _) = jax.jvp(f, primals, (zero, jnp.ones_like(x2), zero, zero, zero))

        if "alpha2dot_c" in self.ablate:
            alpha2dot_c = zero
        z3 = PL - alpha2
        w_ratio = g.w2 / g.w3
        phi3e = (
            w_ratio * z2 * th[0] / m0b
            - th[2] * (sm.A1b * h1 + sm.A2b * sm.Ac * h2) * x2
            - th[3] * (h1 + sm.Ac * h2) * (x3 - x4)
            - th[4] * h1 * (x3 - sm.Prb)
            + th[5] * sm.Ac * h2 * (x4 - sm.Prb)
            - alpha2dot_c
        )
        alpha3a = -phi3e / th[2]
        alpha3 = alpha3a - g.k3s * z3
        u = invert_load_flow(alpha3, x1, x3, x4, sm)
        u_V = jnp.clip(SC4 * u, -self.model.u_max, self.model.u_max)

        # Adaptation (10)-(11), (17), (27), (34) with the discrete projection: an Euler step
        # of Gamma tau, then a clip to the bounds. For a diagonal Gamma and box bounds this
        # is exactly the discontinuous projection evaluated at the sample instants, and it
        # guarantees every estimate stays in its box whatever tau is.
        fg = self._gravity_b(x1)
        phi2 = jnp.stack([(alpha2a if fg is None else alpha2a + fg) / m0b, 1.0 / m0b,
                          zero, zero, zero, zero])
        phi3 = jnp.stack([
            (w_ratio * z2 - da2_dx2 * PLg) / m0b,
            -da2_dx2 / m0b,
            -(sm.A1b * h1 + sm.A2b * sm.Ac * h2) * x2 + alpha3a,
            -(h1 + sm.Ac * h2) * (x3 - x4),
            -h1 * (x3 - sm.Prb),
            sm.Ac * h2 * (x4 - sm.Prb),
        ])
        tau = g.w2 * z2 * phi2 + g.w3 * z3 * phi3
        if "adaptation_sign" in self.ablate:
            tau = -tau
        rate = adaptation_schedule(xd1, g.gamma_hold, g.v_adapt) * jnp.asarray(g.gamma)
        _, theta_min, theta_max = theta_box(g, self.model, jnp)
        theta = project(th + self.Ts * rate * tau, theta_min, theta_max)

        diag = {"z1": z1, "z2": z2, "z3": z3, "alpha2dot_c": alpha2dot_c, "u_scaled": u}
        return u_V, ArcState(theta=theta, m0b_fixed=state.m0b_fixed), diag

    def estimates(self, state: ArcState):
        """The two adapted parameters shown in the figures (theta1, theta2)."""
        return state.theta[:2]


def adaptation_schedule(xd1, gamma_hold, v_adapt):
    """The share of the adaptation rates Gamma applied at reference speed ``xd1`` (m/s).

    s = gamma_hold + (1 - gamma_hold) (1 - exp(-(xd1 / v_adapt)^2)): 1 while the reference
    moves faster than about v_adapt, ``gamma_hold`` while it stands still, smooth between.

    Why: at standstill the lumped-disturbance estimate theta2 adapts on errors that are
    sensor noise and the valve's lag, not model error; with the paper's rate it bangs
    between its projection bounds and the arm limit-cycles at 6-12 Hz (docs/tuning.md).
    Lowering Gamma2 everywhere stops the cycle but loses what the adaptation is for: theta2
    absorbs the friction break-away and the inertia mismatch during the moves (slow-p2p at
    45 kg: 0.61 -> 1.30 mm with Gamma2 / 10). Scheduling on the *reference* speed (known,
    noise free) slows the adaptation only when no move is demanded. The ARC's robust
    performance does not depend on the rate (the projection keeps every estimate inside its
    box whatever the rate; the robust feedback bounds the error for any estimate in it), so
    the schedule keeps the design's guarantees. gamma_hold = 1 gives s = 1 exactly (the
    paper's law, bit for bit).
    """
    r = xd1 / v_adapt
    return gamma_hold + (1.0 - gamma_hold) * (1.0 - jnp.exp(-r * r))


def project(theta, theta_min, theta_max):
    """Discrete projection: clip each component to its box [theta_min, theta_max]."""
    return jnp.clip(theta, jnp.asarray(theta_min), jnp.asarray(theta_max))
