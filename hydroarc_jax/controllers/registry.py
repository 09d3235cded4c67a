"""One vocabulary for controllers and their gains.

Every layer that names a controller or a gain (the gains files in
:mod:`hydroarc_jax.gains_files`, the tuner's gain space, the sweep, the exports and the CLI)
reads it from here, so adding a gain or a controller is one edit in this file.

A *gain name* is a scalar: a field of the gains pytree (``kp``, ``Kvff``) or one entry of a
vector field (``gamma3`` is ``ArcGains.gamma[2]``, the adaptation rate of theta3). Names,
defaults, bounds and units::

    from hydroarc_jax.controllers.registry import CONTROLLERS, gain_names, get_gain, set_gains
    gain_names("arc1")                       # ('kp', 'k2s', 'k3s', 'gamma1', ..., 'wf')
    get_gain(gains, "gamma2")                # 0.15
    set_gains(gains, {"kp": 25.0})           # traceable: values may be tracers
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..params import N_THETA, ArcGains, ArcValveGains, PidGains


@dataclass(frozen=True)
class GainSpec:
    """One scalar gain: where it lives in the pytree, its unit, its physical range.

    ``bounds`` are the tuner's default search box (wide: they keep a search physical, not
    tight). ``zero_ok``: the value 0 is meaningful (a zero adaptation rate freezes that
    estimate; a zero PID term removes it); every other gain must be > 0.
    """

    name: str
    field: str
    index: int | None
    unit: str
    description: str
    bounds: tuple
    zero_ok: bool = False


@dataclass(frozen=True)
class ControllerSpec:
    """A controller: its gains pytree type, the bundled gains file, its gain names."""

    name: str
    family: str  # "arc" or "pid": which gains pytree and law
    gains_type: type
    default_gains_file: str
    description: str
    gains: tuple  # of GainSpec
    default_tuned: tuple  # the names `hydroarc tune` tunes unless told otherwise


def _arc_gains() -> tuple:
    theta_what = ("theta1 = 1/(1+J1/J0)", "theta2, the lumped disturbance",
                  "theta3 ~ bulk modulus x flow gain", "theta4 (leakage Ctm)",
                  "theta5 (leakage Cem1)", "theta6 (leakage Cem2)")
    return (
        GainSpec("kp", "kp", None, "1/s", "position-error gain: x2eq = x1d' - kp z1 "
                 "(paper's scaled units)", (1.0, 300.0)),
        GainSpec("k2s", "k2s", None, "s/m (scaled pressure per m/s)",
                 "robust gain on z2 = x2 - x2eq: alpha2 = alpha2a - k2s z2", (1.0, 300.0)),
        GainSpec("k3s", "k3s", None, "1/s", "robust gain on z3 = PL - alpha2: "
                 "alpha3 = alpha3a - k3s z3", (1.0, 300.0)),
        *(GainSpec(f"gamma{i + 1}", "gamma", i, "per theta unit",
                   f"adaptation rate of {theta_what[i]} (Gamma[{i}]; 0 freezes it)",
                   (1e-5, 100.0), zero_ok=True) for i in range(N_THETA)),
        GainSpec("w2", "w2", None, "-", "weight of z2 in the adaptation function tau",
                 (0.01, 100.0)),
        GainSpec("w3", "w3", None, "-", "weight of z3 in the adaptation function tau",
                 (0.01, 100.0)),
        GainSpec("wf", "wf", None, "rad/s", "reference filter bandwidth: (s + wf)^3",
                 (5.0, 300.0)),
    )


#: The ARC's standstill schedule of the adaptation (controllers/arc.py, adaptation_schedule);
#: after wf in both gains pytrees (before the valve step's gains).
_SCHEDULE = (
    GainSpec("gamma_hold", "gamma_hold", None, "-", "share of the adaptation rates "
             "applied while the reference stands still (1: the paper's law, always full; "
             "0 freezes the estimates at standstill)", (1e-3, 1.0), zero_ok=True),
    GainSpec("v_adapt", "v_adapt", None, "m/s", "reference speed above which the full "
             "adaptation rates apply (the standstill schedule's speed scale)",
             (2e-4, 0.05)),
)


_PID_GAINS = (
    GainSpec("Kp", "Kp", None, "V/m", "proportional gain on e = x1d - x", (1.0, 1e4), True),
    GainSpec("Ki", "Ki", None, "V/(m s)", "integral gain (conditional integration while "
             "saturated)", (1e-2, 1e5), True),
    GainSpec("Kd", "Kd", None, "V s/m", "derivative gain on de/dt = x1d' - v", (1e-4, 1e3), True),
    GainSpec("Kvff", "Kvff", None, "V s/m", "velocity feed-forward on x1d'", (0.1, 1e3), True),
    GainSpec("Kaff", "Kaff", None, "V s^2/m", "acceleration feed-forward on x1d''",
             (1e-4, 1e3), True),
    GainSpec("wf", "wf", None, "rad/s", "reference filter bandwidth: (s + wf)^3", (5.0, 300.0)),
)

_ARC = _arc_gains() + _SCHEDULE
_ARC_TUNED = ("kp", "k2s", "k3s", "gamma1", "gamma2", "gamma_hold", "v_adapt")

#: The valve-aware ARC (controllers/arc_valve.py): the ARC gains plus the extra step's.
_ARC_VALVE = _ARC + (
    GainSpec("k4", "k4", None, "1/s", "valve step: z4 = xv_hat - u_d decays at k4; also the "
             "corner of the blend of u_d (below) and the integrated du_d/dt (above)",
             (1.0, 1000.0)),
    GainSpec("deriv_hz", "deriv_hz", None, "Hz", "bandwidth of the model-based "
             "predictor-corrector the derivative du_d/dt is taken along (noise filter)",
             (1.0, 500.0)),
)
#: (the bundled arc1v gains were tuned and validated without the standstill schedule)
_ARC_VALVE_TUNED = ("kp", "k2s", "k3s", "gamma1", "gamma2", "k4", "deriv_hz")

#: The controllers, by name, in the order the CLI lists them.
CONTROLLERS: Mapping[str, ControllerSpec] = {
    "arc1": ControllerSpec("arc1", "arc", ArcGains, "gains_arc_paper.json",
                           "ARC with time-varying inertia compensation (the paper's ARC1)",
                           _ARC, _ARC_TUNED),
    "arc2": ControllerSpec("arc2", "arc", ArcGains, "gains_arc_paper.json",
                           "ARC with constant inertia compensation (the paper's ARC2)",
                           _ARC, _ARC_TUNED),
    "pid": ControllerSpec("pid", "pid", PidGains, "gains_pid.json",
                          "PID + velocity/acceleration feed-forward (industrial baseline)",
                          _PID_GAINS, ("Kp", "Ki", "Kvff")),
    "arc1v": ControllerSpec("arc1v", "arc", ArcValveGains, "gains_arc1v.json",
                            "ARC1 with one more backstepping step through the valve lag "
                            "(spool observer, du_d/dt by jvp; valve bandwidth from the plant "
                            "file)", _ARC_VALVE, _ARC_VALVE_TUNED),
    "arc2v": ControllerSpec("arc2v", "arc", ArcValveGains, "gains_arc1v.json",
                            "ARC2 with the same valve step as arc1v", _ARC_VALVE,
                            _ARC_VALVE_TUNED),
}
CONTROLLER_NAMES = tuple(CONTROLLERS)

#: The vector fields of ArcGains (length N_THETA each).
ARC_VECTOR_FIELDS = ("gamma", "theta0", "theta_min", "theta_max")


def controller_spec(controller: str) -> ControllerSpec:
    """The spec of ``controller``; ValueError naming the valid ones if unknown."""
    try:
        return CONTROLLERS[controller]
    except KeyError:
        raise ValueError(f"unknown controller {controller!r}; valid: "
                         f"{', '.join(CONTROLLER_NAMES)}") from None


def is_arc(controller: str) -> bool:
    return controller_spec(controller).family == "arc"


def gain_specs(controller: str) -> dict:
    """{name: GainSpec} of ``controller``'s scalar gains, in pytree order."""
    return {g.name: g for g in controller_spec(controller).gains}


