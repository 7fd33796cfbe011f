"""`jbc.models.linear`: simulation, steady-state Kalman gain (vs scipy) and the innovation filter."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from jbc.models import (
    LinearStateSpace,
    filter_state,
    kalman_gain,
    simulate,
    simulate_states,
)
from tests.helpers import assert_allclose

# Doubling vs scipy's Schur-based solver: both reach ~1e-14 on these well-conditioned
# problems (measured); the brief's 1e-9 relative leaves room for other BLAS builds.
RTOL_DARE = 1e-9

# one compiled Riccati solver per shape for the fixtures (eager calls would dispatch op by op)
_kalman_gain = jax.jit(kalman_gain)


def random_system(rng: np.random.Generator, n: int, m: int, p: int, radius: float = 0.9):
    """A stable ``(A, B, C, D)`` with spectral radius ``radius`` (random eigenvectors)."""
    A = rng.normal(size=(n, n))
    A *= radius / np.max(np.abs(np.linalg.eigvals(A)))
    return A, rng.normal(size=(n, m)), rng.normal(size=(p, n)), rng.normal(size=(p, m))


def noise_cov(rng: np.random.Generator, n: int, p: int):
    """A random positive-definite ``[[Q, S], [S^T, R]]``."""
    M = rng.normal(size=(n + p, n + p))
    W = M @ M.T / (n + p) + 0.1 * np.eye(n + p)
    return W[:n, :n], W[n:, n:], W[:n, n:]


def kalman_model(rng: np.random.Generator, n: int = 4, m: int = 2, p: int = 2) -> LinearStateSpace:
    A, B, C, D = random_system(rng, n, m, p)
    Q, R, S = noise_cov(rng, n, p)
    K, _ = _kalman_gain(A, C, Q, R, S)
    return LinearStateSpace(*map(jnp.asarray, (A, B, C, D, K)))


@pytest.mark.parametrize("n, p, radius, with_s", [(4, 2, 0.9, True), (6, 3, 1.3, True), (5, 2, 0.999, False)])
def test_kalman_gain_matches_scipy(n, p, radius, with_s):
    rng = np.random.default_rng(n)
    A, _, C, _ = random_system(rng, n, 1, p, radius)
    Q, R, S = noise_cov(rng, n, p)
    S = S if with_s else np.zeros((n, p))
    # scipy solves the control form A'X A - X - (A'X B + S)(R + B'X B)^-1 (...)' + Q = 0: pass A^T, C^T
    P_ref = scipy.linalg.solve_discrete_are(A.T, C.T, Q, R, s=S)
    K_ref = (A @ P_ref @ C.T + S) @ np.linalg.inv(C @ P_ref @ C.T + R)
    K, P = kalman_gain(A, C, Q, R, S if with_s else None)
    assert_allclose(P, P_ref, rtol=RTOL_DARE, atol=RTOL_DARE * np.abs(P_ref).max())
    assert_allclose(K, K_ref, rtol=RTOL_DARE, atol=RTOL_DARE * np.abs(K_ref).max())
    assert np.max(np.abs(np.linalg.eigvals(A - np.asarray(K) @ C))) < 1.0  # the stabilising solution


def test_simulate_matches_a_numpy_loop_and_continues():
    rng = np.random.default_rng(1)
    A, B, C, D = random_system(rng, 4, 3, 2)
    model = LinearStateSpace(*map(jnp.asarray, (A, B, C, D, np.zeros((4, 2)))))
    x0, u = rng.normal(size=4), rng.normal(size=(50, 3))
    x, y_ref = x0.copy(), []
    for u_k in u:
        y_ref.append(C @ x + D @ u_k)
        x = A @ x + B @ u_k
    y, xs = simulate_states(model, jnp.asarray(x0), jnp.asarray(u))
    assert y.shape == (50, 2) and xs.shape == (51, 4)
    assert_allclose(y, np.array(y_ref))
    assert_allclose(xs[-1], x)
    assert_allclose(simulate(model, jnp.asarray(x0), jnp.asarray(u)), y, rtol=0, atol=0)
    # x[k] is the initial state of the continuation
    assert_allclose(simulate(model, xs[20], jnp.asarray(u[20:])), y[20:])


def test_filter_state_converges_to_the_true_state():
    rng = np.random.default_rng(2)
    model = kalman_model(rng)
    T = 200
    u, e = rng.normal(size=(T, 2)), rng.normal(size=(T, 2))
    # innovation-form data: the true state is the Kalman predictor's state
    A, B, C, D, K = (np.asarray(f) for f in (model.A, model.B, model.C, model.D, model.K))
    x_true, ys = [rng.normal(size=4)], []
    for k in range(T):
        ys.append(C @ x_true[k] + D @ u[k] + e[k])
        x_true.append(A @ x_true[k] + B @ u[k] + K @ e[k])
    y = np.array(ys)
    rho = np.max(np.abs(np.linalg.eigvals(A - K @ C)))
    x = filter_state(model, jnp.asarray(u), jnp.asarray(y))  # from x0 = 0
    # error = (A - K C)^T x_true[0]: far below rounding after 200 steps (rho < 0.9 here)
    assert rho < 0.9
    assert_allclose(x, x_true[T], rtol=0, atol=1e-9)
    err_short = np.linalg.norm(filter_state(model, jnp.asarray(u[:5]), jnp.asarray(y[:5])) - x_true[5])
    assert err_short > 1e-6  # not converged after 5 steps: the test above is not vacuous
    # from the right initial state the filter is exact at once
    x_exact = filter_state(model, jnp.asarray(u[:5]), jnp.asarray(y[:5]), jnp.asarray(x_true[0]))
    assert_allclose(x_exact, x_true[5], rtol=0, atol=1e-12)


def test_prediction_gradients_match_central_differences():
    rng = np.random.default_rng(3)
    model = kalman_model(rng)
    u_past, y_past = jnp.asarray(rng.normal(size=(30, 2))), jnp.asarray(rng.normal(size=(30, 2)))
    u_future = jnp.asarray(rng.normal(size=(12, 2)))

    def cost(model, u_future, y_past):
        y_hat = simulate(model, filter_state(model, u_past, y_past), u_future)
        return jnp.sum(y_hat ** 2) + y_hat[-1, 0]

    g_u = jax.grad(cost, argnums=1)(model, u_future, y_past)
    g_y = jax.grad(cost, argnums=2)(model, u_future, y_past)
    g_a = jax.grad(cost)(model, u_future, y_past).A

    def central(f, x, h):
        """Central differences along every coordinate of ``x``, all at once (one compile)."""
        steps = h * jnp.eye(x.size).reshape(x.size, *x.shape)
        f = jax.jit(jax.vmap(f))
        return np.asarray((f(x + steps) - f(x - steps)) / (2 * h)).reshape(x.shape)

    # the cost is quadratic in u_future and y_past, so central differences are exact up to
    # rounding, ~eps |cost| / h = 1e-16 * 1e2 / 1e-3 ~ 1e-11: rtol 1e-7 is a wide margin
    assert_allclose(g_u, central(lambda v: cost(model, v, y_past), u_future, 1e-3), rtol=1e-7, atol=1e-7)
    assert_allclose(g_y, central(lambda v: cost(model, u_future, v), y_past, 1e-3), rtol=1e-7, atol=1e-7)
    # in A it is a high-degree polynomial: truncation h^2/6 |f'''| ~ 1e-12 relative, rounding
    # eps |cost| / h ~ 1e-9 at h = 1e-5: rtol 1e-6
    fa = lambda A: cost(LinearStateSpace(A, model.B, model.C, model.D, model.K), u_future, y_past)
    assert_allclose(g_a, central(fa, model.A, 1e-5), rtol=1e-6, atol=1e-6)


def test_transformations_jit_vmap():
    rng = np.random.default_rng(4)
    models = [kalman_model(rng) for _ in range(3)]
    stacked = jax.tree_util.tree_map(lambda *f: jnp.stack(f), *models)
    u, y = jnp.asarray(rng.normal(size=(3, 20, 2))), jnp.asarray(rng.normal(size=(3, 20, 2)))
    x_batch = jax.vmap(filter_state)(stacked, u, y)
    x_loop = jnp.stack([filter_state(m_, u_, y_) for m_, u_, y_ in zip(models, u, y)])
    assert_allclose(x_batch, x_loop, rtol=1e-12, atol=1e-12)
    assert_allclose(jax.jit(filter_state)(models[0], u[0], y[0]), x_loop[0], rtol=1e-12, atol=1e-12)
    with jax.disable_jit():
        x_eager = filter_state(models[0], u[0], y[0])
        y_eager = simulate(models[0], x_eager, u[0])
    assert_allclose(x_eager, x_loop[0], rtol=1e-12, atol=1e-12)
    assert_allclose(y_eager, jax.jit(simulate)(models[0], x_eager, u[0]), rtol=1e-12, atol=1e-12)
    assert stacked.order == 4 and stacked.n_inputs == 2 and stacked.n_outputs == 2


def test_validate():
    rng = np.random.default_rng(5)
    A, B, C, D = random_system(rng, 3, 2, 4)
    model = LinearStateSpace(*map(jnp.asarray, (A, B, C, D, rng.normal(size=(3, 4)))))
    assert model.validate() is model
    assert (model.order, model.n_inputs, model.n_outputs) == (3, 2, 4)
    with pytest.raises(ValueError, match=r"LinearStateSpace\.K: expected shape \[n, p\]"):
        LinearStateSpace(model.A, model.B, model.C, model.D, model.K.T).validate()
    with pytest.raises(ValueError, match=r"LinearStateSpace\.D: expected shape \[p, m\]"):
        LinearStateSpace(model.A, model.B, model.C, model.D[:, :1], model.K).validate()
    with pytest.raises(ValueError, match=r"LinearStateSpace\.A: expected shape \[n, n\]"):
        LinearStateSpace(model.A[0], model.B, model.C, model.D, model.K).validate()
    with pytest.raises(ValueError, match=r"LinearStateSpace\.B: expected finite"):
        LinearStateSpace(model.A, model.B.at[0, 0].set(jnp.nan), model.C, model.D, model.K).validate()
    with pytest.raises(ValueError, match=r"LinearStateSpace\.C: expected a floating-point"):
        LinearStateSpace(model.A, model.B, jnp.ones((4, 3), int), model.D, model.K).validate()
