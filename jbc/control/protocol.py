"""What a controller sees and returns.

A controller is an object with

- ``name`` (str), ``horizon`` (int: forecast blocks it wants, 0 for none)
  and ``jittable`` (bool: ``act`` is pure JAX, so the runner can put the
  whole closed loop in one ``lax.scan``);
- ``init() -> state``: its initial state, a pytree of arrays (``()`` if none);
- ``act(state, observation, forecast) -> (u_c, state, info)``: the 9
  setpoints ``u_c`` (order `jbc.signals.CONTROLS`) for the next 15-minute
  block, its new state, and ``info``: a `StepInfo`.

Controllers that call external solvers set ``jittable = False``; the runner
then drives them from a Python loop.
"""

from __future__ import annotations

import dataclasses
from dataclasses import field
from typing import Any, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
from jbc.pytree import Struct
from jbc.signals import OUTPUTS
from jbc.status import Status

N_ZONES = len(OUTPUTS)


class StepInfo(Struct):
    """Per-step information a controller reports.

    Attributes:
      status: a `Status` value (int array scalar).
      solve_time_s: wall time of the step as the controller measured it
        (0 where it cannot, e.g. inside ``jit``).
      iterations: solver iterations (0 for rule-based control).
      objective: the controller's objective value (an MPC's predicted objective over its horizon), or 0.
      solver_status: the controller's solver's own `Status` code (0 for rule-based control).
      predicted_p_th: the thermal power the controller predicted for this block (kW; 0 if none).
      predicted_p_grid: the grid exchange ``p_el - p_pv`` it predicted for this block (kW; 0 if none),
        to compare with what the plant then did.
      predicted_p_el: the building's electric power ``p_th + p_other`` it predicted for this block (kW; 0 if none).
      predicted_t_zone: the zone temperatures ``[8]`` it predicted at this block's end (degC; 0 if none).
      support: its model's support of this block's inputs and predicted outputs
        (`jbc.models.protocol.SupportedPredictor`: LSS-NL's kernel density, >= 0; -1 where the model has none).
      n_missing: its model's channels (`jbc.models.protocol.MODEL_CHANNELS`) that were missing
        (non-finite) in the observation it read, which the model skips or imputes (`jbc.models.protocol`);
        0 if none (int).
      message: what happened, in words (static, so not in the numeric records `INFO_CHANNELS`; the
        runner keeps the first of each non-OK status, `jbc.control.runner.ClosedLoopResult.reasons`).
        "" where the controller says nothing (inside ``jit`` it must be the same every step).
    """

    status: jax.Array = field(default_factory=lambda: jnp.asarray(Status.OK, jnp.int32))
    solve_time_s: jax.Array = field(default_factory=lambda: jnp.asarray(0.0))
    iterations: jax.Array = field(default_factory=lambda: jnp.asarray(0, jnp.int32))
    objective: jax.Array = field(default_factory=lambda: jnp.asarray(0.0))
    solver_status: jax.Array = field(default_factory=lambda: jnp.asarray(Status.OK, jnp.int32))
    predicted_p_th: jax.Array = field(default_factory=lambda: jnp.asarray(0.0))
    predicted_p_grid: jax.Array = field(default_factory=lambda: jnp.asarray(0.0))
    predicted_p_el: jax.Array = field(default_factory=lambda: jnp.asarray(0.0))
    predicted_t_zone: jax.Array = field(default_factory=lambda: jnp.zeros(N_ZONES))
    support: jax.Array = field(default_factory=lambda: jnp.asarray(-1.0))
    n_missing: jax.Array = field(default_factory=lambda: jnp.asarray(0, jnp.int32))
    message: str = field(default="", metadata=dict(static=True))


def _numeric_fields(info) -> tuple:
    """`StepInfo`'s array fields (its static ``message`` is text)."""
    return tuple(f for f in dataclasses.fields(info) if not f.metadata.get("static", False))


#: the per-step records' columns: each scalar `StepInfo` field by its name, a vector field ``v [n]`` as
#: ``v_1 .. v_n`` (``predicted_t_zone_1..8``)
INFO_CHANNELS = tuple(name for f in _numeric_fields(StepInfo)
                      for n in [int(jnp.size(f.default_factory()))]
                      for name in ([f.name] if n == 1 else [f"{f.name}_{i + 1}" for i in range(n)]))


def info_row(info: StepInfo, dtype) -> jax.Array:
    """``info`` as one row ``[len(INFO_CHANNELS)]`` of ``dtype`` (pure JAX)."""
    return jnp.concatenate([jnp.ravel(jnp.asarray(getattr(info, f.name), dtype)) for f in _numeric_fields(info)])


class Observation(Struct):
    """The plant's last 15-minute block: ``values [n]`` named by ``channels``.

    Attributes:
      values: the block's values (end-of-block temperatures, block-mean powers).
      channels: their names (static), the plant's channel order.
      t_s: UTC POSIX time of the block end (float64 where x64 is on).
      state: the plant's own state at the block end where the plant keeps it
        as a pytree (`jbc.sims.plant.PlantState` of the JAX plant), else
        ``None``. Only a controller that knows the plant (the oracle MPC,
        `jbc.control.oracle`) reads it; a real building has none.
    """

    values: jax.Array
    channels: tuple[str, ...] = field(metadata=dict(static=True))
    t_s: jax.Array = field(default_factory=lambda: jnp.asarray(0.0))
    state: Any = None

    def __getitem__(self, name: str) -> jax.Array:
        return self.values[..., self.channels.index(name)]


class Forecast(Struct):
    """Perfect forecasts over the next ``H`` blocks: ``values [H, m]``.

    Row 0 is the block the controller is deciding. Channels are the plant's
    exogenous block channels (``ghi``, ``t_out``, ``rh``, ``p_pv``, ``p_other``).
    """

    values: jax.Array
    channels: tuple[str, ...] = field(metadata=dict(static=True))

    def __getitem__(self, name: str) -> jax.Array:
        return self.values[..., self.channels.index(name)]

    @property
    def horizon(self) -> int:
        return int(self.values.shape[-2])


@runtime_checkable
class Controller(Protocol):
    """A controller (module docstring): rule-based, MPC, or any object of this shape."""

    name: str
    horizon: int
    jittable: bool

    def init(self) -> Any:
        """The controller's initial state (a pytree of arrays; ``()`` if none)."""
        ...

    def act(self, state: Any, observation: Observation, forecast: Forecast) -> tuple[jax.Array, Any, StepInfo]:
        """``(u_c [9], state, info)`` for the next block."""
        ...
