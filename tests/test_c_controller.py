"""The generated C99 controller (hydroarc_jax.c_controller) equals the JAX closed loop.

Replay: the exact raw sensor sequences and commands of JAX closed-loop runs of the paper's
four experiments (slow-p2p at 0 and 45 kg, fast-p2p at 0 kg, sine at 45 kg; noisy sensors,
the 10 Hz valve, friction) go through the compiled C controller via ctypes: every command
equal within 1e-9 V (double build). Closed loop: the C controller drives the project's
plant (``plant.step``, jitted, called per sample) over the full experiments and reproduces
the JAX trajectories to 1e-6 mm; the float build's difference is measured and bounded.
A law with a term removed (alpha2dot_c, the adaptation sign) must fail the replay.
"""

from __future__ import annotations

import ctypes
import re
import shutil
import subprocess
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydroarc_jax import PlantConfig, SensorParams, __version__, plant, sensors
from hydroarc_jax import gains_files, plant_files
from hydroarc_jax.c_controller import FILES, MARKER, render_c_controller, write_c_controller
from hydroarc_jax.c_controller.replay import record_closed_loop
from hydroarc_jax.controllers import make_controller
from hydroarc_jax.errors import InputError
from hydroarc_jax.experiments import get_experiment
from hydroarc_jax.plant import X
from hydroarc_jax.rollout import rollout_jit

GCC = shutil.which("gcc")
pytestmark = pytest.mark.skipif(GCC is None, reason="gcc not found on PATH: the generated C "
                                "controller cannot be compiled here")

WARN = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-Wfloat-conversion",
        "-Wdouble-promotion"]
TS = 1e-3
SP = SensorParams()  # noisy sensors, the default estimator
CONFIG = PlantConfig()  # the truth plant: 10 Hz valve, friction
# The paper's four experiments (spec section 4): (experiment, payload kg, noise seed).
CASES = (("slow-p2p", 0.0, 11), ("slow-p2p", 45.0, 12), ("fast-p2p", 0.0, 13),
         ("sine", 45.0, 14))
CONTROLLERS = ("arc1", "arc2", "pid")
REPLAY_TOL_V = 1e-9
CLOSED_LOOP_TOL_M = 1e-9  # 1e-6 mm
FLOAT_TOL_M = 0.05e-3  # the target for the float build, 0.05 mm
PARAMS = plant_files.load_params()


# -- building --------------------------------------------------------------------------

def _compile(src: Path, out: Path, real: str = "double", extra=()):
    cmd = [GCC, *WARN, "-O2", "-shared", "-fPIC", *extra, "-o", str(out),
           str(src / "hydroarc_controller.c"), "-lm"]
    if real != "double":
        cmd.insert(1, f"-DHYDROARC_REAL={real}")
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, f"{' '.join(cmd)}\n{r.stderr}"
    return out


class CLib:
    """ctypes view of one compiled controller."""

    def __init__(self, path: Path):
        self.lib = lib = ctypes.CDLL(str(path))
        lib.hydroarc_state_size.restype = ctypes.c_size_t
        lib.hydroarc_init.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double]
        lib.hydroarc_init.restype = None
        lib.hydroarc_step.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double]
        lib.hydroarc_step.restype = ctypes.c_double
        lib.hydroarc_provenance.restype = ctypes.c_char_p
        self.size = lib.hydroarc_state_size()

    def new_state(self):
        buf = ctypes.create_string_buffer(self.size)
        return buf, ctypes.addressof(buf)

    def replay(self, raw: np.ndarray, xld: np.ndarray, states=None, window: int = 0,
               scale=None):
        """Commands for the raw readings (T, 4) and desired positions (T,): init from the
        first sample, then a step at every sample (the rollout's order).

        With ``states`` (T, S), the JAX controller's complete state before each sample, the
        C state is compared with it and then re-synchronised to it every ``window`` samples
        (the struct is public: est[3], ref[3], the controller's fields, all hydroarc_real).
        Returns (commands, largest state difference seen before a re-synchronisation,
        relative to max(1, |value|), or to max(scale, |value|) with ``scale`` (S,))."""
        raw = np.ascontiguousarray(raw, dtype=np.float64)
        buf, s = self.new_state()
        # the reals at the start of the struct (its status fields follow)
        n_real = states.shape[1] if states is not None else 1
        view = np.ctypeslib.as_array((ctypes.c_double * n_real).from_buffer(buf))
        base = raw.ctypes.data
        step = self.lib.hydroarc_step
        self.lib.hydroarc_init(s, base, float(xld[0]))
        u = np.empty(len(xld))
        state_err = 0.0
        for k in range(len(xld)):
            if states is not None and window and k % window == 0:
                ref = states[k]
                floor = 1.0 if scale is None else scale
                state_err = max(state_err, float(np.max(
                    np.abs(view - ref) / np.maximum(floor, np.abs(ref)))))
                view[:] = ref
            u[k] = step(s, base + 32 * k, float(xld[k]))
        return u, state_err


