"""The Structured Text export (IEC 61131-3 FUNCTION_BLOCK) and the fault handling of both
exports.

The ST is parsed by blark, a third-party IEC 61131-3 parser, and its parse tree is
translated into Python (tests/st_eval.py): that function block, fed the raw readings of a
recorded JAX closed loop (noisy sensors, the 10 Hz valve, friction), gives the JAX commands
within 1e-9 V (state compared and re-synchronised every 250 samples, as the C replay), and
the C export's commands bit for bit (the same statements in the same order). ARC1 and
ARC1-V. Then every fault case (NaN, infinite, out-of-range readings; a law that computes a
non-finite command) in C and in ST: the command is 0 V, the status word names the cause,
the state is unchanged, and the controller goes on after the fault.
"""

from __future__ import annotations

import ctypes
import math
import re
import shutil

import jax
import numpy as np
import pytest

from hydroarc_jax import gains_files, plant, sensors
from hydroarc_jax.c_controller import write_c_controller
from hydroarc_jax.c_controller.generate import (STATUS_BITS, measurement_limits,
                                                render_c_controller, render_st_controller)
from hydroarc_jax.c_controller.jaxpr_to_c import UnsupportedPrimitive, st_literal
from hydroarc_jax.c_controller.replay import record_closed_loop
from hydroarc_jax.controllers import make_controller
from hydroarc_jax.experiments import get_experiment
from test_c_controller import CONFIG, PARAMS, REPLAY_TOL_V, SP, TS, WINDOW, CLib, _compile

blark = pytest.importorskip("blark", reason="blark (the IEC 61131-3 parser) is not installed")
import st_eval  # noqa: E402  (needs blark)

GCC = shutil.which("gcc")
NAMES = ("arc1", "arc1v")
N = 3000  # fast-p2p at 0 kg, its first 3 s
BIT = {name: 1 << bit for name, bit, _ in STATUS_BITS}


@pytest.fixture(scope="module")
def st(tmp_path_factory):
    """name -> dict(text, fb factory, JAX recording, C library)."""
    exp = get_experiment("fast-p2p")
    xr = np.asarray(exp.x_ref(TS)[:N])
    s0 = plant.initial_state(PARAMS, x0=exp.x0)
    nz = sensors.make_noise(jax.random.PRNGKey(13), N)
    root = tmp_path_factory.mktemp("st")
    out = {}
    for name in NAMES:
        gains = gains_files.load_gains(None, name)[1]
        text = render_st_controller(name, gains, PARAMS, Ts=TS, sensor_params=SP,
                                    provenance={"test": name})["hydroarc_controller.st"]
        fb = st_eval.load_function_block(text)  # blark parses it here
        ctrl = make_controller(name, gains.as_arrays(), PARAMS, Ts=TS)
        raw, u, x, x1d, state = (np.asarray(a) for a in jax.jit(
            lambda: record_closed_loop(ctrl, PARAMS, s0, xr, nz, SP, CONFIG, TS))())
        lib = None
        if GCC:
            write_c_controller(root / name, name, gains, PARAMS, Ts=TS, sensor_params=SP)
            lib = CLib(_compile(root / name, root / f"lib_{name}.so"))
        out[name] = {"text": text, "fb": fb, "raw": raw, "u": u, "state": state, "xr": xr,
                     "lib": lib, "layout": _layout(ctrl)}
    return out


def _layout(ctrl):
    from hydroarc_jax.c_controller.generate import _state_layout

    return [("est", (3,)), ("rfilt", (3,))] + _state_layout(ctrl)[0]


def _fresh(fb_proto: st_eval.FunctionBlock) -> st_eval.FunctionBlock:
    """A new instance of the same parsed function block (the translation is reused)."""
    import copy

    fb = copy.copy(fb_proto)
    fb.state = {k: (list(v) if isinstance(v, list) else v) for k, v in fb_proto.vars.items()}
    return fb


def _get_state(fb, layout) -> np.ndarray:
    vals = []
    for f, sh in layout:
        v = fb.state[f]
        vals += list(v) if sh != () else [v]
    return np.array(vals, dtype=float)


def _set_state(fb, layout, vec):
    k = 0
    for f, sh in layout:
        if sh == ():
            fb.state[f] = float(vec[k])
            k += 1
        else:
            fb.state[f][:] = [float(v) for v in vec[k:k + sh[0]]]
            k += sh[0]


def _run_fb(fb, raw, xr, states=None, layout=None, window=0):
    u = np.empty(len(xr))
    err = 0.0
    for k in range(len(xr)):
        if states is not None and window and k % window == 0 and k > 0:
            ref = states[k]
            got = _get_state(fb, layout)
            scale = np.maximum(1.0, np.max(np.abs(states), axis=0))
            err = max(err, float(np.max(np.abs(got - ref) / scale)))
            _set_state(fb, layout, ref)
        out = fb.call(x=float(raw[k, 0]), v=float(raw[k, 1]), p1=float(raw[k, 2]),
                      p2=float(raw[k, 3]), x_des=float(xr[k]), reset=False)
        assert out["status"] == 0
        u[k] = out["u"]
    return u, err


