"""Rollout benchmark: JAX against hand-written peers, on the same machine, in one run.

    PYTHONPATH=. .venv/bin/python benchmarks/rollout.py            # full run (~5-10 min, 2 cores)
    PYTHONPATH=. .venv/bin/python benchmarks/rollout.py --quick    # a smoke run (~1-2 min)

Prints a table and writes ``benchmarks/results/rollout_<platform>_<N>core.json`` (machine,
versions, flags, load before/after, every timing). What is measured (fast-p2p, 4 s at
Ts = 1 ms, full truth plant: 10 Hz first-order valve, friction, sensor noise, ARC1 with the
paper's gains; payloads spread over 0..45 kg, one noise seed per scenario):

- forward scenario-steps per second for batches 1, 64 and 1024: JAX on 1 CPU device
  (``jit(vmap)``; at batch 1 also ``jit(rollout)`` without vmap, the path ``simulate`` takes), JAX sharded over all CPU devices (``hydroarc_jax.parallel.shard_vmap``),
  the numba peer with ``prange`` on all cores and on 1 thread, float64; the runs of one batch
  size are interleaved (JAX, numba, JAX, numba, ...) and the best of the repeats is kept, so
  a load change on a shared machine hits all contenders alike;
- the scipy peer (``solve_ivp`` per control period), one scenario;
- float32 against float64 (speed, and the trajectory and metric differences);
- the batch-256 tuning loss (``tuning.loss.batch_loss``, 2 s horizon, fast-p2p and sine):
  compile times of the forward pass and of its gradient, gradient time over forward time;
- peak memory of that gradient through the 16 s sine at batch 256 (its own process:
  peak RSS, and XLA's buffer analysis with and without the scan-body checkpoint);
- the CLI a user runs (group ``cli``): wall time of ``hydroarc --help`` and of a repeated
  ``hydroarc simulate --duration 0.5``, first call into an empty compilation cache, then the
  following calls with the cache and with ``--no-compile-cache`` interleaved (the ratio is
  what the cache saves; the absolute seconds follow the machine's load).

Each group runs in its own subprocess (the CPU device count and the float width are fixed
when JAX starts), printing one JSON line that the parent collects.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
BATCHES = (1, 64, 1024)


# ---------------------------------------------------------------------------------------------
# machine description
# ---------------------------------------------------------------------------------------------
def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _load() -> list:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return []


def _git_commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                              text=True, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def machine_info() -> dict:
    import jax
    import jaxlib
    import numpy
    import scipy

    try:
        import numba

        numba_version = numba.__version__
    except ImportError:
        numba_version = None
    try:
        mem_gb = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError, AttributeError):
        mem_gb = None
    return {
        "platform": platform.platform(), "machine": platform.machine(), "cpu": _cpu_model(),
        "cores": _cores(), "memory_gb": round(mem_gb, 1) if mem_gb else None,
        "python": platform.python_version(), "jax": jax.__version__,
        "jaxlib": jaxlib.__version__, "numpy": numpy.__version__, "scipy": scipy.__version__,
        "numba": numba_version, "XLA_FLAGS": os.environ.get("XLA_FLAGS", ""),
        "git_commit": _git_commit(),
    }


# ---------------------------------------------------------------------------------------------
# workers (each runs in its own process)
# ---------------------------------------------------------------------------------------------
def _setup(n_devices: int, x64: bool = True):
    import hydroarc_jax  # enables x64
    from hydroarc_jax.parallel import configure_cpu_devices

    configure_cpu_devices(n_devices)
    import jax

    if not x64:
        jax.config.update("jax_enable_x64", False)
    return jax


def _scenarios(B: int, duration: float | None, seed0: int = 0):
    """(controller, params, s0, x_ref, payloads (B,), noise (B, T, 4)) of the benchmark."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from hydroarc_jax import plant_files, sensors
    from hydroarc_jax.simulate import build

    params = plant_files.load_params()
    ctrl, s0, x_ref = build("arc1", "fast-p2p", params, duration=duration)
    T = x_ref.shape[0]
    keys = jax.random.split(jax.random.PRNGKey(seed0), B)
    noise = jax.vmap(lambda k: sensors.make_noise(k, T))(keys)
    payloads = jnp.asarray(np.linspace(0.0, 45.0, B) if B > 1 else np.zeros(1))
    return ctrl, params, s0, x_ref, payloads, noise


