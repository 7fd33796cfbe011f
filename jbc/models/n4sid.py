"""N4SID subspace identification of a `LinearStateSpace` in innovation form, in pure JAX.

Algorithm: the oblique projection and robust weighting of Van Overschee &
De Moor (1996, *Subspace Identification for Linear Systems*, sec. 4.3,
figs. 4.7-4.8: ``W1 = I``, ``W2 = Pi_{Uf-perp}``) for the extended
observability matrix, then one state sequence whose shift gives the system
matrices by least squares (as in MOESP-type and most practical N4SID
codes), computed from one LQ factor:

1. Block Hankel matrices of ``i = block_rows`` past and ``i`` future rows,
   ``j = T - 2 i + 1`` columns, stacked as
   ``[U_{i+1|2i-1}; U_{i|i}; U_{0|i-1}; Y_{0|i-1}; Y_{i|i}; Y_{i+1|2i-1}]``
   (future inputs ``U_f``, past data ``W_p``, future outputs ``Y_f``); one
   QR of its transpose (``H = L Q^T``, ``L`` lower triangular). The oblique
   projection ``O_i = Y_f /_{U_f} W_p = M_i W_p`` is computed on coefficient
   rows of ``L`` (``Q`` is never formed: for signals ``a Q^T, b Q^T``,
   ``(a Q^T)(b Q^T)^T = a b^T``).
2. SVD of ``O_i Pi_{Uf-perp}``; the ``order`` leading singular vectors give
   the extended observability matrix ``Gamma_i = U_1 S_1^{1/2}``.
3. The state sequence in time, ``X = Gamma_i^+ M_i W_p`` ``[n, j]``: column
   ``t`` is the (non-steady) Kalman state at step ``t + i``.
4. ``[x_{k+1}; y_k] = [[A, B], [C, D]] [x_k; u_k] + [rho_w; rho_v]`` by least
   squares over the ``j - 1`` shifted pairs; ``[[Q, S], [S^T, R]]`` is the
   residual covariance.
5. ``K`` from the filter Riccati equation (`kalman_gain`) on ``(A, C, Q, R, S)``,
   with ``Q`` and ``R`` raised by ``1e-9`` of the state and output variances
   so the Riccati equation is always well posed (noise-free data give
   ``Q = R = S = 0``).

Noise-free data of a true order-``n`` system give ``A, B, C, D`` to
rounding. With a white input, ``A, B, C, D`` are consistent for any
``block_rows`` (the eigenvalue error falls as ``1/sqrt(T)``); with a
coloured input they carry a bias that vanishes as ``block_rows`` grows.
``Q, R, S`` and hence ``K`` come from non-steady-state Kalman states over a
horizon of ``block_rows`` steps: biased by roughly ``rho(A - K C)^block_rows``
whatever the input (measured: the noise impulse response ``C A^k K`` off by
0.09 at ``block_rows = 8``, 0.03 at 15, 0.015 at 30, for ``rho(A - K C)`` of
0.90-0.93). On the building's multisine data the shifted sequence gave
better held-out simulations than the two sequences ``X_i, X_{i+1}`` of
the book's algorithm 2 (R^2 0.83 against 0.81 at 20 block rows), and
stable estimates at 10 to 30 block rows where algorithm 2 gave spectral
radii up to 1.6 (order 8, the seed-1 training set of 4000 points, fitted on
the first 80 % and simulated on the rest).

Stabilisation (``stabilize=True``): when the spectral radius of the estimated
``A`` is ``>= 1``, each eigenvalue ``lambda`` with ``|lambda| >= 1`` is moved
radially to ``min(1 / |lambda|, 0.999)`` (reflection into the unit disc,
capped at 0.999 so marginal modes become strictly stable) through the
eigen-decomposition ``A = V diag(lambda) V^{-1}``, ``A' = A + Re(V diag(lambda' -
lambda) V^{-1})``, which leaves the stable modes as they are. Should the
eigenvectors be too ill-conditioned for that to reach ``rho(A') < 1``, ``A``
is scaled by ``0.999 / rho(A)`` instead. ``B`` is then refitted by least
squares with ``A'`` fixed, and ``Q, S`` (and ``K``) recomputed from the new
residuals.

Scaling is the caller's job: n4sid works on the data as given. Centre and
scale the channels first (comparable variances across channels): any
constant offset in ``y`` that the inputs do not explain is identified as a
mode at ``lambda = 1`` and takes one of the ``order`` states. Float64 only.

Under ``vmap`` the LAPACK calls are chained one after another
(`jbc._lapack.after`): concurrent batched LAPACK calls deadlock XLA's CPU
runtime.

Cost: one QR of a ``[T - 2 i + 1, 2 i (m + p)]`` matrix dominates (for
``T = 4000, m = 12, p = 8, i = 20``: ``[3961, 800]``); then SVDs of
``(m + p) i``-sized blocks.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from jbc._lapack import after
from jbc._validation import is_concrete
from jbc.models.linear import LinearStateSpace, kalman_gain
from jbc.pytree import Struct

#: Relative cut-off of the pseudo-inverses of the past-data blocks of ``L``:
#: noise-free data make them singular to rounding (~1e-14 relative).
PINV_RTOL = 1e-10
#: Regularisation of the residual covariances, relative to the signal variances.
COV_REG = 1e-9
#: Radius the stabilisation moves unstable and marginal eigenvalues to (at most).
STABLE_RADIUS = 0.999


class N4sidInfo(Struct):
    """Diagnostics of one `n4sid` fit (a pytree: passes through `jit` and `vmap`).

    Attributes:
      singular_values: singular values of the weighted oblique projection
        ``[p * block_rows]``, largest first (the order shows as a gap).
      spectral_radius_before: spectral radius of the least-squares ``A``,
        before any stabilisation ``[]``.
      spectral_radius: spectral radius of the returned ``A`` ``[]``.
      stabilized: whether ``A`` was changed to make it stable ``[]`` (bool).
      Q: state-noise covariance ``[n, n]`` (residuals of the state equation).
      R: output-noise covariance ``[p, p]``.
      S: cross covariance ``[n, p]``.
    """

    singular_values: jax.Array
    spectral_radius_before: jax.Array
    spectral_radius: jax.Array
    stabilized: jax.Array
    Q: jax.Array
    R: jax.Array
    S: jax.Array


def n4sid(u: jax.Array, y: jax.Array, *, order: int = 8, block_rows: int = 20,
          stabilize: bool = True) -> tuple[LinearStateSpace, N4sidInfo]:
    """Identify ``x_{k+1} = A x_k + B u_k + K e_k``, ``y_k = C x_k + D u_k + e_k`` by N4SID.

    See the module docstring for the algorithm. Written for one dataset: run
    several of one size at once with ``jax.vmap(partial(n4sid, order=...,
    ...))``; ``order``, ``block_rows`` and ``stabilize`` are static.

    Args:
      u: inputs ``[T, m]``, float64, centred and scaled by the caller.
      y: outputs ``[T, p]``, float64, centred and scaled by the caller.
      order: state dimension ``n`` (static), ``1 <= n <= p * (block_rows - 1)``.
      block_rows: past and future horizon ``i`` of the block Hankel matrices
        (static), ``>= 2``; larger than the order's observability index.
      stabilize: make ``A`` strictly stable when the estimate is not (static).

    Returns:
      ``(model, info)``: the `LinearStateSpace` and its `N4sidInfo`.

    Raises:
      ValueError: for a dtype other than float64, bad shapes, too few samples
        (``T > 2 * block_rows + order + m`` is required: the least squares of
        step 4 has ``n + m`` unknowns per row and ``T - 2 block_rows + 1``
        columns), an order the horizon cannot hold, or (concrete inputs)
        non-finite values.
    """
    u, y = _check_inputs(u, y, order, block_rows)
    return _n4sid(u, y, order=int(order), block_rows=int(block_rows), stabilize=bool(stabilize))


def _check_inputs(u, y, order, block_rows):
    """Host-side checks of `n4sid`'s arguments; returns the arrays as jax arrays."""
    for name, value in (("u", u), ("y", y)):
        dtype = getattr(value, "dtype", None)
        if dtype is not None and dtype != np.float64:
            raise ValueError(f"n4sid: {name} must be float64 (identification needs it), got {dtype}; "
                             "convert with .astype(np.float64) and enable x64 "
                             "(jax.config.update('jax_enable_x64', True) or jax.enable_x64(True))")
    u, y = jnp.asarray(u), jnp.asarray(y)
    for name, value in (("u", u), ("y", y)):
        if value.dtype != jnp.float64:
            raise ValueError(f"n4sid: {name} became {value.dtype}: JAX's float64 mode is off; enable it with "
                             "jax.config.update('jax_enable_x64', True) or jax.enable_x64(True)")
    if u.ndim != 2 or u.shape[1] < 1:
        raise ValueError(f"n4sid: u: expected shape [T, m] with m >= 1, got {u.shape}")
    T, m = u.shape
    if y.ndim != 2 or y.shape[0] != T or y.shape[1] < 1:
        raise ValueError(f"n4sid: y: expected shape [T, p] = [{T}, p] (T from u) with p >= 1, got {y.shape}")
    p = y.shape[1]
    if not (isinstance(block_rows, (int, np.integer)) and block_rows >= 2):
        raise ValueError(f"n4sid: block_rows: expected an integer >= 2, got {block_rows!r}")
    if not (isinstance(order, (int, np.integer)) and 1 <= order <= p * (block_rows - 1)):
        raise ValueError(f"n4sid: order: expected an integer in [1, p * (block_rows - 1)] = "
                         f"[1, {p * (block_rows - 1)}], got {order!r}")
    if T <= 2 * block_rows + order + m:
        raise ValueError(f"n4sid: u, y: expected T > 2 * block_rows + order + m = {2 * block_rows + order + m} "
                         f"samples, got T = {T}")
    if is_concrete(u, y):
        for name, value in (("u", u), ("y", y)):
            if not bool(jnp.all(jnp.isfinite(value))):
                raise ValueError(f"n4sid: {name}: expected finite values, got NaN or inf")
    return u, y


