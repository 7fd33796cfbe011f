"""A missing sample (a non-finite observation) is treated as missing: the Kalman filter skips its update, the
ENC-DEC encoder holds the last value, and an MPC closed loop with one dropped reading never falls back."""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbc.control import Status, run_closed_loop
from jbc.control.mpc import MpcController
from jbc.models import enc_dec as ed
from jbc.models.linear import LinearStateSpace, filter_state
from jbc.models.protocol import MODEL_CHANNELS, fill_missing
from jbc.models.scaling import Standardizer
from jbc.sims.plant import JaxPlant
from jbc.solvers import SqpSettings
from tests.helpers import const_weather, synthetic_lss_nl

H, N_PAST = 8, 4  # as tests/test_mpc.py, so that the SQP's programs compile once for both modules
N_BLOCKS, DROP = 6, 2  # recorded blocks; the recorded block whose observation lacks a sample


def _reference_filter(model, u, y):
    """The innovation filter in NumPy, each step with the missing outputs' rows of C, D and columns of K
    deleted."""
    A, B, C, D, K = (np.asarray(getattr(model, k)) for k in "ABCDK")
    x = np.zeros(A.shape[0])
    for u_k, y_k in zip(u, y):
        o = np.isfinite(y_k)
        x = A @ x + B @ u_k + K[:, o] @ (y_k[o] - C[o] @ x - D[o] @ u_k)
    return x


