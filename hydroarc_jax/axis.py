"""What kind of axis a plant file describes: its geometry kind, payload lever arm and gravity.

An :class:`Axis` is static structure, not a set of numbers to differentiate: it rides inside
:class:`~hydroarc_jax.params.PlantParams` as a pytree node *without leaves* (registered with
``jax.tree_util.register_static`` by :func:`register_pytree`), so every layer that passes a
plant around (the scenario batch, the controller's nominal model, identification, the
exports) carries the kind along without a second argument, jit retraces when the kind
changes, and vmap/grad never see it. Numbers a fit or a perturbation may move (the triangle
``a, b, L0``, ``J0``, the payload mass) stay scalar fields of ``PlantParams``.

Kinds (``Axis.kind``):

- ``"swing_arm"``: the paper's triangle, ``q(x) = phi(L0 + x) - phi(L0)`` from ``a, b, L0``;
  ``J0`` is the arm's inertia about the joint (kg m^2);
- ``"linear"``: the rod drives a mass directly, ``q = x``; ``J0`` is the moving mass (kg)
  and the payload adds its mass (lever arm 1);
- ``"table"``: a measured lever curve, joint angle against rod position, interpolated by a
  cubic spline (C2, not-a-knot ends, so q', q'' exist everywhere and autodiff through it is exact);
- ``"callable"``: any differentiable ``q(x, params)`` given from Python.

This module needs numpy only (no JAX), so files can be read and checked without JAX.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys
from collections.abc import Callable

#: Rotational inertia added per kg of payload at the arm's end (spec 1.1): 45 kg -> 144 kg m^2,
#: i.e. the payload sits at r = sqrt(3.2) m. Used exactly (not as sqrt(3.2)**2, which rounds
#: differently) when an axis gives no lever arm of its own.
J1_PER_KG = 3.2
#: Standard gravity, m/s^2.
G_STANDARD = 9.80665

AXIS_KINDS = ("swing_arm", "linear", "table", "callable")


@dataclasses.dataclass(frozen=True)
class Gravity:
    """Gravity in the plane of motion (absent: the arm swings in a horizontal plane).

    Rotary kinds (swing_arm, table, callable): the arm's elevation against the horizontal is
    ``angle0 + sense * q(x)`` (rad); the arm's own mass ``arm_mass`` (kg) acts at
    ``arm_com`` (m) from the joint and the payload at the axis's payload lever arm, so the
    joint torque is ``-g (arm_mass arm_com + payload_kg r) cos(elevation)`` and the force on
    the rod is that torque times ``sense * dq/dx``.

    Linear kind: ``angle0`` is the incline of the axis (pi/2: vertical, the rod extending
    upwards); the force on the rod is ``-g sin(angle0) (J0 + payload)``; ``arm_mass`` and
    ``arm_com`` are unused (the moving mass is ``J0``).
    """

    angle0: float = 0.0  # rad
    arm_mass: float = 0.0  # kg
    arm_com: float = 0.0  # m
    g: float = G_STANDARD  # m/s^2
    sense: float = 1.0  # +1: extending the rod raises the arm; -1: lowers it


@dataclasses.dataclass(frozen=True)
class Axis:
    """The static description of a single-rod axis (see the module docstring).

    ``payload_arm``: lever arm of the payload, m (J1 = payload_kg r^2); ``None`` means the
    paper's J1 = 3.2 kg m^2 per kg exactly. A linear axis always has r = 1.
    ``table_x``, ``table_q``: the measured lever curve (m, rad), strictly increasing x.
    ``fn``: the ``callable`` kind's ``q(x, params)``.
    """

    kind: str = "swing_arm"
    payload_arm: float | None = None
    table_x: tuple = ()
    table_q: tuple = ()
    fn: Callable | None = None
    gravity: Gravity | None = None

    def __post_init__(self):
        if self.kind not in AXIS_KINDS:
            raise ValueError(f"unknown geometry kind {self.kind!r}; valid: {', '.join(AXIS_KINDS)}")
        if self.kind == "table":
            if len(self.table_x) != len(self.table_q) or len(self.table_x) < 3:
                raise ValueError("a lever table needs at least 3 points, as many x as q")
            if any(b <= a for a, b in zip(self.table_x, self.table_x[1:])):
                raise ValueError("the lever table's rod positions must be strictly increasing")
        if self.kind == "callable" and not callable(self.fn):
            raise ValueError("the callable geometry kind needs fn = q(x, params)")
        if self.kind == "linear" and self.payload_arm not in (None, 1.0):
            raise ValueError("a linear axis carries its payload directly (lever arm 1)")

    @property
    def j1_per_kg(self) -> float:
        """J1 / payload_kg: r^2 (m^2; for the linear kind 1, so J1 is the payload's mass)."""
        if self.kind == "linear":
            return 1.0
        return J1_PER_KG if self.payload_arm is None else self.payload_arm * self.payload_arm

    @property
    def lever(self) -> float:
        """The payload's lever arm r, m (the distance gravity acts at)."""
        if self.kind == "linear":
            return 1.0
        return math.sqrt(J1_PER_KG) if self.payload_arm is None else self.payload_arm

    def spline(self) -> SplineCoefficients:
        return cubic_spline(tuple(self.table_x), tuple(self.table_q))


#: The paper's arm: the default of every plant.
SWING_ARM = Axis()


@dataclasses.dataclass(frozen=True)
class SplineCoefficients:
    """An interpolating cubic spline in the truncated power basis, in u = (x - x0) / span:

        q(x) = c[0] + c[1] u + c[2] u^2 + c[3] u^3 + sum_k d[k] max(u - knots[k], 0)^3

    (knots: the interior breakpoints). Evaluating it needs only subtract, max, multiply and
    add, no search for the interval: it traces to a fixed, gather-free graph that the C
    generator can translate, and its two derivatives are continuous by construction."""

    x0: float
    span: float
    c: tuple
    knots: tuple
    d: tuple


@functools.lru_cache(maxsize=64)
def cubic_spline(x: tuple, y: tuple) -> SplineCoefficients:
    """The interpolating cubic spline through (x, y): C2, with not-a-knot ends (scipy's
    ``CubicSpline`` default) from four points on, natural ends for three."""
    import numpy as np

    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    x0, span = float(x[0]), float(x[-1] - x[0])
    u = (x - x0) / span
    h = np.diff(u)
    n = len(u)
    # second derivatives M (in u) at the knots: the tridiagonal system of a C2 spline
    A = np.zeros((n, n))
    rhs = np.zeros(n)
    if n >= 4:
        # not-a-knot ends: the third derivative is continuous across the second and the
        # second-last knots (a lever curve's curvature is not zero at the table's ends, as
        # natural ends would assume)
        A[0, :3] = (h[1], -(h[0] + h[1]), h[0])
        A[-1, -3:] = (h[-1], -(h[-2] + h[-1]), h[-2])
    else:
        A[0, 0] = A[-1, -1] = 1.0  # three points: natural ends
    for i in range(1, n - 1):
        A[i, i - 1] = h[i - 1]
        A[i, i] = 2.0 * (h[i - 1] + h[i])
        A[i, i + 1] = h[i]
        rhs[i] = 6.0 * ((y[i + 1] - y[i]) / h[i] - (y[i] - y[i - 1]) / h[i - 1])
    M = np.linalg.solve(A, rhs)
    third = np.diff(M) / h  # q''' (in u) on each interval
    b0 = (y[1] - y[0]) / h[0] - h[0] * (2.0 * M[0] + M[1]) / 6.0
    c = (float(y[0]), float(b0), float(M[0] / 2.0), float(third[0] / 6.0))
    d = tuple(float(v) for v in np.diff(third) / 6.0)
    return SplineCoefficients(x0, span, c, tuple(float(v) for v in u[1:-1]), d)


def register_pytree() -> None:
    """Make :class:`Axis` a leafless pytree node (idempotent; needs JAX imported)."""
    import jax

    if getattr(Axis, "_registered", False):
        return
    jax.tree_util.register_static(Axis)
    Axis._registered = True


class _RegisterWhenJaxLoads:
    """A post-import hook: this module must not import JAX (files are read and checked
    without it), yet a PlantParams handed to ``jax.jit`` must find Axis registered whatever
    was imported first. When ``jax`` is first imported, its loader's ``exec_module`` is
    wrapped to register Axis right after JAX has loaded; the hook then removes itself."""

    def find_spec(self, name, path=None, target=None):
        if name != "jax":
            return None
        import importlib.util

        sys.meta_path.remove(self)  # find the real spec without coming back here
        spec = importlib.util.find_spec("jax")
        if spec is not None and spec.loader is not None and hasattr(spec.loader, "exec_module"):
            run = spec.loader.exec_module

            def exec_module(module):
                run(module)
                register_pytree()

            spec.loader.exec_module = exec_module
        return spec


if "jax" in sys.modules:  # JAX already loaded: register now
    register_pytree()
elif not any(isinstance(f, _RegisterWhenJaxLoads) for f in sys.meta_path):
    sys.meta_path.insert(0, _RegisterWhenJaxLoads())
