"""The generated C99 controller of the valve-aware ARC (arc1v, and arc2v) equals the JAX
closed loop, with the checks and tolerances of tests/test_c_controller.py.

arc1v's law adds a spool observer, a model-based predictor-corrector of the measurements, an
exact reference-rate step (whose filter matrices come from the closed-form zero-order hold
of the gain wf, folded to constants at export) and du_d/dt, one jax.jvp of the whole ARC command: all of
it generated from the jaxpr, nothing written by hand. Replay (the recorded raw readings of
JAX closed-loop runs, noisy sensors, the 10 Hz valve, friction) within 1e-9 V with the state
compared and re-synchronised every 250 samples; closed loop (the C drives the project's
plant) within 1e-6 mm in double and 0.05 mm of max error in float; a C controller generated
with one gain changed by 1e-3 (k4, deriv_hz, kp) fails the replay by far.

Shorter runs than the ARC1 file (fast-p2p at 0 kg and sine at 45 kg over their first 4 s,
slow-p2p at 45 kg over its first 3 s) keep the module near 40 s of CPU on 2 cores.
"""

from __future__ import annotations

import re
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydroarc_jax import gains_files, plant, sensors
from hydroarc_jax.c_controller import CONTROLLERS, render_c_controller, write_c_controller
from hydroarc_jax.c_controller.replay import record_closed_loop
from hydroarc_jax.controllers import make_controller, resolve_theta
from hydroarc_jax.experiments import get_experiment
from hydroarc_jax.params import ArcValveGains
from hydroarc_jax.plant import X
from hydroarc_jax.rollout import rollout_jit
from test_c_controller import (CLOSED_LOOP_TOL_M, CONFIG, FLOAT_TOL_M, PARAMS, REPLAY_TOL_V,
                               SP, TS, WINDOW, CLib, _compile)

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None,
                                reason="gcc not found on PATH: the generated C controller "
                                "cannot be compiled here")

# (experiment, payload kg, noise seed, samples)
CASES = (("fast-p2p", 0.0, 13, 4000), ("slow-p2p", 45.0, 12, 3000), ("sine", 45.0, 14, 4000))
N = max(c[3] for c in CASES)
NAMES = ("arc1v", pytest.param("arc2v", marks=pytest.mark.slow))
PERTURBED = ("k4", "deriv_hz", "kp")
REPORT = {}


def _inputs():
    pays, s0s, xrefs, noises = [], [], [], []
    for exp_name, payload, seed, n in CASES:
        exp = get_experiment(exp_name)
        xr = exp.x_ref(TS)[:n]
        xrefs.append(np.concatenate([xr, np.full(N - len(xr), xr[-1])]))
        s0s.append(np.asarray(plant.initial_state(PARAMS, x0=exp.x0)))
        noises.append(np.asarray(sensors.make_noise(jax.random.PRNGKey(seed), N)))
        pays.append(payload)
    return np.array(pays), np.stack(s0s), np.stack(xrefs), np.stack(noises)


def _record(ctrl, truth, s0, x_ref, noise):
    """(raw, u, x, x1d, state) of the rollout's closed loop (same calls, same order; the
    controller state before each sample in the C struct's order): see
    :func:`hydroarc_jax.c_controller.replay.record_closed_loop`."""
    return record_closed_loop(ctrl, truth, s0, x_ref, noise, SP, CONFIG, TS)


class _Setup(dict):
    """name -> export, libraries and JAX recording, built on first use (arc2v's tests are
    marked slow, so the default run builds arc1v only)."""

    def __missing__(self, name):
        self[name] = _build(self, name)
        return self[name]


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    out = _Setup()
    out["root"] = tmp_path_factory.mktemp("c_valve")
    out["inputs"] = _inputs()
    return out


def _build(out, name):
    root = out["root"]
    pays, s0s, xrefs, noises = out["inputs"]
    gains = gains_files.load_gains(None, name)[1]
    d = root / name
    write_c_controller(d, name, gains, PARAMS, Ts=TS, sensor_params=SP,
                       provenance={"test": name})
    ctrl = make_controller(name, gains.as_arrays(), PARAMS, Ts=TS)
    run = jax.jit(jax.vmap(lambda p, s0, xr, nz: _record(
        ctrl, PARAMS._replace(payload_kg=p), s0, xr, nz)))
    raw, u, x, x1d, cstate = (np.asarray(a) for a in run(pays, s0s, xrefs, noises))
    return {"dir": d, "gains": gains, "ctrl": ctrl,
            "double": CLib(_compile(d, root / f"lib_{name}.so")),
            "float": CLib(_compile(d, root / f"lib_{name}_f.so", "float")),
            "raw": raw, "u": u, "x": x, "x1d": x1d, "state": cstate}


