"""LSS-NL predictor and the forecast evaluation: protocol, transformations, files, metrics."""

from __future__ import annotations

import functools

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbc import signals
from jbc.eval import forecast
from jbc.models import kernel_ridge as kr
from jbc.models.linear import LinearStateSpace, simulate_states
from jbc.models.lss_nl import LssNl, fit_arrays, fit_lss_nl, load_lss_nl, save_lss_nl, stack
from jbc.models.scaling import identity_standardizer
from jbc.signals import Trajectory
from tests.helpers import assert_allclose, unordered_lapack_calls

N_U, N_Y = 12, 8


def _system(key, n=4, radius=0.5):
    """A random stable system with the model's channel counts (noise-free, K = 0)."""
    ka, kb, kc, kd = jax.random.split(key, 4)
    a = jax.random.normal(ka, (n, n))
    a = radius * a / jnp.max(jnp.abs(jnp.linalg.eigvals(a)))
    return LinearStateSpace(a, jax.random.normal(kb, (n, N_U)) * 0.3, jax.random.normal(kc, (N_Y, n)),
                            0.1 * jax.random.normal(kd, (N_Y, N_U)), jnp.zeros((n, N_Y)))


def _trajectory(values_u, y, z) -> Trajectory:
    names = signals.MODEL_INPUTS + signals.OUTPUTS + signals.NONLINEAR
    return Trajectory.from_columns(dict(zip(names, np.concatenate([values_u, y, z], axis=1).T)),
                                   start_s=1.4832e9, step_s=900.0)


@pytest.fixture(scope="module")
def data():
    key = jax.random.key(0)
    sys = _system(key)
    u = np.asarray(jax.random.normal(jax.random.key(1), (900, N_U)))
    y, _ = simulate_states(sys, jnp.zeros(4), jnp.asarray(u))
    y = np.asarray(y) + 20.0
    z = (1.0 + np.tanh(u[:, :1] + 0.3 * (y[:, :1] - 20.0)))  # a smooth p_th, kW
    return sys, u, y, z


@pytest.fixture(scope="module")
def fitted(data):
    _, u, y, z = data
    model, info = fit_lss_nl(_trajectory(u, y, z), order=4, block_rows=10)
    return model, info


def test_identified_model_forecasts_its_own_system(fitted, data):
    """Noise-free data of an order-4 system: one-day windows are predicted almost exactly."""
    model, info = fitted
    _, u, y, z = data
    assert not bool(info.stabilized)
    res = forecast.forecast_errors(model, _trajectory(u, y, z), 96, n_past=48)
    # the model is exact up to the centring of u and y by their sample means (the initial transient
    # shifts them slightly), so a few mK remain of the outputs' 1-2 K spread
    assert res.mae_t < 0.01
    # the ridge learns the smooth p_th to well below its spread (mean absolute deviation ~0.5 kW)
    assert res.mae_p < 0.5 * float(np.mean(np.abs(z - z.mean())))


def test_protocol_jit_grad_and_vmap(fitted, data):
    model, _ = fitted
    _, u, y, z = data
    past = jnp.asarray(np.concatenate([u, y, z], axis=1)[:96])
    u_f = jnp.asarray(u[96:120])
    state = model.init_state(past)
    yy, zz = model.predict(state, u_f)
    assert yy.shape == (24, 8) and zz.shape == (24, 1) and state.shape == (4,)
    yj, zj = jax.jit(lambda m, s, v: m.predict(s, v))(model, state, u_f)
    assert_allclose(yj, yy, rtol=1e-12)
    assert_allclose(zj, zz, rtol=1e-12)

    def cost(v):
        yv, zv = model.predict(state, v)
        return jnp.sum(zv) + jnp.sum(yv ** 2) * 1e-3

    g = jax.grad(cost)(u_f)
    e = jnp.zeros_like(u_f).at[3, 5].set(1.0)
    h = 1e-6
    fd = (cost(u_f + h * e) - cost(u_f - h * e)) / (2 * h)
    assert float(g[3, 5]) == pytest.approx(float(fd), rel=1e-6)  # central differences: O(h^2) + rounding/h
    # two instances of one size stacked: vmap equals each alone
    m2, _ = fit_arrays(jnp.asarray(u), jnp.asarray(y) * 1.1, jnp.asarray(z), order=4, block_rows=10)
    both = stack([model, m2])
    ys, zs = jax.vmap(lambda m: m.predict(m.init_state(past), u_f))(both)
    assert_allclose(ys[0], yy, rtol=1e-10)
    assert_allclose(ys[1], m2.predict(m2.init_state(past), u_f)[0], rtol=1e-10)


