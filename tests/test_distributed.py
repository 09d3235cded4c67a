"""``hydroarc sweep --distributed``: two processes with a loopback coordinator give the
single-process sweep's result, and the flags are checked before anything runs."""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from hydroarc_jax.errors import InputError
from tuning import distributed as dist

ROOT = Path(__file__).resolve().parents[1]

SWEEP_ARGS = ["sweep", "--controller", "arc1", "--grid", "kp=10:30:3", "--grid", "gamma2=0:0.3:2",
              "--payloads-kg", "0,45", "--seeds", "2", "--experiments", "fast-p2p",
              "--duration", "0.3", "--chunk-size", "2", "--no-plots"]
SCRIPT = textwrap.dedent("""
    import sys
    from hydroarc.cli import main
    sys.exit(main(sys.argv[1:]))
""")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(args, extra_env=None) -> subprocess.Popen:
    env = dict(os.environ)
    env["JAX_PLATFORMS"] = "cpu"
    env.pop("XLA_FLAGS", None)  # one CPU device per process, as in the single-process run
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.update(extra_env or {})
    return subprocess.Popen([sys.executable, "-c", SCRIPT, *args], env=env, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait(proc, what):
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, f"{what} failed:\n{err[-3000:]}"
    return out


def test_two_processes_equal_the_single_process_sweep(tmp_path):
    port = _free_port()
    single = _start(SWEEP_ARGS + ["--out", str(tmp_path / "single")])
    p0 = _start(SWEEP_ARGS + ["--out", str(tmp_path / "dist"), "--distributed",
                              "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2",
                              "--process-id", "0"])
    # process 1 takes its layout from the environment variables instead of the flags
    p1 = _start(SWEEP_ARGS + ["--out", str(tmp_path / "dist1"), "--distributed"],
                {dist.ENV_COORDINATOR: f"127.0.0.1:{port}", dist.ENV_NUM_PROCESSES: "2",
                 dist.ENV_PROCESS_ID: "1"})
    _wait(p1, "process 1")
    _wait(p0, "process 0")
    _wait(single, "single-process sweep")

    assert not (tmp_path / "dist1").exists(), "only process 0 writes outputs"
    a = (tmp_path / "single" / "sweep.csv").read_text()
    b = (tmp_path / "dist" / "sweep.csv").read_text()
    assert len(a.splitlines()) == 7  # header + 6 grid points
    assert a == b  # every metric of every point, to the last printed digit
    import json

    ja = json.loads((tmp_path / "single" / "sweep.json").read_text())
    jb = json.loads((tmp_path / "dist" / "sweep.json").read_text())
    assert jb["timing"]["n_processes"] == 2 and ja["timing"]["n_processes"] == 1
    for key in ja:
        if key not in ("timing", "date"):  # wall-clock facts differ
            assert ja[key] == jb[key], key


def _ns(**kw):
    base = dict(coordinator=None, num_processes=None, process_id=None, distributed_timeout=300)
    base.update(kw)
    return argparse.Namespace(**base)


def test_flags_win_over_environment():
    env = {dist.ENV_COORDINATOR: "10.0.0.1:1234", dist.ENV_NUM_PROCESSES: "4",
           dist.ENV_PROCESS_ID: "3"}
    cfg = dist.config_from_args(_ns(coordinator="127.0.0.1:9", num_processes=2, process_id=1),
                                env)
    assert (cfg.coordinator, cfg.num_processes, cfg.process_id) == ("127.0.0.1:9", 2, 1)
    cfg = dist.config_from_args(_ns(), env)
    assert (cfg.coordinator, cfg.num_processes, cfg.process_id) == ("10.0.0.1:1234", 4, 3)
    cfg = dist.config_from_args(_ns(), {})  # nothing given: JAX's cluster detection
    assert (cfg.coordinator, cfg.num_processes, cfg.process_id) == (None, None, None)


@pytest.mark.parametrize("kw, env, field", [
    (dict(coordinator="127.0.0.1:9"), {}, "--distributed"),  # incomplete layout
    (dict(coordinator="localhost", num_processes=2, process_id=0), {}, "--coordinator"),
    (dict(coordinator="h:99999", num_processes=2, process_id=0), {}, "--coordinator"),
    (dict(coordinator="h:9", num_processes=2, process_id=2), {}, "--process-id"),
    (dict(coordinator="h:9", num_processes=0, process_id=0), {}, "--num-processes"),
    (dict(), {dist.ENV_COORDINATOR: "h:9", dist.ENV_NUM_PROCESSES: "two",
              dist.ENV_PROCESS_ID: "0"}, dist.ENV_NUM_PROCESSES),
])
def test_bad_layouts_are_input_errors(kw, env, field):
    with pytest.raises(InputError) as e:
        dist.config_from_args(_ns(**kw), env)
    assert e.value.field == field


def test_process_shares_cover_the_grid_once():
    from tuning.sweep import split_points

    for G in (1, 2, 7, 10):
        points = {"kp": np.arange(G, dtype=float)}
        for P in (1, 2, 3, 4):
            shares = [split_points(points, P, p) for p in range(P)]
            sizes = [sl.stop - sl.start for _, sl in shares]
            assert shares[0][1].start == 0 and shares[-1][1].stop == G and sum(sizes) == G
            assert max(sizes) - min(sizes) <= 1
            np.testing.assert_array_equal(np.concatenate([pt["kp"] for pt, _ in shares]),
                                          points["kp"])