@pytest.fixture(scope="module")
def build(tmp_path_factory):
    """Exports of the three controllers (double and float libraries) and of ablated laws."""
    root = tmp_path_factory.mktemp("c_controller")
    out = {}
    for name in CONTROLLERS:
        gains = gains_files.load_gains(None, name)[1]
        d = root / name
        paths = write_c_controller(d, name, gains, PARAMS, Ts=TS, sensor_params=SP,
                                   provenance={"gains_sha256": "0" * 64, "test": name})
        assert [p.name for p in paths] == list(FILES)
        out[name] = {"dir": d,
                     "double": CLib(_compile(d, root / f"lib_{name}.so")),
                     "float": CLib(_compile(d, root / f"lib_{name}_f.so", "float"))}
    for ab in ("alpha2dot_c", "adaptation_sign"):
        d = root / f"arc1_no_{ab}"
        d.mkdir()
        files = render_c_controller("arc1", gains_files.load_gains(None, "arc1")[1], PARAMS, Ts=TS,
                                    sensor_params=SP, _ablate=(ab,))
        (d / "hydroarc_controller.c").write_text(files["hydroarc_controller.c"])
        (d / "hydroarc_controller.h").write_text(files["hydroarc_controller.h"])
        out[f"arc1_no_{ab}"] = CLib(_compile(d, root / f"lib_arc1_no_{ab}.so"))
    return out


# -- the JAX closed loop, recorded -----------------------------------------------------

N_MAX = max(int(round(get_experiment(e).duration / TS)) for e, _, _ in CASES)


def _case_inputs(n: int = N_MAX):
    """Per case: payload, initial state, xLd padded to n samples (holding the last value,
    beyond the experiment's end: nothing there is compared), noise (n, 4)."""
    pays, s0s, xrefs, noises, lengths = [], [], [], [], []
    for exp_name, payload, seed in CASES:
        exp = get_experiment(exp_name)
        xr = exp.x_ref(TS)
        lengths.append(len(xr))
        xrefs.append(np.concatenate([xr, np.full(max(n - len(xr), 0), xr[-1])])[:n])
        s0s.append(np.asarray(plant.initial_state(PARAMS, x0=exp.x0)))
        noises.append(np.asarray(sensors.make_noise(jax.random.PRNGKey(seed), n)))
        pays.append(payload)
    return (np.array(pays), np.stack(s0s), np.stack(xrefs), np.stack(noises),
            np.array(lengths))


def _record(ctrl, truth, s0, x_ref, noise):
    """(raw, u, x, x1d, state) of the rollout's closed loop (same calls, same order; the
    controller state before each sample in the C struct's order): see
    :func:`hydroarc_jax.c_controller.replay.record_closed_loop`."""
    return record_closed_loop(ctrl, truth, s0, x_ref, noise, SP, CONFIG, TS)


@pytest.fixture(scope="module")
def recordings():
    """name -> dict(raw (C, T, 4), u (C, T), x (C, T), x1d (C, T), state (C, T, S)) over
    CASES; ``state`` is the complete controller state before each sample."""
    pays, s0s, xrefs, noises, lengths = _case_inputs()
    rec = {}
    for name in CONTROLLERS:
        gains = gains_files.load_gains(None, name)[1]
        ctrl = make_controller(name, gains.as_arrays(), PARAMS, Ts=TS)
        run = jax.jit(jax.vmap(lambda p, s0, xr, nz: _record(
            ctrl, PARAMS._replace(payload_kg=p), s0, xr, nz)))
        raw, u, x, x1d, cstate = (np.asarray(a) for a in run(pays, s0s, xrefs, noises))
        rec[name] = {"raw": raw, "u": u, "x": x, "x1d": x1d, "state": cstate, "ctrl": ctrl}
    rec["inputs"] = (pays, s0s, xrefs, noises, lengths)
    return rec


