"""The oracle predictor (the relaxed JAX plant, its state known): against the exact plant, its Jacobians against
finite differences, and the oracle MPC in closed loop."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbc import signals
from jbc.constraints import SAFE_ACTION
from jbc.control import Status, run_closed_loop
from jbc.control.runner import start_seconds
from jbc.experiments.mpc_runs import oracle_controller
from jbc.control.oracle import Oracle, oracle_for_run
from jbc.sims.interface import CONTROL_STEP_S, FORECAST_CHANNELS
from jbc.sims.plant import JaxPlant, simulate
from tests.helpers import const_weather

N = 48  # blocks of open loop compared with the exact plant


@pytest.fixture(scope="module")
def case():
    """A weather, its run start, the oracle of a run of ``N`` blocks, and a varied control sequence."""
    w = const_weather(t_out=6.0, days=3, start="2017-02-01")
    t0 = start_seconds("2017-02-02", w)
    plant = JaxPlant()
    oracle = oracle_for_run(plant, w, t0, N, horizon=N)
    episode = plant.reset(w, t0, N, horizon=N)
    rng = np.random.default_rng(0)
    u = np.tile(SAFE_ACTION, (N, 1))
    u[:, :4] = rng.uniform(19.5, 22.0, (N, 4)).round(1)
    u[:, 8] = rng.uniform(42.0, 54.0, N).round(1)
    u[:, 4:8] = np.minimum(rng.uniform(36.0, 48.0, (N, 4)), u[:, 8:9] - 5.0)
    fc = np.asarray(episode.forecast)[:N]
    u_nc = fc[:, [FORECAST_CHANNELS.index(c) for c in signals.DISTURBANCES]]
    return w, t0, plant, oracle, episode, jnp.asarray(u), jnp.asarray(u_nc)


def test_the_oracle_follows_the_exact_plant(case):
    """Relaxed switching is not exact: zones within 0.5 K (measured 0.16 K mean over a day of RB 19.5 in
    February), thermal power within 10 % on average (measured 1.5 %)."""
    _, t0, plant, oracle, episode, u, u_nc = case
    _, traj = simulate(plant.params, episode.state, u, episode.inputs.isel(0, 5 * N))
    y, z = jax.jit(oracle.predict)(oracle.observe(episode.state, t0), jnp.concatenate([u, u_nc], axis=1))
    y_true, z_true = np.asarray(traj.array(signals.OUTPUTS)), np.asarray(traj.array(("p_th",)))
    assert np.abs(np.asarray(y) - y_true).mean() < 0.3
    assert np.abs(np.asarray(y) - y_true).max() < 1.0
    assert abs(float(z.mean()) - z_true.mean()) < 0.1 * z_true.mean()


def test_the_oracle_state_is_where_the_run_is(case):
    """Observed one block later, the oracle predicts from that block's drivers: as the plant does."""
    _, t0, plant, oracle, episode, u, u_nc = case
    state, _ = plant.advance(episode.inputs, episode.state, u[0], 0)
    x1 = oracle.observe(state, t0 + CONTROL_STEP_S)
    assert float(x1.block) == 1.0
    inputs = jnp.concatenate([u, u_nc], axis=1)
    predict = jax.jit(oracle.predict)  # one program: three blocks from each state
    # from the exact state after block 0 against the oracle's own block 0: the same drivers of block 1
    y1, _ = predict(x1, inputs[1:4])
    y0, _ = predict(oracle.observe(episode.state, t0), inputs[:3])
    np.testing.assert_allclose(np.asarray(y1[:2]), np.asarray(y0[1:]), atol=0.3)
    shifted, _ = predict(x1.replace(block=x1.block + 40), inputs[1:4])  # drivers 10 h later
    assert not np.allclose(np.asarray(shifted), np.asarray(y1), atol=1e-9)


def test_oracle_jacobians_match_finite_differences(case):
    """``d sum(p_th) / d u_c`` over 8 blocks: forward mode against central differences (step 1e-4 K; the
    relaxed plant is smooth, so they agree to 1e-5 relative of the largest entry)."""
    _, t0, _, oracle, episode, u, u_nc = case
    x0 = oracle.observe(episode.state, t0)

    def total(uc):
        return jnp.sum(oracle.predict(x0, jnp.concatenate([uc, u_nc[:8]], axis=1))[1])

    g = jax.jit(jax.jacfwd(total))(u[:8])
    scale = float(jnp.abs(g).max())
    total = jax.jit(total)
    for k, j in ((0, 8), (2, 0), (3, 4), (6, 8)):
        e = jnp.zeros_like(u[:8]).at[k, j].set(1e-4)
        fd = (total(u[:8] + e) - total(u[:8] - e)) / 2e-4
        assert abs(float(g[k, j]) - float(fd)) < 1e-5 * scale, (k, j)


def test_the_oracle_refuses_what_it_cannot_be(case):
    w, t0, plant, oracle, *_ = case
    with pytest.raises(ValueError, match="reads the plant's own state"):
        oracle.init_state(jnp.zeros((4, 21)))
    with pytest.raises(ValueError, match="plant_state"):
        oracle.observe(None, t0)
    with pytest.raises(ValueError, match="switch_width_k"):
        Oracle(plant.params, oracle.drivers, oracle.t0_s, oracle.n_blocks)
    with pytest.raises(ValueError, match="tank_width_k"):
        oracle_for_run(plant, w, t0, 4, tank_width_k=0.0)
    with pytest.raises(ValueError, match="JAX plant"):
        oracle_for_run(object(), w, t0, 4)


@pytest.mark.parametrize("curvature", [pytest.param("bfgs"), pytest.param("exact", marks=pytest.mark.slow)])
def test_the_oracle_mpc_in_closed_loop(curvature):
    """Four blocks of the oracle MPC: every step solved, its applied blocks' thermal power near what the plant did.
    With the oracle's own curvature (exact: 1.5x the time, measured, for the relaxed plant's Hessians) behind
    ``slow``; the exact curvature's SQP is tested on its own in test_sqp."""
    w = const_weather(t_out=6.0, days=3, start="2017-02-01")
    plant = JaxPlant()
    _, ctl = oracle_controller(plant, w, start="2017-02-02", days=4 / 96, warmup_days=0, horizon=8, max_iter=4,
                               curvature=curvature)
    res = run_closed_loop(ctl, plant, w, start="2017-02-02", n_blocks=4)
    tr = res.trajectory
    assert res.n_fallback == 0 and res.n_projected == 0
    assert (np.asarray(tr["status"]) == Status.OK).all()
    # block by block the exact heat pump cycles on and off where the relaxed one runs part load (4.8 kW
    # against 9.4 kW predicted, measured): compare the mean over the four blocks
    predicted, realised = float(np.mean(tr["predicted_p_th"])), float(np.mean(tr["p_th"]))
    assert abs(predicted - realised) < 0.25 * realised
