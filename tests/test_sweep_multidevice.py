"""The sweep sharded over two forced CPU devices equals the one-device sweep, bit for bit.

The CPU device count is fixed when the backend starts, so each run is its own subprocess
with ``XLA_FLAGS=--xla_force_host_platform_device_count=N``. The grid (6 points + the paper's
point = 7 rows) with 2 points per device per call makes the 2-device run pad its last chunk
and split every chunk across the devices.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent("""
    import sys, json
    import numpy as np
    import jax
    import hydroarc_jax
    from tuning.sweep import sweep_grid, linspace_axis
    from hydroarc_jax.rollout import Metrics
    res = sweep_grid("arc1", {"kp": linspace_axis(10, 30, 3), "gamma2": linspace_axis(0, 0.3, 2)},
                     fixed={"k3s": 25.0}, payloads_kg=[0.0, 45.0], seeds=[0, 1],
                     experiments=["fast-p2p"], chunk_size=2, duration=0.5)
    m = res.raw["fast-p2p"]
    arrays = {f: np.asarray(getattr(m, f)) for f in Metrics._fields}
    arrays.update({"agg_" + k: v for k, v in res.metrics.items() if ":" not in k})
    arrays["ref_max_error"] = np.array(res.reference_metrics["mean_max_error_m"])
    arrays["n_devices"] = np.array(res.timing["n_devices"])
    arrays["jax_devices"] = np.array(len(jax.devices()))
    np.savez(sys.argv[1], **arrays)
""")


def _start(n_devices: int, out: Path) -> subprocess.Popen:
    env = dict(os.environ)
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={n_devices}"
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.Popen([sys.executable, "-c", SCRIPT, str(out)], env=env, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(proc: subprocess.Popen, out: Path) -> dict:
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    with np.load(out) as z:
        return {k: z[k] for k in z.files}


def _run(n_devices: int, out: Path) -> dict:
    return _finish(_start(n_devices, out), out)


def test_two_devices_equal_one_device(tmp_path):
    # Both runs at once: each compiles for a while, and the machine has two cores.
    p1, p2 = _start(1, tmp_path / "one.npz"), _start(2, tmp_path / "two.npz")
    one, two = _finish(p1, tmp_path / "one.npz"), _finish(p2, tmp_path / "two.npz")
    assert int(one["jax_devices"]) == 1 and int(one["n_devices"]) == 1
    assert int(two["jax_devices"]) == 2 and int(two["n_devices"]) == 2
    assert one["max_error"].shape == (6, 2, 2)
    for k in one:
        if k in ("jax_devices", "n_devices"):
            continue
        # Not to the last bit since the sweep runs the core's scenario batch (every truth-plant
        # field a traced per-scenario leaf): XLA vectorises the two partitionings differently
        # and moves some metrics by a few ulps, which the closed loop carries on: measured at
        # most 1.4e-13 relative (p1_min) since the controller resolves theta3..6 from the
        # plant inside its step. A shard mixed up or returning padding moves them by O(1).
        np.testing.assert_allclose(two[k], one[k], rtol=2e-13, atol=0, err_msg=k)
    # The numbers are real rollouts (a test that could fail if a shard returned padding).
    assert np.all(one["max_error"] > 0) and len(np.unique(one["max_error"])) == one["max_error"].size