def _replay(lib, rec, xrefs, c):
    """The replay of case c; the state difference relative to each state element's largest
    magnitude over the run (at least 1). arc1v's state holds the model derivatives of the
    pressures (ydot[2:4], Pa/s, up to 8e7 in these runs), differences of flow terms that
    pass through zero: relative to their instantaneous value the rounding read 3.8e-9
    (sine), though they are recomputed from yf every sample and carry no error forward."""
    n = CASES[c][3]
    st = rec["state"][c, :n]
    scale = np.maximum(1.0, np.max(np.abs(st), axis=0))
    return lib.replay(rec["raw"][c, :n], xrefs[c, :n], st, WINDOW, scale)


def test_valve_variants_are_exported():
    assert {"arc1v", "arc2v"} <= set(CONTROLLERS)


@pytest.mark.slow  # tests/test_c_controller.py checks the same recording loop on ARC1
def test_recording_is_the_projects_rollout(setup):
    rec = setup["arc1v"]
    pays, s0s, xrefs, noises = setup["inputs"]
    n = 1500
    series, m = rollout_jit(rec["ctrl"], PARAMS._replace(payload_kg=float(pays[0])),
                            jnp.asarray(s0s[0]), jnp.asarray(xrefs[0, :n]),
                            jnp.asarray(noises[0, :n]), SP, CONFIG, record=True)
    series = np.asarray(series)
    assert not bool(m.diverged)
    np.testing.assert_allclose(series[:, 6], rec["u"][0, :n], rtol=0, atol=1e-10)
    np.testing.assert_allclose(series[:, 1], rec["x"][0, :n], rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", NAMES)
def test_replay_commands_equal_jax_within_1e_9_volt(setup, name):
    rec = setup[name]
    xrefs = setup["inputs"][2]
    # the C struct holds the flattened state: est, ref, then every leaf
    assert rec["double"].size == 8 * rec["state"].shape[-1] + 8  # + status word and flags
    worst, worst_state = 0.0, 0.0
    for c, (exp_name, payload, _, n) in enumerate(CASES):
        u_c, state_err = _replay(rec["double"], rec, xrefs, c)
        u_j = rec["u"][c, :n]
        d = float(np.max(np.abs(u_c - u_j)))
        assert np.all(np.isfinite(u_c))
        assert d <= REPLAY_TOL_V, f"{name} {exp_name} {payload} kg: max |du| = {d:.3e} V"
        assert state_err <= 1e-9, f"{name} {exp_name}: C state drifted by {state_err:.3e}"
        assert np.max(np.abs(u_j)) > 1.0
        worst, worst_state = max(worst, d), max(worst_state, state_err)
    REPORT[f"replay_{name}"] = (worst, worst_state)
    print(f"\n{name}: replay max |u_C - u_JAX| = {worst:.3e} V over "
          f"{sum(c[3] for c in CASES)} samples; state before re-sync within "
          f"{worst_state:.1e} (relative)")


@pytest.mark.parametrize("field", PERTURBED)
def test_replay_fails_with_one_gain_changed_in_the_c(setup, field):
    """The C generated with one arc1v gain 1e-3 larger is told apart by the same replay."""
    rec = setup["arc1v"]
    xrefs = setup["inputs"][2]
    g = rec["gains"]
    bad = g._replace(**{field: float(getattr(g, field)) * (1 + 1e-3)})
    d = setup["root"] / f"arc1v_{field}"
    d.mkdir()
    files = render_c_controller("arc1v", bad, PARAMS, Ts=TS, sensor_params=SP)
    for f in ("hydroarc_controller.c", "hydroarc_controller.h"):
        (d / f).write_text(files[f])
    lib = CLib(_compile(d, setup["root"] / f"lib_arc1v_{field}.so"))
    u_c, _ = _replay(lib, rec, xrefs, 0)  # fast-p2p
    du = float(np.max(np.abs(u_c - rec["u"][0, :CASES[0][3]])))
    print(f"\n{field} x (1 + 1e-3) in the C: replay max |du| = {du:.3e} V")
    assert du > 1e3 * REPLAY_TOL_V, f"changing {field} moved the commands by only {du:.3e} V"


def _closed_loop(setup, name, prec, c):
    """The C controller drives the project's plant (jitted plant.step) sample by sample."""
    pays, s0s, xrefs, noises = setup["inputs"]
    lib = setup[name][prec]
    truth = PARAMS._replace(payload_kg=float(pays[c]))
    n = CASES[c][3]
    nz = jnp.asarray(noises[c])

    @jax.jit
    def advance(s, u, k):
        s_new = plant.step(s, u, TS, truth, CONFIG)
        return jnp.concatenate([s_new, jnp.stack(sensors._raw(s_new, nz[k], SP))])

    s0 = jnp.asarray(s0s[c])
    host = np.ascontiguousarray(np.asarray(
        jnp.concatenate([s0, jnp.stack(sensors._raw(s0, nz[0], SP))])))
    buf, addr = lib.new_state()
    lib.lib.hydroarc_init(addr, host.ctypes.data + 48, float(xrefs[c, 0]))
    x = np.empty(n)
    for k in range(n):
        x[k] = host[X]
        u = lib.lib.hydroarc_step(addr, host.ctypes.data + 48, float(xrefs[c, k]))
        host = np.ascontiguousarray(np.asarray(advance(host[:6], u, min(k + 1, N - 1))))
    return x


@pytest.mark.parametrize("name", NAMES)
def test_closed_loop_double_and_float(setup, name):
    """Full closed loop, run free: double within 1e-6 mm of the JAX trajectory, the float
    build's max tracking error within 0.05 mm of JAX's (fast-p2p 0 kg, sine 45 kg)."""
    rec = setup[name]
    lines = []
    for c in (0, 2):
        n = CASES[c][3]
        xj, x1d = rec["x"][c, :n], rec["x1d"][c, :n]
        xd = _closed_loop(setup, name, "double", c)
        dd = float(np.max(np.abs(xd - xj)))
        assert dd <= CLOSED_LOOP_TOL_M, f"{name} {CASES[c]}: max |x_C - x_JAX| = {dd * 1e3:.3e} mm"
        xf = _closed_loop(setup, name, "float", c)
        e_j, e_f = np.max(np.abs(xj - x1d)), np.max(np.abs(xf - x1d))
        df = float(abs(e_f - e_j))
        lines.append(f"{name} {CASES[c][0]} {CASES[c][1]:g} kg: double max |dx| {dd * 1e3:.2e} "
                     f"mm; max error {e_j * 1e3:.4f} mm (JAX) vs {e_f * 1e3:.4f} mm (C float), "
                     f"difference {df * 1e3:.2e} mm, max |x_C - x_JAX| "
                     f"{np.max(np.abs(xf - xj)) * 1e3:.2e} mm")
        assert df <= FLOAT_TOL_M, lines[-1]
        assert float(np.max(np.abs(xf - xj))) <= 1e-3, lines[-1]
    print("\n  " + "\n  ".join(lines))


def test_header_has_every_gain_field_to_the_last_bit(setup):
    """The header is generic over the gains NamedTuple: every field of ArcValveGains (k4 and
    deriv_hz included) is a macro with the gains file's value, exactly (theta3..6, which the
    file leaves to the plant, with the plant's values)."""
    h = (setup["arc1v"]["dir"] / "hydroarc_controller.h").read_text()
    g = resolve_theta(setup["arc1v"]["gains"], PARAMS)
    for f in ArcValveGains._fields:
        v = np.asarray(getattr(g, f), dtype=float)
        names = [f.upper()] if v.ndim == 0 else [f"{f.upper()}_{i}" for i in range(v.size)]
        for macro, val in zip(names, np.ravel(v)):
            lit = re.escape(abs(float(val)).hex())
            assert re.search(rf"#define HYDROARC_{macro}\s+\(?-?{lit}\)?\n", h), macro
    assert re.search(rf"#define HYDROARC_PLANT_VALVE_HZ\s+{re.escape(float(PARAMS.valve_hz).hex())}",
                     h)
    c = (setup["arc1v"]["dir"] / "hydroarc_controller.c").read_text()
    assert "arc_valve.py" in c and "du_d/dt is one more jax.jvp" in c.replace("\n * ", " ")
