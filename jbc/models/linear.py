"""Linear state-space models in innovation form, simulation, steady-state Kalman gain and filter.

The model (Van Overschee & De Moor 1996, forward innovation form)::

    x_{k+1} = A x_k + B u_k + K e_k
    y_k     = C x_k + D u_k + e_k

with ``x [n]`` the state, ``u [m]`` the inputs, ``y [p]`` the outputs and
``e [p]`` the white innovation. Everything here is written for one model and
one trajectory (time-major arrays ``[T, .]``); batch with `jax.vmap`. All
functions are pure, jittable and differentiable and follow their inputs'
dtype (identification wants float64).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jbc._validation import check_array
from jbc.pytree import Struct

#: Doubling steps of `kalman_gain`: the error after k steps is of the order of
#: rho(A - K C)^(2^k), so 40 steps converge for closed-loop spectral radii up to 1 - 1e-10.
DOUBLING_STEPS = 40


class LinearStateSpace(Struct):
    """``x_{k+1} = A x_k + B u_k + K e_k``, ``y_k = C x_k + D u_k + e_k``.

    Attributes:
      A: state transition ``[n, n]``.
      B: input matrix ``[n, m]``.
      C: output matrix ``[p, n]``.
      D: feed-through ``[p, m]``.
      K: steady-state (predictor) Kalman gain ``[n, p]``.

    A stack of models (leading axes on every field, e.g. from `jax.vmap`) is
    a valid pytree too; the properties read the trailing axes.
    """

    A: jax.Array
    B: jax.Array
    C: jax.Array
    D: jax.Array
    K: jax.Array

    @property
    def order(self) -> int:
        """State dimension ``n``."""
        return self.A.shape[-1]

    @property
    def n_inputs(self) -> int:
        """Input dimension ``m``."""
        return self.B.shape[-1]

    @property
    def n_outputs(self) -> int:
        """Output dimension ``p``."""
        return self.C.shape[-2]

    def __check_init__(self) -> None:
        """Shapes as above (the same leading batch axes on every field, if any), floating dtype, finite values."""
        A = self.A
        if np.ndim(A) < 2:
            raise ValueError(f"LinearStateSpace.A: expected shape [n, n], got {np.shape(A)}")
        n = np.shape(A)[-1]
        batch = tuple(np.shape(A)[:-2])
        m = np.shape(self.B)[-1] if np.ndim(self.B) >= 2 else None
        p = np.shape(self.C)[-2] if np.ndim(self.C) >= 2 else None
        expected = {"A": (n, n), "B": (n, m), "C": (p, n), "D": (p, m), "K": (n, p)}
        names = {"A": "[n, n]", "B": "[n, m]", "C": "[p, n]", "D": "[p, m]", "K": "[n, p]"}
        for name, shape in expected.items():
            value = getattr(self, name)
            if None in shape or tuple(np.shape(value)) != batch + shape:
                raise ValueError(f"LinearStateSpace.{name}: expected shape {names[name]} = "
                                 f"{batch + tuple(s if s is not None else '?' for s in shape)} "
                                 f"(n={n}, m={m}, p={p}), got {np.shape(value)}")
            if not jnp.issubdtype(jnp.result_type(value), jnp.floating):
                raise ValueError(f"LinearStateSpace.{name}: expected a floating-point array, "
                                 f"got dtype {jnp.result_type(value)}")
            check_array("LinearStateSpace", name, value)


def simulate_states(model: LinearStateSpace, x0: jax.Array, u: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Deterministic response (``e = 0``) and the state trajectory.

    Args:
      model: the system.
      x0: initial state ``[n]``.
      u: inputs ``[T, m]``.

    Returns:
      ``(y, x)``: outputs ``y [T, p]`` (``y_k = C x_k + D u_k``) and states
      ``x [T + 1, n]`` with ``x[0] = x0`` and ``x[T]`` the state after the last
      input (the initial state of a continuation).
    """
    (_, x_T), (y, x) = lax.scan(_simulate_step, (model, x0), u)
    return y, jnp.concatenate([x, x_T[None]], axis=0)


def simulate(model: LinearStateSpace, x0: jax.Array, u: jax.Array) -> jax.Array:
    """Deterministic output ``y [T, p]`` from state ``x0 [n]`` under inputs ``u [T, m]``.

    See `simulate_states` for the states as well.
    """
    return simulate_states(model, x0, u)[0]


