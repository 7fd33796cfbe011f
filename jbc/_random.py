"""Random draws that are the same numbers in float32 and float64.

``jax.random.uniform`` consumes 32 random bits per float32 value and 64 per
float64 value, and ``jax.random.randint`` follows the default integer
width: the same seed gives other weather and other excitations with and
without ``jax_enable_x64``. These draw 32 bits per value in both modes and
keep 24 of them for a uniform, which both float types hold exactly.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

_SCALE = 2.0 ** -24


def uniform(key, shape, dtype, minval=0.0, maxval=1.0) -> jax.Array:
    """Uniform draws in the open interval ``(minval, maxval)``, identical (before scaling) in float32 and float64.

    The unit draws are ``(k + 1/2) / 2**24`` for 24-bit integers ``k``.
    """
    bits = jax.random.bits(key, tuple(shape), jnp.uint32) >> 8
    unit = (bits.astype(dtype) + 0.5) * jnp.asarray(_SCALE, dtype)
    return minval + (maxval - minval) * unit


def randint(key, shape, minval, maxval) -> jax.Array:
    """``jax.random.randint`` drawn with 32-bit integers in both modes, in JAX's default int dtype: ``[minval, maxval)``."""
    return jax.random.randint(key, tuple(shape), minval, maxval, dtype=jnp.int32).astype(jnp.result_type(int))