def gain_names(controller: str) -> tuple:
    return tuple(gain_specs(controller))


def get_gain(gains, name: str) -> float:
    """The value of the scalar gain ``name`` in a gains pytree (a plain float)."""
    spec = _spec_for(gains, name)
    v = getattr(gains, spec.field)
    return float(np.asarray(v)[spec.index]) if spec.index is not None else float(v)


def set_gains(gains, values: Mapping):
    """``gains`` with the named scalars replaced (jnp leaves; traceable in the values)."""
    import jax.numpy as jnp  # not at module level: the registry is read by JAX-free layers

    fields = {f: jnp.asarray(v, dtype=float) for f, v in gains._asdict().items()}
    for name, v in values.items():
        spec = _spec_for(gains, name)
        if spec.index is None:
            fields[spec.field] = jnp.asarray(v, dtype=float)
        else:
            fields[spec.field] = fields[spec.field].at[spec.index].set(v)
    return type(gains)(**fields)


def _spec_for(gains, name: str) -> GainSpec:
    family = "pid" if isinstance(gains, PidGains) else "arc"
    specs = {g.name: g for g in (_PID_GAINS if family == "pid" else _ARC)}
    if isinstance(gains, ArcValveGains):
        specs = {g.name: g for g in _ARC_VALVE}
    try:
        return specs[name]
    except KeyError:
        raise ValueError(f"unknown gain {name!r} for a {type(gains).__name__}; valid: "
                         f"{', '.join(specs)}") from None