def test_recording_loop_is_the_projects_rollout(recordings):
    """The recorded loop is hydroarc_jax.rollout's closed loop (checked on a shortened run:
    commands and positions agree to rounding)."""
    pays, s0s, xrefs, noises, _ = recordings["inputs"]
    n = 1500
    for name in ("arc1",):
        ctrl = recordings[name]["ctrl"]
        series, m = rollout_jit(ctrl, PARAMS._replace(payload_kg=float(pays[1])),
                                jnp.asarray(s0s[1]), jnp.asarray(xrefs[1, :n]),
                                jnp.asarray(noises[1, :n]), SP, CONFIG, record=True)
        series = np.asarray(series)
        assert not bool(m.diverged)
        np.testing.assert_allclose(series[:, 6], recordings[name]["u"][1, :n], rtol=0,
                                   atol=1e-10)
        np.testing.assert_allclose(series[:, 1], recordings[name]["x"][1, :n], rtol=0,
                                   atol=1e-12)


# -- replay ------------------------------------------------------------------------------

REPORT = {}


#: Samples between re-synchronisations of the C state with the JAX state in the replay.
#: Replayed open loop (the plant frozen into a recording), the adaptation's error dynamics
#: are unstable: d(tau2)/d(theta2) = phi3[1]/theta1 > 0, so a difference in theta grows like
#: exp(Gamma2 (kp/theta1^2 + k2s/(m0b theta1)) t), about exp(15 t). A rounding difference of
#: 1e-16 (XLA multiplies by reciprocals of constants, contracts FMAs, approximates rsqrt; C
#: does none of that) then reaches volts within seconds, in JAX against JAX as much as in C
#: against JAX (benchmarks/c_controller.py measures both). Every 250 samples the C state is
#: first compared with the JAX state, then set to it: 0.25 s of free running grows a
#: rounding difference ~40-fold, far below 1e-9 V, and the comparison proves that the C
#: carries its state forward as JAX does. The closed-loop tests run free, without any reset.
WINDOW = 250


@pytest.mark.parametrize("name", CONTROLLERS)
def test_replay_commands_equal_jax_within_1e_9_volt(build, recordings, name):
    rec = recordings[name]
    _, _, xrefs, _, lengths = recordings["inputs"]
    worst, worst_state = 0.0, 0.0
    for c, (exp_name, payload, _) in enumerate(CASES):
        n = lengths[c]
        u_c, state_err = build[name]["double"].replay(rec["raw"][c, :n], xrefs[c, :n],
                                                      rec["state"][c, :n], WINDOW)
        u_j = rec["u"][c, :n]
        d = float(np.max(np.abs(u_c - u_j)))
        assert np.all(np.isfinite(u_c))
        assert d <= REPLAY_TOL_V, f"{name} {exp_name} {payload} kg: max |du| = {d:.3e} V"
        assert state_err <= 1e-9, f"{name} {exp_name}: C state drifted by {state_err:.3e}"
        assert np.max(np.abs(u_j)) > 1.0  # the runs exercise the law, not an idle valve
        worst, worst_state = max(worst, d), max(worst_state, state_err)
    REPORT[f"replay_max_du_{name}"] = worst
    print(f"\n{name}: replay max |u_C - u_JAX| = {worst:.3e} V over {int(lengths.sum())} "
          f"samples; state before re-sync within {worst_state:.1e} (relative)")