def _forward_fn(ctrl, params, s0, x_ref, mesh, record=False):
    from hydroarc_jax.parallel import shard_vmap
    from hydroarc_jax.params import SensorParams
    from hydroarc_jax.plant import PlantConfig
    from hydroarc_jax.rollout import rollout

    def one(pay, nz):
        series, m = rollout(ctrl, params._replace(payload_kg=pay), s0, x_ref, nz,
                            SensorParams(), PlantConfig(), record=record)
        return (series[:, 1], m) if record else m

    return shard_vmap(one, mesh)


def _timed(fn, *args):
    import jax

    t = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return time.perf_counter() - t, out


def worker_throughput(a) -> dict:
    """JAX (1 device, all devices) and numba (all cores, 1 thread), interleaved; scipy."""
    jax = _setup(a.devices)
    import numpy as np

    from hydroarc_jax.parallel import batch_mesh
    from hydroarc_jax.params import SensorParams
    from hydroarc_jax.simulate import default_gains

    try:
        import numba

        from benchmarks.peers import numba_arc
    except ImportError:
        numba = numba_arc = None
    devs = jax.devices()
    meshes = {"jax_1dev": batch_mesh(devs[:1]), f"jax_{len(devs)}dev": batch_mesh(devs)}
    res = {"n_devices": len(devs), "batches": {}}
    gains = default_gains("arc1")
    n_threads = numba.get_num_threads() if numba else 0
    for B in a.batches:
        ctrl, params, s0, x_ref, pay, noise = _scenarios(B, a.duration)
        T = int(x_ref.shape[0])
        entry = {"T": T, "scenario_steps": B * T}
        runners = {}
        for name, mesh in meshes.items():
            if name != "jax_1dev" and len(devs) == 1:
                continue
            fn = _forward_fn(ctrl, params, s0, x_ref, mesh)
            t_first, m = _timed(fn, pay, noise)
            entry[name] = {"first_call_s": t_first,
                           "max_error_mean_m": float(np.mean(np.asarray(m.max_error)))}
            runners[name] = lambda fn=fn: _timed(fn, pay, noise)[0]
        if B == 1:  # the path `simulate` takes: jit(rollout) of the one scenario, no vmap
            from hydroarc_jax.plant import PlantConfig
            from hydroarc_jax.rollout import rollout

            one = jax.jit(lambda p, nz: rollout(ctrl, params._replace(payload_kg=p), s0, x_ref,
                                                nz, SensorParams(), PlantConfig())[1])
            t_first, m = _timed(one, pay[0], noise[0])
            entry["jax_unbatched"] = {"first_call_s": t_first,
                                      "max_error_mean_m": float(np.asarray(m.max_error))}
            runners["jax_unbatched"] = lambda: _timed(one, pay[0], noise[0])[0]
        if numba_arc is not None:
            truth = [params._replace(payload_kg=float(p)) for p in np.asarray(pay)]
            nz = np.asarray(noise)
            t = time.perf_counter()
            met, _ = numba_arc.run(truth, params, gains, SensorParams(), s0, x_ref, nz)
            first = time.perf_counter() - t
            for threads in sorted({n_threads, 1}, reverse=True):
                name = f"numba_{threads}thr"
                entry[name] = {"first_call_s": first, "max_error_mean_m": float(np.mean(met[:, 1]))}

                def run_nb(threads=threads):
                    numba.set_num_threads(threads)
                    t = time.perf_counter()
                    numba_arc.run(truth, params, gains, SensorParams(), s0, x_ref, nz)
                    return time.perf_counter() - t

                runners[name] = run_nb
        times = {k: [] for k in runners}
        for _ in range(a.repeats):
            for k, run in runners.items():
                times[k].append(run())
        if numba:
            numba.set_num_threads(n_threads)
        for k, ts in times.items():
            best = min(ts)
            entry[k].update(times_s=ts, best_s=best, steps_per_s=B * T / best)
        res["batches"][str(B)] = entry
        print(f"  batch {B}: " + ", ".join(f"{k} {v['steps_per_s']:.3g}/s" for k, v in entry.items()
                                          if isinstance(v, dict)), file=sys.stderr, flush=True)
    if a.scipy_duration > 0:
        from benchmarks.peers import scipy_arc

        ctrl, params, s0, x_ref, pay, noise = _scenarios(1, a.scipy_duration)
        fn = _forward_fn(ctrl, params, s0, x_ref, meshes["jax_1dev"], record=True)
        (xj, _m) = fn(pay, noise)
        t = time.perf_counter()
        xs, max_err, nfev = scipy_arc.simulate(params, params, gains, SensorParams(), s0, x_ref,
                                               np.asarray(noise[0]))
        wall = time.perf_counter() - t
        T = int(x_ref.shape[0])
        res["scipy"] = {"T": T, "wall_s": wall, "steps_per_s": T / wall, "nfev": int(nfev),
                        "method": "RK45", "rtol": 1e-7,
                        "max_abs_dx_vs_jax_m": float(np.max(np.abs(xs - np.asarray(xj[0]))))}
    return res


