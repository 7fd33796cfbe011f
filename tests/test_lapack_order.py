"""`jbc._lapack.after`: an identity on its value that orders LAPACK calls by a data dependency."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jbc._lapack import after
from tests.helpers import unordered_lapack_calls


def _two_svds(a, b, ordered):
    s1 = jnp.linalg.svd(a, compute_uv=False)
    s2 = jnp.linalg.svd(after(b, s1) if ordered else b, compute_uv=False)
    return s1.sum() + s2.sum()


def test_after_orders_two_independent_lapack_calls():
    a, b = jnp.ones((2, 5, 5)) + jnp.eye(5), jnp.ones((2, 5, 5)) + 2 * jnp.eye(5)
    for ordered, n_pairs in ((False, 1), (True, 0)):
        f = jax.jit(jax.vmap(lambda x, y, o=ordered: _two_svds(x, y, o)))
        assert len(unordered_lapack_calls(f.lower(a, b).compile().as_text())) == n_pairs


def test_after_is_the_identity_for_values_and_derivatives():
    x, dep = jnp.array([1.0, -2.0, 3.0]), jnp.array([jnp.nan, 4.0])
    np.testing.assert_array_equal(after(x, dep), x)  # a NaN in deps never reaches the value
    np.testing.assert_array_equal(after({"x": x, "i": jnp.arange(3)}, dep)["i"], jnp.arange(3))
    f = lambda v, d: jnp.sum(after(v, d) ** 2 * d[1])  # noqa: E731
    np.testing.assert_array_equal(jax.grad(f)(x, dep), 2 * x * 4.0)
    np.testing.assert_array_equal(jax.grad(f, argnums=1)(x, jnp.array([1.0, 4.0])), [0.0, 14.0])
    np.testing.assert_array_equal(jax.jacfwd(lambda v: after(v, dep))(x), np.eye(3))
    np.testing.assert_array_equal(jax.vmap(after)(jnp.ones((2, 3)), jnp.ones((2, 4))), jnp.ones((2, 3)))