@pytest.mark.parametrize("ablated", ["alpha2dot_c", "adaptation_sign"])
def test_replay_fails_when_a_term_of_the_law_is_removed(build, recordings, ablated):
    """A law with a term removed is told apart from the real one by the same replay."""
    rec = recordings["arc1"]
    _, _, xrefs, _, lengths = recordings["inputs"]
    c = 2  # fast-p2p
    n = lengths[c]
    u_c, state_err = build[f"arc1_no_{ablated}"].replay(rec["raw"][c, :n], xrefs[c, :n],
                                                        rec["state"][c, :n], WINDOW)
    d = float(np.max(np.abs(u_c - rec["u"][c, :n])))
    print(f"\nwithout {ablated}: replay max |du| = {d:.3e} V, state {state_err:.1e}")
    assert d > 1e3 * REPLAY_TOL_V, f"removing {ablated} changed the commands by only {d:.3e} V"


# -- closed loop -----------------------------------------------------------------------

@pytest.fixture(scope="module")
def closed_loop(build, recordings):
    """Every controller x case x precision in lockstep: the C controller computes the
    command, the project's plant (jitted plant.step, vmapped over the lanes) integrates."""
    pays, s0s, xrefs, noises, lengths = recordings["inputs"]
    lanes = [(name, c, prec) for prec in ("double", "float") for name in CONTROLLERS
             for c in range(len(CASES))]
    L = len(lanes)
    lane_case = np.array([c for _, c, _ in lanes])
    pay = jnp.asarray(pays[lane_case])
    nz_all = noises[lane_case]  # (L, T, 4)

    nz_dev = jnp.asarray(np.swapaxes(nz_all, 0, 1))  # (T, L, 4), stays on the device

    @jax.jit
    def advance(sr, u, k):
        """[plant state | raw readings] of every lane -> the same one sample later."""
        def one(s, u, p, nz):
            s_new = plant.step(s, u, TS, PARAMS._replace(payload_kg=p), CONFIG)
            return jnp.concatenate([s_new, jnp.stack(sensors._raw(s_new, nz, SP))])
        return jax.vmap(one)(sr[:, :6], u, pay, nz_dev[k])

    s0 = jnp.asarray(s0s[lane_case])
    sr = jnp.concatenate([s0, jax.vmap(lambda s, nz: jnp.stack(sensors._raw(s, nz, SP)))(
        s0, jnp.asarray(nz_all[:, 0]))], axis=1)
    host = np.ascontiguousarray(np.asarray(sr))
    states, steps = [], []
    for (name, c, prec), r in zip(lanes, host):
        lib = build[name][prec]
        buf, addr = lib.new_state()
        lib.lib.hydroarc_init(addr, r.ctypes.data + 48, float(xrefs[c, 0]))
        states.append((buf, addr))
        steps.append((lib.lib.hydroarc_step, addr))
    T = N_MAX
    x = np.empty((L, T))
    u = np.empty(L)
    xl = xrefs[lane_case]  # (L, T)
    t0 = time.perf_counter()
    for k in range(T):
        x[:, k] = host[:, X]
        base = host.ctypes.data + 48  # the raw readings follow the 6 plant states
        for i, (step, addr) in enumerate(steps):
            u[i] = step(addr, base + 80 * i, xl[i, k])
        host = np.ascontiguousarray(np.asarray(advance(host, u, min(k + 1, T - 1))))
    wall = time.perf_counter() - t0
    return {"lanes": lanes, "x": x, "wall": wall}


def test_closed_loop_double_reproduces_jax_to_1e_6_mm(closed_loop, recordings):
    """Full-length experiments, all three controllers: the C-driven trajectories equal the
    JAX closed loop's to 1e-6 mm, and so do their tracking-error metrics."""
    _, _, _, _, lengths = recordings["inputs"]
    worst = {}
    for i, (name, c, prec) in enumerate(closed_loop["lanes"]):
        if prec != "double":
            continue
        n = lengths[c]
        xc, xj = closed_loop["x"][i, :n], recordings[name]["x"][c, :n]
        d = float(np.max(np.abs(xc - xj)))
        assert d <= CLOSED_LOOP_TOL_M, f"{name} {CASES[c]}: max |x_C - x_JAX| = {d * 1e3:.3e} mm"
        worst[name] = max(worst.get(name, 0.0), d)
    for name, d in worst.items():
        REPORT[f"closed_loop_max_dx_mm_{name}"] = d * 1e3
    print("\nclosed loop, double: max |x_C - x_JAX| (mm): "
          + ", ".join(f"{k} {v * 1e3:.2e}" for k, v in worst.items())
          + f"  [{closed_loop['wall']:.1f} s for the lockstep loop]")


