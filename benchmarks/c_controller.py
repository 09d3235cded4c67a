"""Benchmark of the generated C controller (hydroarc_jax.c_controller), beside its JAX peer.

    PYTHONPATH=. .venv/bin/python benchmarks/c_controller.py            # ~1 min, 2 cores
    PYTHONPATH=. .venv/bin/python benchmarks/c_controller.py --quick    # shorter timing loops
    ... --controllers arc1,arc1v                                         # a subset

What it measures, for ARC1, ARC2, PID+FF and ARC1-V (arc1v) with the bundled gains and
plant (``--controllers``, any of hydroarc_jax.c_controller.CONTROLLERS):

- **ns per hydroarc_step**: a C main (compiled ``-O2``, no ``-march``) replays a recorded
  closed-loop measurement sequence (fast-p2p, 4 s, noisy sensors) through
  ``hydroarc_step`` in a timing loop (``clock_gettime``), best of several repeats; double
  and ``-DHYDROARC_REAL=float`` builds;
- **state size**: ``hydroarc_state_size()`` in bytes (double and float);
- **the JAX peer**: the same work (estimator + reference filter + control law, per sample)
  in JAX: (a) amortised inside one jitted ``lax.scan`` over the same 4000 samples, (b) one
  jitted call per sample from Python, the way a Python real-time loop would run it; printed
  as ratios JAX / C;
- **replay conditioning**: the open-loop replay of a recorded JAX closed loop through (i)
  the C controller and (ii) the *same* JAX controller compiled differently (its gains and
  model as jit arguments instead of closed-over constants), both run free from the first
  sample: the largest command difference to the recording. It shows that an open-loop replay
  of the adaptive law amplifies rounding differences whoever computes it (the reason the
  test re-synchronises the state every 250 samples).

Prints a table and one JSON line (``--json``) with every number.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hydroarc_jax import PlantConfig, SensorParams, plant, sensors  # noqa: E402
from hydroarc_jax import gains_files, plant_files  # noqa: E402
from hydroarc_jax.c_controller import write_c_controller  # noqa: E402
from hydroarc_jax.c_controller.replay import record_closed_loop  # noqa: E402
from hydroarc_jax.controllers import make_controller  # noqa: E402
from hydroarc_jax.experiments import get_experiment  # noqa: E402
from hydroarc_jax.reference import filter_sequence  # noqa: E402

TS = 1e-3
SP = SensorParams()
CONFIG = PlantConfig()
PARAMS = plant_files.load_params()

BENCH_MAIN = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "hydroarc_controller.h"

static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

int main(int argc, char **argv)
{
    /* argv: LOG (binary doubles: n rows of xLd x v p1 p2), n, passes, repeats */
    long n = atol(argv[2]), passes = atol(argv[3]), repeats = atol(argv[4]), k, p, r;
    double *d = malloc(sizeof(double) * 5 * (size_t)n), best = 1e30, sink = 0.0;
    FILE *f = fopen(argv[1], "rb");
    hydroarc_state s;
    if (d == NULL || f == NULL || fread(d, sizeof(double), 5 * (size_t)n, f) != 5 * (size_t)n)
        return 2;
    fclose(f);
    for (r = 0; r < repeats; ++r) {
        double t0 = now(), dt;
        for (p = 0; p < passes; ++p) {
            hydroarc_init(&s, d + 1, d[0]);
            for (k = 0; k < n; ++k)
                sink += hydroarc_step(&s, d + 5 * k + 1, d[5 * k]);
        }
        dt = (now() - t0) / (double)(n * passes);
        if (dt < best)
            best = dt;
    }
    printf("%.6g %zu %.17g\n", best * 1e9, hydroarc_state_size(), sink);
    free(d);
    return 0;
}
"""


def _record(ctrl, truth, s0, x_ref, noise):
    """The rollout's closed loop: the raw readings, the command and x per sample."""
    return record_closed_loop(ctrl, truth, s0, x_ref, noise, SP, CONFIG, TS)[:3]


