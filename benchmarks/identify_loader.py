"""Log loader benchmark: the loader (``identification.logs.load_log``: pandas' C parser, then
every check) against the bare parsers it could be built on and against the hand-written
reader it replaced, on the same file: wall time, CPU time and peak memory, each load in a
fresh subprocess (the cost one ``hydroarc identify`` call pays).

    python benchmarks/identify_loader.py --rows 1000000
    python benchmarks/identify_loader.py --rows 10000000 --repeat 1 --log /tmp/big10m.csv

Loaders: ``load_log`` (parse, SI units, line numbers, every check); ``pandas`` (bare
``read_csv``, C engine, float64, comments on); ``pyarrow`` (bare ``pyarrow.csv.read_csv``,
multithreaded; it cannot skip comment lines, so the file's metadata lines are skipped by
count); ``previous`` (the hand-written block parser this project used before, run from the
git history: ``--previous-commit``); ``loadtxt`` (``np.loadtxt``, for scale). polars is
measured when it is installed. The log is the bundled format (``t[s],x[mm],p1[bar],p2[bar],
u[V]``, 4-5 decimals, 1 kHz) of a plausible motion, so every check runs and passes. Memory
is the peak resident size above the process's size after its imports (Linux: VmHWM reset
after the imports). Results in docs/log_formats.md. Not a test: nothing is asserted.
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
#: The last commit with the hand-written reader (identification/logs.py + csvblock.py).
PREVIOUS = "2b25191"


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


def previous_package(dest: Path, commit: str) -> Path:
    """The previous reader's modules from git, as a package ``previous_logs`` in ``dest``."""
    pkg = dest / "previous_logs"
    pkg.mkdir(parents=True, exist_ok=True)
    (pkg / "__init__.py").write_text("")
    for name in ("logs.py", "csvblock.py", "units.py"):
        text = subprocess.run(["git", "show", f"{commit}:identification/{name}"], cwd=ROOT,
                              check=True, capture_output=True, text=True).stdout
        # the core's error type moved (hydroarc_jax.io -> hydroarc_jax.errors) since then
        text = text.replace("from hydroarc_jax.io import InputError",
                            "from hydroarc_jax.errors import InputError")
        (pkg / name).write_text(text)
    return dest


def _status(field: str) -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def _prepare(which: str):
    """Import what the loader needs (outside the timing) and return the load function."""
    if which == "load_log":
        from identification.logs import load_log
        return lambda p: len(load_log(p))
    if which == "previous":
        from previous_logs.logs import load_log as old  # noqa: F401 (from --child's path)
        return lambda p: len(old(p))
    if which == "pandas":
        import pandas as pd
        return lambda p: len(pd.read_csv(p, comment="#", dtype=np.float64, engine="c"))
    if which == "pyarrow":
        import pyarrow.csv as pc
        ro = pc.ReadOptions(skip_rows=SKIP - 1)
        return lambda p: pc.read_csv(p, read_options=ro).num_rows
    if which == "polars":
        import polars as pl
        return lambda p: pl.read_csv(p, comment_prefix="#").height
    if which == "loadtxt":
        return lambda p: len(np.loadtxt(p, delimiter=",", skiprows=SKIP, comments="#"))
    raise ValueError(which)


def child(which: str, path: str):
    """In a fresh subprocess: import, reset the peak, load once, report."""
    fn = _prepare(which)
    base = _status("VmRSS") or 0
    try:
        Path("/proc/self/clear_refs").write_text("5")
        reset = True
    except OSError:
        reset = False
    t0, c0 = time.perf_counter(), time.process_time()
    rows = fn(path)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    peak = _status("VmHWM") if reset else None
    if peak is None:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    print(json.dumps({"wall": wall, "cpu": cpu, "rows": rows, "above": peak - base, "reset": reset}))


def run_child(which: str, path: Path, extra_path: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(extra_path)]))
    r = subprocess.run([sys.executable, __file__, "--child", which, str(path)], check=True,
                       capture_output=True, text=True, cwd=ROOT, env=env)
    return json.loads(r.stdout.strip().splitlines()[-1])


def available() -> list[str]:
    out = ["load_log", "previous", "pandas"]
    for mod, name in (("pyarrow", "pyarrow"), ("polars", "polars")):
        try:
            __import__(mod)
            out.append(name)
        except ImportError:
            pass
    return out + ["loadtxt"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3, help="fresh-process loads per loader (best kept)")
    ap.add_argument("--log", metavar="FILE", help="use (and keep) this log file")
    ap.add_argument("--previous-commit", default=PREVIOUS)
    ap.add_argument("--skip", default="", help="comma-separated loaders to leave out")
    ap.add_argument("--child", nargs=2, metavar=("WHICH", "PATH"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        return child(*args.child)

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(args.log) if args.log else Path(tmp) / "big.csv"
        rows_file = path.with_name(path.name + ".rows")
        t0 = time.perf_counter()
        if path.is_file() and rows_file.is_file() and rows_file.read_text().strip() == str(args.rows):
            size, how = path.stat().st_size, "reused"
        else:
            size, how = write_log(path, args.rows), "written"
            rows_file.write_text(str(args.rows))
        extra = previous_package(Path(tmp) / "prev", args.previous_commit)
        print(f"log: {args.rows:,} rows, {size / 1e6:.1f} MB, {how} in {time.perf_counter() - t0:.1f} s; "
              f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
        loaders = [w for w in available() if w not in args.skip.split(",")]
        best: dict = {}
        for _ in range(args.repeat):
            for which in loaders:  # alternating, so a busy spell hits all of them
                m = run_child(which, path, extra)
                assert m["rows"] == args.rows, (which, m["rows"])
                b = best.setdefault(which, m)
                for k in ("wall", "cpu", "above"):
                    b[k] = min(b[k], m[k])
        print(f"best of {args.repeat} fresh-process loads; load average now {os.getloadavg()[0]:.1f}")
        print(f"{'loader':>10s} {'wall s':>8s} {'rows/s':>12s} {'CPU s':>7s} {'peak above imports':>19s} {'/file':>6s}")
        for which in loaders:
            m = best[which]
            print(f"{which:>10s} {m['wall']:8.3f} {args.rows / m['wall']:12,.0f} {m['cpu']:7.3f} "
                  f"{m['above'] / 1e6:17.0f}MB {m['above'] / size:6.2f}")
        print(json.dumps({"rows": args.rows, "bytes": size, "repeat": args.repeat, "best": best}))


if __name__ == "__main__":
    main()