# -- the text ------------------------------------------------------------------------------

def test_literals_read_back_exactly():
    for v in (1e-05, 0.1, -2.5e-3, 1 / 3, 6.9e6, 2.0 ** -1074, -1.7976931348623157e308, 0.0):
        lit = st_literal(v)
        assert re.fullmatch(r"LREAL#-?\d+\.\d+(E[+-]\d+)?", lit), lit
        assert float(lit.split("#")[1]) == v
    with pytest.raises(UnsupportedPrimitive):
        st_literal(math.nan)


@pytest.mark.parametrize("name", NAMES)
def test_function_block_interface_is_lreal_and_parsed_by_blark(st, name):
    text, fb = st[name]["text"], st[name]["fb"]
    assert f"FUNCTION_BLOCK FB_Hydroarc_{name.upper()}" in text
    assert fb.inputs == ["x", "v", "p1", "p2", "x_des", "reset"]
    assert fb.outputs == ["u", "status"]
    assert not re.search(r"\bREAL\b|\bINT\b|\bDINT\b", re.sub(r"\(\*.*?\*\)", "", text, flags=re.S))
    assert fb.n_lines > 500 and fb.n_shapes < fb.n_lines / 5  # the law, parsed by shape
    # the same constants as the C header, under the same schema names
    h = render_c_controller(name, gains_files.load_gains(None, name)[1], PARAMS, Ts=TS,
                            sensor_params=SP)["hydroarc_controller.h"]
    macros = dict(re.findall(r"#define HYDROARC_(\w+?)\s+(\S+)\n", h))
    for cname, v in fb.consts.items():
        if cname.startswith(("STATUS_", "LREAL_MAX")):
            continue
        lit = macros[cname]
        want = -float.fromhex(lit[2:-1]) if lit.startswith("(-") else float.fromhex(lit)
        assert v == want or (math.isinf(want) and v == math.copysign(1.7976931348623157e308,
                                                                      want)), cname
    assert {n for n in macros if n.startswith(("LIMIT_", "REF_AD", "SENSOR_"))
            and not n.endswith("_F")} <= set(fb.consts)


def test_blark_rejects_a_broken_function_block(st):
    text = st["arc1"]["text"]
    line = next(ln for ln in text.split("\n") if re.match(r"\s+t\d+ := .* \* ", ln))
    broken = text.replace(line, line.replace(" * ", " * * ", 1), 1)
    with pytest.raises(Exception):
        st_eval.load_function_block(broken)


# -- the numbers ---------------------------------------------------------------------------

@pytest.mark.parametrize("name", NAMES)
def test_st_equals_jax_within_1e_9_volt_and_c_bit_for_bit(st, name):
    rec = st[name]
    fb = _fresh(rec["fb"])
    u_st, err = _run_fb(fb, rec["raw"], rec["xr"], rec["state"], rec["layout"], WINDOW)
    d = float(np.max(np.abs(u_st - rec["u"])))
    print(f"\n{name}: ST max |u - u_JAX| = {d:.3e} V over {N} samples; state before "
          f"re-sync within {err:.1e}")
    assert np.max(np.abs(rec["u"])) > 1.0
    assert d <= REPLAY_TOL_V and err <= 1e-9
    if rec["lib"] is not None:  # free running, from the same start: the same statements
        fb = _fresh(rec["fb"])
        u_free, _ = _run_fb(fb, rec["raw"], rec["xr"])
        u_c, _ = rec["lib"].replay(rec["raw"], rec["xr"])
        np.testing.assert_array_equal(u_free, u_c)


@pytest.mark.parametrize("name", ["arc1", pytest.param("arc1v", marks=pytest.mark.slow)])
def test_st_with_a_changed_gain_fails_the_comparison(st, name):
    """The comparison can fail: an ST export whose kp is 1e-3 larger misses by far."""
    gains = gains_files.load_gains(None, name)[1]
    gains = gains._replace(kp=gains.kp * 1.001)
    text = render_st_controller(name, gains, PARAMS, Ts=TS, sensor_params=SP)[
        "hydroarc_controller.st"]
    fb = st_eval.load_function_block(text)
    rec = st[name]
    u_st, _ = _run_fb(fb, rec["raw"][:WINDOW], rec["xr"][:WINDOW])
    assert float(np.max(np.abs(u_st - rec["u"][:WINDOW]))) > 1e3 * REPLAY_TOL_V


