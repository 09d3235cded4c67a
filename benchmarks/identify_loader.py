"""Log loader benchmark: rows/s of ``identification.logs.load_log`` (parse + every check) against
a bare ``np.loadtxt`` of the same file, and the peak memory of each (in a fresh subprocess).

    python benchmarks/identify_loader.py --rows 10000000        # ~430 MB log in a temp folder
    python benchmarks/identify_loader.py --rows 1000000 --repeat 5
    python benchmarks/identify_loader.py --rows 10000000 --log /tmp/big10m.csv   # kept for reruns

The log is the bundled format (``t[s],x[mm],p1[bar],p2[bar],u[V]``, 4-5 decimals, 1 kHz) of a
plausible motion (a 10 s triangle over most of the stroke), so every plausibility check runs
and passes. Timings alternate the two loaders and keep the best of ``--repeat`` runs each
(the machine may be shared); memory is ``ru_maxrss`` of a subprocess that only imports,
loads and exits, reported as the peak and as the peak above the process's size after its
imports, each divided by the file size. Not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

HEADER = "# payload_kg: 10\n# rig: benchmark (synthetic)\nt[s],x[mm],p1[bar],p2[bar],u[V]\n"
SKIP = HEADER.count("\n")


def write_log(path: Path, rows: int, seed: int = 0, chunk: int = 200_000) -> int:
    """A `rows`-row log in the bundled format; returns its size in bytes."""
    rng = np.random.default_rng(seed)
    with open(path, "w") as f:
        f.write(HEADER)
        for k0 in range(0, rows, chunk):
            k = np.arange(k0, min(rows, k0 + chunk))
            t = k * 1e-3
            phase = (t % 10.0) / 10.0
            tri = np.where(phase < 0.5, phase, 1.0 - phase) * 2.0  # 0..1..0 every 10 s
            x = 20.0 + 230.0 * tri + 0.3 * rng.standard_normal(k.size)  # mm
            p1 = 15.0 + 10.0 * tri + 0.3 * rng.standard_normal(k.size)  # bar
            p2 = 29.0 - 5.0 * tri + 0.3 * rng.standard_normal(k.size)
            u = np.where(phase < 0.5, 2.5, -2.5) + 0.05 * rng.standard_normal(k.size)  # V
            f.write("".join(f"{a:.4f},{b:.4f},{c:.4f},{d:.4f},{e:.5f}\n"
                            for a, b, c, d, e in zip(t, x, p1, p2, u)))
    return path.stat().st_size


def _ours(path, threads=None):
    from identification.logs import LoadOptions, load_log
    return load_log(path, options=LoadOptions(threads=threads))


def _ours1(path):
    return _ours(path, threads=1)


def _loadtxt(path):
    return np.loadtxt(path, delimiter=",", skiprows=SKIP, comments="#")


def _status(field: str) -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def child(which: str, path: str):
    """Run in a subprocess: import, note the size, load once, report the peak. On Linux the
    peak (VmHWM) is reset after the imports (``/proc/self/clear_refs``), so the transient
    peak of importing jax does not hide the load's; elsewhere ru_maxrss is the whole run's."""
    if which == "ours":
        import identification.logs  # noqa: F401  (the loader's imports: numpy, jax via the core)
    base = _status("VmRSS")
    try:
        Path("/proc/self/clear_refs").write_text("5")
        reset = True
    except OSError:
        reset = False
    t0, c0 = time.perf_counter(), time.process_time()
    out = _ours(path) if which == "ours" else _loadtxt(path)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    peak = _status("VmHWM") if reset else None
    if peak is None:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    if base is None:
        base = 0
    print(json.dumps({"base": base, "peak": peak, "wall": wall, "cpu": cpu, "rows": len(out),
                      "reset": reset}))


def measure_memory(which: str, path: Path) -> dict:
    r = subprocess.run([sys.executable, __file__, "--child", which, str(path)], check=True,
                       capture_output=True, text=True, cwd=ROOT)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--dir", help="folder for the log (default: a temporary one, removed after)")
    ap.add_argument("--log", metavar="FILE", help="use (and keep) this log: written there if "
                    "it does not exist or has another row count (a 10 M-row log takes minutes "
                    "to write)")
    ap.add_argument("--child", nargs=2, metavar=("WHICH", "PATH"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        return child(*args.child)

    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        path = Path(args.log) if args.log else Path(tmp) / "big.csv"
        t0 = time.perf_counter()
        rows_file = path.with_name(path.name + ".rows")
        if args.log and path.is_file() and rows_file.is_file() \
                and rows_file.read_text().strip() == str(args.rows):
            size, how = path.stat().st_size, "reused"
        else:
            size, how = write_log(path, args.rows), "written"
            if args.log:
                rows_file.write_text(str(args.rows))
        print(f"log: {args.rows:,} rows, {size / 1e6:.1f} MB, {how} in {time.perf_counter() - t0:.1f} s "
              f"({os.cpu_count()} CPUs; numpy {np.__version__})")
        from identification.logs import load_log
        lg = load_log(path)  # warm-up (imports, page cache); also checks the result
        ref = _loadtxt(path)
        same = all(np.array_equal(getattr(lg, c), ref[:, i] * f)
                   for i, (c, f) in enumerate([("t", 1.0), ("x", 1e-3), ("p1", 1e5), ("p2", 1e5),
                                               ("u", 1.0)]))
        del lg, ref
        runs = (("ours", _ours), ("ours1", _ours1), ("loadtxt", _loadtxt))
        wall = {w: np.inf for w, _ in runs}
        cpu = {w: np.inf for w, _ in runs}
        for _ in range(args.repeat):
            for which, fn in runs:  # alternating, so a busy spell hits all of them
                t0, c0 = time.perf_counter(), time.process_time()
                out = fn(path)
                wall[which] = min(wall[which], time.perf_counter() - t0)
                cpu[which] = min(cpu[which], time.process_time() - c0)
                del out
        mem = {w: measure_memory(w, path) for w in ("ours", "loadtxt")}
    from identification.logs import default_threads

    print(f"best of {args.repeat}; CPU s = process time (all threads), the fairer figure when the "
          f"machine is shared; default threads now: {default_threads()} (load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)")
    print(f"{'loader':>34s} {'wall s':>7s} {'rows/s':>11s} {'CPU s':>7s} {'peak RSS':>9s} {'/file':>6s} "
          f"{'above imports':>13s} {'/file':>6s}")
    labels = {"ours": "load_log (threads: default)", "ours1": "load_log (threads=1)",
              "loadtxt": "np.loadtxt"}
    for which, _ in runs:
        m = mem.get(which)
        memtxt = (f"{m['peak'] / 1e6:7.0f}MB {m['peak'] / size:6.2f} {(m['peak'] - m['base']) / 1e6:11.0f}MB "
                  f"{(m['peak'] - m['base']) / size:6.2f}") if m else ""
        print(f"{labels[which]:>34s} {wall[which]:7.3f} {args.rows / wall[which]:11,.0f} {cpu[which]:7.3f} "
              + memtxt)
    print(f"speed ratio load_log / np.loadtxt (rows/s, wall): default threads "
          f"{wall['loadtxt'] / wall['ours']:.2f}x, one thread {wall['loadtxt'] / wall['ours1']:.2f}x; "
          f"CPU time: one thread {cpu['loadtxt'] / cpu['ours1']:.2f}x, default threads (all "
          f"threads' CPU) {cpu['loadtxt'] / cpu['ours']:.2f}x")
    fresh = {w: m["wall"] for w, m in mem.items()}
    fresh_cpu = {w: m["cpu"] for w, m in mem.items()}
    print(f"one load in a fresh process (the memory runs: what one identify call pays, first "
          f"touch of the output pages included; one sample each): load_log {fresh['ours']:.3f} s "
          f"wall / {fresh_cpu['ours']:.3f} s CPU, np.loadtxt {fresh['loadtxt']:.3f} / "
          f"{fresh_cpu['loadtxt']:.3f} s; ratio {fresh['loadtxt'] / fresh['ours']:.2f}x wall, "
          f"{fresh_cpu['loadtxt'] / fresh_cpu['ours']:.2f}x CPU")
    print(json.dumps({"rows": args.rows, "fresh_process_wall_s": fresh,
                      "fresh_process_cpu_s": fresh_cpu, "bytes": size, "repeat": args.repeat,
                      "wall_s": wall, "cpu_s": cpu,
                      "peak_over_file": {w: m["peak"] / size for w, m in mem.items()},
                      "peak_above_imports_over_file": {w: (m["peak"] - m["base"]) / size
                                                       for w, m in mem.items()}}))
    print(f"SI values equal to np.loadtxt's times the unit factors: {same}")
    print("load_log also converts to SI, checks time, sampling, ranges and units, and keeps the "
          "line number of every row; np.loadtxt only parses.")


if __name__ == "__main__":
    main()