def test_stacking_ridges_of_different_sizes_pads_them_without_changing_a_prediction():
    """`stack(pad=True)` of a 200-centre and a 120-centre model: under vmap, predictions and the kernel
    density equal each model's alone (1e-12: the padded points' kernel is exactly 0)."""
    from tests.helpers import synthetic_lss_nl
    big, small = synthetic_lss_nl(0), synthetic_lss_nl(1, centres=120)
    with pytest.raises(ValueError, match="pad=True"):
        stack([big, small])
    both = stack([big, small], pad=True)
    assert both.ridge.x_train.shape[:2] == (2, 200)
    u = jnp.asarray(np.random.default_rng(0).normal(size=(6, len(signals.MODEL_INPUTS)))) + 10.0
    y0 = jnp.full(len(signals.OUTPUTS), 20.0)

    def outputs(m):
        state = m.init_state(jnp.full((8, len(signals.MODEL_INPUTS) + len(signals.OUTPUTS) + 1), 15.0))
        return m.predict(state, u)[1], m.support(u[0], y0)

    stacked = jax.jit(jax.vmap(outputs))(both)
    for i, m in enumerate((big, small)):
        for got, want in zip(stacked, jax.jit(outputs)(m)):
            assert_allclose(got[i], want, rtol=1e-12, atol=1e-12)


def test_vmapped_fit_runs_one_lapack_call_at_a_time():
    # two unordered batched LAPACK calls deadlock XLA's CPU runtime on a 2-thread pool (`jbc._lapack`)
    args = (jnp.zeros((2, 300, 12)), jnp.zeros((2, 300, 8)), jnp.zeros((2, 300, 1)))
    for sizes in ({}, {"order": 4, "block_rows": 10}):
        fit = jax.jit(jax.vmap(functools.partial(fit_arrays, **sizes)))
        assert unordered_lapack_calls(fit.lower(*args).compile().as_text()) == []


def test_vmapped_fit_equals_single_fits(data):
    _, u, y, z = data
    us = jnp.stack([jnp.asarray(u), jnp.asarray(u[::-1])])
    ys = jnp.stack([jnp.asarray(y), jnp.asarray(y[::-1])])
    zs = jnp.stack([jnp.asarray(z), jnp.asarray(z[::-1])])
    batch, _ = jax.vmap(lambda a, b, c: fit_arrays(a, b, c, order=4, block_rows=10))(us, ys, zs)
    for i in range(2):
        single, _ = fit_arrays(us[i], ys[i], zs[i], order=4, block_rows=10)
        q = jnp.asarray(u[:5])
        assert_allclose(kr.predict(jax.tree_util.tree_map(lambda x: x[i], batch.ridge), jnp.concatenate(
            [q, jnp.asarray(y[:5])], 1)), kr.predict(single.ridge, jnp.concatenate([q, jnp.asarray(y[:5])], 1)),
            rtol=1e-9)


