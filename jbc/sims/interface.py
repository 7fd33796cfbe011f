"""The plant role: what a closed loop, a data set or a comparison needs of a building simulation.

Two implementations: `jbc.sims.plant.JaxPlant` (pure JAX, jittable) and
`jbc.sims.energyplus.EnergyPlusPlant` (EnergyPlus in a worker process,
Python loop only). Code that drives a plant is typed against `Plant` and
never asks which one it holds.

A run has three parts:

1. ``episode = plant.reset(weather, start_s, n_blocks, horizon=H)``: set up
   ``n_blocks`` 15-minute blocks from ``start_s`` (after the plant's own
   warm-up under ``u_warmup``); the `Episode` holds the plant state, the
   observation at ``start_s``, what `Plant.advance` reads per block
   (``inputs``) and the exogenous forecast table.
2. ``state, values = plant.advance(episode.inputs, state, u_c, b)``: block
   ``b`` under the 9 setpoints ``u_c``; ``values`` in ``plant.channels``
   order. Pure JAX where ``plant.jittable``.
3. ``plant.simulate(u_c, weather, start_s, ...)``: open loop over a control
   sequence, the 15-minute `jbc.signals.Trajectory`.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import jax

from jbc.pytree import Struct, static_field
from jbc.signals import Trajectory

__all__ = ["CONTROL_STEP_S", "Episode", "FORECAST_CHANNELS", "Plant"]

#: Length of one control block (s): the plant role's step.
CONTROL_STEP_S = 900.0
#: Exogenous channels of `Episode.forecast` (a controller's perfect forecasts), in this order.
FORECAST_CHANNELS = ("ghi", "t_out", "rh", "p_pv", "p_other")


class Episode(Struct):
    """A run set up by `Plant.reset`.

    Attributes:
      state: the plant state at ``start_s`` (a pytree; ``None`` where the
        plant keeps its state elsewhere, as EnergyPlus does).
      values: observation ``[len(plant.channels)]`` at ``start_s`` (end of
        the last warm-up block).
      inputs: what `Plant.advance` reads for each block (the JAX plant's
        drivers; ``None`` for EnergyPlus).
      forecast: exogenous values ``[n_blocks + horizon, 5]`` per block
        (`FORECAST_CHANNELS`: block-mean ``ghi``, ``p_pv``, ``p_other``,
        block-end ``t_out``, ``rh``); rows past the weather's end repeat the
        last one.
      start_s: UTC POSIX time of the observation, the start of block 0 (static).
      utc_offset_h: local standard time minus UTC (static).
    """

    state: Any
    values: jax.Array
    inputs: Any
    forecast: jax.Array
    start_s: float = static_field()
    utc_offset_h: float = static_field(default=0.0)


@runtime_checkable
class Plant(Protocol):
    """A building simulation stepped in 15-minute blocks.

    Attributes:
      name: a short label (``"JAX plant"``, ``"EnergyPlus plant"``).
      channels: names of the values `advance` returns (`jbc.sims.plant.PLANT_CHANNELS`).
      recorded_channels: the `channels` that hold data (the others are NaN).
      control_step_s, plant_step_s: block length and internal step, s.
      jittable: `advance` is pure JAX, so a closed loop can run in one `lax.scan`.
      resumable: a run can restart from a saved ``state`` (checkpoints); a
        plant that cannot resumes a checkpointed run by replaying its
        recorded actions, so its runs must be deterministic.
    """

    name: str
    channels: tuple[str, ...]
    recorded_channels: tuple[str, ...]
    control_step_s: float
    plant_step_s: float
    jittable: bool
    resumable: bool

    def reset(self, weather, start_s: float, n_blocks: int, *, horizon: int = 0, u_warmup=None) -> Episode:
        """Set up ``n_blocks`` blocks from ``start_s`` (UTC POSIX s); ``weather`` a `Weather` or EPW path."""
        ...

    def advance(self, inputs, state, u_c: jax.Array, block) -> tuple[Any, jax.Array]:
        """Block ``block`` of the episode under ``u_c [9]``: ``(state, values [len(channels)])``."""
        ...

    def simulate(self, u_c, weather, start_s: float, *, warmup_days: int = 7, progress: bool = False) -> Trajectory:
        """Open loop: ``u_c [K, 9]`` from ``start_s``; the 15-minute trajectory of `recorded_channels`."""
        ...

    def metadata(self) -> dict:
        """What identifies the plant in a data set's or a run's metadata (JSON values)."""
        ...