def _controller_only(ctrl, raw, x_ref):
    """The controller's work per sample (estimator, filter, law) over a measurement log:
    what hydroarc_step does, in JAX."""
    lim = SP.v_channel_limit
    v0 = jnp.where(jnp.abs(raw[0, 1]) < lim, raw[0, 1], 0.0)
    est0 = sensors.SensorState(jnp.stack([raw[0, 0], v0, v0]))

    def meas(est, r):
        x_prev, f1, f2 = est.est[0], est.est[1], est.est[2]
        a = jnp.exp(-2.0 * jnp.pi * SP.bd_lowpass_hz * TS)
        diff = (r[0] - x_prev) / TS
        f1 = a * f1 + (1.0 - a) * diff
        f2 = a * f2 + (1.0 - a) * f1
        v = jnp.where(jnp.abs(r[1]) < lim, r[1], f2)
        return jnp.stack([r[0], v, r[2], r[3]]), sensors.SensorState(jnp.stack([r[0], f1, f2]))

    y0, _ = meas(est0, raw[0])
    c0 = ctrl.init(y0)
    refs = filter_sequence(ctrl.reference_init(c0, y0), x_ref, ctrl.gains.wf, TS)

    def body(carry, inp):
        est, c = carry
        r, ref = inp
        y, est = meas(est, r)
        u, c, _ = ctrl.step(c, y, ref)
        return (est, c), jnp.where(jnp.isfinite(u), u, 0.0)

    return jax.lax.scan(body, (est0, c0), (raw, refs))[1]


