"""Immutable parameter pytrees: the plant, the sensors, and the controllers' gains.

Every field is a JAX leaf (a float, or a small array for the adaptation vectors), so a
parameter set can be vmapped over (a payload batch, +-20 % bulk modulus, a gain grid) and
differentiated with respect to. Change a value with ``params._replace(beta_e=3e8)``.

All values are SI (m, s, Pa, kg, N, V) unless a field name says otherwise. Defaults are the
paper's (Bu & Yao, adaptive robust control of single-rod hydraulic actuators with time-varying
unknown inertia) values; ``data/plant_params.json``, ``data/gains_arc_paper.json`` and
``data/gains_pid.json`` hold the same numbers as files.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

# No JAX import here: the parameter pytrees are plain NamedTuples, so the layers that only
# read, check or export parameters (the files layer, export, the CLI's parsers) run without
# importing JAX.
# ``as_arrays`` imports jax.numpy when it is called.

#: A length-6 vector (a tuple in the defaults, a JAX array after ``as_arrays``).
Vector = Sequence[float]

from .axis import J1_PER_KG, SWING_ARM, Axis  # noqa: F401  (J1_PER_KG re-exported)

#: The arm's rated payload range, kg (spec 1.1: 0 .. 100 lb). Every command checks payloads
#: against it (outside only with --allow-payload-outside).
PAYLOAD_RANGE_KG = (0.0, 45.0)


class PlantParams(NamedTuple):
    """Physical constants of the swing-arm cylinder, valve and load (spec section 1)."""

    # Geometry (spec 1.1): base pivot a, arm pivot b from the joint, pin-to-pin length at x=0.
    a: float = 0.800
    b: float = 0.19688
    L0: float = 0.62844
    stroke: float = 0.279
    # Inertia: arm J0 (kg m^2; the moving mass in kg on a linear axis), payload mass
    # (J1 = payload_kg r^2, r the axis's payload lever arm; the paper's r^2 = 3.2 m^2).
    J0: float = 78.69
    payload_kg: float = 0.0
    # Cylinder and chambers (spec 1.3).
    A1: float = 2.027e-3
    A2: float = 1.069e-3
    Vh1: float = 4.995e-4
    Vh2: float = 9.068e-4
    beta_e: float = 2.71e8
    Ps: float = 6.9e6
    Pr: float = 0.0
    Ctm: float = 0.0
    Cem1: float = 0.0
    Cem2: float = 0.0
    # Servovalve (spec 1.4): flow gains, saturation, bandwidth and damping of the spool.
    kq1: float = 3.590e-8
    kq2: float = 3.721e-8
    u_max: float = 10.0
    valve_hz: float = 10.0
    valve_zeta: float = 0.7
    valve_offset: float = 0.0  # null offset of the spool, V (identification may fit it)
    dp_laminar: float = 2.0e4  # width of the smoothed orifice law near dp = 0, Pa
    # Friction (spec 1.2): Stribeck + viscous, smoothed sign.
    Fc: float = 200.0
    Fs: float = 300.0
    vs: float = 0.01
    b_v: float = 1000.0
    eps_v: float = 1.0e-4
    # Constant external force on the rod, N (the lumped disturbance of the design).
    f_dist: float = 0.0
    # End stops: stiff spring-damper acting only past x=0 and x=stroke.
    stop_k: float = 1.0e8
    stop_c: float = 1.0e5
    #: The axis's static structure (geometry kind, payload lever arm, gravity): a pytree
    #: node without leaves, so it travels with the numbers but is never traced.
    axis: Axis = SWING_ARM

    @property
    def J1(self):
        return self.axis.j1_per_kg * self.payload_kg

    def map_numeric(self, fn) -> "PlantParams":
        """``fn`` applied to every numeric field (the axis is structure: kept as it is)."""
        return self._replace(**{f: fn(getattr(self, f)) for f in NUMERIC_FIELDS})


#: The scalar (numeric) fields of PlantParams: every field but ``axis``.
NUMERIC_FIELDS = tuple(f for f in PlantParams._fields if f != "axis")


#: Fields that must be strictly positive for the plant to make sense.
POSITIVE_FIELDS = (
    "a", "b", "L0", "stroke", "J0", "A1", "A2", "Vh1", "Vh2", "beta_e", "Ps",
    "kq1", "kq2", "u_max", "valve_hz", "valve_zeta", "dp_laminar", "vs", "eps_v",
    "stop_k", "stop_c",
)
#: Fields that must be >= 0.
NONNEGATIVE_FIELDS = ("payload_kg", "Pr", "Ctm", "Cem1", "Cem2", "Fc", "Fs", "b_v")
#: Fields that may take any finite value.
SIGNED_FIELDS = ("valve_offset", "f_dist")
#: Pseudo-fields of a plant perturbation that expand to several plant fields.
PERTURB_ALIASES = {"kq": ("kq1", "kq2")}


def perturbable_fields() -> tuple:
    """Names a plant perturbation may name (``--perturb``): every field and the aliases."""
    return NUMERIC_FIELDS + tuple(PERTURB_ALIASES)


def design_model(params: PlantParams) -> PlantParams:
    """The model the ARC is designed on: no friction, no disturbance (spec section 6).

    The valve is made ideal by the plant configuration (``PlantConfig(valve_order=0)``),
    noise by ``SensorParams.ideal()``.
    """
    return params._replace(Fc=0.0, Fs=0.0, b_v=0.0, f_dist=0.0, valve_offset=0.0)


class SensorParams(NamedTuple):
    """Measurement model (spec 1.5). Noise enters the rollout as standard-normal scan inputs
    scaled by these standard deviations, so a zero std gives an exact measurement."""

    sigma_x: float = 0.3e-3  # m
    sigma_v: float = 3.0e-3  # m/s
    sigma_p: float = 0.3e5  # Pa
    v_channel_limit: float = 0.09  # m/s: the velocity channel is valid only below this
    # Above the limit the controller uses a backward difference of position over
    # `bd_window_s`, low-passed at `bd_lowpass_hz` (first order).
    bd_window_s: float = 0.010
    bd_lowpass_hz: float = 40.0

    @staticmethod
    def ideal() -> "SensorParams":
        """Exact measurements of x, v, p1, p2 (the design model of spec section 6)."""
        return SensorParams(0.0, 0.0, 0.0, float("inf"), 0.010, 40.0)


N_THETA = 6
#: Marks an entry of theta0 / theta_min / theta_max "from the plant" (theta3..6 only; see
#: ``hydroarc_jax.controllers.nominal``): NaN in memory, ``null`` in a gains file.
FROM_PLANT = float("nan")
_FROM_PLANT4 = (FROM_PLANT,) * 4


def _as_arrays(gains) -> list:
    import jax.numpy as jnp  # here, not at module level (see the note on imports above)

    return [jnp.asarray(v, dtype=float) for v in gains]


class ArcGains(NamedTuple):
    """ARC1/ARC2 gains, in the paper's scaled units (spec 2-3), plus the reference filter.

    ``gamma``, ``theta0``, ``theta_min`` and ``theta_max`` are length-6 vectors over
    (theta1 = 1/(1+J1/J0), theta2 = nominal disturbance, theta3 ~ bulk modulus x flow gain,
    theta4..6 leakages). A zero adaptation rate freezes that parameter at ``theta0``.
    An entry NaN (:data:`FROM_PLANT`; ``null`` in a gains file) for theta3..6 is "from the
    plant": the controller uses the nominal value of the plant it is built on, and bounds
    around it (``hydroarc_jax.controllers.nominal``); the defaults leave all four to it.
    """

    kp: float = 19.0
    k2s: float = 19.0
    k3s: float = 19.0
    gamma: Vector = (0.01, 0.15, 0.0, 0.0, 0.0, 0.0)
    theta0: Vector = (0.7, 0.0) + _FROM_PLANT4
    theta_min: Vector = (0.3, -0.1) + _FROM_PLANT4
    theta_max: Vector = (1.05, 0.1) + _FROM_PLANT4
    w2: float = 1.0
    w3: float = 1.0
    wf: float = 50.0  # reference filter (s + wf)^3, rad/s
    #: Standstill schedule of the adaptation (an extension; the defaults are the paper's law):
    #: the rates are Gamma s(t) with s = gamma_hold + (1 - gamma_hold)(1 - exp(-(x1d'/v_adapt)^2)),
    #: full while the reference moves, ``gamma_hold`` times Gamma while it stands still.
    #: gamma_hold = 1 is the paper's law exactly (s = 1). See controllers/arc.py.
    gamma_hold: float = 1.0
    v_adapt: float = 0.002  # m/s: reference speed above which the full rates apply

    def as_arrays(self) -> "ArcGains":
        return ArcGains(*_as_arrays(self))


class PidGains(NamedTuple):
    """PID + velocity/acceleration feed-forward ("Motion Controller" baseline), SI units.

    u_V = Kp e + Ki int(e) + Kd de/dt + Kvff x1d' + Kaff x1d'',  e = x1d - x  (volts).
    Defaults from ``controllers.pid.classical_pid_gains`` on the nominal plant.
    """

    Kp: float = 136.3
    Ki: float = 81.0
    Kd: float = 0.0
    Kvff: float = 22.9
    Kaff: float = 0.0
    wf: float = 50.0

    def as_arrays(self) -> "PidGains":
        return PidGains(*_as_arrays(self))


class ArcValveGains(NamedTuple):
    """Valve-aware ARC (``arc1v``/``arc2v``, :mod:`hydroarc_jax.controllers.arc_valve`): the
    ARC gains (same fields, same scaled units, same order) plus the gains of the extra
    backstepping step through the valve lag.

    ``k4`` (1/s): rate at which the spool observer xv_hat is pulled onto the ARC's desired
    opening u_d (z4 = xv_hat - u_d decays as exp(-k4 t)); it is also the corner frequency of
    the complementary blend between u_d (below k4) and the integrated model derivative
    du_d/dt (above k4), so it sets how much of the measurement noise of u_d reaches the
    command (high-frequency gain k4 / w_v). ``deriv_hz`` (Hz): bandwidth of the model-based
    predictor-corrector that cleans the measurements the derivative du_d/dt is taken along.
    The valve bandwidth w_v is not a gain: it is the plant file's ``valve_hz``.
    """

    kp: float = 19.0
    k2s: float = 19.0
    k3s: float = 19.0
    gamma: Vector = (0.01, 0.15, 0.0, 0.0, 0.0, 0.0)
    theta0: Vector = (0.7, 0.0) + _FROM_PLANT4
    theta_min: Vector = (0.3, -0.1) + _FROM_PLANT4
    theta_max: Vector = (1.05, 0.1) + _FROM_PLANT4
    w2: float = 1.0
    w3: float = 1.0
    wf: float = 50.0
    gamma_hold: float = 1.0  # the ARC's standstill schedule (see ArcGains)
    v_adapt: float = 0.002
    k4: float = 30.0
    deriv_hz: float = 20.0

    def as_arrays(self) -> "ArcValveGains":
        return ArcValveGains(*_as_arrays(self))
