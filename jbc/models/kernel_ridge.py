r"""RBF kernel ridge regression, the non-linear output of LSS-NL (paper eq. 2, appendix A.2).

The thermal power is regressed on the features ``w = (u, y)`` (12 inputs, 8
outputs) with

.. math::

    z(w) = \sum_{i=1}^{N} c_i \, \varphi(w_i, w), \qquad
    \varphi(a, b) = \exp(-\gamma \|a - b\|^2), \qquad
    c = (K + \alpha I)^{-1} Z, \quad K_{ij} = \varphi(w_i, w_j),

on standardised features (the `Standardizer` is part of the model), with the
paper's ``gamma = 0.1`` and ``alpha = 1.0`` as defaults. This is exactly
scikit-learn's ``KernelRidge(kernel="rbf", gamma=0.1, alpha=1.0)`` fitted on
``StandardScaler``-transformed features: targets are neither centred nor
scaled, so far from the data the prediction decays to 0 (``mean="zero"``).
Two prior means keep predictions physical where the data are sparse (an
optimiser then finds no "free" regions there): ``mean="constant"`` regresses
the targets less their mean, which is added back (``offset``), so far from
the data the prediction decays to the mean; ``mean="linear"`` first fits a
ridge-regularised linear function of the standardised features (``offset``
and ``coef``, penalty ``alpha`` on the slopes) and the kernel regresses its
residuals, so far from the data the prediction follows the linear trend:

.. math::

    z(w) = b + w_s^\top \beta + \sum_i c_i \, \varphi(w_i, w).

Everything is pure JAX and written for one instance: `fit_kernel_ridge` is
jittable and vmappable over several datasets of one size, `predict` and
`predict_grad` over query points or stacked models.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero
from jax.scipy.linalg import cho_factor, cho_solve

from jbc._limits import RIDGE_MEANS as MEANS
from jbc._validation import check_array, check_range, is_concrete
from jbc.models.scaling import Standardizer, fit_standardizer, identity_standardizer
from jbc.pytree import Struct

__all__ = ["MEANS", "KernelRidge", "density", "fit_kernel_ridge", "kernel_matvec", "predict", "predict_grad",
           "rbf_kernel", "support"]

_HIGHEST = jax.lax.Precision.HIGHEST  # no TF32/bf16 passes in the distance products


class KernelRidge(Struct):
    """A fitted RBF kernel ridge regressor ``z = sum_i c_i exp(-gamma ||x_s - x_i||^2)``.

    Attributes:
      x_train: standardised training features ``x_i`` ``[N, d]``.
      dual_coef: dual coefficients ``c`` ``[N, k]``.
      gamma: kernel width ``gamma`` (scalar array), in standardised units.
      x_scaler: maps raw features to standardised ones (the identity when
        fitted with ``standardize=False``).
      offset: added to every prediction, ``[k]`` (the targets' mean with ``mean="constant"``, the
        intercept with ``mean="linear"``) or a scalar; 0 by default.
      coef: the linear mean's slopes on the standardised features ``[d, k]`` (``mean="linear"``) or a
        scalar 0 (no linear term; the default).
    """

    x_train: jax.Array
    dual_coef: jax.Array
    gamma: jax.Array
    x_scaler: Standardizer
    offset: jax.Array = 0.0
    coef: jax.Array = 0.0

    @property
    def n_features(self) -> int:
        """``d``, the feature count."""
        return self.x_train.shape[-1]

    @property
    def n_targets(self) -> int:
        """``k``, the target count."""
        return self.dual_coef.shape[-1]

    def __check_init__(self) -> None:
        """Shapes ``[N, d]``, ``[N, k]``, ``[]`` and a ``d``-feature scaler (the same leading axes on
        every field for a stack), finite values, ``gamma > 0``."""
        x_shape = tuple(np.shape(self.x_train))
        if len(x_shape) < 2 or min(x_shape[-2:]) < 1:
            raise ValueError(f"KernelRidge.x_train: expected shape [N, d] with N, d >= 1, got {list(x_shape)}")
        *batch, n, d = x_shape
        batch = tuple(batch)
        c_shape = tuple(np.shape(self.dual_coef))
        if len(c_shape) != len(x_shape) or c_shape[:-1] != batch + (n,) or c_shape[-1] < 1:
            raise ValueError(f"KernelRidge.dual_coef: expected shape [N, k] with N = {n} training points "
                             f"(the rows of x_train {list(x_shape)}), got {list(c_shape)}")
        if tuple(np.shape(self.gamma)) != batch:
            per = f" per model {list(batch)}" if batch else ""
            raise ValueError(f"KernelRidge.gamma: expected a scalar{per}, got shape {list(np.shape(self.gamma))}")
        if not isinstance(self.x_scaler, Standardizer):
            raise ValueError(f"KernelRidge.x_scaler: expected a Standardizer, got {type(self.x_scaler).__name__}")
        if tuple(np.shape(self.x_scaler.mean)) != batch + (d,):
            raise ValueError(f"KernelRidge.x_scaler: expected {d} features (the columns of x_train), got mean "
                             f"of shape {list(np.shape(self.x_scaler.mean))}")
        k = c_shape[-1]
        if tuple(np.shape(self.offset)) not in ((), batch + (k,)):
            raise ValueError(f"KernelRidge.offset: expected a scalar or shape {list(batch + (k,))} (one per target), "
                             f"got {list(np.shape(self.offset))}")
        if tuple(np.shape(self.coef)) not in ((), batch + (d, k)):
            raise ValueError(f"KernelRidge.coef: expected a scalar or shape {list(batch + (d, k))} (one slope per "
                             f"feature and target), got {list(np.shape(self.coef))}")
        check_array("KernelRidge", "offset", self.offset)
        check_array("KernelRidge", "coef", self.coef)
        check_array("KernelRidge", "x_train", self.x_train)
        check_array("KernelRidge", "dual_coef", self.dual_coef)
        check_range("KernelRidge", "gamma", self.gamma, 0.0, float("inf"), lo_open=True, hi_open=True)


def _sq_distances(a: jax.Array, b: jax.Array) -> jax.Array:
    """``||a_i - b_j||^2`` ``[Na, Nb]`` as ``||a||^2 + ||b||^2 - 2 a b^T``, clipped at 0.

    The expansion is what scikit-learn computes; its absolute error is about
    ``eps (||a||^2 + ||b||^2)``, which moves ``exp(-gamma d2)`` by a relative
    ``gamma`` times that: harmless for standardised features.
    """
    aa = jnp.sum(jnp.square(a), axis=-1)
    bb = jnp.sum(jnp.square(b), axis=-1)
    ab = jnp.matmul(a, b.T, precision=_HIGHEST)
    return jnp.maximum(aa[:, None] + bb[None, :] - 2.0 * ab, 0.0)


def rbf_kernel(a: jax.Array, b: jax.Array, gamma) -> jax.Array:
    """RBF kernel matrix ``K_ij = exp(-gamma ||a_i - b_j||^2)`` ``[Na, Nb]``.

    Same formula as ``sklearn.metrics.pairwise.rbf_kernel`` (squared
    distances by the norm expansion, clipped at 0). Unbatched; follows the
    inputs' dtype.

    Args:
      a: points ``[Na, d]``.
      b: points ``[Nb, d]``.
      gamma: kernel width, scalar, > 0.
    """
    a, b = jnp.asarray(a), jnp.asarray(b)
    return jnp.exp(-gamma * _sq_distances(a, b))


@jax.custom_jvp
def kernel_matvec(a: jax.Array, b: jax.Array, c: jax.Array, gamma) -> jax.Array:
    """``rbf_kernel(a, b, gamma) @ c`` ``[Na, k]`` for ``c [Nb, k]``, with a JVP that forms no ``[Na, Nb, d]`` tangent.

    The values are `rbf_kernel`'s. Its derivative in the query points ``a`` is
    ``-2 gamma sum_j c_j K_ij (a_i - b_j)``, one ``[Na, k, d]`` array computed once from the
    primal values, so a Jacobian in ``a`` (``jax.jacfwd`` over ``d`` tangents, as the SQP's
    linearisation takes per block) costs one contraction per tangent instead of a pass over all
    ``Nb`` training points. The tangents of ``b``, ``c`` and ``gamma`` (fine-tuning the ridge) are
    exact too; those that are symbolically zero cost nothing. Higher derivatives differentiate
    the rule itself.
    """
    return jnp.matmul(rbf_kernel(a, b, gamma), c, precision=_HIGHEST)


def _kernel_matvec_jvp(primals, tangents):
    a, b, c, gamma = primals
    da, db, dc, dgamma = tangents
    d2 = _sq_distances(a, b)
    K = jnp.exp(-gamma * d2)  # [Na, Nb]
    out = jnp.matmul(K, c, precision=_HIGHEST)
    dout = jnp.zeros_like(out)
    if not isinstance(da, SymbolicZero):  # sum_j c_jk K_ij (a_i - b_j), by the expansion (features standardised)
        g = out[:, :, None] * a[:, None, :] - jnp.einsum("mn,nk,nd->mkd", K, c, b, precision=_HIGHEST)
        dout = dout - 2.0 * gamma * jnp.einsum("mkd,md->mk", g, da, precision=_HIGHEST)
    if not isinstance(db, SymbolicZero):  # d d2_ij = -2 (a_i - b_j) . db_j
        e = jnp.matmul(a, db.T, precision=_HIGHEST) - jnp.sum(b * db, axis=-1)[None, :]
        dout = dout + 2.0 * gamma * jnp.matmul(K * e, c, precision=_HIGHEST)
    if not isinstance(dc, SymbolicZero):
        dout = dout + jnp.matmul(K, dc, precision=_HIGHEST)
    if not isinstance(dgamma, SymbolicZero):
        dout = dout - dgamma * jnp.matmul(K * d2, c, precision=_HIGHEST)
    return out, dout


kernel_matvec.defjvp(_kernel_matvec_jvp, symbolic_zeros=True)


def _as_float64(name: str, v) -> jax.Array:
    arr = jnp.asarray(v)
    if jnp.issubdtype(arr.dtype, jnp.integer) or arr.dtype == jnp.bool_:
        arr = arr.astype(jnp.result_type(float))
    if arr.dtype != jnp.float64:
        hint = ("" if jax.config.read("jax_enable_x64") else
                " (float64 is off: enable it with jax.config.update('jax_enable_x64', True) "
                "in your entry point)")
        raise ValueError(f"{name}: kernel ridge fitting needs float64, got {arr.dtype}{hint}")
    return arr


def fit_kernel_ridge(x: jax.Array, y: jax.Array, *, gamma=0.1, alpha=1.0,
                     standardize: bool = True, mean: str = "zero") -> KernelRidge:
    """Fit ``c = (K + alpha I)^{-1} y`` in closed form by Cholesky.

    With ``standardize`` the features are standardised first (the scaler is
    fitted to ``x`` and stored in the model); targets are used as given, as
    scikit-learn's ``KernelRidge`` does.

    Float64 only: the Gram matrix has condition number up to ``N / alpha + 1``.
    Shapes and dtypes are checked at trace time, values (finite, ``gamma > 0``,
    ``alpha > 0``) when concrete. Jittable (``standardize`` static) and
    vmappable over datasets ``[B, N, d]``, ``[B, N, k]``.

    Args:
      x: features ``[N, d]`` (the paper's ``w = (u, y)``, ``d = 20``).
      y: targets ``[N, k]``, or ``[N]`` for ``k = 1``.
      gamma: RBF width, > 0, in standardised units (paper: 0.1).
      alpha: ridge penalty, > 0 (paper: 1.0).
      standardize: standardise ``x`` as ``StandardScaler`` would (static).
      mean: the prior mean the kernel regresses around (static; module docstring): ``"zero"``
        (scikit-learn's), ``"constant"`` (the targets' mean) or ``"linear"`` (a ridge-regularised linear fit).

    Returns:
      The fitted `KernelRidge` (``dual_coef`` is ``[N, k]`` even for 1-D ``y``).

    Raises:
      ValueError: a shape, dtype or value of ``x``, ``y``, ``gamma`` or
        ``alpha`` is wrong.
    """
    x = _as_float64("x", x)
    y = _as_float64("y", y)
    if x.ndim != 2 or x.shape[0] < 1 or x.shape[1] < 1:
        raise ValueError(f"x: expected features of shape [N, d], got shape {x.shape}")
    if y.ndim == 1:
        y = y[:, None]
    if y.ndim != 2 or y.shape[0] != x.shape[0]:
        raise ValueError(f"y: expected targets of shape [N] or [N, k] with N = {x.shape[0]} "
                         f"(the rows of x), got shape {y.shape}")
    gamma = jnp.asarray(gamma, x.dtype)
    alpha = jnp.asarray(alpha, x.dtype)
    if mean not in MEANS:
        raise ValueError(f"fit_kernel_ridge: mean: expected one of {MEANS}, got {mean!r}")
    if gamma.ndim or alpha.ndim:
        raise ValueError(f"gamma, alpha: expected scalars, got shapes {gamma.shape}, {alpha.shape}")
    check_range("fit_kernel_ridge", "gamma", gamma, 0.0, float("inf"), lo_open=True, hi_open=True)
    check_range("fit_kernel_ridge", "alpha", alpha, 0.0, float("inf"), lo_open=True, hi_open=True)
    if is_concrete(x, y):
        if not bool(jnp.all(jnp.isfinite(x))):
            raise ValueError("x: expected finite values, found NaN or inf")
        if not bool(jnp.all(jnp.isfinite(y))):
            raise ValueError("y: expected finite values, found NaN or inf")

    return _fit(x, y, gamma, alpha, standardize=standardize, mean=mean)


def _linear_mean(x_s, y, alpha):
    """Intercept ``[k]`` and slopes ``[d, k]`` of ``y ~ b + x_s beta``, penalty ``alpha ||beta||^2``."""
    n, d = x_s.shape
    X = jnp.concatenate([jnp.ones((n, 1), x_s.dtype), x_s], axis=1)
    penalty = jnp.diag(jnp.concatenate([jnp.zeros(1, x_s.dtype), jnp.full(d, alpha, x_s.dtype)]))
    G = jnp.matmul(X.T, X, precision=_HIGHEST) + penalty
    beta = cho_solve(cho_factor(G, lower=True), jnp.matmul(X.T, y, precision=_HIGHEST))
    return beta[0], beta[1:]


@jax.jit(static_argnames=("standardize", "mean"))
def _fit(x, y, gamma, alpha, *, standardize: bool, mean: str) -> KernelRidge:
    # one compiled program per shape for eager callers; inlined under an outer jit or vmap
    scaler = fit_standardizer(x) if standardize else identity_standardizer(x.shape[1], x.dtype)
    x_s = scaler.transform(x)
    n = x_s.shape[0]
    K = rbf_kernel(x_s, x_s, gamma)
    # sklearn zeroes the diagonal distances of a Gram matrix: K_ii = 1 exactly
    K = K.at[jnp.arange(n), jnp.arange(n)].set(1.0 + alpha)
    if mean == "linear":
        offset, coef = _linear_mean(x_s, y, alpha)
        prior = offset + jnp.matmul(x_s, coef, precision=_HIGHEST)
    else:
        offset = jnp.mean(y, axis=0) if mean == "constant" else jnp.zeros(y.shape[1], y.dtype)
        coef = jnp.zeros((), y.dtype)
        prior = offset
    c = cho_solve(cho_factor(K, lower=True), y - prior)
    return KernelRidge(x_train=x_s, dual_coef=c, gamma=gamma, x_scaler=scaler, offset=offset, coef=coef)


def _check_query(model: KernelRidge, x: jax.Array) -> jax.Array:
    x = jnp.asarray(x)
    d = model.n_features
    if x.ndim < 1 or x.shape[-1] != d:
        raise ValueError(f"x: expected features of shape [..., {d}], got shape {x.shape}")
    return x


def predict(model: KernelRidge, x: jax.Array) -> jax.Array:
    """Predictions ``z(x) = sum_i c_i exp(-gamma ||x_s - x_i||^2)`` ``[..., k]``.

    Pure and differentiable; ``x`` is one point ``[d]`` or any batch
    ``[..., d]`` of raw (unstandardised) features. For a stacked model, `vmap`.

    Args:
      model: a fitted `KernelRidge`.
      x: raw features ``[..., d]``.
    """
    x = _check_query(model, x)
    lead = x.shape[:-1]
    x_s = model.x_scaler.transform(x.reshape(-1, model.n_features))
    z = kernel_matvec(x_s, model.x_train, model.dual_coef, model.gamma) + model.offset + _linear(model, x_s)
    return z.reshape(*lead, model.n_targets)


def _linear(model: KernelRidge, x_s: jax.Array) -> jax.Array:
    """The linear mean's slope term ``x_s coef`` ``[M, k]`` (0 without one)."""
    if jnp.ndim(model.coef) == 0:
        return model.coef
    return jnp.matmul(x_s, model.coef, precision=_HIGHEST)


def support(model: KernelRidge, x: jax.Array) -> jax.Array:
    """How densely the training points surround ``x``: ``sum_i exp(-gamma ||x_s - x_i||^2)`` ``[...]``.

    The kernel density (unnormalised: a training point counts 1 at itself,
    and the value is at most N) of raw features ``x [..., d]``. Where it is
    small the prediction decays to its prior mean whatever the true value, so an
    optimiser can keep its inputs where the model has seen data
    (`jbc.solvers.mpc_problem.MpcConfig.support_min`). Pure and differentiable.
    """
    x = _check_query(model, x)
    lead = x.shape[:-1]
    x_s = model.x_scaler.transform(x.reshape(-1, model.n_features))
    return density(x_s, model.x_train, model.gamma).reshape(lead)


def density(x_s: jax.Array, x_train: jax.Array, gamma) -> jax.Array:
    """``sum_i exp(-gamma ||x_s - x_i||^2)`` ``[M]`` of standardised points ``x_s [M, d]`` (`kernel_matvec`'s JVP)."""
    return kernel_matvec(x_s, x_train, jnp.ones((x_train.shape[0], 1), x_s.dtype), gamma)[:, 0]


def predict_grad(model: KernelRidge, x: jax.Array) -> jax.Array:
    """Analytic Jacobian ``dz/dx`` ``[k, d]`` at one raw point ``x [d]``.

    ``dz/dx = (coef^T + sum_i c_i (-2 gamma) (x_s - x_i) exp(-gamma ||x_s - x_i||^2)) / scale``,
    with the differences formed directly (no cancellation). Equal to
    ``jax.jacfwd(predict, argnums=1)``; `vmap` over points for a batch.

    Args:
      model: a fitted `KernelRidge`.
      x: one raw feature vector ``[d]``.
    """
    x = _check_query(model, x)
    if x.ndim != 1:
        raise ValueError(f"x: expected one point of shape [{model.n_features}], got shape "
                         f"{x.shape} (vmap over points for a batch)")
    diff = model.x_scaler.transform(x) - model.x_train  # [N, d]
    phi = jnp.exp(-model.gamma * jnp.sum(jnp.square(diff), axis=-1))  # [N]
    g_s = -2.0 * model.gamma * jnp.einsum("nk,n,nd->kd", model.dual_coef, phi, diff,
                                          precision=_HIGHEST)
    if jnp.ndim(model.coef):
        g_s = g_s + model.coef.T
    return g_s / model.x_scaler.scale
