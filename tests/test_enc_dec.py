"""ENC-DEC: the predictor protocol under jit/vmap/jacfwd, files, and training (vmap, resume, early stopping).

Sizes are tiny (hidden 8) so that every compiled program is small; the
float32 tolerances (1e-5 relative) are a few float32 roundings of values of
order 1, for programs that batch the same arithmetic differently (``vmap``).
"""

from __future__ import annotations

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbc.models import RecurrentPredictor, load_model
from jbc.models import enc_dec as ed
from jbc.models.enc_dec_training import TrainSettings, train_enc_dec
from jbc.models.protocol import MODEL_CHANNELS
from jbc.models.scaling import Standardizer
from jbc.signals import Trajectory

CFG = ed.EncDecConfig(hidden=8, mlp=(8,))
SCALER = Standardizer(jnp.linspace(0.0, 20.0, 21, dtype=jnp.float32), jnp.linspace(1.0, 3.0, 21, dtype=jnp.float32))


# one compiled program per function and model shape for the whole module (eager calls would compile each scan)
_forecast = jax.jit(lambda m, past, u: m.predict(m.init_state(past), u))
_step = jax.jit(lambda m, s, u: m.step(s, u))


@pytest.fixture(scope="module")
def model():
    return ed.init_enc_dec(jax.random.key(3), SCALER, config=CFG, n_past=6).astype(jnp.float64)


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    past = jnp.asarray(rng.normal(10.0, 3.0, (10, 21)))
    u = jnp.asarray(rng.normal(10.0, 3.0, (5, 12)))
    return past, u


