"""Ordering of LAPACK calls inside one XLA program, for the CPU runtime.

jaxlib's CPU LAPACK kernels (SVD, QR, eigen, LU, Cholesky) split a batched
call (any of them under `jax.vmap`) into tasks on XLA's intra-op thread
pool and block their pool thread until those tasks finish. XLA runs
operations that share no buffers concurrently on that same pool, so as many
concurrent batched LAPACK calls as the pool has threads (two on a 2-core
machine) wait for tasks no thread is left to run: the program deadlocks
(no CPU use, ``block_until_ready`` never returns; seen with jaxlib 0.10.2
on the vmapped LSS-NL fit). jbc's identification code therefore chains its
LAPACK calls with `after`, so that at most one of them runs at a time; one
blocked thread then leaves the others free for its tasks.

Control dependencies do not do it: `jax.lax.optimization_barrier` orders
the HLO schedule, but XLA's CPU executor orders operations by the buffers
they read and write, so `after` makes ``value`` read what ``deps`` wrote.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax


def after(value, *deps):
    """``value`` (any pytree), computed only once every array in ``deps`` is.

    Adds a zero that is read from one element of each floating or complex
    array in ``deps`` (a non-finite element counts as 0, so NaN never
    spreads into ``value``); XLA keeps ``finite * 0`` for floating point
    because of its NaN rule. No gradient flows through the zero. Costs one
    elementwise add on ``value``. Passes through `jit`, `vmap`, `grad` and
    `jacfwd` as the identity on ``value``.
    """
    firsts = [jnp.real(jnp.ravel(d)[0]) for d in jax.tree_util.tree_leaves(deps)
              if jnp.size(d) and jnp.issubdtype(jnp.result_type(d), jnp.inexact)]
    if not firsts:
        return value
    first = sum(jnp.where(jnp.isfinite(f), f, 0.0) for f in firsts)
    zero = lax.stop_gradient(first * 0.0)

    def tie(v):
        return v + zero.astype(v.dtype) if jnp.issubdtype(jnp.result_type(v), jnp.inexact) else v

    return jax.tree_util.tree_map(tie, value)
