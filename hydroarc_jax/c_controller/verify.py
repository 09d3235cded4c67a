"""Check a C export against the JAX closed loop it was generated from (``hydroarc verify``).

:func:`verify_c_export` compiles the export's ``hydroarc_controller.c`` with the system's C
compiler, then runs one experiment twice from the same start with the same sensor noise:
the JAX closed loop (the project's controller, :func:`hydroarc_jax.c_controller.replay.
record_closed_loop`) and the compiled C controller driving the same JAX plant, sample by
sample. It reports the largest differences of the command and of the position; both loops
see noisy readings, so the comparison covers the estimator, the reference filter and the
law exactly as the target runs them. The JAX loop is written to a replay file whose
columns are what the controller saw: ``t, x_des, x, v, p1, p2, u`` (the raw readings with
their noise, not the plant's true states; ``u`` the JAX command), the columns the example
``main.c`` and ``hydroarc replay`` read.

The export's own record (``export_record.json``, written by the export beside the C) gives
the controller, gains, plant, sensor settings and Ts; nothing else is read.

Core module: imports numpy, jax and hydroarc_jax core modules only.
"""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .. import plant, sensors
from ..errors import InputError
from ..experiments import get_experiment
from ..gains_files import gains_from_dict
from ..params import SensorParams
from ..plant import PlantConfig, X
from ..plant_files import axis_from_doc, params_from_dict
from .generate import RECORD_FILE, RECORD_FORMAT
from .replay import record_closed_loop

REPLAY_FILE = "verify_replay.csv"
#: Default tolerances: the C and the JAX loops run the same operations in float64; what
#: differs is rounding (XLA contracts and reorders some of them), far below these.
TOL_U_V = 1e-6
TOL_X_M = 1e-6
REPLAY_HEADER = (
    "# hydroarc closed-loop replay: one row per control period, SI units.\n"
    "# t [s]; x_des [m] the desired position given to the controller (unfiltered);\n"
    "# x [m], v [m/s], p1 [Pa], p2 [Pa]: the RAW READINGS the controller saw (sensor noise\n"
    "# included), not the plant's true states; u [V] the command the controller returned.\n"
    "t,x_des,x,v,p1,p2,u\n")


@dataclass
class VerifyResult:
    controller: str
    experiment: str
    samples: int
    max_du_V: float
    max_dx_m: float
    tol_u_V: float
    tol_x_m: float
    compiler: str
    replay_file: Path | None

    @property
    def passed(self) -> bool:
        return bool(self.max_du_V <= self.tol_u_V and self.max_dx_m <= self.tol_x_m)

    def summary(self) -> str:
        verdict = "PASS" if self.passed else "FAIL"
        return (f"{verdict}: {self.controller} on {self.experiment}, {self.samples} samples "
                f"(C compiled with {self.compiler}): max |u_C - u_JAX| = {self.max_du_V:.3e} V "
                f"(tolerance {self.tol_u_V:g}), max |x_C - x_JAX| = {self.max_dx_m:.3e} m "
                f"(tolerance {self.tol_x_m:g})")


def read_record(folder) -> dict:
    """The export record of a C (or ST) export folder; InputError naming the file if it is
    missing or not one."""
    path = Path(folder) / RECORD_FILE
    if not path.is_file():
        raise InputError(f"no {RECORD_FILE}: not a controller export of this version "
                         f"(re-export with 'hydroarc export GAINS --format c-controller "
                         f"--out DIR')", Path(folder))
    try:
        doc = json.loads(path.read_text())
    except ValueError as e:
        raise InputError(f"not valid JSON ({e})", path) from None
    if not isinstance(doc, dict) or doc.get("format") != RECORD_FORMAT:
        raise InputError(f"expected format {RECORD_FORMAT!r}", path, "format")
    for key in ("controller", "Ts", "gains", "params", "sensor_params"):
        if key not in doc:
            raise InputError("missing", path, key)
    return doc


def _compiler(cc=None) -> str:
    for c in ([cc] if cc else []) + [os.environ.get("CC"), "cc", "gcc", "clang"]:
        if c and shutil.which(c):
            return shutil.which(c)
    raise InputError("no C compiler found (looked for $CC, cc, gcc, clang); pass --cc",
                     field="--cc")


