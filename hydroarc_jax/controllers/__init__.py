"""Controllers behind one interface.

Each controller is a pytree (its gains and nominal model are leaves, its structure static)
with ``init(y0) -> state``, ``reference_init(state, y0) -> [x1d, x1d', x1d'']`` and
``step(state, y, ref) -> (u_V, new_state, diagnostics)``.

The registry (names, gains, units) and the scalings are imported eagerly and need no JAX; the
controller classes, which do, are imported on first use (module ``__getattr__``), so the
layers that only name controllers (the exports, the CLI's parsers) never start JAX.
"""

from ..lazy import lazy_exports
from .nominal import nominal_theta, resolve_theta, theta_box
from .registry import CONTROLLER_NAMES, CONTROLLERS, controller_spec, is_arc
from .scaling import SC3, SC4

#: Public name -> the submodule that defines it (imported when first asked for).
_LAZY = {"ArcController": "arc", "ArcState": "arc", "ArcValveController": "arc_valve",
         "ArcValveState": "arc_valve", "VALVE_VARIANTS": "arc_valve",
         "PidController": "pid", "PidState": "pid", "classical_pid_gains": "pid"}
__getattr__, __dir__ = lazy_exports(__name__, _LAZY)


def make_controller(name: str, gains, model, Ts: float = 1e-3, geometry=None, **options):
    """Build a controller by name ('arc1', 'arc2', 'pid', 'arc1v', 'arc2v').

    ``options`` go to the valve-aware ARC only (``noise``, ``ablate``; see
    :class:`ArcValveController`)."""
    from .arc import ArcController
    from .arc_valve import VALVE_VARIANTS, ArcValveController
    from .pid import PidController

    family = controller_spec(name).family  # ValueError naming the valid ones if unknown
    if name in VALVE_VARIANTS:
        return ArcValveController(gains=gains, model=model, variant=name, Ts=Ts,
                                  geometry=geometry, **options)
    if options:
        raise TypeError(f"options {sorted(options)} are for the valve-aware ARC, not {name!r}")
    if family == "arc":
        return ArcController(gains=gains, model=model, variant=name, Ts=Ts, geometry=geometry)
    return PidController(gains=gains, model=model, Ts=Ts)


__all__ = ["ArcController", "ArcState", "ArcValveController", "ArcValveState", "PidController",
           "PidState", "classical_pid_gains", "VALVE_VARIANTS",
           "make_controller", "CONTROLLER_NAMES", "CONTROLLERS", "controller_spec", "is_arc",
           "SC3", "SC4", "nominal_theta", "resolve_theta", "theta_box"]