def test_save_load_round_trip_and_bad_files(fitted, data, tmp_path):
    model, _ = fitted
    _, u, y, z = data
    path = tmp_path / "m.h5"
    save_lss_nl(model, path, metadata={"points": 900, "seed": 3})
    loaded, meta = load_lss_nl(path)
    assert meta == {"points": 900, "seed": 3}
    for a, b in zip(jax.tree_util.tree_leaves(model), jax.tree_util.tree_leaves(loaded)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(ValueError, match="no such file"):
        load_lss_nl(tmp_path / "missing.h5")
    (tmp_path / "junk.h5").write_bytes(b"not hdf5")
    with pytest.raises(ValueError, match="not a readable HDF5"):
        load_lss_nl(tmp_path / "junk.h5")
    with h5py.File(path, "a") as f:
        del f["params"][".linear.A"]
    with pytest.raises(ValueError, match="damaged"):
        load_lss_nl(path)
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f.attrs["format"] = "something else"
    with pytest.raises(ValueError, match="format attribute is 'something else', expected 'jbc.lss_nl'"):
        load_lss_nl(tmp_path / "other.h5")
    with h5py.File(tmp_path / "newer.h5", "w") as f:
        f.attrs.update(format="jbc.lss_nl", format_version=99)
    with pytest.raises(ValueError, match="format_version 99 is not supported"):
        load_lss_nl(tmp_path / "newer.h5")


def test_fit_refuses_bad_input(data):
    _, u, y, z = data
    traj = _trajectory(u, y, z)
    with pytest.raises(ValueError, match="lacks"):
        fit_lss_nl(traj.select(signals.MODEL_INPUTS))
    with pytest.raises(ValueError, match="needs more than"):
        fit_lss_nl(traj.isel(0, 50))


def test_smrae_and_windows():
    assert float(forecast.smrae(jnp.array([1.0, 0.0]), jnp.array([3.0, 0.0]))) == pytest.approx(0.5)
    assert float(forecast.smrae(jnp.array([2.0]), jnp.array([-2.0]))) == pytest.approx(2.0)
    np.testing.assert_array_equal(forecast.window_starts(20, 4, 8), [8, 12, 16])


def test_windows_are_aligned_with_the_truth():
    """A model that returns its inputs' first 8 columns as y: errors vanish only if windows line up."""
    lin = LinearStateSpace(jnp.zeros((1, 1)), jnp.zeros((1, N_U)), jnp.zeros((N_Y, 1)),
                           jnp.eye(N_Y, N_U), jnp.zeros((1, N_Y)))
    ridge = kr.KernelRidge(jnp.zeros((1, N_U + N_Y)), jnp.zeros((1, 1)), jnp.asarray(0.1),
                           identity_standardizer(N_U + N_Y))
    model = LssNl(lin, identity_standardizer(N_U), identity_standardizer(N_Y), ridge)
    u = np.random.default_rng(0).normal(size=(300, N_U))
    y = u[:, :8]
    z = np.zeros((300, 1))
    res = forecast.forecast_errors(model, _trajectory(u, y, z), 96, n_past=10)
    assert res.mae_t == 0.0 and res.mae_p == 0.0
    assert res.t_errors.size == 3 * 96 * 8  # windows at 10, 106, 202


def test_cli_identify_and_evaluate(tmp_path, capsys):
    from jbc.cli import main

    # the sizes of the README's identification block, whose programs the compilation cache then shares
    path = tmp_path / "m.h5"
    assert main(["identify", "--points", "750", "--seed", "5", "--out", str(path), "--quiet"]) == 0
    model, meta = load_lss_nl(path)
    assert meta["points"] == 750 and meta["seed"] == 5 and meta["dataset"]["points"] == 750
    # the chosen power model (jbc._limits.POWER_MODEL): held-setpoint data of the instance's size, a linear
    # prior mean, a zone-temperature mean over 48 blocks (its burn-in of 144 blocks dropped)
    assert (meta["ridge_data"], meta["ridge_dataset"]["points"], meta["ridge_mean"]) == ("held", 750, "linear")
    assert model.memory_blocks == (48.0,) and model.ridge.x_train.shape == (750 - 144, 28)
    capsys.readouterr()
    assert main(["evaluate", str(path), "--stop", "01-08", "--paper", "--plot", str(tmp_path / "e.png"),
                 "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "one hour ahead" in out and "one day ahead" in out and "| m " in out and "paper LSS-NL5" in out
    assert (tmp_path / "e.png").exists()
    assert main(["evaluate", str(tmp_path / "missing.h5")]) == 2
    assert main(["identify", "--plant", "energyplus", "--out", str(path)]) == 2


# --- memory: zone-temperature means the ridge reads ----------------------------------------------------

MEMORY = (4.0, 24.0)


def _ema(y, tau, m0):
    """NumPy reference of `memory_means`: the mean before each block, then the one after the last."""
    m, out = np.array(m0, float), []
    for y_k in y:
        out.append(m.copy())
        m = m + (y_k - m) / tau
    return np.array(out), m


@pytest.fixture(scope="module")
def with_memory(data):
    _, u, y, _ = data
    # a p_th that depends on how far the zones are from their 24-block mean (a slow mass)
    m24, _ = _ema(y, 24.0, y[0])
    z = 2.0 + np.tanh(u[:, :1]) + 2.0 * np.tanh(np.mean(y - m24, axis=1, keepdims=True))
    model, _ = fit_lss_nl(_trajectory(u, y, z), order=4, block_rows=10, ridge_mean="linear", memory=MEMORY)
    return model, z


def test_memory_model_predicts_what_its_recursion_steps_and_its_means_follow_the_reference(with_memory, data):
    model, z = with_memory
    _, u, y, _ = data
    assert model.memory_blocks == MEMORY and model.state_size == 4 + 16
    assert model.ridge.x_train.shape == (900 - 72, 36)  # burn-in: three of the longest time constant
    past = jnp.asarray(np.concatenate([u, y, z], axis=1)[100:196])
    state = model.init_state(past)
    assert state.shape == (20,)
    # the means start at the window's mean and follow the observed zone temperatures
    for j, tau in enumerate(MEMORY):
        _, m_ref = _ema(y[100:196], tau, y[100:196].mean(axis=0))
        assert_allclose(state[4 + 8 * j:12 + 8 * j], m_ref, rtol=1e-12)
    u_f = jnp.asarray(u[196:244])
    yy, zz = model.predict(state, u_f)
    def step(s, u_k):
        s, y_k, z_k = model.step(s, u_k)
        return s, (y_k, z_k)

    _, (ys, zs) = jax.lax.scan(step, state, u_f)  # the recursion, block by block
    assert_allclose(ys, yy, rtol=1e-12)
    assert_allclose(zs, zz, rtol=1e-10)
    yj, zj = jax.jit(lambda m, s, v: m.predict(s, v))(model, state, u_f)
    assert_allclose(zj, zz, rtol=1e-12)
    # memory helps on this p_th: the same linear model with a ridge of the same data without memory fits it worse
    plain = model.replace(memory_blocks=(), ridge=kr.fit_kernel_ridge(np.concatenate([u, y], 1)[72:], z[72:],
                                                                      mean="linear"))
    err = lambda m: float(forecast.forecast_errors(m, _trajectory(u, y, z), 48, n_past=96).mae_p)  # noqa: E731
    assert err(model) < 0.85 * err(plain), (err(model), err(plain))  # measured 0.076 against 0.101 kW


def test_memory_model_jacobian_vmap_support_and_file(with_memory, data, tmp_path):
    model, z = with_memory
    _, u, y, _ = data
    past = jnp.asarray(np.concatenate([u, y, z], axis=1)[:96])
    state, u_f = model.init_state(past), jnp.asarray(u[96:120])

    @jax.jit
    def cost(v):
        yv, zv = model.predict(state, v)
        return jnp.sum(zv) + 1e-3 * jnp.sum(yv ** 2)

    g = jax.jit(jax.grad(cost))(u_f)
    for k, c in ((2, 8), (20, 0)):
        e = jnp.zeros_like(u_f).at[k, c].set(1.0)
        fd = (cost(u_f + 1e-6 * e) - cost(u_f - 1e-6 * e)) / 2e-6
        # central differences: O(h^2) truncation plus rounding of about eps |cost| / h = 3e-8 (|cost| ~ 130)
        assert float(g[k, c]) == pytest.approx(float(fd), rel=1e-6, abs=1e-7)
    m2 = model.replace(ridge=model.ridge.replace(dual_coef=1.2 * model.ridge.dual_coef), linear=model.linear.replace(
        B=0.9 * model.linear.B))
    zs = jax.vmap(lambda m: m.predict(m.init_state(past), u_f)[1])(stack([model, m2]))
    assert_allclose(zs[1], m2.predict(m2.init_state(past), u_f)[1], rtol=1e-10)
    # the support is the density of the training points' (u, y) columns
    w = np.concatenate([u[5], y[5]])
    xs = (w - np.asarray(model.ridge.x_scaler.mean[:20])) / np.asarray(model.ridge.x_scaler.scale[:20])
    ref = np.exp(-0.1 * np.sum((np.asarray(model.ridge.x_train[:, :20]) - xs) ** 2, axis=1)).sum()
    assert float(model.support(jnp.asarray(u[5]), jnp.asarray(y[5]))) == pytest.approx(ref, rel=1e-10)
    save_lss_nl(model, tmp_path / "m.h5")
    back, _ = load_lss_nl(tmp_path / "m.h5")
    assert back.memory_blocks == MEMORY
    assert_allclose(back.predict(state, u_f)[1], model.predict(state, u_f)[1], rtol=0, atol=0)


def test_memory_refuses_bad_time_constants_and_short_data(data):
    _, u, y, z = data
    traj = _trajectory(u, y, z)
    with pytest.raises(ValueError, match="memory: expected time constants of at least 1 block"):
        fit_lss_nl(traj, order=4, block_rows=10, memory=(0.5,))
    with pytest.raises(ValueError, match="burn-in"):
        fit_lss_nl(traj, order=4, block_rows=10, memory=(400.0,))
    model = fit_lss_nl(traj, order=4, block_rows=10)[0]
    with pytest.raises(ValueError, match="LssNl.memory_blocks"):
        model.replace(memory_blocks=(float("nan"),))
    with pytest.raises(ValueError, match=r"LssNl.predict: state: expected shape \[4\]"):
        model.predict(jnp.zeros(20), jnp.zeros((3, N_U)))
