"""The jittable MPC (`jbc.control.mpc_jit`) and closed loops under vmap (`jbc.control.batch`): half a day on
the JAX plant, two instances in one program, against the host MPC one by one; resume; refused batches."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from jbc.control import JitMpcController, MpcController, Status, rule_based, run_closed_loop, run_closed_loops
from jbc.sims.plant import JaxPlant
from jbc.solvers import RiccatiBackend, SqpSettings
from tests.helpers import assert_allclose, const_weather, synthetic_lss_nl

H, N_PAST = 8, 4
SETTINGS = SqpSettings(max_iter=4)
RUN = dict(start="2017-02-02", n_blocks=48, warmup_blocks=N_PAST)
EVERY = 20  # chunks of 20, 20 and 12 blocks: the last one runs the same program with its tail skipped


@pytest.fixture(scope="module")
def weather():
    return const_weather(t_out=6.0, days=3, start="2017-02-01")


@pytest.fixture(scope="module")
def models():
    return [synthetic_lss_nl(0), synthetic_lss_nl(1)]


@pytest.fixture(scope="module")
def batch(models, weather, tmp_path_factory):
    """Both models' MPCs, half a day each, as one program, checkpointed every `EVERY` blocks."""
    ckpt = tmp_path_factory.mktemp("batch") / "batch.checkpoint.h5"
    controllers = [JitMpcController(m, horizon=H, n_past=N_PAST, settings=SETTINGS, label=f"MPC {i}")
                   for i, m in enumerate(models)]
    results = run_closed_loops(controllers, JaxPlant(), weather, checkpoint=ckpt, checkpoint_every=EVERY, **RUN)
    return controllers, results, ckpt


def test_each_instance_of_the_batch_is_the_host_mpc_run_alone(batch, models, weather):
    """Each instance against `MpcController` through the same QP solver (`RiccatiBackend`) in the runner's
    Python loop: the same plans and plant to 1e-6 over the half day (measured 1e-7: the same arithmetic in
    another order, through a switching plant), the same statuses and records."""
    controllers, results, _ = batch
    for i, (model, res) in enumerate(zip(models, results)):
        host = run_closed_loop(MpcController(model, horizon=H, n_past=N_PAST,
                                             settings=dataclasses.replace(SETTINGS, backend=RiccatiBackend())),
                               JaxPlant(), weather, **RUN)
        a, b = res.trajectory, host.trajectory
        assert a.channels == b.channels and res.trajectory.start_s == host.trajectory.start_s
        assert np.array_equal(np.asarray(a["status"]), np.asarray(b["status"]))
        assert np.all(np.asarray(a["status"]) == Status.OK) and res.n_fallback == 0
        for name in a.channels:
            if name != "solve_time_s":
                assert_allclose(a[name], b[name], rtol=1e-6, atol=1e-6, err_msg=f"instance {i}: {name}")
        assert res.controller_state.has_plan and int(res.controller_state.n_seen) == N_PAST + 48
        assert controllers[i].name == f"MPC {i}"


def test_a_batch_resumes_from_its_checkpoint(batch, weather):
    """Run again with the same arguments, the finished checkpoint gives the same trajectories; other arguments
    refuse it."""
    controllers, results, ckpt = batch
    again = run_closed_loops(controllers, JaxPlant(), weather, checkpoint=ckpt, checkpoint_every=EVERY, **RUN)
    for r, s in zip(results, again):
        assert np.array_equal(np.asarray(r.trajectory.values), np.asarray(s.trajectory.values), equal_nan=True)
    with pytest.raises(ValueError, match="different run"):
        run_closed_loops(controllers[::-1], JaxPlant(), weather, checkpoint=ckpt, checkpoint_every=EVERY, **RUN)


def test_batches_that_cannot_be_one_program_are_refused(models, weather):
    a = JitMpcController(models[0], horizon=H, n_past=N_PAST, settings=SETTINGS)
    with pytest.raises(ValueError, match="differs in structure"):
        run_closed_loops([a, dataclasses.replace(a, settings=SqpSettings(max_iter=3))], JaxPlant(), weather, **RUN)
    with pytest.raises(ValueError, match="not jittable"):
        run_closed_loops([a, MpcController(models[0], horizon=H, n_past=N_PAST)], JaxPlant(), weather, **RUN)
    with pytest.raises(ValueError, match="at least one"):
        run_closed_loops([], JaxPlant(), weather, **RUN)


def test_bad_jitted_controllers_are_refused(models):
    with pytest.raises(ValueError, match="qp_form"):
        JitMpcController(models[0], settings=SqpSettings(qp_form="condensed"))
    with pytest.raises(ValueError, match="predictor"):
        JitMpcController(jnp.zeros(3))
    with pytest.raises(ValueError, match="horizon"):
        JitMpcController(models[0], horizon=0)
    with pytest.raises(ValueError, match="fallback"):
        JitMpcController(models[0], fallback="RB 20")
    assert JitMpcController(models[0], fallback=rule_based(19.5)).name == "MPC"
