"""The plant under JAX transformations: jit == eager, vmap == loop, grad == central differences."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbc.sims import plant
from jbc.sims.plant import params as P
from tests.helpers import RB20, assert_allclose, const_weather

B = 4  # batch size shared by the vmapped tests (one compilation)


@pytest.fixture(scope="module")
def params():
    return plant.default_params()


@pytest.fixture(scope="module")
def drivers(params):
    # three days, as the other modules' constant weather: the drivers' compiled code is shared
    return plant.make_drivers(params, const_weather(t_out=3.0, days=3, ghi=80.0)).isel(0, 480)


@pytest.fixture(scope="module")
def warm_state(params, drivers):
    """A state after one day under RB 20 (thermostats cycling, tanks charged)."""
    u = np.tile(RB20, (96, 1))
    return plant.simulate_chunked(params, plant.initial_state(params), u, drivers)[0]


def stack(trees):
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *trees)


# One jitted, vmapped simulate over (params, controls) for every batched test.
vsim = jax.jit(jax.vmap(plant.simulate, in_axes=(0, None, 0, None)))


def test_step_jit_equals_eager(params, warm_state, drivers):
    s_eager, s_jit = warm_state, warm_state
    step = jax.jit(plant.step)
    for i in range(2):
        s_eager, o_eager = plant.step(params, s_eager, RB20, drivers.at(i))
        s_jit, o_jit = step(params, s_jit, RB20, drivers.at(i))
    for a, b in zip(jax.tree_util.tree_leaves((s_eager, o_eager)), jax.tree_util.tree_leaves((s_jit, o_jit))):
        assert_allclose(a, b, rtol=1e-12, atol=1e-10)  # loosened from 1e-8: XLA fuses differently


def test_dtype_follows_inputs(params, warm_state, drivers):
    f32 = lambda t: jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), t)  # noqa: E731
    s, out = jax.jit(plant.step)(f32(params), f32(warm_state), jnp.asarray(RB20, jnp.float32), f32(drivers.at(0)))
    assert all(x.dtype == jnp.float32 for x in jax.tree_util.tree_leaves((s, out)))


def test_vmap_over_parameter_sets_equals_loop(params, warm_state, drivers):
    variants = [P.scale(params, {"infiltration": f, "fan_coil_ua": g})
                for f, g in ((0.8, 1.0), (1.0, 1.0), (1.2, 0.9), (1.0, 1.2))]
    u = np.tile(RB20, (96, 1))
    _, batched = vsim(stack(variants), warm_state, np.stack([u] * B), drivers)
    assert batched.values.shape == (B, 96, len(plant.PLANT_CHANNELS))
    for b, p in enumerate(variants):
        _, one = plant.simulate_chunked(p, warm_state, u, drivers)
        assert_allclose(batched.values[b], one.values, rtol=1e-9, atol=1e-9)  # loosened: batched kernels
    p_th = np.asarray(batched["p_th"]).mean(axis=1)
    assert p_th[0] < p_th[1] < p_th[2]  # more infiltration, more heating


def test_vmap_over_control_scenarios(params, warm_state, drivers):
    us = np.stack([np.tile(RB20, (96, 1)) for _ in range(B)])
    us[:, :, 0:4] = np.array([19.0, 19.5, 20.0, 21.0])[:, None, None]
    _, batched = vsim(stack([params] * B), warm_state, us, drivers)
    _, one = plant.simulate_chunked(params, warm_state, us[3], drivers)
    assert_allclose(batched.values[3], one.values, rtol=1e-9, atol=1e-9)  # loosened: batched kernels
    assert np.all(np.diff(np.asarray(batched["p_th"]).mean(axis=1)) > 0)


def test_grad_over_a_day_matches_central_differences(params, warm_state, drivers):
    """A day of exact switching: the derivative holds the switching instants fixed, and central
    differences with a small step see no switch move (the day is smooth in the parameters there)."""
    u = np.tile(RB20, (96, 1))
    names = ("infiltration", "window_u", "fan_coil_ua")

    def kpi(traj):
        return jnp.mean(traj["p_th"]) + jnp.mean(traj["t_zone_mean_2"])

    def f(theta):
        p = P.scale(params, dict(zip(names, theta)))
        return kpi(plant.simulate(p, warm_state, u, drivers)[1])

    x = jnp.ones(3)
    g = jax.jit(jax.grad(f))(x)
    eps = 1e-6

    def f_chunked(theta):  # the same function through the already compiled chunked path
        return float(kpi(plant.simulate_chunked(P.scale(params, dict(zip(names, theta))), warm_state, u,
                                                drivers)[1]))

    fd = np.array([(f_chunked(x.at[i].add(eps)) - f_chunked(x.at[i].add(-eps))) / (2 * eps) for i in range(3)])
    assert np.all(np.abs(np.asarray(g)) > 1e-3)
    assert_allclose(g, fd, rtol=1e-5, atol=1e-7)  # loosened: O(eps^2) truncation and rounding of the FD


def test_grad_relaxed_step_matches_central_differences(params, warm_state, drivers):
    """The fit's relaxed thermostats: smooth in the parameters (checked on one step)."""
    base = params.replace(switch_width_k=0.2)

    def f(theta):
        p = P.scale(base, {"infiltration": theta[0], "fan_coil_ua": theta[1]})
        s, out = plant.step(p, warm_state, RB20, drivers.at(7))
        return jnp.sum(s.t_air) + out.p_th_kw + jnp.sum(out.q_fc_w) * 1e-3

    x = jnp.ones(2)
    g = jax.jit(jax.grad(f))(x)
    fj = jax.jit(f)
    eps = 1e-6
    fd = np.array([(fj(x.at[i].add(eps)) - fj(x.at[i].add(-eps))) / (2 * eps) for i in range(2)])
    assert np.all(np.abs(np.asarray(g)) > 1e-4)
    assert_allclose(g, fd, rtol=1e-5, atol=1e-8)


def test_grad_through_one_exact_step(params, warm_state, drivers):
    """Exact switching: a step is smooth away from the switching thresholds."""
    def f(h_scale):
        e = dataclasses.replace(params.envelope, h_inf_w_per_k=params.envelope.h_inf_w_per_k * h_scale)
        s, out = plant.step(params.replace(envelope=e), warm_state, RB20, drivers.at(0))
        return jnp.sum(s.t_air) + out.p_th_kw

    g = jax.jit(jax.grad(f))(1.0)
    eps = 1e-6
    fd = (f(1.0 + eps) - f(1.0 - eps)) / (2 * eps)
    assert float(g) < 0.0
    assert_allclose(g, fd, rtol=1e-5)