def _best(fn, repeats):
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _c_replay(lib_path, raw, xld):
    lib = ctypes.CDLL(str(lib_path))
    lib.hydroarc_state_size.restype = ctypes.c_size_t
    lib.hydroarc_init.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double]
    lib.hydroarc_step.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double]
    lib.hydroarc_step.restype = ctypes.c_double
    buf = ctypes.create_string_buffer(lib.hydroarc_state_size())
    s = ctypes.addressof(buf)
    raw = np.ascontiguousarray(raw)
    base = raw.ctypes.data
    lib.hydroarc_init(s, base, float(xld[0]))
    return np.array([lib.hydroarc_step(s, base + 32 * k, float(xld[k]))
                     for k in range(len(xld))])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="shorter timing loops")
    ap.add_argument("--json", action="store_true", help="also print one JSON line")
    ap.add_argument("--controllers", default="arc1,arc2,pid,arc1v",
                    help="comma-separated controllers to measure")
    args = ap.parse_args(argv)
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        sys.exit("no C compiler (gcc or cc) on PATH")
    passes, repeats = (20, 3) if args.quick else (100, 7)

    exp = get_experiment("fast-p2p")
    x_ref = np.asarray(exp.x_ref(TS))
    n = len(x_ref)
    s0 = plant.initial_state(PARAMS, x0=exp.x0)
    noise = sensors.make_noise(jax.random.PRNGKey(3), n)
    res = {"machine": {"cpu": platform.processor() or platform.machine(),
                       "cores": len(os.sched_getaffinity(0)), "compiler": cc,
                       "jax": jax.__version__},
           "experiment": "fast-p2p", "samples": n, "controllers": {},
           "load_avg_start": os.getloadavg()}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                res["machine"]["cpu"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for name in args.controllers.split(","):
            gains = gains_files.load_gains(None, name)[1]
            ctrl = make_controller(name, gains.as_arrays(), PARAMS, Ts=TS)
            raw, u_rec, _ = (np.asarray(a) for a in jax.jit(
                lambda s0, xr, nz: _record(ctrl, PARAMS, s0, xr, nz))(s0, x_ref, noise))
            d = tmp / name
            write_c_controller(d, name, gains, PARAMS, Ts=TS, sensor_params=SP)
            (d / "bench.c").write_text(BENCH_MAIN)
            log = d / "log.bin"
            np.ascontiguousarray(np.column_stack([x_ref, raw]), dtype=np.float64).tofile(log)
            r = {}
            for real in ("double", "float"):
                exe = d / f"bench_{real}"
                subprocess.run([cc, "-std=c99", "-O2", f"-DHYDROARC_REAL={real}", "-o",
                                str(exe), str(d / "bench.c"), str(d / "hydroarc_controller.c"),
                                "-lm"], check=True)
                out = subprocess.run([str(exe), str(log), str(n), str(passes), str(repeats)],
                                     capture_output=True, text=True, check=True).stdout.split()
                r[f"c_ns_per_step_{real}"] = float(out[0])
                r[f"state_bytes_{real}"] = int(out[1])
            # the JAX peer: the same work per sample
            f = jax.jit(lambda raw, xr: _controller_only(ctrl, raw, xr))
            raw_j, xr_j = jnp.asarray(raw), jnp.asarray(x_ref)
            u_j = np.asarray(f(raw_j, xr_j))
            r["jax_scan_ns_per_step"] = _best(
                lambda: f(raw_j, xr_j).block_until_ready(), repeats) / n * 1e9
            c0 = ctrl.init(jnp.asarray(raw[0]))
            one = jax.jit(lambda c, y, ref: ctrl.step(c, y, ref)[:2])
            y1, ref1 = jnp.asarray(raw[0]), jnp.asarray([x_ref[0], 0.0, 0.0, 0.0])
            one(c0, y1, ref1)[0].block_until_ready()
            k_calls = 2000 if args.quick else 10000

            def per_call():
                c = c0
                for _ in range(k_calls):
                    u, c = one(c, y1, ref1)
                u.block_until_ready()
            r["jax_call_ns_per_step"] = _best(per_call, 3) / k_calls * 1e9
            r["ratio_jax_scan_over_c"] = r["jax_scan_ns_per_step"] / r["c_ns_per_step_double"]
            r["ratio_jax_call_over_c"] = r["jax_call_ns_per_step"] / r["c_ns_per_step_double"]
            # replay conditioning: both replays run free from the first sample
            lib = d / "lib.so"
            subprocess.run([cc, "-std=c99", "-O2", "-shared", "-fPIC", "-o", str(lib),
                            str(d / "hydroarc_controller.c"), "-lm"], check=True)
            u_c = _c_replay(lib, raw, x_ref)
            g = jax.jit(_controller_only)  # the controller as an argument: not constants
            try:
                u_alt = np.asarray(g(ctrl, raw_j, xr_j))
            except TypeError:  # a controller that is not a pytree cannot be an argument
                u_alt = np.full_like(u_rec, np.nan)
            r["replay_free_max_du_c_V"] = float(np.max(np.abs(u_c - u_rec)))
            r["replay_free_max_du_jax_const_V"] = float(np.max(np.abs(u_j - u_rec)))
            r["replay_free_max_du_jax_args_V"] = float(np.max(np.abs(u_alt - u_rec)))
            r["replay_first_second_max_du_c_V"] = float(np.max(np.abs(u_c - u_rec)[:1000]))
            r["generated_c_lines"] = len((d / "hydroarc_controller.c").read_text().splitlines())
            res["controllers"][name] = r
    res["load_avg_end"] = os.getloadavg()

    print(f"machine: {res['machine']['cpu']}, {res['machine']['cores']} cores, jax "
          f"{res['machine']['jax']}, {cc} -O2; fast-p2p log, {n} samples\n")
    hdr = ("controller", "C ns/step", "C float", "state B", "float B", "JAX scan ns",
           "JAX/C", "JAX call ns", "JAX/C")
    print(" | ".join(hdr))
    for name, r in res["controllers"].items():
        print(" | ".join([
            name, f"{r['c_ns_per_step_double']:.0f}", f"{r['c_ns_per_step_float']:.0f}",
            str(r["state_bytes_double"]), str(r["state_bytes_float"]),
            f"{r['jax_scan_ns_per_step']:.0f}", f"{r['ratio_jax_scan_over_c']:.1f}x",
            f"{r['jax_call_ns_per_step']:.0f}", f"{r['ratio_jax_call_over_c']:.0f}x"]))
    print("\nopen-loop replay of the recorded JAX closed loop, free running (max |du| V):")
    print("controller | C | JAX controller-only scan | same scan, gains as jit arguments "
          "| C, 1st s")
    for name, r in res["controllers"].items():
        print(f"{name} | {r['replay_free_max_du_c_V']:.2e} | "
              f"{r['replay_free_max_du_jax_const_V']:.2e} | "
              f"{r['replay_free_max_du_jax_args_V']:.2e} | "
              f"{r['replay_first_second_max_du_c_V']:.2e}")
    if args.json:
        print(json.dumps(res))
    return res


if __name__ == "__main__":
    main()