def test_enc_dec_is_a_recurrent_predictor_whose_predict_is_its_step_scanned(model, data):
    past, u = data
    assert isinstance(model, RecurrentPredictor)
    state = model.init_state(past)
    y, z = model.predict(state, u)  # eager
    assert y.shape == (5, 8) and z.shape == (5, 1) and y.dtype == jnp.float64
    s, ys, zs = state, [], []
    for k in range(5):
        s, yk, zk = _step(model, s, u[k])
        ys.append(yk), zs.append(zk)
    np.testing.assert_allclose(np.stack(ys), y, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.stack(zs), z, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(_forecast(model, past, u)[0], y, rtol=1e-12, atol=1e-12)


def test_the_encoder_reads_only_its_last_n_past_rows(model, data):
    past, u = data
    full = _forecast(model, past, u)[0]
    np.testing.assert_array_equal(_forecast(model, past[-6:], u)[0], full)
    changed = past.at[0].set(1e3)  # before the encoder's window: no effect
    np.testing.assert_array_equal(_forecast(model, changed, u)[0], full)
    with pytest.raises(ValueError, match="at least n_past = 6 rows"):
        model.init_state(past[-5:])
    with pytest.raises(ValueError, match=r"past: expected shape \[n, 21\]"):
        model.init_state(past[:, :20])
    with pytest.raises(ValueError, match=r"u_future: expected shape \[H, 12\]"):
        model.predict(model.init_state(past), u[:, :9])


def test_jacobian_in_u_future_matches_central_differences(model, data):
    past, u = data
    outputs = jax.jit(lambda v: jnp.concatenate(_forecast(model, past, v), axis=-1))
    jac = jax.jit(jax.jacfwd(outputs))(u)  # [5, 9, 5, 12]
    h = 1e-6
    for k, j in [(0, 0), (2, 8), (4, 11)]:
        e = jnp.zeros_like(u).at[k, j].set(h)
        fd = outputs(u + e) - outputs(u - e)
        # central differences of a smooth float64 function: error O(h^2) plus rounding 1e-16 / h
        np.testing.assert_allclose(jac[:, :, k, j], fd / (2 * h), rtol=1e-6, atol=1e-8)
    assert np.all(np.asarray(jac[:2, :, 2:, :]) == 0.0)  # causal: no block depends on later inputs


def test_vmap_over_stacked_instances_of_different_encoder_lengths_equals_a_loop(data):
    past, u = data
    models = [ed.init_enc_dec(jax.random.key(i), SCALER, config=CFG, n_past=n) for i, n in enumerate((3, 9))]
    stacked = ed.stack(models)
    batched = jax.jit(jax.vmap(lambda m: _forecast(m, past, u)[0]))(stacked)
    for i, m in enumerate(models):
        np.testing.assert_allclose(batched[i], _forecast(m, past, u)[0], rtol=1e-5, atol=1e-5)
    back = ed.unstack(stacked)
    assert [int(m.n_past) for m in back] == [3, 9]
    with pytest.raises(ValueError, match="different configurations"):
        ed.stack([models[0], ed.init_enc_dec(jax.random.key(0), SCALER, config=ed.EncDecConfig(hidden=4))])


def test_bad_models_are_refused_naming_the_field():
    good = ed.init_enc_dec(jax.random.key(0), SCALER, config=CFG)
    with pytest.raises(ValueError, match="EncDecConfig.hidden"):
        ed.EncDecConfig(hidden=0)
    with pytest.raises(ValueError, match="EncDecConfig.activation"):
        ed.EncDecConfig(activation="sigmoidal")
    with pytest.raises(ValueError, match="EncDec.scaler"):
        good.replace(scaler=Standardizer(jnp.zeros(20), jnp.ones(20)))
    with pytest.raises(ValueError, match=r"EncDec.params\['head'\]\['out'\]\['kernel'\]: expected shape"):
        good.replace(params={**good.params, "head": {**good.params["head"], "out": {
            "kernel": jnp.zeros((7, 9)), "bias": jnp.zeros(9)}}})
    with pytest.raises(ValueError, match="finite"):
        good.replace(params=jax.tree_util.tree_map(lambda a: a * jnp.nan, good.params))
    with pytest.raises(ValueError, match="n_past"):
        ed.init_enc_dec(jax.random.key(0), SCALER, config=CFG, n_past=0)


def test_files_round_trip_and_damaged_or_foreign_files_are_refused(tmp_path, model, data):
    past, u = data
    path = tmp_path / "m.h5"
    ed.save_enc_dec(model, path, metadata={"seed": 3})
    loaded, meta = load_model(path)
    assert isinstance(loaded, ed.EncDec) and meta == {"seed": 3} and loaded.config == CFG
    np.testing.assert_array_equal(_forecast(loaded, past, u)[0], _forecast(model, past, u)[0])
    with h5py.File(path, "r+") as f:
        ds = f["params"]["['decoder']['hi']['kernel']"]
        ds[0, 0] = ds[0, 0] + 1.0
    with pytest.raises(ValueError, match=r"hi'\]\['kernel'\]' fails its checksum"):
        load_model(path)
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f.attrs["format"] = "someone.else"
    with pytest.raises(ValueError, match="expected a jbc model file"):
        load_model(tmp_path / "other.h5")
    with pytest.raises(ValueError, match="a stack"):
        ed.save_enc_dec(ed.stack([model, model]), tmp_path / "s.h5")


# -- training ---------------------------------------------------------------------------------------------

# one decoding length: one compiled training program per instance count (the draw is tested on its own)
TINY = TrainSettings(iterations=12, batch=8, learning_rate=1e-2, decode_lengths=(3,), validation_length=3,
                     validation_windows=8, eval_every=4, patience=100)


@pytest.fixture(scope="module")
def series() -> Trajectory:
    """Ten days of a smooth, learnable system: y follows u through a first-order lag, p_th from u."""
    rng = np.random.default_rng(1)
    T = 960
    u = np.cumsum(rng.normal(0.0, 0.3, (T, 12)), axis=0) * 0.2 + 20.0
    y = np.zeros((T, 8))
    y[0] = 20.0
    for t in range(1, T):
        y[t] = 0.9 * y[t - 1] + 0.1 * u[t, :8]
    z = 5.0 + 0.5 * (u[:, 8:9] - 20.0)
    cols = {c: v for c, v in zip(MODEL_CHANNELS, np.concatenate([u, y, z], axis=1).T)}
    return Trajectory.from_columns(cols, start_s=0.0, step_s=900.0)


def _same(a, b, rtol):
    for x, y in zip(jax.tree_util.tree_leaves(a.params), jax.tree_util.tree_leaves(b.params)):
        np.testing.assert_allclose(x, y, rtol=rtol, atol=rtol)


@pytest.fixture(scope="module")
def pair(series, tmp_path_factory):
    ck = tmp_path_factory.mktemp("train") / "ck.h5"
    return train_enc_dec(series, seeds=(0, 1), n_past=[4, 6], config=CFG, settings=TINY, checkpoint=ck,
                         progress=False), ck


def test_training_lowers_the_validation_loss_and_keeps_each_best(pair):
    trained, _ = pair
    val = trained.history["val_loss"]
    assert val.shape == (3, 2) and np.all(val[-1] < val[0])
    assert trained.iterations == 12 and trained.stopped == "iterations"
    assert trained.best_iteration == [4 * (int(np.argmin(val[:, i])) + 1) for i in range(2)]
    assert [int(m.n_past) for m in trained.models] == [4, 6]
    assert trained.models[0].params["head"]["out"]["kernel"].dtype == jnp.float32


def test_instances_under_vmap_train_as_each_alone(series, pair):
    trained, _ = pair
    alone = train_enc_dec(series, seeds=(1,), n_past=6, config=CFG, settings=TINY, progress=False)
    _same(alone.models[0], trained.models[1], 1e-4)


def test_a_training_resumed_from_its_checkpoint_reaches_the_same_parameters(series, pair, tmp_path):
    trained, _ = pair
    ck = tmp_path / "ck.h5"
    first = train_enc_dec(series, seeds=(0, 1), n_past=[4, 6], config=CFG,
                          settings=TrainSettings(**{**TINY.as_dict(), "decode_lengths": (3,), "iterations": 8}),
                          checkpoint=ck, progress=False)
    assert first.iterations == 8
    resumed = train_enc_dec(series, seeds=(0, 1), n_past=[4, 6], config=CFG, settings=TINY, checkpoint=ck,
                            progress=False)
    for a, b in zip(resumed.models, trained.models):
        _same(a, b, 0.0)
    np.testing.assert_array_equal(resumed.history["val_loss"], trained.history["val_loss"])
    with pytest.raises(ValueError, match="of another training"):
        train_enc_dec(series, seeds=(0, 2), n_past=[4, 6], config=CFG, settings=TINY, checkpoint=ck, progress=False)


def test_the_decoding_length_is_drawn_from_the_set_as_a_function_of_the_iteration():
    s = TrainSettings()
    draws = [s.decode_length(i) for i in range(2000)]
    assert set(draws) == set(s.decode_lengths)  # each of the 11 about 180 times
    assert draws == [TrainSettings().decode_length(i) for i in range(2000)]
    assert draws != [TrainSettings(length_seed=1).decode_length(i) for i in range(2000)]


def test_early_stopping_and_bad_arguments(series):
    # steps too small to change the validation loss: no improvement after the first validation (iteration 4)
    s = TrainSettings(**{**TINY.as_dict(), "decode_lengths": (3,), "learning_rate": 1e-12, "patience": 2,
                         "iterations": 40})  # shapes as in the other tests: the programs are compiled already
    t = train_enc_dec(series, seeds=(0, 1), n_past=[4, 6], config=CFG, settings=s, progress=False)
    assert t.stopped == "patience" and t.iterations == 12 and t.best_iteration == [4, 4]
    with pytest.raises(ValueError, match="TrainSettings.batch"):
        TrainSettings(batch=0)
    with pytest.raises(ValueError, match="too few"):
        train_enc_dec(series.isel(0, 200), seeds=(0,), config=CFG, settings=TINY, progress=False)
    with pytest.raises(ValueError, match="seeds"):
        train_enc_dec(series, seeds=(1, 1), config=CFG, settings=TINY, progress=False)


def test_jbc_mpc_builds_the_enc_dec_controller_with_condensed_qps(tmp_path, model):
    from jbc.experiments.mpc_runs import mpc_controller

    path = tmp_path / "enc_dec1.h5"
    ed.save_enc_dec(model, path)
    label, controller = mpc_controller(path, backoff_k=1.0, power_bias_blocks=0)
    assert label == "mpc_enc_dec1_backoff1"
    # without settings, the ENC-DEC family's (jbc._limits.MPC_SETTINGS)
    label, chosen = mpc_controller(path)
    assert label == "mpc_enc_dec1_backoff0_3_bias96"
    assert (chosen.config.backoff_k, chosen.power_bias_blocks, chosen.settings.curvature,
            chosen.settings.max_iter) == (0.3, 96, "bfgs", 12)
    assert controller.predictor.params["head"]["out"]["kernel"].dtype == jnp.float64  # the SQP's precision
    s = controller.settings
    assert (s.qp_form, s.reduced_order, s.jacobian_lags, s.backend.direct_solve_method) == \
        ("condensed", 16, None, "faer")
    _, whole = mpc_controller(path, jacobian_lags=None)
    assert (whole.settings.jacobian_lags, whole.settings.reduced_order) == (None, None)
    _, lags = mpc_controller(path, jacobian_lags=32)
    assert (lags.settings.jacobian_lags, lags.settings.reduced_order) == (32, None)


def test_the_balanced_reduction_of_the_decoder_is_exact_at_its_state_size(model):
    """The decoder's state (2 x 8) reduced to 16 states keeps its whole-horizon Jacobian (to 1e-7);
    its Hankel singular values fall fast, so 4 states keep it within 1e-3 of its largest entry."""
    from jbc.solvers.linearize import Linearization, chain, horizon_linearize
    from jbc.solvers.reduction import reduced_linearize
    from tests.helpers import synthetic_problem

    problem = synthetic_problem(model, 12)
    u = jnp.asarray(np.tile([21.0] * 4 + [40.0] * 4 + [50.0], (12, 1)))
    hl = jax.jit(horizon_linearize)(problem, u)
    J = np.concatenate([hl.gy, hl.gz], axis=1)
    errors = {}
    for order in (16, 4):
        red, _ = jax.jit(reduced_linearize, static_argnums=(2, 3))(problem, u, order, 16)
        lin = Linearization(None, red.a, red.b, None, red.c[:, :8], red.d[:, :8], None, red.c[:, 8:9],
                            red.d[:, 8:9], None, red.c[:, 9:], red.d[:, 9:])
        errors[order] = np.abs(np.concatenate(jax.jit(chain)(lin), axis=1) - J).max() / np.abs(J).max()
        assert np.all(np.diff(np.asarray(red.hsv)[1:], axis=1) <= 0)  # sorted, largest first
    # 1e-7: the reduction's eigendecompositions of Gram matrices square their condition, so the weakest
    # modes (kept at full order) come back to about sqrt(eps) of the strongest
    assert errors[16] < 1e-7 and 1e-7 < errors[4] < 1e-3, errors