def _block_hankel_t(w: jax.Array, rows: int, cols: int) -> jax.Array:
    """Transposed block Hankel matrix ``[cols, rows * c]``: row ``t`` is ``w[t], ..., w[t + rows - 1]``."""
    idx = jnp.arange(cols)[:, None] + jnp.arange(rows)[None, :]
    return w[idx].reshape(cols, rows * w.shape[1])


def _spectral_radius(A: jax.Array) -> jax.Array:
    return jnp.max(jnp.abs(jnp.linalg.eigvals(A)))


def _stabilized_a(A: jax.Array, rho: jax.Array) -> jax.Array:
    """``A`` with every eigenvalue of modulus ``>= 1`` moved to modulus ``min(1/|l|, 0.999)``."""
    lam, V = jnp.linalg.eig(after(A, rho))
    mag = jnp.abs(lam)
    target = jnp.minimum(1.0 / jnp.maximum(mag, 1e-300), STABLE_RADIUS)
    delta = jnp.where(mag >= 1.0, lam * (target / jnp.maximum(mag, 1e-300) - 1.0), 0.0)
    # A + V diag(delta) V^-1; conjugate pairs get conjugate shifts, so the imaginary part is rounding
    A_eig = A + jnp.real(jnp.linalg.solve(V.T, (V * delta[None, :]).T).T)
    ok = jnp.all(jnp.isfinite(A_eig)) & (_spectral_radius(A_eig) < 1.0)
    return jnp.where(ok, A_eig, A * (STABLE_RADIUS / rho))