def test_closed_loop_float_build_within_0_05_mm(closed_loop, recordings):
    """Single precision: the max tracking error (x - x1d) differs from the float64 JAX
    closed loop's by at most 0.05 mm on every experiment; the trajectories stay close."""
    _, _, _, _, lengths = recordings["inputs"]
    lines = []
    for i, (name, c, prec) in enumerate(closed_loop["lanes"]):
        if prec != "float":
            continue
        n = lengths[c]
        x1d = recordings[name]["x1d"][c, :n]
        xc, xj = closed_loop["x"][i, :n], recordings[name]["x"][c, :n]
        e_c, e_j = np.max(np.abs(xc - x1d)), np.max(np.abs(xj - x1d))
        dmax = float(abs(e_c - e_j))
        dtraj = float(np.max(np.abs(xc - xj)))
        lines.append(f"{name} {CASES[c][0]} {CASES[c][1]:g} kg: max error {e_j * 1e3:.4f} mm "
                     f"(JAX) vs {e_c * 1e3:.4f} mm (C float), difference {dmax * 1e3:.2e} mm, "
                     f"max |x_C - x_JAX| {dtraj * 1e3:.2e} mm")
        assert dmax <= FLOAT_TOL_M, lines[-1]
        assert dtraj <= 1e-3, lines[-1]  # a sanity bound: the sensor noise is 0.3 mm
    print("\nclosed loop, float build:\n  " + "\n  ".join(lines))


# -- the generated files ---------------------------------------------------------------

_HEX = re.compile(r"0x[0-9a-fA-F]+(\.[0-9a-fA-F]*)?[pP][+-]?\d+[fF]?")


def _code_only(text: str) -> str:
    text = re.sub(r"/\*.*?\*/", " ", text, flags=re.S)
    return re.sub(r'"(\\.|[^"\\])*"', '""', text)


