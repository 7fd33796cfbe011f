"""Feature standardisation ``x_s = (x - mean) / scale``, as scikit-learn's ``StandardScaler``.

Pure JAX: `fit_standardizer` is jittable and vmappable over datasets of one
size; a `Standardizer` is a pytree, so it is stacked, saved and passed
through `jit` like any other parameter.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jbc._validation import check_array, check_range, is_concrete
from jbc.pytree import Struct

__all__ = ["Standardizer", "fit_standardizer", "identity_standardizer"]


class Standardizer(Struct):
    """Per-feature affine map ``x_s = (x - mean) / scale``.

    Attributes:
      mean: feature means ``[d]``.
      scale: feature scales ``[d]``, strictly positive (population standard
        deviations, 1 for constant features).
    """

    mean: jax.Array
    scale: jax.Array

    @property
    def n_features(self) -> int:
        """``d``, the feature count."""
        return np.shape(self.mean)[-1]

    def __check_init__(self) -> None:
        """``mean`` and ``scale`` of one shape ``[d]`` (or ``[..., d]`` for a stack), finite, ``scale > 0``."""
        shape = tuple(np.shape(self.mean))
        if len(shape) < 1:
            raise ValueError(f"Standardizer.mean: expected shape [d], got {list(shape)}")
        if tuple(np.shape(self.scale)) != shape:
            raise ValueError(f"Standardizer.scale: expected the shape of mean, {list(shape)}, got "
                             f"{list(np.shape(self.scale))}")
        check_array("Standardizer", "mean", self.mean)
        check_range("Standardizer", "scale", self.scale, 0.0, float("inf"), lo_open=True, hi_open=True)

    def transform(self, x: jax.Array) -> jax.Array:
        """Standardise ``x [..., d]`` to ``(x - mean) / scale`` ``[..., d]``."""
        return (jnp.asarray(x) - self.mean) / self.scale

    def inverse(self, x_s: jax.Array) -> jax.Array:
        """Map standardised ``x_s [..., d]`` back to ``x_s * scale + mean`` ``[..., d]``."""
        return jnp.asarray(x_s) * self.scale + self.mean


def identity_standardizer(d: int, dtype=None) -> Standardizer:
    """The identity map on ``d`` features (mean 0, scale 1)."""
    return Standardizer(mean=jnp.zeros((d,), dtype), scale=jnp.ones((d,), dtype))


def fit_standardizer(x: jax.Array, *, min_scale: float = 1e-12) -> Standardizer:
    """Fit feature means and population standard deviations to ``x [N, d]``.

    Matches ``sklearn.preprocessing.StandardScaler().fit(x)``: two-pass
    variance ``mean((x - mean)^2)`` (ddof 0), and a feature is constant, and
    gets scale 1, when its variance is within the rounding error bound of the
    two-pass algorithm, ``var <= N eps var + (N eps mean)^2`` (Chan, Golub and
    LeVeque; scikit-learn's test), or its standard deviation is below
    ``min_scale``.

    Follows the dtype of ``x`` (integers are promoted to the default float).

    Args:
      x: samples ``[N, d]``, ``N >= 1``.
      min_scale: standard deviations below this count as constant.

    Returns:
      The `Standardizer`, leaves ``[d]``.

    Raises:
      ValueError: ``x`` is not 2-D with at least one row, or (when concrete)
        holds NaN or inf.
    """
    x = jnp.asarray(x)
    if x.ndim != 2 or x.shape[0] < 1:
        raise ValueError(f"x: expected samples of shape [N, d] with N >= 1, got shape {x.shape}")
    if not jnp.issubdtype(x.dtype, jnp.inexact):
        x = x.astype(jnp.result_type(float))
    if is_concrete(x) and not bool(jnp.all(jnp.isfinite(x))):
        raise ValueError("x: expected finite values, found NaN or inf")
    n = x.shape[0]
    mean = jnp.mean(x, axis=0)
    var = jnp.mean(jnp.square(x - mean), axis=0)
    eps = jnp.finfo(x.dtype).eps
    constant = (var <= n * eps * var + jnp.square(n * eps * mean)) | (jnp.sqrt(var) < min_scale)
    scale = jnp.where(constant, jnp.ones_like(var), jnp.sqrt(var))
    return Standardizer(mean=mean, scale=scale)
