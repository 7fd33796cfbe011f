"""The JAX plant in the plant role (`jbc.sims.interface.Plant`).

`JaxPlant` wraps the pure functions of `jbc.sims.plant.core` around one
`PlantParams`: `reset` makes the drivers of a run from the weather and
runs one block under ``u_warmup`` so that the first observation exists,
`advance` is `jbc.sims.plant.advance` on block ``b`` of those drivers
(pure, jittable, differentiable), and `simulate` runs a control sequence
open loop after an EnergyPlus-style warm-up, in pieces and chunks so that
memory stays bounded and one compiled program serves every run.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from jbc import calendar, constraints, signals
from jbc._progress import Progress
from jbc.pytree import Struct
from jbc.sims.interface import FORECAST_CHANNELS, Episode
from jbc.sims.plant.core import advance, initial_state, simulate_chunked
from jbc.sims.plant.drivers import (CONTROL_STEP_S, PLANT_STEP_S, SUBSTEPS, Drivers, drivers_to_blocks,
                                    make_drivers)
from jbc.sims.plant.outputs import PLANT_CHANNELS
from jbc.sims.plant.params import PlantParams, default_params, energyplus_params
from jbc.sims.weather import Weather, read_epw

__all__ = ["JaxPlant", "as_weather", "block_drivers", "forecast_table"]

BLOCKS_PER_DAY = 96


def as_weather(weather) -> Weather:
    """A `Weather` (validated) from a `Weather` or an EPW path; ``ValueError`` otherwise."""
    if isinstance(weather, Weather):
        return weather.validate()
    if isinstance(weather, (str, bytes)) or hasattr(weather, "__fspath__"):
        return read_epw(weather)
    raise ValueError(f"weather: expected a jbc.sims.weather.Weather or an EPW path, got {type(weather).__name__}")


def block_drivers(drivers: Drivers, b, n: int = 1) -> Drivers:
    """Drivers of blocks ``b .. b + n - 1`` (``b`` may be traced)."""
    return jax.tree_util.tree_map(lambda x: jax.lax.dynamic_slice_in_dim(x, b * SUBSTEPS, n * SUBSTEPS, axis=0),
                                  drivers)


def forecast_table(drivers: Drivers, n_blocks: int, horizon: int) -> jax.Array:
    """Exogenous block values ``[n_blocks + horizon, 5]`` (`FORECAST_CHANNELS`) of drivers from block 0.

    Rows past the drivers' end repeat the last block they hold.
    """
    table = drivers_to_blocks(drivers).array(FORECAST_CHANNELS)[:n_blocks + horizon]
    if table.shape[0] < n_blocks:
        raise ValueError(f"drivers: cover {table.shape[0]} blocks, the run needs {n_blocks}")
    pad = n_blocks + horizon - table.shape[0]
    return jnp.concatenate([table, jnp.repeat(table[-1:], pad, axis=0)], axis=0) if pad else table


@jax.jit
def _advance(params, state, u_c, d_block):
    return advance(params, state, u_c, d_block)


class JaxPlant(Struct):
    """The building as a pure JAX plant (`jbc.sims.interface.Plant`).

    A pytree (its leaves are the parameters'), so a jitted closed loop
    takes it as an argument and `vmap` runs many plant variants at once.

    Attributes:
      params: `PlantParams` (default `jbc.sims.plant.default_params`).
    """

    params: PlantParams = dataclasses.field(default_factory=default_params)

    name = "JAX plant"
    channels = PLANT_CHANNELS
    recorded_channels = PLANT_CHANNELS
    control_step_s = CONTROL_STEP_S
    plant_step_s = PLANT_STEP_S
    jittable = True
    resumable = True

    def __check_init__(self) -> None:
        if not isinstance(self.params, PlantParams):
            raise ValueError(f"JaxPlant.params: expected a jbc.sims.plant.PlantParams, got "
                             f"{type(self.params).__name__}")

    # -- the plant role ---------------------------------------------------------------------------------
    def reset(self, weather, start_s: float, n_blocks: int, *, horizon: int = 0, u_warmup=None) -> Episode:
        """Drivers for ``n_blocks`` blocks from ``start_s``, and the state and observation at ``start_s``.

        The plant starts from `jbc.sims.plant.initial_state` one block
        before ``start_s`` and runs that block under ``u_warmup`` (default
        `jbc.constraints.SAFE_ACTION`), which gives the first observation.
        Forecast rows reach ``horizon`` blocks past the run where the weather does.

        Raises:
          ValueError: the weather does not cover the run (the message gives both spans).
        """
        w = as_weather(weather)
        fine = w.resample(PLANT_STEP_S)
        t0 = float(start_s) - CONTROL_STEP_S
        t1 = float(start_s) + n_blocks * CONTROL_STEP_S
        fine.check_covers(t0, t1, what="weather")
        t_end = min(t1 + horizon * CONTROL_STEP_S, float(fine.times_s()[-1]))
        drivers = make_drivers(self.params, fine.between(t0, t_end))
        u0 = constraints.SAFE_ACTION if u_warmup is None else u_warmup
        constraints.check_controls(u0, name="u_warmup", tank_rule=False)
        dtype = jnp.result_type(drivers.t_out)
        state, values = _advance(self.params, initial_state(self.params), jnp.asarray(u0, dtype),
                                 drivers.isel(0, SUBSTEPS))
        inputs = drivers.isel(SUBSTEPS, drivers.n_steps)
        return Episode(state=state, values=values, inputs=inputs, forecast=forecast_table(inputs, n_blocks, horizon),
                       start_s=float(start_s), utc_offset_h=float(w.location.utc_offset_h))

    def advance(self, inputs: Drivers, state, u_c, block):
        """Block ``block`` of the episode's drivers under ``u_c [9]`` (`jbc.sims.plant.advance`); pure."""
        return advance(self.params, state, u_c, block_drivers(inputs, block))

    def simulate(self, u_c, weather, start_s: float, *, warmup_days: int = 7, progress: bool = False,
                 piece_days: int = 365, chunk_blocks: int = BLOCKS_PER_DAY) -> signals.Trajectory:
        """Open loop: ``u_c [K, 9]`` from ``start_s`` (UTC POSIX s, on the weather's 3-minute grid).

        ``warmup_days`` repetitions of the first day under ``u_c[0]`` come
        first (EnergyPlus' warm-up; 0: start from `initial_state`). Long runs
        go in pieces of ``piece_days`` carrying the plant state, so memory
        stays bounded (a year of 3-minute drivers is about 50 MB), each piece
        through `jbc.sims.plant.simulate_chunked` in chunks of
        ``chunk_blocks`` (the last chunk is padded with the last control and
        cut off, so one compiled program serves every run). Each piece's
        drivers come from the weather with a two-sample margin, so the
        pieces join seamlessly.

        Returns:
          `Trajectory` ``[K, len(PLANT_CHANNELS)]`` stamped at block ends.
        """
        u = np.asarray(u_c, dtype=np.float64)
        w = as_weather(weather)
        t0 = float(start_s)
        k = u.shape[0]
        need_end = t0 + max(k * CONTROL_STEP_S, BLOCKS_PER_DAY * CONTROL_STEP_S if warmup_days else 0.0)
        w.check_covers(t0, need_end, what="weather")
        piece = chunk_blocks * math.ceil(BLOCKS_PER_DAY * piece_days / chunk_blocks)
        n_warm = BLOCKS_PER_DAY * warmup_days
        bar = Progress(n_warm + k, "JAX plant", disable=not progress, warmup=n_warm,
                       warmup_label=f"warm-up ({warmup_days} x the first day, unrecorded)")
        done = [0]

        def callback(offset):
            def update(i, _total):  # a padded last chunk runs past the end: clamp
                target = min(offset + i, n_warm + k)
                bar.update(target - done[0])
                done[0] = target
            return update

        params = self.params
        state = initial_state(params)
        parts = []
        try:
            for b0 in range(0, k, piece):
                n = min(piece, k - b0)
                n_run = chunk_blocks * math.ceil(n / chunk_blocks)  # the last piece is padded to whole chunks
                d = _drivers(params, w, t0 + b0 * CONTROL_STEP_S, n_run)
                if b0 == 0 and warmup_days:
                    covered = t0 + BLOCKS_PER_DAY * CONTROL_STEP_S <= float(w.times_s()[-1]) + 1e-6
                    day = d if n_run >= BLOCKS_PER_DAY and covered else _drivers(params, w, t0, BLOCKS_PER_DAY)
                    d_warm = day.isel(0, SUBSTEPS * BLOCKS_PER_DAY).tile(warmup_days)
                    state, _ = simulate_chunked(params, state, np.repeat(u[:1], n_warm, axis=0), d_warm,
                                                chunk_blocks=chunk_blocks, callback=callback(0))
                u_run = np.concatenate([u[b0:b0 + n], np.repeat(u[b0 + n - 1:b0 + n], n_run - n, axis=0)])
                state, traj = simulate_chunked(params, state, u_run, d, chunk_blocks=chunk_blocks,
                                               callback=callback(n_warm + b0))
                parts.append(traj.isel(0, n))
        finally:
            bar.close()
        return signals.concatenate(parts)

    def metadata(self) -> dict:
        """``{"plant": "jax", "plant_params": "default_params" | "energyplus_params" | "custom"}``."""
        def same(a, b):
            la, ta = jax.tree_util.tree_flatten(a)
            lb, tb = jax.tree_util.tree_flatten(b)
            return ta == tb and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))

        known = {"default_params": default_params, "energyplus_params": energyplus_params}
        name = next((n for n, make in known.items() if same(self.params, make())), "custom")
        return dict(plant="jax", plant_params=name)


def _drivers(params, w: Weather, t0: float, n_blocks: int) -> Drivers:
    """Drivers of ``n_blocks`` blocks from ``t0``, from weather with a margin; the tail beyond it repeats."""
    margin = 2.0 * w.step_s  # resampling sees the neighbours of each end, as inside a longer run
    t1 = min(t0 + n_blocks * CONTROL_STEP_S, float(w.times_s()[-1]))
    d = make_drivers(params, w.between(t0 - margin, t1 + margin))
    i0 = (t0 + PLANT_STEP_S - d.start_s) / PLANT_STEP_S
    if abs(i0 - round(i0)) > 1e-6 or round(i0) < 0:
        raise ValueError(f"start: {calendar.to_datetime64(t0, w.location.utc_offset_h)} is not on the 3-minute "
                         f"plant grid of the weather (its steps end at multiples of 180 s from "
                         f"{calendar.to_datetime64(d.start_s, w.location.utc_offset_h)})")
    i0 = round(i0)
    n_steps = SUBSTEPS * n_blocks
    d = d.isel(i0, i0 + n_steps)
    short = n_steps - d.n_steps
    if short > 0:  # padding past the weather's end: results there are cut off
        d = jax.tree_util.tree_map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], short, axis=0)]), d)
    return d