def filter_state(model: LinearStateSpace, u_past: jax.Array, y_past: jax.Array,
                 x0: jax.Array | None = None, *, observed: jax.Array | None = None) -> jax.Array:
    """State after the observed window, by the forward-innovation (steady-state Kalman) filter.

    Runs ``x_{k+1} = A x_k + B u_k + K (y_k - C x_k - D u_k)`` from ``x0`` over
    the ``n_p`` observed steps and returns ``x_{n_p}``, the state of the step
    right after the last observation: ``simulate(model, x, u_future)``
    predicts ``y`` from there on. The error ``x - x_true`` decays as
    ``(A - K C)^{n_p}`` when the data come from the model itself.

    A missing output (``observed`` False) gets no measurement update: its
    innovation is 0, so step ``k`` is the filter with that channel's row of
    ``C`` and ``D`` and column of ``K`` removed. (The optimal gain for the
    remaining channels would also need the innovation covariance, which the
    innovation form does not keep.) With every output missing the step is the
    model's own prediction ``A x_k + B u_k``.

    Args:
      model: the system (its ``K`` is the filter gain).
      u_past: observed inputs ``[n_p, m]`` (finite).
      y_past: observed outputs ``[n_p, p]``; entries where ``observed`` is False are never read.
      x0: state at the first observed step ``[n]`` (default zeros).
      observed: ``[n_p, p]`` bool, where ``y_past`` holds a measurement (default: its finite entries).

    Returns:
      ``x [n]``.
    """
    if x0 is None:
        x0 = jnp.zeros(model.order, jnp.result_type(model.A, u_past, y_past))
    if observed is None:
        observed = jnp.isfinite(y_past)
    (_, x), _ = lax.scan(_filter_step, (model, x0), (u_past, y_past, observed))
    return x


def kalman_gain(A: jax.Array, C: jax.Array, Q: jax.Array, R: jax.Array, S: jax.Array | None = None,
                *, doubling_steps: int = DOUBLING_STEPS) -> tuple[jax.Array, jax.Array]:
    """Steady-state predictor gain from the filter Riccati equation, by structured doubling.

    For ``x_{k+1} = A x_k + w_k``, ``y_k = C x_k + v_k`` with
    ``cov([w; v]) = [[Q, S], [S^T, R]]``, the stabilising solution ``P [n, n]`` of

        P = A P A^T + Q - (A P C^T + S) (C P C^T + R)^{-1} (A P C^T + S)^T

    gives ``K = (A P C^T + S) (C P C^T + R)^{-1}``, the gain of the
    innovation form (`LinearStateSpace`). The cross term is removed first
    (``A_s = A - S R^{-1} C``, ``Q_s = Q - S R^{-1} S^T``), then the
    structure-preserving doubling algorithm (Chu, Fan & Lin 2005) runs a fixed
    number of steps, so the function is jittable, vmappable and
    differentiable; its error falls as ``rho(A - K C)^(2^k)``.

    Args:
      A: ``[n, n]``. C: ``[p, n]``. Q: ``[n, n]`` (symmetric PSD).
      R: ``[p, p]`` (symmetric PD). S: ``[n, p]`` (default zeros).
      doubling_steps: fixed number of doubling steps (static).

    Returns:
      ``(K [n, p], P [n, n])``.

    Requires ``(A, C)`` detectable and ``(A_s, Q_s^{1/2})`` stabilisable
    (e.g. ``[[Q, S], [S^T, R]]`` positive definite); otherwise ``P`` is not
    finite.
    """
    n = A.shape[-1]
    if S is None:
        S = jnp.zeros((n, C.shape[-2]), jnp.result_type(A, C))
    # R^-1 C and (S R^-1)^T, [p, n] each, from one factorisation
    Rinv_C, Rinv_St = jnp.split(jnp.linalg.solve(R, jnp.concatenate([C, S.T], axis=1)), 2, axis=1)
    A_s = A - Rinv_St.T @ C
    Q_s = Q - Rinv_St.T @ S.T
    # control-form doubling on (A_s^T, C^T): A_k -> 0, H_k -> P
    G0 = C.T @ Rinv_C
    _, _, P = lax.fori_loop(0, doubling_steps, _doubling_step, (A_s.T, 0.5 * (G0 + G0.T), 0.5 * (Q_s + Q_s.T)))
    innovation_cov = C @ P @ C.T + R
    K = jnp.linalg.solve(innovation_cov, (A @ P @ C.T + S).T).T
    return K, P


# Loop bodies live at module level (the model rides in the carry) so that eager calls
# with the same shapes reuse the compiled loop instead of tracing a new closure.
def _simulate_step(carry, u_k):
    model, x = carry
    return (model, model.A @ x + model.B @ u_k), (model.C @ x + model.D @ u_k, x)


def _filter_step(carry, uyo):
    model, x = carry
    u_k, y_k, o_k = uyo
    e_k = jnp.where(o_k, y_k - model.C @ x - model.D @ u_k, 0)  # a missing output: no update
    return (model, model.A @ x + model.B @ u_k + model.K @ e_k), None


def _doubling_step(_, carry):
    """One step of the structure-preserving doubling algorithm (control form)."""
    A_k, G_k, H_k = carry
    n = A_k.shape[-1]
    W = jnp.eye(n, dtype=A_k.dtype) + G_k @ H_k
    Z = jnp.linalg.solve(W, jnp.concatenate([A_k, G_k @ A_k.T], axis=1))
    Z1, Z2 = Z[:, :n], Z[:, n:]
    G_next = G_k + A_k @ Z2
    H_next = H_k + A_k.T @ H_k @ Z1
    return A_k @ Z1, 0.5 * (G_next + G_next.T), 0.5 * (H_next + H_next.T)