@pytest.mark.parametrize("name", CONTROLLERS)
def test_generated_sources_are_plain_c99_with_exact_constants(build, name):
    d = build[name]["dir"]
    h = (d / "hydroarc_controller.h").read_text()
    c = (d / "hydroarc_controller.c").read_text()
    for text in (h, c):
        assert MARKER in text.splitlines()[0]
        code = _HEX.sub("HEX", _code_only(text))
        assert not re.search(r"\d\.|\.\d|\b\d+[eE][-+]?\d", code), \
            "a decimal floating literal: every constant must be an exact hex literal"
    includes = set(re.findall(r"#include\s*([<\"][^>\"]+[>\"])", h + c))
    assert includes <= {"<math.h>", "<stddef.h>", "<stdint.h>", '"hydroarc_controller.h"'}
    assert re.search(r"size_t hydroarc_state_size\(void\);", h)
    assert "void hydroarc_init(hydroarc_state *s, const double y0[4], double xLd0);" in h
    assert "double hydroarc_step(hydroarc_state *s, const double y[4], double xLd);" in h
    assert "HYDROARC_SENSOR_BD_ALPHA_F" in h and "HYDROARC_SENSOR_V_CHANNEL_LIMIT" in h
    assert "uint16_t hydroarc_status(const hydroarc_state *s);" in h
    assert ("HYDROARC_KP_F" in h) and ("HYDROARC_GAMMA_1_F" in h) == (name != "pid")
    # the gains are the gains: the header's KP is the file's value to the last bit
    kp = gains_files.load_gains(None, name)[1]
    kp = float(kp.Kp if name == "pid" else kp.kp)
    assert re.search(rf"#define HYDROARC_KP\s+{re.escape(kp.hex())}\n", h)
    assert "generated code from one definition" in c
    # no heap, no mutable globals: the object file defines no data or bss symbols
    obj = d / "ctrl.o"
    for real in ("double", "float"):
        r = subprocess.run([GCC, *WARN, f"-DHYDROARC_REAL={real}", "-O2", "-c", "-o",
                            str(obj), str(d / "hydroarc_controller.c")],
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        nm = shutil.which("nm")
        if nm:
            syms = subprocess.run([nm, "--defined-only", str(obj)], capture_output=True,
                                  text=True).stdout.split("\n")
            data = [s for s in syms if re.match(r"^\S*\s+[BbDdCGgSs]\s", s)]
            assert not data, f"mutable globals: {data}"
            undefined = subprocess.run([nm, "-u", str(obj)], capture_output=True,
                                       text=True).stdout
            assert "malloc" not in undefined and "free" not in undefined
    assert "malloc" not in _code_only(c)


def test_state_size_and_provenance(build):
    for name, n_ctrl in (("arc1", 7), ("arc2", 7), ("pid", 1)):
        # the reals, then the status word and three flags (padded to 8 bytes)
        assert build[name]["double"].size == 8 * (6 + n_ctrl) + 8
        assert build[name]["float"].size == 4 * (6 + n_ctrl) + 8
        prov = build[name]["double"].lib.hydroarc_provenance().decode()
        assert f"hydroarc_jax_version: {__version__}" in prov
        assert "gains_sha256: " + "0" * 64 in prov and f"controller: {name}" in prov
        assert "0" * 64 in (build[name]["dir"] / "hydroarc_controller.c").read_text()


def test_example_main_replays_a_log_through_the_makefile(build, recordings, tmp_path):
    make = shutil.which("make")
    if make is None:
        pytest.skip("make not found")
    d = build["arc1"]["dir"]
    r = subprocess.run([make, "-s", "replay", "replay_float", "CC=" + GCC], cwd=d,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rec = recordings["arc1"]
    _, _, xrefs, _, lengths = recordings["inputs"]
    c, n = 2, lengths[2]  # fast-p2p, full length
    # the replay format of hydroarc verify: t, x_des, raw x, v, p1, p2, u
    rows = np.column_stack([np.arange(n) * TS, xrefs[c, :n], rec["raw"][c, :n],
                            rec["u"][c, :n]])

    def write_log(path, rows):
        path.write_text("# a comment\nt,x_des,x,v,p1,p2,u\n" + "\n".join(
            ",".join(float(v).hex() for v in row) for row in rows) + "\n")
        return path

    # the whole run without tolerance: main.c gives what the library gives through ctypes
    full = write_log(tmp_path / "full.log", rows[:, :6])
    r = subprocess.run([str(d / "replay"), str(full)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    out = [ln.split() for ln in r.stdout.splitlines()]
    u = np.array([float(a) for a, _ in out])
    assert {st for _, st in out} == {"0x0000"}  # no fault: a status word of 0
    np.testing.assert_array_equal(u, build["arc1"]["double"].replay(rows[:, 2:6], rows[:, 1])[0])
    # the first WINDOW samples (free running from hydroarc_init) against JAX, with a tolerance
    head = write_log(tmp_path / "head.log", rows[:WINDOW])
    r = subprocess.run([str(d / "replay"), str(head), "1e-9"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([str(d / "replay_float"), str(head), "1e-9"], capture_output=True,
                       text=True)
    assert r.returncode == 1  # the float build is not equal to 1e-9 V, and the check notices


def test_write_refuses_a_foreign_folder_and_rewrites_its_own(tmp_path):
    g = gains_files.load_gains(None, "pid")[1]
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="not a previous export"):
        write_c_controller(foreign, "pid", g, PARAMS)
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]
    afile = tmp_path / "a_file"
    afile.write_text("x")
    with pytest.raises(InputError):
        write_c_controller(afile, "pid", g, PARAMS)
    ours = tmp_path / "ours"
    write_c_controller(ours, "pid", g, PARAMS)
    (ours / "replay").write_text("a build output")
    paths = write_c_controller(ours, "pid", g, PARAMS._replace(u_max=9.0))
    assert "0x1.2000000000000p+3" in (ours / "hydroarc_controller.h").read_text()
    assert sorted(p.name for p in ours.iterdir()) == sorted(list(FILES) + ["replay"])
    assert not list(ours.glob(".*tmp"))
    assert [p.name for p in paths] == list(FILES)
    with pytest.raises(InputError):
        render_c_controller("arc1", g, PARAMS)  # PID gains for an ARC
    with pytest.raises(InputError):
        render_c_controller("lqr", g, PARAMS)
