"""Instances split over devices (`jbc.sharding`): the same numbers as on one device, on two CPU devices."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax.numpy as jnp
import pytest

from jbc.sharding import shard_instances

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent("""
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp, numpy as np
    from jbc.models.lss_nl import stack
    from jbc.sharding import shard_instances
    from tests.helpers import synthetic_lss_nl

    assert len(jax.devices()) == 2, jax.devices()
    models = stack([synthetic_lss_nl(s) for s in range(4)])
    x0 = jnp.zeros(4)
    u = jnp.tile(jnp.array([20.0] * 4 + [40.0] * 4 + [50.0, 100.0, 8.0, 70.0]), (24, 1))
    f = jax.jit(jax.vmap(lambda m: m.predict(x0, u)))
    one = f(models)  # on the default device
    two = f(shard_instances(models))
    assert {d.id for d in two[0].sharding.device_set} == {0, 1}, two[0].sharding
    assert all(np.array_equal(a, b) for a, b in zip(one, two))
    print("ok")
""")


def test_four_models_on_two_cpu_devices_give_one_devices_numbers():
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2", "JAX_PLATFORMS": "cpu",
           "PYTHONPATH": str(ROOT)}
    done = subprocess.run([sys.executable, "-c", SCRIPT], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0 and done.stdout.strip().endswith("ok"), done.stderr[-2000:]


CLOSED_LOOPS = textwrap.dedent("""
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    from jbc.control import JitMpcController, run_closed_loops
    from jbc.sims.plant import JaxPlant
    from jbc.solvers import SqpSettings
    from tests.helpers import const_weather, synthetic_lss_nl

    assert len(jax.devices()) == 2, jax.devices()
    w = const_weather(t_out=6.0, days=3, start="2017-02-01")
    cs = [JitMpcController(synthetic_lss_nl(s), horizon=8, n_past=4, settings=SqpSettings(max_iter=4))
          for s in (0, 1)]
    run = dict(start="2017-02-02", n_blocks=24, warmup_blocks=4)
    two = run_closed_loops(cs, JaxPlant(), w, **run)  # the batch split over both devices
    one = run_closed_loops(cs, JaxPlant(), w, devices=jax.devices()[:1], **run)
    for a, b in zip(one, two):
        keep = [i for i, c in enumerate(a.trajectory.channels) if c != "solve_time_s"]
        va, vb = np.asarray(a.trajectory.values)[:, keep], np.asarray(b.trajectory.values)[:, keep]
        assert np.allclose(va, vb, rtol=1e-6, atol=1e-6, equal_nan=True), np.nanmax(np.abs(va - vb))
    print("ok")
""")


@pytest.mark.slow  # a closed-loop MPC compiled twice in a subprocess (1-2 min)
def test_mpc_closed_loops_split_over_two_cpu_devices_give_one_devices_numbers():
    """`run_closed_loops` with the batch sharded over two devices against one device (1e-6: another
    partitioning of the same arithmetic through a switching plant; measured 8e-8 over a day)."""
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2", "JAX_PLATFORMS": "cpu",
           "PYTHONPATH": str(ROOT)}
    done = subprocess.run([sys.executable, "-c", CLOSED_LOOPS], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0 and done.stdout.strip().endswith("ok"), done.stderr[-2000:]


def test_stacks_that_do_not_split_are_refused():
    with pytest.raises(ValueError, match="leading sizes"):
        shard_instances({"a": jnp.zeros((2, 3)), "b": jnp.zeros((3,))})
    with pytest.raises(ValueError, match="and scalars"):
        shard_instances({"a": jnp.zeros((2, 3)), "b": jnp.zeros(())})
    assert shard_instances(jnp.arange(3.0)).shape == (3,)  # one device: anything splits