def worker_dtype(a) -> dict:
    """Forward at one batch on all devices in float32 or float64; x traces for comparison."""
    jax = _setup(a.devices, x64=(a.dtype == "float64"))
    import numpy as np

    from hydroarc_jax.parallel import batch_mesh

    B = a.batches[0]
    ctrl, params, s0, x_ref, pay, noise = _scenarios(B, a.duration)
    ctrl_dtype = str(np.asarray(ctrl.gains.kp).dtype)
    fn = _forward_fn(ctrl, params, s0, x_ref, batch_mesh(), record=True)
    _timed(fn, pay, noise)
    best = min(_timed(fn, pay, noise)[0] for _ in range(a.repeats))
    (x, m) = fn(pay, noise)
    T = int(x_ref.shape[0])
    np.savez(a.save, x=np.asarray(x[:8], dtype=np.float64),
             max_error=np.asarray(m.max_error, dtype=np.float64),
             rms_error=np.asarray(m.rms_error, dtype=np.float64),
             diverged=np.asarray(m.diverged))
    return {"dtype": str(np.asarray(x).dtype), "gains_dtype": ctrl_dtype, "batch": B, "T": T,
            "n_devices": len(jax.devices()), "best_s": best, "steps_per_s": B * T / best,
            "note": "record=True (the x trace is returned) in both widths"}


def _tuning_batch(experiments, horizon_s, n_payloads=4, n_seeds=32):
    import numpy as np

    from hydroarc_jax import plant_files
    from tuning.loss import make_batch

    params = plant_files.load_params()
    batch, _ = make_batch(params, experiments, list(np.linspace(0, 45, n_payloads)),
                          list(range(n_seeds)), [{}], horizon_s)
    return params, batch


def _tuner_objective(params, names=None):
    """The tuner's differentiated function: the batch loss of the gains exp(theta) for the
    tuned names (``tuning.tune`` differentiates exactly this), and theta at the paper's gains."""
    import jax.numpy as jnp

    from hydroarc_jax.simulate import default_gains
    from tuning.gain_space import DEFAULT_TUNED, gains_from_theta
    from tuning.loss import batch_loss
    from tuning.sweep import gain_value

    base = default_gains("arc1").as_arrays()
    names = tuple(names or DEFAULT_TUNED["arc1"])
    theta0 = jnp.log(jnp.asarray([gain_value(base, n) for n in names]))

    def loss(theta, batch, checkpoint=True):
        return batch_loss("arc1", gains_from_theta(theta, base, names), params, batch,
                          checkpoint=checkpoint)[0]

    return loss, theta0, names


