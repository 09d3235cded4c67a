"""Valve-aware ARC (``arc1v``, ``arc2v``): one more backstepping step through the valve lag.

The paper's ARC (:mod:`hydroarc_jax.controllers.arc`) is designed without the servovalve:
its output u_d is the spool opening it wants *now*. The real spool follows the command through
a lag of bandwidth w_v (about 10 Hz, the plant file's ``valve_hz``), which limits the usable
feedback gains. The extra step treats the spool as one more state:

    z4 = xv_hat - u_d,            xv_hat' = w_v (u - xv_hat)         (open-loop observer)
    u  = xv_hat + (du_d/dt - k4 z4) / w_v       =>   z4' = -k4 z4     (for a matching valve)

u_d is the ARC command in volts before saturation (clipped to the valve's range as a target:
an opening beyond u_max cannot be tracked, and its derivative is then 0). The law is applied
in its exact zero-order-hold form: over one period under a constant command the observer
moves by (1 - a)(u - xv_hat), a = exp(-w_v Ts), and it is asked to move by
Ts du_d/dt - (1 - exp(-k4 Ts)) z4; for Ts -> 0 this is the continuous law above.

**du_d/dt** is one ``jax.jvp`` of the ARC's command (the whole ARC step, with its own inner
jvps for alpha2dot_c and d(alpha2)/dx2) along the model-predicted derivatives of its inputs,
never written by hand:

- the measurements [x, v, p1, p2] move along [v, x2hat', p1', p2'] of the ARC's own nominal
  model (13), (6) with the current estimates theta_hat and the observed spool xv_hat;
- the filtered reference row [x1d, x1d', x1d'', x1d'''] along its slope over the coming
  period (:meth:`ArcValveController.reference_rate`): the rows are samples of the filter
  under a zero-order hold of xLd, whose within-period derivative is not what the next
  sample shows (the sampled jerk of a 0.3 m/s cruise sits 19 m/s^3 above the slope of
  x1d''; taken as a tangent it put a 40 .. 50 V/s bias into du_d/dt).

The estimate theta_hat is held constant along the jvp (``theta_rate=True`` adds its rate
(theta_new - theta) / Ts as a tangent; measured worse: with a fast Gamma_2 it follows the
theta2 limit cycle of the ARC and doubles a standstill oscillation).

**Noise in the derivative path.** Linearised, the command is u = (1 + s/w_v) xv_hat and the
observer is a complementary filter, xv_hat = (D + k4) / (s + k4) u_d, with D the model
derivative. The position noise of u_d (the largest, ~kp k2s k3s x 0.3 mm) reaches the
command only through k4 / w_v at high frequency: k4 below w_v *reduces* it against the plain
ARC (whose command is u_d). The derivative D carries the velocity and pressure noise along
which it is taken; three treatments (``noise``), compared in ``docs/arc_valve.md``:

- ``"raw"``: the jvp at the measurements themselves;
- ``"lowpass"``: at first-order low-passed measurements (``deriv_hz``), lag not compensated;
- ``"predict"`` (default): at the estimates of a model-based predictor-corrector: each sample
  the estimate is propagated one period along the same model derivatives and then pulled
  towards the measurement by 1 - exp(-2 pi deriv_hz Ts); the velocity innovation also
  integrates into an estimate of the model's acceleration error (friction and payload are
  not in x2hat'), so that D has no bias for k4 to fight. The model prediction removes the
  filter's lag for every motion the model explains (the lag acts only on the model error).

``ablate`` removes pieces for studies and tests: ``"du_d"`` drops du_d/dt (the step is then a
lead-lag on u_d), ``"valve_step"`` returns the plain ARC command (with the observer running).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp

from ..params import ArcGains, ArcValveGains, PlantParams
from ..reference import discretize, filter_matrices
from .arc import SC3, SC4, ArcController, ArcState, flow_gains, scaled_model

#: Valve-aware controllers and the ARC variant each extends.
VALVE_VARIANTS = {"arc1v": "arc1", "arc2v": "arc2"}
#: Treatments of the derivative path (see the module doc).
NOISE_MODES = ("raw", "lowpass", "predict")


class ArcValveState(NamedTuple):
    arc: ArcState  # theta_hat and ARC2's frozen inertia
    xv_hat: jnp.ndarray  # open-loop spool observer, V
    yf: jnp.ndarray  # (4,) derivative-path estimate of [x, v, p1, p2] (SI)
    ydot: jnp.ndarray  # (4,) its model derivative at the previous sample (SI)
    acc_bias: jnp.ndarray  # estimated error of the model's acceleration x2hat' (m/s^2)
    xld_prev: jnp.ndarray  # the desired trajectory xLd at the previous sample (m)
    started: jnp.ndarray  # 0.0 at the first sample, then 1.0


def arc_gains_of(g: ArcValveGains) -> ArcGains:
    """The ARC part of the gains (same fields, same values; leaves may be tracers)."""
    return ArcGains(**{f: getattr(g, f) for f in ArcGains._fields})


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["gains", "model"],
    meta_fields=["variant", "Ts", "geometry", "ablate", "noise", "theta_rate"],
)
@dataclasses.dataclass(frozen=True)
class ArcValveController:
    """ARC1 (``variant="arc1v"``) or ARC2 (``"arc2v"``) with the valve step; the same
    init / reference_init / step / estimates interface as :class:`ArcController`.

    ``model`` is the nominal plant: the ARC's design model, and ``model.valve_hz`` is the
    bandwidth the observer and the step assume.
    """

    gains: ArcValveGains
    model: PlantParams
    variant: str = "arc1v"
    Ts: float = 1e-3
    geometry: Optional[Callable] = None  # None: the kind the model's axis names
    ablate: tuple = ()
    noise: str = "predict"
    #: also move theta_hat along its rate (theta_new - theta) / Ts in the jvp (a study
    #: option: measured worse, see docs/arc_valve.md)
    theta_rate: bool = False

    def __post_init__(self):
        if self.variant not in VALVE_VARIANTS:
            raise ValueError(f"unknown variant {self.variant!r}; "
                             f"valid: {', '.join(VALVE_VARIANTS)}")
        if self.noise not in NOISE_MODES:
            raise ValueError(f"unknown noise treatment {self.noise!r}; "
                             f"valid: {', '.join(NOISE_MODES)}")

    # -- the ARC it extends -----------------------------------------------------------------
    @property
    def arc(self) -> ArcController:
        arc_ablate = tuple(a for a in self.ablate if a in ("alpha2dot_c", "adaptation_sign"))
        return ArcController(gains=arc_gains_of(self.gains), model=self.model,
                             variant=VALVE_VARIANTS[self.variant], Ts=self.Ts,
                             geometry=self.geometry, ablate=arc_ablate)

    def desired_command(self, arc_state: ArcState, y, ref):
        """u_d: the ARC's valve command in volts, before saturation."""
        _, _, diag = self.arc.step(arc_state, y, ref)
        return SC4 * diag["u_scaled"]

    def model_rates(self, arc_state: ArcState, y, xv):
        """d/dt of the measurements [x, v, p1, p2] (SI) by the ARC's nominal model, (13) and
        (6), with the current estimates and spool opening ``xv`` (V)."""
        sm = scaled_model(self.model)
        th = arc_state.theta
        x1, x2 = y[0], y[1]
        x3, x4 = y[2] / SC3, y[3] / SC3
        m0b, pq = self.arc._inertia(x1, arc_state.m0b_fixed)
        PL = x3 - sm.Ac * x4
        x2_dot = th[0] / m0b * self.arc._driving(PL, x1) - pq * x2 * x2 + th[1] / m0b
        h1 = 1.0 / (1.0 + sm.Ah1 * x1)
        h2 = 1.0 / (sm.kv - sm.Ah2 * x1)
        u = xv / SC4
        g3, g4 = flow_gains(x3, x4, u >= 0, sm)
        x3_dot = h1 * (th[2] * (-sm.A1b * x2 + g3 * u) - th[3] * (x3 - x4) - th[4] * (x3 - sm.Prb))
        x4_dot = h2 * (th[2] * (sm.A2b * x2 - g4 * u) + th[3] * (x3 - x4) - th[5] * (x4 - sm.Prb))
        return jnp.stack([x2, x2_dot, SC3 * x3_dot, SC3 * x4_dot])

    def command_rate(self, arc_state: ArcState, y, ref, ydot, ref_dot, theta_dot=None):
        """(u_d, du_d/dt) at (y, ref) along (ydot, ref_dot) and, if given, the estimates'
        rate ``theta_dot``: one forward-mode pass."""
        if theta_dot is None:
            return jax.jvp(lambda yy, rr: self.desired_command(arc_state, yy, rr), (y, ref),
                           (ydot, ref_dot))
        f = lambda yy, rr, th: self.desired_command(arc_state._replace(theta=th), yy, rr)
        return jax.jvp(f, (y, ref, arc_state.theta), (ydot, ref_dot, theta_dot))

    def reference_rate(self, ref, xld_prev, started):
        """(slope of the reference row over the coming period, xLd now).

        The rows the rollout passes are samples of the reference filter under a zero-order
        hold of xLd; within a period its state is not the smooth trajectory (in a 0.3 m/s
        cruise the sampled jerk sits wf^3 v Ts / 2 = 19 m/s^3 above the slope of x1d''), so
        the slope the ARC's inputs will actually have is taken from the filter itself: xLd[k]
        is recovered from the row (the jerk is wf^3 (xLd - x1d) - 3 wf^2 x1d' - 3 wf x1d''),
        the next state is Ad r + Bd xLd[k] exactly, and the next jerk uses xLd extrapolated
        linearly from the last two samples (held at the first sample).
        """
        wf = self.gains.wf
        Ts = self.Ts
        r = ref[:3]
        xld = r[0] + (ref[3] + 3.0 * wf * wf * r[1] + 3.0 * wf * r[2]) / wf**3
        Ad, Bd = discretize(wf, Ts)
        A, B = filter_matrices(wf)
        r_next = Ad @ r + Bd * xld
        xld_next = xld + started * (xld - xld_prev)
        jerk_next = A[2] @ r_next + B[2] * xld_next
        rate = jnp.concatenate([(r_next - r) / Ts, ((jerk_next - ref[3]) / Ts)[None]])
        return rate, xld

    # -- interface ----------------------------------------------------------------------------
    def init(self, y0) -> ArcValveState:
        arc_state = self.arc.init(y0)
        y0 = jnp.asarray(y0, dtype=float)
        zero = jnp.zeros_like(y0[0])
        return ArcValveState(arc=arc_state, xv_hat=zero, yf=y0,
                             ydot=self.model_rates(arc_state, y0, zero), acc_bias=zero,
                             xld_prev=zero, started=zero)

    def reference_init(self, state: ArcValveState, y0):
        return self.arc.reference_init(state.arc, y0)

    def estimates(self, state: ArcValveState):
        return state.arc.theta[:2]

    def step(self, state: ArcValveState, y, ref):
        """One period: (u_V in volts, saturated; new state; diagnostics)."""
        g = self.gains
        Ts = self.Ts
        u_max = self.model.u_max
        _, arc_new, arc_diag = self.arc.step(state.arc, y, ref)
        u_d = SC4 * arc_diag["u_scaled"]

        # derivative-path estimate of the measurements
        bias = state.acc_bias
        if self.noise == "raw":
            yf = y
        else:
            lam = 2.0 * jnp.pi * g.deriv_hz
            L = 1.0 - jnp.exp(-lam * Ts)
            prior = state.yf + Ts * state.ydot if self.noise == "predict" else state.yf
            innov = y - prior
            yf = prior + L * innov
            if self.noise == "predict":
                # the velocity innovation also integrates into the model's acceleration error
                # (critically damped pair: s^2 + lam s + lam^2 / 4)
                bias = bias + Ts * 0.25 * lam * lam * innov[1]
        ydot = self.model_rates(state.arc, yf, state.xv_hat)
        if self.noise == "predict":
            ydot = ydot.at[1].add(bias)
        ref_dot, xld = self.reference_rate(ref, state.xld_prev, state.started)
        theta_dot = (arc_new.theta - state.arc.theta) / Ts if self.theta_rate else None
        _, du_d = self.command_rate(state.arc, yf, ref, ydot, ref_dot, theta_dot)
        if "du_d" in self.ablate:
            du_d = jnp.zeros_like(du_d)

        # the extra step, exact under the zero-order hold
        inside = jnp.abs(u_d) < u_max
        target = jnp.clip(u_d, -u_max, u_max)
        rate = jnp.where(inside, du_d, 0.0)
        w_v = 2.0 * jnp.pi * self.model.valve_hz
        a = jnp.exp(-w_v * Ts)
        z4 = state.xv_hat - target
        u = state.xv_hat + (Ts * rate - (1.0 - jnp.exp(-g.k4 * Ts)) * z4) / (1.0 - a)
        if "valve_step" in self.ablate:
            u = u_d
        u_V = jnp.clip(u, -u_max, u_max)
        xv_hat = u_V + (state.xv_hat - u_V) * a

        new = ArcValveState(arc=arc_new, xv_hat=xv_hat, yf=yf, ydot=ydot, acc_bias=bias,
                            xld_prev=xld, started=jnp.ones_like(state.started))
        diag = dict(arc_diag, u_d=u_d, du_d=du_d, z4=z4, xv_hat=state.xv_hat)
        return u_V, new, diag


__all__ = ["ArcValveController", "ArcValveState", "VALVE_VARIANTS", "NOISE_MODES",
           "arc_gains_of"]
