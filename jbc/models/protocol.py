"""The predictor role: what the MPC and the forecast evaluation need of a model.

A predictor is a pytree (its leaves are its parameters; `jbc.pytree.Struct`)
with two pure methods:

- ``init_state(past [n, 21]) -> state``: the state after the last ``n``
  observed blocks, columns `MODEL_CHANNELS` (inputs ``u``, outputs ``y``,
  ``p_th``): the Kalman filter in forward-innovation form for LSS-NL, the
  LSTM encoder for ENC-DEC;
- ``predict(state, u_future [H, 12]) -> (y [H, 8], z [H, 1])``: zone
  temperatures (degC) and ``p_th`` (kW) over the inputs ``u = (u_c, u_nc)``.

A *recurrent* predictor (`RecurrentPredictor`) also exposes its recursion,
``step(state, u [12]) -> (state, y [8], z [1])``: one block's outputs and
the next state, so that ``predict`` is ``step`` scanned over the horizon.
The MPC's SQP (`jbc.solvers.sqp`) linearises ``step`` per block and keeps
the states as QP variables, which keeps its QPs banded. A *supported*
predictor (`SupportedPredictor`) also says, by ``support(u [12], y [8])``,
how densely its training data surround an operating point (LSS-NL: the
kernel density of its ridge), so that the MPC can keep its plans where the
model has seen data.

Both are jittable, differentiable in ``u_future`` (the MPC's Jacobians come
from `jax.jacfwd` through ``predict``) and vmappable over stacked instances
of one shape. DESIGN.md writes them ``init_state(params, past)`` and
``predict(params, state, u)``: here the parameters are the object itself.

Missing observations: a non-finite entry of ``past`` is a sample the
building did not deliver (a dropped sensor reading). ``init_state``
treats it as missing and returns a finite state: LSS-NL's Kalman filter
skips the measurement update of a missing output (`jbc.models.linear.filter_state`),
and an input, or any channel of ENC-DEC's encoder, is carried forward from
its last observed value (`fill_missing`). The masks are arrays, so this
holds under ``jit`` and ``vmap`` with the shapes unchanged.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import jax
import jax.numpy as jnp

from jbc import signals

__all__ = ["MODEL_CHANNELS", "Predictor", "RecurrentPredictor", "SupportedPredictor", "fill_missing"]

#: Columns of a predictor's observed past, in order: inputs u (12), outputs y (8), p_th (1).
MODEL_CHANNELS: tuple[str, ...] = signals.MODEL_INPUTS + signals.OUTPUTS + signals.NONLINEAR


def fill_missing(x: jax.Array, observed: jax.Array) -> jax.Array:
    """``x [n, m]`` with each unobserved entry replaced by the last observed one of its column before it.

    Entries before a column's first observation become 0 (for standardised
    channels: the training mean). The unobserved entries of ``x`` are never
    read (NaN there reaches neither the result nor its gradients). Pure JAX.

    Args:
      x: ``[n, m]``, oldest row first.
      observed: ``[n, m]`` bool, where ``x`` holds a sample.
    """
    rows = jnp.arange(x.shape[0])[:, None]
    last = jax.lax.cummax(jnp.where(observed, rows, -1), axis=0)  # [n, m]: the row of each column's last sample
    held = jnp.take_along_axis(jnp.where(observed, x, 0), jnp.maximum(last, 0), axis=0)
    return jnp.where(last >= 0, held, 0)


@runtime_checkable
class Predictor(Protocol):
    """A predictive model of the building (module docstring)."""

    def init_state(self, past: jax.Array) -> Any:
        """State after the observed ``past [n, 21]`` (`MODEL_CHANNELS`)."""
        ...

    def predict(self, state: Any, u_future: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``(y [H, 8] degC, z [H, 1] kW)`` over ``u_future [H, 12]``."""
        ...


@runtime_checkable
class RecurrentPredictor(Predictor, Protocol):
    """A predictor whose ``predict`` is its ``step`` scanned over the horizon (module docstring)."""

    def step(self, state: Any, u: jax.Array) -> tuple[Any, jax.Array, jax.Array]:
        """``(next state, y [8] degC, z [1] kW)`` of one block with inputs ``u [12]`` from ``state``."""
        ...


@runtime_checkable
class SupportedPredictor(Predictor, Protocol):
    """A predictor that can say how well its training data cover an operating point.

    ``support`` is large where the model has seen data and small where it
    extrapolates; the MPC can keep its plans where it is at least
    ``MpcConfig.support_min`` (`jbc.solvers.mpc_problem`). Pure JAX, differentiable.
    """

    def support(self, u: jax.Array, y: jax.Array) -> jax.Array:
        """Scalar support of one block's inputs ``u [12]`` and outputs ``y [8]``."""
        ...