def _build(folder: Path, cc: str, work: Path) -> Path:
    lib = work / "libhydroarc_verify.so"
    cmd = [cc, "-std=c99", "-O2", "-shared", "-fPIC", "-o", str(lib),
           str(folder / "hydroarc_controller.c"), "-lm"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise InputError(f"the C compiler failed ({' '.join(cmd)}):\n{r.stderr.strip()}",
                         folder / "hydroarc_controller.c")
    return lib


def verify_c_export(folder, *, experiment: str = "fast-p2p", payload_kg: float = 0.0,
                    seed: int = 0, duration_s: float | None = None, cc: str | None = None,
                    tol_u: float = TOL_U_V, tol_x: float = TOL_X_M,
                    replay_file: str | os.PathLike | None = "") -> VerifyResult:
    """Compile the C export in ``folder`` and compare its closed loop with the JAX one.

    ``experiment`` (one of hydroarc_jax.experiments), ``payload_kg``, ``seed`` (the sensor
    noise) and ``duration_s`` (default: the experiment's length) choose the run; the truth
    plant is the export's nominal plant with ``PlantConfig()`` (first-order valve,
    friction). ``replay_file``: where the JAX loop's replay is written ("" = the folder's
    ``verify_replay.csv``, None = not written). Raises InputError for a folder that is not
    an export, an unknown experiment or a compiler failure.
    """
    folder = Path(folder)
    doc = read_record(folder)
    where = folder / RECORD_FILE
    controller, Ts = doc["controller"], float(doc["Ts"])
    gains = gains_from_dict(controller, doc["gains"], where)
    params = params_from_dict(doc["params"], where, axis_from_doc(doc, where))
    sp = SensorParams(**{k: float(v) for k, v in doc["sensor_params"].items()})
    try:
        exp = get_experiment(experiment)
    except (KeyError, ValueError) as e:
        raise InputError(str(e), field="--experiment") from None
    x_ref = np.asarray(exp.x_ref(Ts), dtype=float)
    if duration_s is not None:
        x_ref = x_ref[:max(1, int(round(duration_s / Ts)))]
    n = len(x_ref)
    cc = _compiler(cc)
    truth = params._replace(payload_kg=float(payload_kg))
    config = PlantConfig()
    s0 = plant.initial_state(params, x0=exp.x0)
    noise = sensors.make_noise(jax.random.PRNGKey(int(seed)), n)

    from ..controllers import make_controller

    ctrl = make_controller(controller, gains.as_arrays(), params, Ts=Ts)
    raw_j, u_j, x_j, _, _ = (np.asarray(a) for a in jax.jit(
        lambda: record_closed_loop(ctrl, truth, s0, jnp.asarray(x_ref), noise, sp, config,
                                   Ts))())

    @jax.jit
    def advance(s, u, nz):
        s_new = plant.step(s, u, Ts, truth, config)
        return s_new, jnp.stack(sensors._raw(s_new, nz, sp))

    with tempfile.TemporaryDirectory(prefix="hydroarc_verify_") as work:
        lib = ctypes.CDLL(str(_build(folder, cc, Path(work))))
        lib.hydroarc_state_size.restype = ctypes.c_size_t
        lib.hydroarc_init.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double]
        lib.hydroarc_step.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double]
        lib.hydroarc_step.restype = ctypes.c_double
        buf = ctypes.create_string_buffer(lib.hydroarc_state_size())
        s = s0
        raw = np.ascontiguousarray(np.asarray(jnp.stack(sensors._raw(s0, noise[0], sp))))
        lib.hydroarc_init(ctypes.addressof(buf), raw.ctypes.data, float(x_ref[0]))
        u_c, x_c = np.empty(n), np.empty(n)
        noise_next = jnp.concatenate([noise[1:], noise[-1:]])
        for k in range(n):
            x_c[k] = float(s[X])
            u_c[k] = lib.hydroarc_step(ctypes.addressof(buf), raw.ctypes.data, float(x_ref[k]))
            s, r = advance(s, u_c[k], noise_next[k])
            raw = np.ascontiguousarray(np.asarray(r))
        del lib
    result = VerifyResult(controller, experiment, n, float(np.max(np.abs(u_c - u_j))),
                          float(np.max(np.abs(x_c - x_j))), float(tol_u), float(tol_x),
                          os.path.basename(cc), None)
    if replay_file is not None:
        path = folder / REPLAY_FILE if replay_file == "" else Path(replay_file)
        write_replay(path, Ts, x_ref, raw_j, u_j)
        result.replay_file = path
    return result


def write_replay(path, Ts, x_des, raw, u) -> None:
    """The replay file (see the module docstring): exact decimals (repr)."""
    from ..jsonfiles import write_atomic

    rows = [REPLAY_HEADER]
    for k in range(len(x_des)):
        vals = (k * Ts, x_des[k], *raw[k], u[k])
        rows.append(",".join(repr(float(v)) for v in vals) + "\n")
    write_atomic(path, "".join(rows))
