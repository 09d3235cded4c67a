"""hydroarc_jax.parallel: N CPU devices and a scenario batch sharded over them.

The device count is fixed when JAX's backend starts, so the multi-device checks run in a
fresh interpreter."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent("""
    import sys
    import numpy as np
    import hydroarc_jax
    from hydroarc_jax.parallel import configure_cpu_devices, batch_mesh, shard_vmap
    assert configure_cpu_devices(2) == 2
    import jax, jax.numpy as jnp
    from hydroarc_jax import plant_files, sensors
    from hydroarc_jax.rollout import rollout
    from hydroarc_jax.simulate import build
    assert len(jax.devices()) == 2
    assert configure_cpu_devices(2) == 2  # same count again: fine
    try:
        configure_cpu_devices(3)
        raise SystemExit("expected a RuntimeError")
    except RuntimeError as e:
        assert "configure_cpu_devices(3)" in str(e) and "JAX_NUM_CPU_DEVICES=3" in str(e)
    params = plant_files.load_params()
    ctrl, s0, x_ref = build("arc1", "fast-p2p", params, duration=0.2)
    B = 3  # odd: the 2-device run pads one row
    keys = jax.random.split(jax.random.PRNGKey(0), B)
    noise = jax.vmap(lambda k: sensors.make_noise(k, x_ref.shape[0]))(keys)
    pay = jnp.array([0.0, 20.0, 45.0])
    one = lambda p, n: rollout(ctrl, params._replace(payload_kg=p), s0, x_ref, n, record=False)[1]
    two = shard_vmap(one)
    m2 = two(pay, noise)
    assert two.mesh.devices.size == 2
    m1 = shard_vmap(one, batch_mesh(jax.devices()[:1]))(pay, noise)
    ref = jax.jit(jax.vmap(one))(pay, noise)
    np.savez(sys.argv[1], two=np.asarray(m2.max_error), one=np.asarray(m1.max_error),
             ref=np.asarray(ref.max_error), rms2=np.asarray(m2.rms_error),
             rms_ref=np.asarray(ref.rms_error))
""")


def test_two_cpu_devices_shard_a_batch_with_padding(tmp_path):
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    env.pop("JAX_NUM_CPU_DEVICES", None)
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    out = tmp_path / "m.npz"
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(out)], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with np.load(out) as z:
        assert z["two"].shape == (3,)
        # Each device runs the same per-row program, so sharding changes no number beyond
        # rounding (XLA may vectorise a different block width differently).
        np.testing.assert_allclose(z["two"], z["ref"], rtol=1e-12, atol=0)
        np.testing.assert_allclose(z["rms2"], z["rms_ref"], rtol=1e-12, atol=0)
        np.testing.assert_array_equal(z["one"], z["ref"])
        assert z["ref"][2] != z["ref"][0]  # the payload matters: rows are not all alike