def test_the_kalman_update_with_a_missing_channel_is_the_update_without_its_row():
    rng = np.random.default_rng(0)
    n, m, p, T = 3, 2, 4, 10
    model = LinearStateSpace(*(jnp.asarray(a) for a in (0.5 * rng.normal(size=(n, n)), rng.normal(size=(n, m)),
                                                        rng.normal(size=(p, n)), rng.normal(size=(p, m)),
                                                        0.3 * rng.normal(size=(n, p)))))
    u, y = rng.normal(size=(T, m)), rng.normal(size=(T, p))
    gappy = y.copy()
    gappy[4, 1] = np.nan
    gappy[7, [0, 2]] = np.nan
    gappy[8] = np.nan  # every output missing: the model's own prediction
    run = jax.jit(filter_state)
    np.testing.assert_allclose(run(model, u, gappy), _reference_filter(model, u, gappy), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(run(model, u, y), _reference_filter(model, u, y), rtol=1e-12, atol=1e-12)
    # the gaps reach neither the state nor its gradients
    grads = jax.grad(lambda mdl: jnp.sum(filter_state(mdl, u, gappy)))(model)
    assert all(np.isfinite(np.asarray(g)).all() for g in jax.tree_util.tree_leaves(grads))


def test_fill_missing_holds_the_last_observed_value_of_each_column():
    x = jnp.asarray([[1.0, np.nan], [np.nan, 5.0], [np.nan, np.nan], [4.0, 6.0]])
    filled = jax.jit(fill_missing)(x, jnp.isfinite(x))
    np.testing.assert_array_equal(filled, [[1.0, 0.0], [1.0, 5.0], [1.0, 5.0], [4.0, 6.0]])


@pytest.fixture(scope="module")
def past():
    rng = np.random.default_rng(1)
    u = np.array([21.0] * 4 + [40.0] * 4 + [50.0, 100.0, 9.0, 70.0]) + rng.normal(0.0, 0.5, (6, 12))
    return np.concatenate([u, 21.0 + 0.3 * rng.normal(size=(6, 8)), np.full((6, 1), 3.0)], axis=1)


def _with(past, row, channel, value=np.nan):
    out = past.copy()
    out[row, MODEL_CHANNELS.index(channel)] = value
    return jnp.asarray(out)


def test_lss_nl_skips_a_missing_output_and_holds_a_missing_input(past):
    model = synthetic_lss_nl(0)
    init = jax.jit(lambda p: model.init_state(p))
    x = init(jnp.asarray(past))
    x_gap = init(_with(past, 3, "t_zone_1"))
    assert np.isfinite(np.asarray(x_gap)).all() and not np.allclose(x_gap, x)
    # the missing output's step is the filter with its row removed (in the model's standardised units)
    u_s = (past[:, :12] - np.asarray(model.u_scaler.mean)) / np.asarray(model.u_scaler.scale)
    y_s = (np.asarray(_with(past, 3, "t_zone_1"))[:, 12:20] - np.asarray(model.y_scaler.mean)) \
        / np.asarray(model.y_scaler.scale)
    np.testing.assert_allclose(x_gap, _reference_filter(model.linear, u_s, y_s), rtol=1e-12, atol=1e-12)
    # p_th is not read; a missing input holds its last observed value
    np.testing.assert_array_equal(init(_with(past, 5, "p_th")), x)
    np.testing.assert_array_equal(init(_with(past, 4, "t_out")), init(_with(past, 4, "t_out", past[3, 10])))


@pytest.fixture(scope="module")
def enc_dec_model():
    """A tiny untrained ENC-DEC (float64, as the MPC runs it) with the channels' plausible means and scales."""
    mean = np.concatenate([[22.0] * 4 + [38.7] * 4 + [47.5, 127.0, 9.8, 71.6], [21.7] * 8, [3.0]])
    scale = np.concatenate([[1.3] * 4 + [2.4] * 4 + [3.2, 189.0, 3.6, 12.4], [1.0] * 8, [2.0]])
    scaler = Standardizer(jnp.asarray(mean, jnp.float32), jnp.asarray(scale, jnp.float32))
    return ed.init_enc_dec(jax.random.key(3), scaler, config=ed.EncDecConfig(hidden=8, mlp=(8,)),
                           n_past=N_PAST).astype(jnp.float64)


def test_enc_dec_reads_a_missing_sample_as_its_last_observed_value(enc_dec_model, past):
    model = enc_dec_model
    init = jax.jit(lambda p: model.init_state(p))
    leaves = lambda s: np.concatenate([np.asarray(s.c), np.asarray(s.h)])  # noqa: E731
    k, j = 4, MODEL_CHANNELS.index("p_th")
    np.testing.assert_array_equal(leaves(init(_with(past, k, "p_th"))),
                                  leaves(init(_with(past, k, "p_th", past[k - 1, j]))))
    # before any observation of its channel: the training mean
    gappy = np.array(past)
    gappy[:, MODEL_CHANNELS.index("t_zone_1")] = np.nan
    mean = float(model.scaler.mean[MODEL_CHANNELS.index("t_zone_1")])
    np.testing.assert_array_equal(leaves(init(jnp.asarray(gappy))),
                                  leaves(init(_with(past, slice(None), "t_zone_1", mean))))
    grads = jax.grad(lambda p: jnp.sum(model.replace(params=p).init_state(_with(past, k, "p_th")).h))(model.params)
    assert all(np.isfinite(np.asarray(g)).all() for g in jax.tree_util.tree_leaves(grads))


class DropsOneSample:
    """``inner`` (an MPC) seeing, at one block, an observation whose ``channel`` is NaN (a dropped reading)."""

    def __init__(self, inner, at, channel):
        self.inner, self.at, self.channel, self.calls = inner, at, channel, 0
        self.name, self.horizon, self.jittable, self.admissible = inner.name, inner.horizon, False, inner.admissible

    def init(self):
        return self.inner.init()

    def act(self, state, obs, forecast):
        self.calls += 1
        if self.calls == self.at:
            obs = obs.replace(values=obs.values.at[obs.channels.index(self.channel)].set(jnp.nan))
        return self.inner.act(state, obs, forecast)


@pytest.mark.parametrize("case", ["lss_nl t_zone_1", "enc_dec p_th"])
def test_one_dropped_reading_costs_no_fallback_in_closed_loop(case, enc_dec_model):
    """Before, the NaN stayed in the MPC's past for n_past blocks, and each of them fell back."""
    model, channel = case.split()
    if model == "lss_nl":
        ctl = MpcController(synthetic_lss_nl(0), horizon=H, n_past=N_PAST, settings=SqpSettings(max_iter=4))
    else:
        ctl = MpcController(enc_dec_model, horizon=H, n_past=N_PAST,
                            settings=SqpSettings(max_iter=4, qp_form="condensed"))
    # call N_PAST + DROP + 1 decides recorded block DROP (the warm-up's N_PAST blocks come first)
    dropping = DropsOneSample(ctl, at=N_PAST + DROP + 1, channel=channel)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no fallback warning
        res = run_closed_loop(dropping, JaxPlant(), const_weather(t_out=6.0, days=3, start="2017-02-01"),
                              start="2017-02-02", n_blocks=N_BLOCKS, warmup_blocks=N_PAST)
    tr = res.trajectory
    assert res.n_fallback == 0 and np.all(np.asarray(tr["status"]) == Status.OK)
    np.testing.assert_array_equal(np.asarray(tr["n_missing"]), np.eye(N_BLOCKS)[DROP])  # the step's flag
