"""The predictor role: what the MPC and the forecast evaluation need of a model.

A predictor is a pytree (its leaves are its parameters; `jbc.pytree.Struct`)
with two pure methods:

- ``init_state(past [n, 21]) -> state``: the state after the last ``n``
  observed blocks, columns `MODEL_CHANNELS` (inputs ``u``, outputs ``y``,
  ``p_th``): the Kalman filter in forward-innovation form for LSS-NL, the
  LSTM encoder for ENC-DEC;
- ``predict(state, u_future [H, 12]) -> (y [H, 8], z [H, 1])``: zone
  temperatures (degC) and ``p_th`` (kW) over the inputs ``u = (u_c, u_nc)``.

Both are jittable, differentiable in ``u_future`` (the MPC's Jacobians come
from `jax.jacfwd` through ``predict``) and vmappable over stacked instances
of one shape. DESIGN.md writes them ``init_state(params, past)`` and
``predict(params, state, u)``: here the parameters are the object itself.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import jax

from jbc import signals

__all__ = ["MODEL_CHANNELS", "Predictor"]

#: Columns of a predictor's observed past, in order: inputs u (12), outputs y (8), p_th (1).
MODEL_CHANNELS: tuple[str, ...] = signals.MODEL_INPUTS + signals.OUTPUTS + signals.NONLINEAR


@runtime_checkable
class Predictor(Protocol):
    """A predictive model of the building (module docstring)."""

    def init_state(self, past: jax.Array) -> Any:
        """State after the observed ``past [n, 21]`` (`MODEL_CHANNELS`)."""
        ...

    def predict(self, state: Any, u_future: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``(y [H, 8] degC, z [H, 1] kW)`` over ``u_future [H, 12]``."""
        ...