@partial(jax.jit, static_argnames=("order", "block_rows", "stabilize"))
def _n4sid(u, y, *, order, block_rows, stabilize):
    n, i = order, block_rows
    T, m = u.shape
    p = y.shape[1]
    j = T - 2 * i + 1
    Hu = _block_hankel_t(u, 2 * i, j)  # [j, 2 i m], column block k = u at offset k
    Hy = _block_hankel_t(y, 2 * i, j)
    HT = jnp.concatenate([Hu[:, (i + 1) * m:], Hu[:, i * m:(i + 1) * m], Hu[:, :i * m],
                          Hy[:, :i * p], Hy[:, i * p:(i + 1) * p], Hy[:, (i + 1) * p:]], axis=1)
    N = HT.shape[1]
    if j < N:  # zero columns of H change no inner product and make R square
        HT = jnp.concatenate([HT, jnp.zeros((N - j, N), HT.dtype)], axis=0)
    L = jnp.linalg.qr(HT, mode="r").T / jnp.sqrt(j)  # [N, N] lower triangular, H H^T / j = L L^T

    # row blocks: U_f^- | U_i | U_p | Y_p | Y_i | Y_f^-
    a1, a2 = m * (i - 1), m * i
    a4 = 2 * m * i + p * i
    a5 = a4 + p
    # O_i = Y_f /_{U_f} W_p (U_f = rows [0, a2), W_p = [a2, a4), Y_f = [a4, N))
    M_i = L[a4:, a2:a4] @ jnp.linalg.pinv(L[a2:a4, a2:a4], rtol=PINV_RTOL)
    O_i = M_i @ L[a2:a4, :]  # [p i, N]

    # O_i Pi_{U_f-perp}: drop the Q columns that span U_f
    U_svd, sv, _ = jnp.linalg.svd(O_i[:, a2:a4], full_matrices=False)
    sqrt_s = jnp.sqrt(sv[:n])
    # the state sequence in time, Gamma_i^+ O_i with O_i = M_i W_p: column t is the state at step t + i
    X = ((U_svd[:, :n].T / sqrt_s[:, None]) @ M_i) @ HT[:j, a2:a4].T  # [n, j]
    # [x_{k+1}; y_k] against [x_k; u_k], k = i .. i + j - 2, scaled so that products are covariances
    scale = 1.0 / jnp.sqrt(j - 1.0)
    lhs = jnp.concatenate([X[:, 1:], HT[:j - 1, a4:a5].T], axis=0) * scale  # [n + p, j - 1]
    rhs = jnp.concatenate([X[:, :-1], HT[:j - 1, a1:a2].T], axis=0) * scale  # [n + m, j - 1]
    X_next, X_now, U_now, Y_now = lhs[:n], rhs[:n], rhs[n:], lhs[n:]
    theta = jnp.linalg.lstsq(rhs.T, lhs.T)[0].T  # [[A, B], [C, D]]
    A, B, C, D = theta[:n, :n], theta[:n, n:], theta[n:, :n], theta[n:, n:]
    rho_before = _spectral_radius(A)
    stabilized = jnp.asarray(False)
    if stabilize:
        stabilized = rho_before >= 1.0
        A_s = _stabilized_a(A, rho_before)
        B_s = jnp.linalg.lstsq(after(U_now.T, A_s), (X_next - A_s @ X_now).T)[0].T
        A, B = jnp.where(stabilized, A_s, A), jnp.where(stabilized, B_s, B)
    A = after(A, rho_before)  # the Kalman gain's LAPACK calls wait for the eigenvalues (`jbc._lapack`)

    resid = lhs - jnp.block([[A, B], [C, D]]) @ rhs
    cov = resid @ resid.T  # [n + p, n + p], already divided by j - 1 through the scale
    cov = 0.5 * (cov + cov.T)
    Q, S, R = cov[:n, :n], cov[:n, n:], cov[n:, n:]
    # lift Q and R by a tiny fraction of the signal variances: the Riccati equation stays well posed
    eps = jnp.finfo(L.dtype).tiny
    q_reg = COV_REG * jnp.sum(X_now * X_now) / n + eps
    r_reg = COV_REG * jnp.sum(Y_now * Y_now) / p + eps
    K, _ = kalman_gain(A, C, Q + q_reg * jnp.eye(n, dtype=L.dtype), R + r_reg * jnp.eye(p, dtype=L.dtype), S)

    model = LinearStateSpace(A=A, B=B, C=C, D=D, K=K)
    info = N4sidInfo(singular_values=sv, spectral_radius_before=rho_before,
                     spectral_radius=_spectral_radius(after(A, K)), stabilized=stabilized, Q=Q, R=R, S=S)
    return model, info