def worker_gradient(a) -> dict:
    """Batch-256 tuning loss: compile times, forward and gradient times (1 device). The
    gradient the tuner runs (``checkpoint=True``: sub-step states kept) and the plain
    checkpoint of the scan body (``"recompute"``, before issue 13) are compiled and timed
    side by side, interleaved, in this one process."""
    load0 = _load()
    jax = _setup(1)

    params, batch = _tuning_batch(("fast-p2p", "sine"), a.horizon, n_seeds=a.grad_batch // 8)
    loss, theta0, names = _tuner_objective(params)
    n = int(batch.noise.shape[0])
    T = int(batch.noise.shape[1])
    fwd = jax.jit(loss)
    t = time.perf_counter()
    fwd_c = fwd.lower(theta0, batch).compile()
    t_cf = time.perf_counter() - t
    from benchmarks.variants import VARIANTS, gradient_variant

    # "stored": what the tuner runs (sub-step states kept, hand-written adjoint of the plant's
    # right-hand side); "stored_autodiff": the same with jax.vjp of the sub-step (the code
    # before the hand adjoint); "recompute": the plain checkpoint (benchmarks/variants.py)
    variants = VARIANTS
    comp, t_cg = {}, {}
    for k in variants:
        with gradient_variant(k):
            vg = jax.jit(jax.value_and_grad(lambda th, b: loss(th, b, checkpoint=True)))
            t = time.perf_counter()
            comp[k] = vg.lower(theta0, batch).compile()
            t_cg[k] = time.perf_counter() - t
    # further compiles of each variant in rotated order (a fresh trace each time, so XLA
    # compiles again): compile times follow the machine's load, so one of each says little
    t_all = {k: [v] for k, v in t_cg.items()}
    keys = list(variants)
    for r in range(1, a.compile_repeats):
        for k in keys[r % len(keys):] + keys[:r % len(keys)]:
            with gradient_variant(k):
                vg = jax.jit(jax.value_and_grad(lambda th, b: loss(th, b, checkpoint=True)))
                t = time.perf_counter()
                vg.lower(theta0, batch).compile()
                t_all[k].append(time.perf_counter() - t)
    _timed(fwd_c, theta0, batch)
    for c in comp.values():
        _timed(c, theta0, batch)
    tf, tg = [], {k: [] for k in comp}
    for _ in range(a.repeats):
        tf.append(_timed(fwd_c, theta0, batch)[0])
        for k, c in comp.items():
            tg[k].append(_timed(c, theta0, batch)[0])
    value, grad = comp["stored"](theta0, batch)
    value_r, grad_r = comp["recompute"](theta0, batch)
    value_a, grad_a = comp["stored_autodiff"](theta0, batch)
    jnp = jax.numpy
    rel = lambda g, r: float(jnp.max(jnp.abs(g - r)) / jnp.max(jnp.abs(r)))
    return {"batch": n, "T": T, "horizon_s": a.horizon, "experiments": ["fast-p2p", "sine"],
            "tuned": list(names), "compile_forward_s": t_cf,
            "compile_gradient_s": t_cg["stored"], "compile_gradient_recompute_s": t_cg["recompute"],
            "compile_gradient_stored_autodiff_s": t_cg["stored_autodiff"],
            "compile_gradient_all_s": t_all,
            "forward_s": tf, "gradient_s": tg["stored"], "gradient_recompute_s": tg["recompute"],
            "gradient_stored_autodiff_s": tg["stored_autodiff"],
            "ratio_best": min(tg["stored"]) / min(tf),
            "ratio_recompute_best": min(tg["recompute"]) / min(tf),
            "ratio_stored_autodiff_best": min(tg["stored_autodiff"]) / min(tf),
            "ratio_per_round": [g / f for g, f in zip(tg["stored"], tf)],
            "ratio_recompute_per_round": [g / f for g, f in zip(tg["recompute"], tf)],
            "ratio_stored_autodiff_per_round": [g / f for g, f in zip(tg["stored_autodiff"], tf)],
            "stored_over_recompute_per_round": [g / r for g, r in zip(tg["stored"], tg["recompute"])],
            "hand_over_autodiff_per_round": [
                g / r for g, r in zip(tg["stored"], tg["stored_autodiff"])],
            "loss": float(value), "gradient": [float(g) for g in grad],
            "gradient_max_rel_diff_vs_recompute": rel(grad, grad_r),
            "gradient_max_rel_diff_vs_stored_autodiff": rel(grad, grad_a),
            "loss_diff_vs_stored_autodiff": abs(float(value) - float(value_a)),
            "load_before": load0,
            "gradient_finite": bool(jnp.all(jnp.isfinite(grad))),
            "checkpoint": True, "load_after": _load()}


def worker_memory(a) -> dict:
    """Peak memory of the gradient through sine (16 s) at batch 256, in a fresh process."""
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    jax = _setup(1)

    params, batch = _tuning_batch(("sine",), a.sine_duration, n_payloads=8,
                                  n_seeds=a.grad_batch // 8)
    loss, theta0, _ = _tuner_objective(params)
    out = {"batch": int(batch.noise.shape[0]), "T": int(batch.noise.shape[1])}
    # The checkpointed gradient (what the tuner runs) first, so that the process's peak RSS
    # is its own; XLA's buffer analysis of both variants afterwards (compiled, not run).
    vg = jax.jit(jax.value_and_grad(loss))
    t = time.perf_counter()
    compiled = vg.lower(theta0, batch).compile()
    t_compile = time.perf_counter() - t
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t, (value, _) = _timed(compiled, theta0, batch)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    out.update(run_s=t, compile_s=t_compile, loss=float(value), peak_rss_bytes=rss * 1024,
               rss_at_start_bytes=rss0 * 1024, rss_before_run_bytes=rss_before * 1024,
               note="peak_rss: the whole process (Python, JAX, XLA, the batch inputs) while "
                    "compiling and running the checkpointed gradient")
    for ck in (False, True):
        vgk = jax.jit(jax.value_and_grad(lambda th, b, ck=ck: loss(th, b, checkpoint=ck)))
        ma = vgk.lower(theta0, batch).compile().memory_analysis()
        out["checkpoint" if ck else "no_checkpoint"] = {
            "xla_temp_bytes": int(ma.temp_size_in_bytes),
            "xla_argument_bytes": int(ma.argument_size_in_bytes),
            "xla_output_bytes": int(ma.output_size_in_bytes)}
    return out


WORKERS = {"throughput": worker_throughput, "dtype": worker_dtype, "gradient": worker_gradient,
           "memory": worker_memory}


# ---------------------------------------------------------------------------------------------
# orchestration
# ---------------------------------------------------------------------------------------------
def _spawn(kind: str, extra: list[str], timeout: float) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("JAX_PLATFORMS", "cpu")
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", kind, *extra]
    t = time.perf_counter()
    proc = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)
    sys.stderr.write(proc.stderr[-4000:] if proc.returncode else
                     "".join(l + "\n" for l in proc.stderr.splitlines() if l.startswith("  ")))
    if proc.returncode != 0:
        raise RuntimeError(f"worker {kind} failed (exit {proc.returncode})")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["process_wall_s"] = time.perf_counter() - t
    return out


def _hydroarc(args: list[str], env: dict) -> float:
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "hydroarc.cli", *args], env=env,
                          cwd=ROOT, capture_output=True, text=True, timeout=1200)
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        raise RuntimeError(f"hydroarc {' '.join(args)} failed: {proc.stderr[-2000:]}")
    return wall


