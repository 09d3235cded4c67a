"""The generated C controller on other axes: a vertical boom (gravity compensated in the
model), a measured lever table (its spline as constants) and a vertical linear axis. Each
export's closed loop equals the JAX loop to ``hydroarc verify``'s tolerances, and the
record carries the axis, so verify rebuilds the same plant."""

import json
import math
import shutil

import jax.numpy as jnp
import numpy as np
import pytest

from hydroarc_jax import gains_files
from hydroarc_jax.axis import Axis, Gravity
from hydroarc_jax.c_controller import write_c_controller
from hydroarc_jax.c_controller.verify import TOL_U_V, TOL_X_M, verify_c_export
from hydroarc_jax.geometry import swing_arm_angle
from hydroarc_jax.params import PlantParams

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None,
                                reason="no C compiler")

BOOM = Gravity(angle0=math.radians(-20.0), arm_mass=30.0, arm_com=0.6)


def _table_axis():
    xs = np.linspace(-0.01, 0.29, 13)
    qs = [float(swing_arm_angle(jnp.asarray(x), PlantParams())) for x in xs]
    return Axis(kind="table", table_x=tuple(xs), table_q=tuple(qs), payload_arm=1.5,
                gravity=BOOM)


AXES = {"boom": PlantParams(axis=Axis(gravity=BOOM)),
        "table": PlantParams(axis=_table_axis()),
        "linear-vertical": PlantParams(J0=800.0, axis=Axis(kind="linear",
                                                             gravity=Gravity(math.pi / 2)))}


@pytest.mark.parametrize("name", [pytest.param("boom", marks=pytest.mark.slow), "table",
                                  pytest.param("linear-vertical", marks=pytest.mark.slow)])
def test_c_export_of_another_axis_equals_the_jax_loop(tmp_path, name):
    """The table with gravity runs by default (the spline's coefficients and the gravity
    compensation both in the C); the boom and the vertical linear axis are its slow twins."""
    params = AXES[name]
    gains = gains_files.load_gains(None, "arc1")[1]
    write_c_controller(tmp_path, "arc1", gains, params, provenance={"test": name},
                       record={"validated": False})
    record = json.loads((tmp_path / "export_record.json").read_text())
    assert record.get("geometry", {"kind": "swing_arm"})["kind"] == params.axis.kind
    assert "gravity" in record
    res = verify_c_export(tmp_path, experiment="slow-p2p", payload_kg=20.0, duration_s=1.0,
                          replay_file=None)
    assert res.passed, res.summary()
    assert res.max_du_V <= TOL_U_V and res.max_dx_m <= TOL_X_M


def test_the_test_axes_are_plausible():
    from hydroarc_jax.plausibility import check_plausibility

    for name, p in AXES.items():
        assert check_plausibility(p) == [], name
