"""Controllers behind one interface.

Each controller is a pytree (its gains and nominal model are leaves, its structure static)
with ``init(y0) -> state``, ``reference_init(state, y0) -> [x1d, x1d', x1d'']`` and
``step(state, y, ref) -> (u_V, new_state, diagnostics)``.
"""

from .arc import ArcController, ArcState, SC3, SC4
from .pid import PidController, PidState, classical_pid_gains

CONTROLLER_NAMES = ("arc1", "arc2", "pid")


def make_controller(name: str, gains, model, Ts: float = 1e-3, geometry=None):
    """Build a controller by name ('arc1', 'arc2', 'pid')."""
    from ..geometry import swing_arm_angle

    geometry = geometry or swing_arm_angle
    if name in ("arc1", "arc2"):
        return ArcController(gains=gains, model=model, variant=name, Ts=Ts, geometry=geometry)
    if name == "pid":
        return PidController(gains=gains, model=model, Ts=Ts)
    raise ValueError(f"unknown controller {name!r}; valid: {', '.join(CONTROLLER_NAMES)}")


__all__ = ["ArcController", "ArcState", "PidController", "PidState", "classical_pid_gains",
           "make_controller", "CONTROLLER_NAMES", "SC3", "SC4"]