# -- faults, in C and in ST ----------------------------------------------------------------

LIM = measurement_limits(PARAMS, SP)
#: (case, reading index (0..3 = x, v, p1, p2; 4 = desired position), value, status bit)
FAULTS = (
    ("x NaN", 0, math.nan, "X_NONFINITE"),
    ("x +inf", 0, math.inf, "X_NONFINITE"),
    ("x below the stroke", 0, LIM["x_min"] - 1e-3, "X_RANGE"),
    ("x above the stroke", 0, LIM["x_max"] + 1e-3, "X_RANGE"),
    ("v NaN", 1, math.nan, "V_NONFINITE"),
    ("v -inf", 1, -math.inf, "V_NONFINITE"),
    ("v too fast", 1, LIM["v_max"] * 1.01, "V_RANGE"),
    ("p1 NaN", 2, math.nan, "P1_NONFINITE"),
    ("p1 below vacuum", 2, LIM["p_min"] - 1.0, "P1_RANGE"),
    ("p2 inf", 3, math.inf, "P2_NONFINITE"),
    ("p2 above 1.5 Ps", 3, LIM["p_max"] + 1.0, "P2_RANGE"),
    ("desired NaN", 4, math.nan, "XDES_NONFINITE"),
    ("desired outside", 4, LIM["x_max"] + 1e-2, "XDES_RANGE"),
)
K_FAULT = 400  # the fault sample (the loop is moving: fast-p2p)


class _C:
    """The C export through ctypes, with the status word."""

    def __init__(self, lib: CLib, n_real: int):
        self.lib, self.n = lib, n_real
        lib.lib.hydroarc_status.restype = ctypes.c_uint16
        lib.lib.hydroarc_status.argtypes = [ctypes.c_void_p]
        self.buf, self.addr = lib.new_state()
        self.view = np.ctypeslib.as_array((ctypes.c_double * n_real).from_buffer(self.buf))

    def init(self, y, xd):
        self.lib.lib.hydroarc_init(self.addr, np.ascontiguousarray(y, float).ctypes.data, xd)

    def step(self, y, xd):
        y = np.ascontiguousarray(y, float)
        u = self.lib.lib.hydroarc_step(self.addr, y.ctypes.data, float(xd))
        return u, int(self.lib.lib.hydroarc_status(self.addr))

    def state(self):
        return self.view.copy()


class _ST:
    def __init__(self, fb, layout):
        self.fb, self.layout = fb, layout

    def init(self, y, xd):
        pass  # the first call starts it

    def step(self, y, xd):
        out = self.fb.call(x=float(y[0]), v=float(y[1]), p1=float(y[2]), p2=float(y[3]),
                           x_des=float(xd), reset=False)
        return out["u"], int(out["status"])

    def state(self):
        return _get_state(self.fb, self.layout)


def _target(st, kind, name="arc1"):
    rec = st[name]
    if kind == "C":
        if rec["lib"] is None:
            pytest.skip("gcc not found")
        return _C(rec["lib"], rec["state"].shape[1])
    return _ST(_fresh(rec["fb"]), rec["layout"])


def _drive(t, rec, k_end):
    raw, xr = rec["raw"], rec["xr"]
    t.init(raw[0], xr[0])
    for k in range(k_end):
        u, status = t.step(raw[k], xr[k])
        assert status == 0


@pytest.mark.parametrize("kind", ["C", "ST"])
@pytest.mark.parametrize("case,index,value,bit", FAULTS, ids=[f[0] for f in FAULTS])
def test_bad_reading_gives_0_volt_a_status_and_freezes_the_state(st, kind, case, index,
                                                                 value, bit):
    rec = st["arc1"]
    t = _target(st, kind)
    _drive(t, rec, K_FAULT)
    before = t.state()
    u, status = t.step(*_bad(rec, K_FAULT, index, value))
    assert u == 0.0
    assert status == BIT[bit] | BIT["FAULT_SEEN"], f"{case}: status {status:#06x}"
    np.testing.assert_array_equal(t.state(), before)  # the adaptation (theta) included
    # the next valid samples: the controller goes on, the fault stays reported as seen
    for k in range(K_FAULT + 1, K_FAULT + 30):
        u, status = t.step(rec["raw"][k], rec["xr"][k])
        assert math.isfinite(u) and status == BIT["FAULT_SEEN"]
    assert abs(u - rec["u"][K_FAULT + 29]) < 0.5  # back on the JAX loop's command


def _bad(rec, k, index, value):
    y, xd = rec["raw"][k].copy(), float(rec["xr"][k])
    if index == 4:
        xd = value
    else:
        y[index] = value
    return y, xd


