"""The closed loop: a controller driving the JAX plant over a period.

Block ``b`` is the ``b``-th 15-minute control step of the drivers. Block 0
runs `SAFE_ACTION` to produce the first observation; blocks
``1..warmup_blocks`` run the controller unrecorded (the plant settles);
the next ``n_blocks`` are the result. Before block ``b`` the controller
sees the plant's values at the end of block ``b - 1`` and perfect
forecasts of blocks ``b .. b + H - 1`` (weather, PV, non-thermal loads;
past the end of the drivers the last block repeats).

Two paths, one result: a jittable controller runs inside ``lax.scan`` in
chunks; any other controller runs from a Python loop with one jitted plant
block per step. Every ``checkpoint_every`` blocks the state is written to
an HDF5 checkpoint (atomically); a run started again with the same
arguments resumes from it and ends with identical results.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from jbc._hdf5 import atomic_write, open_checked
from jbc.constraints import SAFE_ACTION, AdmissibleSet
from jbc.control.protocol import INFO_CHANNELS, Forecast, Observation, Status, StepInfo
from jbc.signals import Trajectory
from jbc.sims import plant as jplant

CHECKPOINT_FORMAT = "jbc.closed_loop_checkpoint"
CHECKPOINT_VERSION = 1
RUN_CHANNELS = INFO_CHANNELS + ("projected",)
RUN_UNITS = {"status": "-", "solve_time_s": "s", "iterations": "-", "objective": "-", "projected": "-"}


@dataclass(frozen=True)
class ClosedLoopResult:
    """What a closed-loop run returns.

    Attributes:
      trajectory: the recorded blocks: the plant's channels, then
        `RUN_CHANNELS` (controller status, solve time, iterations, objective,
        and 1 where the runner projected the action onto the admissible set).
      n_projected: recorded blocks whose action was projected.
      n_fallback: recorded blocks where the controller fell back or raised.
      plant_state, controller_state: at the end.
      wall_s: wall time of the (last) call, seconds.
    """

    trajectory: Trajectory
    n_projected: int
    n_fallback: int
    plant_state: Any
    controller_state: Any
    wall_s: float


def _slice_blocks(drivers, b, n):
    """Drivers of blocks ``b .. b + n - 1`` (traceable ``b``)."""
    steps = jplant.SUBSTEPS

    def cut(x):
        return jax.lax.dynamic_slice_in_dim(x, b * steps, n * steps, axis=0)

    return jax.tree_util.tree_map(cut, drivers)


def _block_step(controller, admissible, params, drivers, table, fchannels, carry, b):
    """One block of the loop; shared by both paths (the scan body)."""
    pstate, cstate, obs_values, t_obs = carry
    horizon = controller.horizon
    forecast = Forecast(jax.lax.dynamic_slice_in_dim(table, b, horizon, axis=0), fchannels)
    obs = Observation(obs_values, jplant.PLANT_CHANNELS, t_obs)
    u, cstate, info = controller.act(cstate, obs, forecast)
    u_applied, moved = admissible.project(jnp.asarray(u, obs_values.dtype))
    pstate, values = jplant.advance(params, pstate, u_applied, _slice_blocks(drivers, b, 1))
    row = jnp.stack([jnp.asarray(getattr(info, k), values.dtype) for k in INFO_CHANNELS]
                    + [moved.astype(values.dtype)])
    return (pstate, cstate, values, t_obs + jplant.CONTROL_STEP_S), (values, row)


@jax.jit
def _bootstrap(params, pstate, drivers, u):
    return jplant.advance(params, pstate, u, _slice_blocks(drivers, 0, 1))


@functools.partial(jax.jit, static_argnames=("admissible", "n", "controller_type"))
def _run_chunk(controller, params, drivers, table, carry, b0, *, admissible, n, controller_type):
    """``lax.scan`` over blocks ``b0 .. b0 + n - 1`` (compiled once per chunk length).

    ``controller_type`` is in the cache key because jaxlib 0.10 may treat
    tree structures of two dataclass types with equal leaves as equal.
    """
    del controller_type

    def step(c, b):
        return _block_step(controller, admissible, params, drivers, table, _FCHANNELS, c, b)

    return jax.lax.scan(step, carry, b0 + jnp.arange(n))


_FCHANNELS = ("ghi", "t_out", "rh", "p_pv", "p_other")


def _forecast_table(drivers, total_blocks: int, horizon: int) -> jax.Array:
    blocks = jplant.drivers_to_blocks(drivers)
    table = blocks.array(_FCHANNELS)[:total_blocks]
    if table.shape[0] < total_blocks:
        raise ValueError(f"run_closed_loop: drivers cover {table.shape[0]} blocks, the run needs {total_blocks}")
    pad = jnp.repeat(table[-1:], max(horizon, 1), axis=0)
    return jnp.concatenate([table, pad], axis=0)


def _fingerprint(*trees, extra: str) -> str:
    h = hashlib.sha256(extra.encode())
    for tree in trees:
        leaves, treedef = jax.tree_util.tree_flatten(tree)
        h.update(str(treedef).encode())
        for leaf in leaves:
            a = np.asarray(leaf)
            h.update(str(a.dtype).encode() + str(a.shape).encode())
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _save_checkpoint(path: Path, fingerprint: str, next_block: int, carry, rows_values, rows_info,
                     complete: bool) -> None:
    with atomic_write(path) as f:
        f.attrs.update(format=CHECKPOINT_FORMAT, format_version=CHECKPOINT_VERSION, fingerprint=fingerprint,
                       next_block=next_block, complete=complete)
        f.create_dataset("values", data=np.asarray(rows_values))
        f.create_dataset("info", data=np.asarray(rows_info))
        g = f.create_group("carry")
        for i, leaf in enumerate(jax.tree_util.tree_leaves(carry)):
            g.create_dataset(str(i), data=np.asarray(leaf))


def _load_checkpoint(path: Path, fingerprint: str, carry_template):
    with open_checked(path, "checkpoint", CHECKPOINT_FORMAT, CHECKPOINT_VERSION,
                      "jbc.control.runner.run_closed_loop") as f:
        if f.attrs.get("fingerprint") != fingerprint:
            raise ValueError(f"checkpoint {path}: written by a different run (controller, plant, drivers or "
                             "period differ); delete it or choose another path")
        leaves, treedef = jax.tree_util.tree_flatten(carry_template)
        loaded = [jnp.asarray(np.asarray(f["carry"][str(i)]), dtype=jnp.asarray(t).dtype)
                  for i, t in enumerate(leaves)]
        return (int(f.attrs["next_block"]), jax.tree_util.tree_unflatten(treedef, loaded),
                np.asarray(f["values"]), np.asarray(f["info"]), bool(f.attrs["complete"]))


def run_closed_loop(controller, params, drivers, *, n_blocks: int, warmup_blocks: int = 0,
                    state0=None, admissible: AdmissibleSet = AdmissibleSet(),
                    checkpoint: str | Path | None = None, checkpoint_every: int = 96,
                    progress: bool = False, use_scan: bool | None = None) -> ClosedLoopResult:
    """Run ``controller`` on the JAX plant.

    Args:
      controller: see `jbc.control.protocol` (a pytree when ``jittable``).
      params: `jbc.sims.plant.PlantParams`.
      drivers: `jbc.sims.plant.Drivers` from the start of block 0, covering
        ``1 + warmup_blocks + n_blocks`` blocks.
      n_blocks: recorded 15-minute blocks.
      warmup_blocks: unrecorded closed-loop blocks before them.
      state0: initial plant state (default `jbc.sims.plant.initial_state`).
      admissible: where actions are projected (counted per block).
      checkpoint: HDF5 path; resumed from when it exists for the same run.
      checkpoint_every: blocks between checkpoints (and the scan chunk).
      progress: show a progress bar.
      use_scan: force the path (default: ``controller.jittable``).

    Returns:
      `ClosedLoopResult`; its trajectory starts at the end of the first
      recorded block.
    """
    if n_blocks < 1 or warmup_blocks < 0 or checkpoint_every < 1:
        raise ValueError(f"run_closed_loop: n_blocks must be >= 1, warmup_blocks >= 0 and checkpoint_every >= 1; "
                         f"got {n_blocks}, {warmup_blocks}, {checkpoint_every}")
    use_scan = bool(getattr(controller, "jittable", False)) if use_scan is None else use_scan
    total = 1 + warmup_blocks + n_blocks
    horizon = int(controller.horizon)
    table = _forecast_table(drivers, total, horizon)
    pstate = jplant.initial_state(params) if state0 is None else state0
    t_first = drivers.start_s + (jplant.SUBSTEPS - 1) * drivers.step_s  # end of block 0
    fingerprint = _fingerprint(params, drivers, controller if use_scan else (), pstate,
                               extra=f"{getattr(controller, 'name', type(controller).__name__)}|{n_blocks}|"
                                     f"{warmup_blocks}|{checkpoint_every}|{admissible}|{use_scan}")
    tic = time.perf_counter()
    pstate, values0 = _bootstrap(params, pstate, drivers, jnp.asarray(SAFE_ACTION, table.dtype))
    carry = (pstate, controller.init(), values0, jnp.asarray(t_first, jnp.result_type(float)))
    b, values_rows, info_rows, complete = 1, [], [], False
    ckpt = Path(checkpoint) if checkpoint is not None else None
    if ckpt is not None and ckpt.exists():
        b, carry, v, i, complete = _load_checkpoint(ckpt, fingerprint, carry)
        values_rows, info_rows = list(v), list(i)
    bar = tqdm(total=total - 1, initial=b - 1, disable=not progress, unit="block", desc=getattr(controller, "name", "run"))
    step_py = None if use_scan else jax.jit(
        lambda params, pstate, u, d: jplant.advance(params, pstate, u, d))
    while b < total:
        n = min(checkpoint_every, total - b)
        if use_scan:
            t0 = time.perf_counter()
            carry, (vals, infos) = _run_chunk(controller, params, drivers, table, carry, b,
                                              admissible=admissible, n=n, controller_type=type(controller))
            infos = np.array(infos)
            # inside the scan nothing can time a step: record the chunk's wall time per block
            infos[:, INFO_CHANNELS.index("solve_time_s")] = (time.perf_counter() - t0) / n
            values_rows.extend(np.asarray(vals))
            info_rows.extend(infos)
        else:
            for k in range(b, b + n):
                carry, (vals, infos) = _python_block(controller, admissible, params, drivers, table, carry, k,
                                                     step_py)
                values_rows.append(np.asarray(vals))
                info_rows.append(np.asarray(infos))
        b += n
        bar.update(n)
        if ckpt is not None:
            _save_checkpoint(ckpt, fingerprint, b, carry, values_rows, info_rows, complete=b >= total)
    bar.close()
    wall = time.perf_counter() - tic
    rec = slice(warmup_blocks, warmup_blocks + n_blocks)
    values = np.asarray(values_rows)[rec]
    info = np.asarray(info_rows)[rec]
    return _result(values, info, t_first + (1 + warmup_blocks) * jplant.CONTROL_STEP_S, drivers.utc_offset_h,
                   jplant.PLANT_CHANNELS, carry[0], carry[1], wall)


def _python_act(controller, admissible, cstate, obs, forecast):
    """Call a controller from Python; a raising controller falls back to `SAFE_ACTION`, never stops the run.

    Returns the projected action, the new controller state and the info row (`RUN_CHANNELS`).
    """
    dtype = jnp.asarray(obs.values).dtype
    tic = time.perf_counter()
    try:
        u, cstate_new, info = controller.act(cstate, obs, forecast)
        u = jnp.asarray(u, dtype)
    except Exception:  # noqa: BLE001 - recorded as Status.ERROR; the loop must go on
        u, cstate_new = jnp.asarray(SAFE_ACTION, dtype), cstate
        info = StepInfo(status=jnp.asarray(Status.ERROR, jnp.int32))
    if float(info.solve_time_s) == 0.0:
        info = dataclasses.replace(info, solve_time_s=jnp.asarray(time.perf_counter() - tic))
    u_applied, moved = admissible.project(u)
    row = np.array([float(getattr(info, k)) for k in INFO_CHANNELS] + [float(moved)])
    return u_applied, cstate_new, row


def _python_block(controller, admissible, params, drivers, table, carry, b, step_py):
    """One block of the JAX plant with the controller called from Python."""
    pstate, cstate, obs_values, t_obs = carry
    forecast = Forecast(table[b:b + int(controller.horizon)], _FCHANNELS)
    obs = Observation(obs_values, jplant.PLANT_CHANNELS, t_obs)
    u_applied, cstate_new, row = _python_act(controller, admissible, cstate, obs, forecast)
    pstate, values = step_py(params, pstate, u_applied, _slice_blocks(drivers, b, 1))
    return (pstate, cstate_new, values, t_obs + jplant.CONTROL_STEP_S), (values, row)


def _result(values, info, start_s, utc_offset_h, channels, plant_state, controller_state,
            wall_s) -> ClosedLoopResult:
    """The `ClosedLoopResult` of recorded rows.

    ``values`` has the columns `PLANT_CHANNELS`, of which ``channels`` are kept; ``info`` has `RUN_CHANNELS`.
    """
    units = dict(zip(jplant.PLANT_CHANNELS, jplant.PLANT_UNITS)) | RUN_UNITS
    cols = [jplant.PLANT_CHANNELS.index(c) for c in channels]
    names = tuple(channels) + RUN_CHANNELS
    traj = Trajectory(jnp.asarray(np.concatenate([np.asarray(values)[:, cols], info], axis=1)), names,
                      tuple(units[n] for n in names), start_s, jplant.CONTROL_STEP_S, utc_offset_h)
    status = info[:, INFO_CHANNELS.index("status")]
    return ClosedLoopResult(traj, int(info[:, -1].sum()), int((status != Status.OK).sum()), plant_state,
                            controller_state, wall_s)


def run_closed_loop_energyplus(controller, plant, weather, *, start: str, days: int, warmup_days: int = 0,
                               params=None, admissible: AdmissibleSet = AdmissibleSet(), u_warmup=None,
                               progress: bool = False) -> ClosedLoopResult:
    """Run ``controller`` on the EnergyPlus plant (the Python-loop path, one block per call).

    EnergyPlus first warms up on the run's first day under ``u_warmup``;
    then ``warmup_days`` closed-loop days run unrecorded and ``days`` are
    recorded. Forecasts (weather, PV, non-thermal loads) come from the same
    weather through `jbc.sims.plant.make_drivers` with ``params`` (default
    `jbc.sims.plant.energyplus_params`, the model's own PV), so they follow
    EnergyPlus' inputs closely but not exactly.

    Args:
      controller: see `jbc.control.protocol`.
      plant: a `jbc.sims.energyplus.EnergyPlusPlant`.
      weather: an EPW path or a `jbc.sims.weather.Weather`.
      start: first recorded day (``MM-DD`` or ``YYYY-MM-DD``, local midnight).
      days, warmup_days: whole days.
      params: `PlantParams` for the forecasts.
      admissible: where actions are projected (counted per block).
      u_warmup: controls for EnergyPlus' warm-up (default `SAFE_ACTION`).
      progress: show a progress bar.

    Returns:
      `ClosedLoopResult` with ``plant_state=None``; its trajectory holds the
      plant's ``recorded_channels`` (what the mapping gives), then `RUN_CHANNELS`.
    """
    from jbc import calendar
    from jbc.sims.weather import Weather, read_epw

    if int(days) != days or days < 1 or int(warmup_days) != warmup_days or warmup_days < 0:
        raise ValueError(f"run_closed_loop_energyplus: days must be a whole number >= 1 and warmup_days >= 0; "
                         f"got {days}, {warmup_days}")
    w = weather if isinstance(weather, Weather) else read_epw(weather)
    off = float(w.location.utc_offset_h)
    year = calendar.year_of(float(w.start_s), off)
    t_start = calendar.parse_local_time(start, year=year, utc_offset_h=off, field="start")
    t_run = t_start - warmup_days * 86400.0
    first_day = str(calendar.to_datetime64(t_run, off))[:10]
    params = jplant.energyplus_params() if params is None else params
    horizon = int(controller.horizon)
    total = (int(warmup_days) + int(days)) * 96
    fine = w.resample(jplant.PLANT_STEP_S)
    t_end = min(t_run + (total + max(horizon, 1)) * jplant.CONTROL_STEP_S, float(fine.times_s()[-1]))
    drivers = jplant.make_drivers(params, fine.between(t_run, t_end))
    table = _forecast_table(drivers, total, horizon)
    tic = time.perf_counter()
    obs_values = plant.reset(first_day, int(warmup_days) + int(days), weather, u_warmup=u_warmup, year=year)
    cstate = controller.init()
    values_rows, info_rows = [], []
    bar = tqdm(total=total, disable=not progress, unit="block",
               desc=f"{getattr(controller, 'name', 'run')} on EnergyPlus")
    for b in range(total):
        obs = Observation(jnp.asarray(obs_values), jplant.PLANT_CHANNELS, jnp.asarray(t_run + b * jplant.CONTROL_STEP_S))
        forecast = Forecast(table[b:b + horizon], _FCHANNELS)
        u_applied, cstate, row = _python_act(controller, admissible, cstate, obs, forecast)
        obs_values = plant.step(np.asarray(u_applied))
        values_rows.append(obs_values)
        info_rows.append(row)
        bar.update(1)
    bar.close()
    wall = time.perf_counter() - tic
    rec = slice(int(warmup_days) * 96, total)
    info = np.asarray(info_rows)[rec]
    return _result(np.asarray(values_rows)[rec], info, t_start + jplant.CONTROL_STEP_S, off, plant.recorded_channels,
                   None, cstate, wall)