def group_cli(repeats: int) -> dict:
    """CLI wall times: ``--help``; ``export`` of the paper gains to JSON; ``simulate
    --duration 0.5`` first call (empty cache), then cached and uncached calls interleaved."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ)
        env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
        env["HYDROARC_COMPILE_CACHE_DIR"] = str(Path(tmp) / "cache")
        env.pop("HYDROARC_COMPILE_CACHE", None)
        sim = ["simulate", "--duration", "0.5", "--out", str(Path(tmp) / "sim")]
        out = {"load_before": _load(), "help_s": [], "simulate_cached_s": [],
               "simulate_uncached_s": [], "export_json_s": []}
        out["simulate_first_s"] = _hydroarc(sim, env)
        export = ["export", str(ROOT / "data" / "gains_arc_paper.json"), "--format", "json",
                  "--force", "--out", str(Path(tmp) / "gains_export.json")]
        for _ in range(repeats):
            out["help_s"].append(_hydroarc(["--help"], env))
            out["export_json_s"].append(_hydroarc(export, env))
            out["simulate_uncached_s"].append(_hydroarc(["--no-compile-cache", *sim], env))
            out["simulate_cached_s"].append(_hydroarc(sim, env))
        out["load_after"] = _load()
    out["cache_speedup_best"] = min(out["simulate_uncached_s"]) / min(out["simulate_cached_s"])
    return out


def _summary(r: dict) -> dict:
    """The issue's table, computed from the raw timings."""
    thr = r["throughput"]
    nd = thr["n_devices"]
    big = thr["batches"].get("1024") or thr["batches"][max(thr["batches"], key=int)]
    jn = big.get(f"jax_{nd}dev", big["jax_1dev"])
    nb_all = next((v for k, v in big.items() if k.startswith("numba_") and k != "numba_1thr"),
                  big.get("numba_1thr"))
    s = {"batch": big["scenario_steps"] // big["T"]}
    if nb_all:
        s["jax_over_numba_all_cores"] = jn["steps_per_s"] / nb_all["steps_per_s"]
    if "numba_1thr" in big:
        s["jax_1dev_over_numba_1thread"] = (big["jax_1dev"]["steps_per_s"]
                                            / big["numba_1thr"]["steps_per_s"])
    s["jax_ndev_over_1dev"] = jn["steps_per_s"] / big["jax_1dev"]["steps_per_s"]
    if "scipy" in thr:
        s["jax_per_scenario_over_scipy"] = jn["steps_per_s"] / thr["scipy"]["steps_per_s"]
        one = thr["batches"].get("1")
        if one:
            s["jax_batch1_over_scipy"] = one["jax_1dev"]["steps_per_s"] / thr["scipy"]["steps_per_s"]
    g = r.get("gradient")
    if g:
        s["gradient_over_forward"] = g["ratio_best"]
        s["compile_gradient_s"] = g["compile_gradient_s"]
    c = r.get("cli")
    if c:
        s["cli_help_s"] = min(c["help_s"])
        s["cli_simulate_repeat_s"] = min(c["simulate_cached_s"])
        if c.get("export_json_s"):
            s["cli_export_json_s"] = min(c["export_json_s"])
        s["cli_cache_speedup"] = c["cache_speedup_best"]
    m = r.get("memory")
    if m:
        s["peak_rss_gradient_sine_gb"] = m["peak_rss_bytes"] / 2**30
    d = r.get("dtype")
    if d:
        s["float32_over_float64_speed"] = d["float32_over_float64_speed"]
        s["float32_max_abs_dx_m"] = d["max_abs_dx_m"]
    return s


TARGETS = {
    "jax_over_numba_all_cores": (">=", 1.0), "jax_per_scenario_over_scipy": (">=", 100.0),
    "gradient_over_forward": ("<=", 4.0), "jax_ndev_over_1dev": (">=", 1.6),
    "compile_gradient_s": ("<=", 10.0), "peak_rss_gradient_sine_gb": ("<=", 2.0),
    "cli_help_s": ("<=", 1.0), "cli_simulate_repeat_s": ("<=", 4.0),
    "cli_export_json_s": ("<=", 1.0),
}


def _print_table(r: dict):
    thr = r["throughput"]
    print(f"\nmachine: {r['machine']['cpu']}, {r['machine']['cores']} cores; jax "
          f"{r['machine']['jax']}, numba {r['machine']['numba']}; load before "
          f"{r['load_before']} after {r['load_after']}")
    print("\nforward scenario-steps/s (fast-p2p, full truth plant, float64, best of "
          f"{r['settings']['repeats']}):")
    keys = [k for k in next(iter(thr["batches"].values())) if isinstance(
        next(iter(thr["batches"].values()))[k], dict)]
    print("  batch " + "".join(f"{k:>14s}" for k in keys))
    for B, e in thr["batches"].items():
        print(f"  {B:>5s} " + "".join(f"{e[k]['steps_per_s']:14.4g}" if k in e else " " * 14
                                      for k in keys))
    if "scipy" in thr:
        sc = thr["scipy"]
        print(f"  scipy solve_ivp, 1 scenario: {sc['steps_per_s']:.4g} steps/s "
              f"({sc['wall_s']:.1f} s for {sc['T']} steps, max|dx| vs JAX "
              f"{sc['max_abs_dx_vs_jax_m']:.1e} m)")
    if "gradient" in r:
        g = r["gradient"]
        print(f"\ntuning loss, batch {g['batch']}, {g['horizon_s']} s: forward "
              f"{min(g['forward_s']):.2f} s, gradient {min(g['gradient_s']):.2f} s (x"
              f"{g['ratio_best']:.2f}); compile forward {g['compile_forward_s']:.1f} s, "
              f"gradient {g['compile_gradient_s']:.1f} s")
        if "gradient_recompute_s" in g:
            print(f"  plain checkpoint (recompute, before issue 13): gradient "
                  f"{min(g['gradient_recompute_s']):.2f} s (x{g['ratio_recompute_best']:.2f}); "
                  "stored/recompute per round " + " ".join(
                      f"{x:.3f}" for x in g["stored_over_recompute_per_round"])
                  + f"; max rel. gradient difference {g['gradient_max_rel_diff_vs_recompute']:.1e}")
        if "gradient_stored_autodiff_s" in g:
            print(f"  sub-step vjp by jax.vjp (before the hand adjoint): gradient "
                  f"{min(g['gradient_stored_autodiff_s']):.2f} s "
                  f"(x{g['ratio_stored_autodiff_best']:.2f}), compile "
                  f"{g['compile_gradient_stored_autodiff_s']:.1f} s; hand/autodiff per round "
                  + " ".join(f"{x:.3f}" for x in g["hand_over_autodiff_per_round"])
                  + f"; max rel. gradient difference "
                  f"{g['gradient_max_rel_diff_vs_stored_autodiff']:.1e}")
    if "memory" in r:
        m = r["memory"]
        print(f"gradient through sine {m['T'] / 1000:.0f} s, batch {m['batch']}: peak RSS "
              f"{m['peak_rss_bytes'] / 2**30:.2f} GiB; XLA temp {m['checkpoint']['xla_temp_bytes'] / 2**30:.2f}"
              f" GiB with checkpoint, {m['no_checkpoint']['xla_temp_bytes'] / 2**30:.2f} GiB without")
    if "dtype" in r:
        d = r["dtype"]
        print(f"float32 vs float64 (batch {d['batch']}): speed x{d['float32_over_float64_speed']:.2f}, "
              f"max|dx| {d['max_abs_dx_m']:.2e} m, max rel. diff of max_error "
              f"{d['max_rel_diff_max_error']:.2e}")
    if "cli" in r:
        c = r["cli"]
        if c.get("export_json_s"):
            print(f"\nCLI: export to JSON {min(c['export_json_s']):.2f} s")
        print(f"\nCLI: --help {min(c['help_s']):.2f} s; simulate --duration 0.5: first "
              f"{c['simulate_first_s']:.1f} s, repeated {min(c['simulate_cached_s']):.1f} s "
              f"(cache) vs {min(c['simulate_uncached_s']):.1f} s (--no-compile-cache); load "
              f"{c['load_before']} -> {c['load_after']}")
    print("\ntargets:")
    for k, v in r["summary"].items():
        if k in TARGETS:
            op, t = TARGETS[k]
            ok = v >= t if op == ">=" else v <= t
            print(f"  {k:34s} {v:10.3f}   target {op} {t:<6g} {'met' if ok else 'MISSED'}")
        elif k != "batch":
            print(f"  {k:34s} {v:10.4g}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true",
                    help="short horizons and batches: checks the script, numbers not comparable")
    ap.add_argument("--devices", type=int, default=_cores(),
                    help="CPU devices for the sharded runs (default: the available cores)")
    ap.add_argument("--repeats", type=int, default=None, help="timed repeats per contender")
    ap.add_argument("--skip", default="", help="comma list of groups to skip: "
                    "throughput,scipy,dtype,gradient,memory,cli")
    ap.add_argument("--out", type=Path, default=None, help="JSON output path")
    # worker-only arguments
    ap.add_argument("--worker", choices=sorted(WORKERS), help=argparse.SUPPRESS)
    ap.add_argument("--batches", default=",".join(map(str, BATCHES)), help=argparse.SUPPRESS)
    ap.add_argument("--duration", type=float, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--scipy-duration", type=float, default=4.0, help=argparse.SUPPRESS)
    ap.add_argument("--dtype", default="float64", help=argparse.SUPPRESS)
    ap.add_argument("--save", default="", help=argparse.SUPPRESS)
    ap.add_argument("--horizon", type=float, default=2.0, help=argparse.SUPPRESS)
    ap.add_argument("--sine-duration", type=float, default=16.0, help=argparse.SUPPRESS)
    ap.add_argument("--grad-batch", type=int, default=256, help=argparse.SUPPRESS)
    ap.add_argument("--compile-repeats", type=int, default=1, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    a.batches = [int(b) for b in str(a.batches).split(",") if b]

    if a.worker:
        a.repeats = a.repeats or 3
        print(json.dumps(WORKERS[a.worker](a)))
        return 0

    import numpy as np

    skip = {s.strip() for s in a.skip.split(",") if s.strip()}
    repeats = a.repeats or (2 if a.quick else 3)
    common = ["--devices", str(a.devices), "--repeats", str(repeats)]
    quick = a.quick
    r = {"machine": machine_info(), "load_before": _load(), "settings": {
        "quick": quick, "repeats": repeats, "devices": a.devices, "experiment": "fast-p2p",
        "controller": "arc1", "plant": "PlantConfig() truth: valve_order=1, 4 RK4 sub-steps, "
        "friction, SensorParams() noise", "Ts_s": 1e-3}}
    dur = ["--duration", "0.5"] if quick else []
    t0 = time.perf_counter()
    if "throughput" not in skip:
        print("throughput (JAX 1 and N devices, numba, scipy) ...", file=sys.stderr, flush=True)
        r["throughput"] = _spawn("throughput", common + dur + [
            "--batches", "1,64,256" if quick else "1,64,1024",
            "--scipy-duration", "0" if "scipy" in skip else ("0.5" if quick else "4.0")],
            timeout=3600)
    if "dtype" not in skip:
        print("float32 vs float64 ...", file=sys.stderr, flush=True)
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            runs = {}
            for dt in ("float64", "float32"):
                runs[dt] = _spawn("dtype", common + dur + [
                    "--batches", "256" if quick else "1024", "--dtype", dt,
                    "--save", f"{tmp}/{dt}.npz"], timeout=1800)
                with np.load(f"{tmp}/{dt}.npz") as z:
                    runs[dt]["arrays"] = {k: z[k] for k in z.files}
        a64, a32 = runs["float64"].pop("arrays"), runs["float32"].pop("arrays")
        r["dtype"] = {
            "batch": runs["float64"]["batch"], "float64": runs["float64"],
            "float32": runs["float32"],
            "float32_over_float64_speed": runs["float32"]["steps_per_s"]
            / runs["float64"]["steps_per_s"],
            "max_abs_dx_m": float(np.max(np.abs(a32["x"] - a64["x"]))),
            "max_rel_diff_max_error": float(np.max(np.abs(a32["max_error"] - a64["max_error"])
                                                   / a64["max_error"])),
            "max_abs_diff_max_error_m": float(np.max(np.abs(a32["max_error"] - a64["max_error"]))),
            "diverged_float32": int(np.sum(a32["diverged"])),
            "diverged_float64": int(np.sum(a64["diverged"])),
        }
    if "gradient" not in skip:
        print("tuning-loss gradient ...", file=sys.stderr, flush=True)
        r["gradient"] = _spawn("gradient", common + (
            ["--horizon", "0.5", "--grad-batch", "64"] if quick else []), timeout=1800)
    if "memory" not in skip:
        print("gradient memory through sine ...", file=sys.stderr, flush=True)
        r["memory"] = _spawn("memory", common + (
            ["--sine-duration", "2", "--grad-batch", "64"] if quick else []), timeout=1800)
    if "cli" not in skip:
        print("CLI start-up and repeated simulate ...", file=sys.stderr, flush=True)
        r["cli"] = group_cli(repeats)
    r["load_after"] = _load()
    r["total_wall_s"] = time.perf_counter() - t0
    if "throughput" in r:
        r["summary"] = _summary(r)
        _print_table(r)
    elif "cli" in r:
        print(json.dumps(r["cli"], indent=1))
    out = a.out or RESULTS / (f"rollout_{platform.system().lower()}_{a.devices}core"
                              f"{'_quick' if quick else ''}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    sys.path.insert(0, str(ROOT))
    from hydroarc_jax.jsonfiles import dumps, write_atomic

    write_atomic(out, dumps(r))
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