@pytest.mark.parametrize("kind", ["C", "ST"])
def test_non_finite_law_output_gives_0_volt_and_holds_the_state(st, kind):
    """Valid readings but a corrupted state (theta1 NaN): the law's command is NaN, so the
    sample commands 0 V, reports LAW_NONFINITE and stores nothing."""
    rec = st["arc1"]
    t = _target(st, kind)
    _drive(t, rec, 50)
    if kind == "C":
        t.view[6] = math.nan  # theta[0] follows est[3], ref[3]
    else:
        t.fb.state["theta"][0] = math.nan
    before = t.state()
    u, status = t.step(rec["raw"][50], rec["xr"][50])
    assert u == 0.0 and status == BIT["LAW_NONFINITE"] | BIT["FAULT_SEEN"]
    np.testing.assert_array_equal(np.isnan(t.state()), np.isnan(before))
    np.testing.assert_array_equal(np.nan_to_num(t.state()), np.nan_to_num(before))


@pytest.mark.parametrize("kind", ["C", "ST"])
def test_a_bad_first_sample_starts_the_controller_at_the_first_valid_one(st, kind):
    rec = st["arc1"]
    t = _target(st, kind)
    y0 = rec["raw"][0].copy()
    y0[2] = math.nan
    t.init(y0, rec["xr"][0])
    u, status = t.step(y0, rec["xr"][0])
    assert u == 0.0 and status == BIT["P1_NONFINITE"] | BIT["FAULT_SEEN"]
    u, status = t.step(rec["raw"][0], rec["xr"][0])
    assert status == BIT["FAULT_SEEN"]
    assert u == pytest.approx(rec["u"][0], abs=1e-9)  # started from this sample, as JAX


# -- one constants schema ------------------------------------------------------------------

def _macro_values(text):
    out = {}
    for name, lit in re.findall(r"^#define (HYDROARC_\w+?)\s+(\S+)$", text, re.M):
        s = lit.strip("()")
        neg, s = s.startswith("-"), s.lstrip("-")
        try:
            v = float.fromhex(s) if s.startswith("0x") else float(s)
        except ValueError:
            continue
        out[name] = -v if neg else v
    return out


@pytest.mark.parametrize("name", ["arc1", pytest.param("arc1v", marks=pytest.mark.slow), "pid"])
def test_the_c_header_export_and_the_controller_share_one_schema(name):
    """The same name is the same quantity in the c-header export and the generated
    controller's header: every shared macro has the same value, except the ZOH filter
    matrices, which the controller takes from the jitted JAX function the rollout runs and
    the JAX-free export from its numpy twin (within 1 ulp)."""
    from hydroarc_jax import export as ex

    gains = gains_files.load_gains(None, name)[1]
    a = _macro_values(ex.render(ex.export_entries(name, gains, PARAMS, validated=True,
                                                  Ts=TS), "c-header"))
    b = _macro_values(render_c_controller(name, gains, PARAMS, Ts=TS, sensor_params=SP)[
        "hydroarc_controller.h"])
    shared = set(a) & set(b)
    assert len(shared) >= (30 if name == "pid" else 80)
    assert {"HYDROARC_KP", "HYDROARC_TS", "HYDROARC_PLANT_U_MAX", "HYDROARC_REF_AD_0_0"} <= shared
    if name != "pid":
        assert {"HYDROARC_PLANT_KQ1", "HYDROARC_GAMMA_1", "HYDROARC_SCALED_A1B"} <= shared
    for k in shared:
        if k.startswith(("HYDROARC_REF_AD_", "HYDROARC_REF_BD_")):
            assert abs(a[k] - b[k]) <= abs(math.ulp(b[k])), k
        else:
            assert a[k] == b[k], k
    assert not any("MODEL_" in k or "FILTER_" in k for k in b)  # the old second scheme


def test_an_operation_without_a_standard_st_function_is_refused():
    """tanh has a C translation and no IEC 61131-3 standard function: the ST back end
    refuses it (a law is never approximated), the C back end translates it."""
    import jax.numpy as jnp

    from hydroarc_jax.c_controller.jaxpr_to_c import C, ST, translate

    cj = jax.make_jaxpr(lambda x: jnp.tanh(x) * 2.0)(0.5)
    assert "HR_TANH(x)" in "\n".join(translate(cj, ["x"], C).lines())
    with pytest.raises(UnsupportedPrimitive, match="tanh.*Structured Text"):
        translate(cj, ["x"], ST)
    body = translate(jax.make_jaxpr(lambda x: jnp.maximum(x, 0.0) / 3.0)(0.5), ["x"], ST)
    code = [re.sub(r"\s*\(\*.*\*\)$", "", ln) for ln in body.lines()]
    assert code == ["    t0 := SEL((x <> x) OR (x > LREAL#0.0), LREAL#0.0, x);",
                    "    t1 := t0 / LREAL#3.0;"]  # max with XLA's NaN semantics
