"""The closed loop: a controller driving a plant over a period.

One front door, `run_closed_loop(controller, plant, weather, ...)`, for
every `jbc.sims.interface.Plant` and `jbc.control.protocol.Controller`.
The plant's `reset` sets up the run (its warm-up gives the first
observation); blocks ``0 .. warmup_blocks - 1`` run the controller
unrecorded (the plant settles) and the next ``n_blocks`` are the result.
Before block ``b`` the controller sees the plant's values at the end of
block ``b - 1`` and perfect forecasts of blocks ``b .. b + H - 1``
(weather, PV, non-thermal loads; past the weather's end the last block
repeats). Every action is projected onto the admissible set
(`jbc.constraints.AdmissibleSet`) and the projections are counted.

Two paths, one result: when plant and controller are both jittable the
loop runs inside ``lax.scan`` in chunks (`rollout` is the pure scan, to
differentiate or ``vmap`` a closed loop); otherwise a Python loop calls
the controller, with one jitted plant block per step for a jittable
plant. A controller that raises, or returns anything but 9 finite
setpoints, never stops the run and never reaches the plant: its step is
recorded as `Status.ERROR`, the safe action is applied, and the run ends
with a warning that counts such blocks and gives the first one's reason;
so it does for recorded blocks where the controller fell back
(`Status.FALLBACK`), and `ClosedLoopResult.reasons` keeps both reasons.
Every ``checkpoint_every`` blocks the state is written to an HDF5
checkpoint (atomically); a run started again with the same arguments
resumes from it and ends with identical results. A plant whose state lives outside Python (EnergyPlus')
resumes by replay: it is started again and driven through the recorded
actions, each block checked against the recorded values, and the
controller goes on from its saved state.

A plant that returns a non-finite value stops the run with a
``ValueError`` naming the block and the channel: each chunk's values are
checked on the host between chunks (inside the scan nothing can raise),
before its checkpoint is written. A run in float32 (``jax_enable_x64``
off) warns once, and `ClosedLoopResult.precision` records its precision.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jbc import calendar
from jbc._hdf5 import atomic_write, open_checked, read_array, write_array
from jbc._progress import Progress
from jbc._validation import check_int
from jbc.constraints import COMFORT_BAND_C, SAFE_ACTION, AdmissibleSet, band_violation
from jbc.control.protocol import INFO_CHANNELS, Controller, Forecast, Observation, Status, StepInfo, info_row
from jbc.pytree import digest
from jbc.signals import CONTROLS, OUTPUTS, Trajectory
from jbc.sims.forecast_error import ForecastError, SeededForecastError
from jbc.sims.interface import CONTROL_STEP_S, FORECAST_CHANNELS, Episode, Plant
from jbc.sims.plant import PLANT_CHANNELS, PLANT_UNITS
from jbc.sims.plant.jax_plant import as_weather

CHECKPOINT_FORMAT = "jbc.closed_loop_checkpoint"
#: 3: checksummed arrays (jbc._hdf5.write_array); 4: the per-step records solver_status, predicted_p_th and
#: predicted_p_grid; 5: predicted_p_el, predicted_t_zone_1..8 and support; 6: n_missing, and the first
#: reason of each non-OK status (attribute ``reasons``) (older checkpoints hold fewer columns and are refused)
CHECKPOINT_VERSION = 6
RUN_CHANNELS = INFO_CHANNELS + ("projected",)
RUN_UNITS = {"status": "-", "solve_time_s": "s", "iterations": "-", "objective": "-", "solver_status": "-",
             "predicted_p_th": "kW", "predicted_p_grid": "kW", "predicted_p_el": "kW", "support": "-",
             "n_missing": "-", "projected": "-"} | {f"predicted_t_zone_{i}": "degC" for i in range(1, 9)}


@dataclass(frozen=True)
class ClosedLoopResult:
    """What a closed-loop run returns.

    Attributes:
      trajectory: the recorded blocks: the plant's recorded channels, then
        `RUN_CHANNELS` (controller status, solve time, iterations, objective,
        and 1 where the runner projected the action onto the admissible set).
      n_projected: recorded blocks whose action was projected.
      n_fallback: recorded blocks where the controller fell back or raised.
      plant_state, controller_state: at the end (``plant_state`` is ``None``
        for a plant that keeps its state elsewhere).
      wall_s: wall time of the (last) call, seconds.
      admissible: the `AdmissibleSet` the actions were projected onto.
      reasons: ``{status name: (block, message)}``: the first recorded block (the trajectory's row) of
        each non-OK status, and for ``ERROR`` the first of the run (negative: in the warm-up), with what
        the controller said (`StepInfo.message`; a raising controller's exception), or where it said
        nothing (inside ``lax.scan``) the recorded status codes' messages.
    """

    trajectory: Trajectory
    n_projected: int
    n_fallback: int
    plant_state: Any
    controller_state: Any
    wall_s: float
    admissible: AdmissibleSet = AdmissibleSet()
    reasons: dict = dataclasses.field(default_factory=dict)

    @property
    def precision(self) -> str:
        """The floating type the run computed in, ``"float64"`` or ``"float32"`` (its trajectory's dtype)."""
        return np.dtype(self.trajectory.values.dtype).name

    @classmethod
    def of_trajectory(cls, trajectory: Trajectory, *, plant_state=None, controller_state=None, wall_s: float = 0.0,
                      admissible: AdmissibleSet = AdmissibleSet(), reasons=None) -> "ClosedLoopResult":
        """The result of a recorded ``trajectory`` (with `RUN_CHANNELS`): its counts read from its records."""
        status = np.asarray(trajectory["status"])
        return cls(trajectory, int(np.asarray(trajectory["projected"]).sum()), int((status != Status.OK).sum()),
                   plant_state, controller_state, wall_s, admissible, dict(reasons or {}))


def block_step(controller: Controller, plant: Plant, admissible: AdmissibleSet, inputs, forecast, carry, b,
               forecast_error: SeededForecastError | None = None):
    """One block of the closed loop (pure JAX for a jittable plant and controller).

    Args:
      carry: ``(plant_state, controller_state, observation values [n], observation time s)``.
      b: the block (may be traced).
      forecast: the episode's forecast table ``[n_blocks + H, 5]``.
      forecast_error: ``None`` (the controller sees the table's perfect forecasts) or the errors of the
        forecasts it sees (`jbc.sims.forecast_error.SeededForecastError`); the plant runs on ``inputs``.

    Returns:
      ``(carry, (values [n], info row [len(RUN_CHANNELS)]))``.
    """
    pstate, cstate, obs_values, t_obs = carry
    window = jax.lax.dynamic_slice_in_dim(forecast, b, controller.horizon, axis=0)
    fc = Forecast(window if forecast_error is None else forecast_error.issue(window, b), FORECAST_CHANNELS)
    obs = Observation(obs_values, plant.channels, t_obs, pstate)
    u, cstate, info = controller.act(cstate, obs, fc)
    u, info = checked_action(u, info, obs_values.dtype, who=type(controller).__name__)  # its name may need values
    u_applied, moved = admissible.project(u)
    pstate, values = plant.advance(inputs, pstate, u_applied, b)
    row = jnp.concatenate([info_row(info, values.dtype), moved.astype(values.dtype)[None]])
    return (pstate, cstate, values, t_obs + CONTROL_STEP_S), (values, row)


def checked_action(u, info: StepInfo, dtype, *, who: str = "controller") -> tuple[jax.Array, StepInfo]:
    """A controller's action as the plant may see it: ``u`` when it is 9 finite setpoints, else `SAFE_ACTION`.

    An unusable action sets ``info.status`` to `Status.ERROR`. Pure JAX
    (the shape is static: a wrong one is known at trace time and warned
    about there; a non-finite value is caught per block).
    """
    u = jnp.asarray(u, dtype)
    safe = jnp.asarray(SAFE_ACTION, dtype)
    error = jnp.asarray(Status.ERROR, jnp.int32)
    if u.shape != (len(CONTROLS),):
        warnings.warn(f"{who}: act returned an action of shape {list(u.shape)}, expected [{len(CONTROLS)}] "
                      f"({', '.join(CONTROLS)}); the safe action is applied instead", RuntimeWarning, stacklevel=2)
        return safe, dataclasses.replace(info, status=error)
    finite = jnp.all(jnp.isfinite(u))
    return jnp.where(finite, u, safe), dataclasses.replace(info, status=jnp.where(finite, info.status, error))


def initial_carry(controller: Controller, episode: Episode):
    """The loop's carry at the start of an episode."""
    return (episode.state, controller.init(), episode.values, jnp.asarray(episode.start_s, jnp.result_type(float)))


def rollout(controller: Controller, plant: Plant, episode: Episode, n_blocks: int, *, first_block=0, carry=None,
            admissible: AdmissibleSet = AdmissibleSet(), forecast_error: SeededForecastError | None = None,
            stop=None):
    """The closed loop over blocks ``first_block .. first_block + n_blocks - 1`` as one pure `lax.scan`.

    For a jittable plant and controller: ``jit``, ``grad`` (through
    controller parameters, plant parameters or the episode's inputs) and
    ``vmap`` (over stacked plants or controllers) apply. ``carry`` defaults
    to `initial_carry`; ``forecast_error`` as `block_step`'s. ``stop``
    (a traced block index, optional): blocks from it on are skipped, the
    carry kept and their rows zero, so a run's shorter last chunk is the
    same program as its others.

    Returns:
      ``(carry, values [n_blocks, len(plant.channels)], info [n_blocks, len(RUN_CHANNELS)])``.
    """
    carry = initial_carry(controller, episode) if carry is None else carry

    def step(c, b):
        return block_step(controller, plant, admissible, episode.inputs, episode.forecast, c, b, forecast_error)

    if stop is not None:
        run = step

        def step(c, b):
            def skip(c, b):  # the carry's last observation has the values' shape (`block_step`)
                return c, (jnp.zeros_like(c[2]), jnp.zeros(len(RUN_CHANNELS), c[2].dtype))
            return jax.lax.cond(b < stop, run, skip, c, b)

    carry, (values, info) = jax.lax.scan(step, carry, first_block + jnp.arange(n_blocks))
    return carry, values, info


def unlabelled(controller):
    """``controller`` without its name where it keeps one as a static ``label`` field: a name is no part of
    the program, so controllers differing in their names share one compiled loop."""
    if "label" in getattr(controller, "__dataclass_fields__", {}):
        return dataclasses.replace(controller, label="")
    return controller


@functools.partial(jax.jit, static_argnames=("admissible", "n", "types"))
def _run_chunk(controller, plant, episode, carry, b0, stop, forecast_error, *, admissible, n, types):
    """`rollout` of ``n`` blocks from ``b0``, those from ``stop`` on skipped (one program for every chunk).

    ``types`` is in the cache key as a second guard on the classes (every
    jbc pytree's treedef names its class; a user's controller may not).
    """
    del types
    return rollout(controller, plant, episode, n, first_block=b0, carry=carry, admissible=admissible,
                   forecast_error=forecast_error, stop=stop)


@jax.jit
def _advance_jit(plant, inputs, state, u, b):
    return plant.advance(inputs, state, u, b)


@jax.jit
def _issue_jit(forecast_error: SeededForecastError, window, b):
    return forecast_error.issue(window, b)


def _seeded_forecast_error(forecast_error, seed, t_run: float) -> SeededForecastError | None:
    """`run_closed_loop`'s forecast errors (checked), or ``None`` for perfect forecasts."""
    if forecast_error is None:
        return None
    if not isinstance(forecast_error, ForecastError):
        raise ValueError(f"run_closed_loop: forecast_error: expected a jbc.sims.forecast_error.ForecastError "
                         f"(e.g. LEVELS['high']) or None, got {type(forecast_error).__name__}")
    seed = check_int("forecast_seed", seed, 0, 2**32 - 1, where="run_closed_loop")
    if forecast_error.validate().is_perfect:
        return None
    return SeededForecastError(forecast_error, jax.random.key(seed), jnp.asarray(round(t_run / CONTROL_STEP_S)))


def _save_checkpoint(path: Path, fingerprint: str, next_block: int, carry, rows_values, rows_info,
                     complete: bool, reasons: dict | None = None) -> None:
    # every array with its checksum; "values" also covers next_block and complete (`jbc._hdf5.write_array`)
    with atomic_write(path) as f:
        f.attrs.update(format=CHECKPOINT_FORMAT, format_version=CHECKPOINT_VERSION, fingerprint=fingerprint,
                       next_block=next_block, complete=complete, reasons=json.dumps(reasons or {}))
        write_array(f, "values", np.asarray(rows_values),
                    bound=f"next_block={int(next_block)}|complete={bool(complete)}")
        write_array(f, "info", np.asarray(rows_info))
        g = f.create_group("carry")
        for i, leaf in enumerate(jax.tree_util.tree_leaves(carry)):
            write_array(g, str(i), np.asarray(leaf))


def _load_checkpoint(path: Path, fingerprint: str, carry_template, instances: int | None = None):
    """``(next_block, carry, values, info, complete, reasons)`` of a checkpoint of this run.

    Checked: the format version (6: older ones hold fewer records), the
    run's fingerprint, every array's checksum, the rows against
    ``next_block``, and each carry leaf's shape against ``carry_template``
    and its values finite (NaN only where the template has NaN).
    ``instances``: a batch's checkpoint (`jbc.control.batch`), its rows
    ``[next_block, instances, ...]``.
    """
    where = f"checkpoint {path}"
    with open_checked(path, "checkpoint", CHECKPOINT_FORMAT, CHECKPOINT_VERSION,
                      "jbc.control.runner.run_closed_loop") as f:
        version = int(f.attrs["format_version"])
        if version < CHECKPOINT_VERSION:
            raise ValueError(f"{where}: written by an older jbc (format version {version}) with fewer per-step "
                             "records; delete it to start the run again")
        if f.attrs.get("fingerprint") != fingerprint:
            raise ValueError(f"checkpoint {path}: written by a different run (controller, plant, drivers or "
                             "period differ); delete it or choose another path")
        try:
            next_block, complete = int(f.attrs["next_block"]), bool(f.attrs["complete"])
            reasons = {k: (int(b), str(m)) for k, (b, m) in json.loads(f.attrs["reasons"]).items()}
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{where}: a missing or damaged attribute ({err}); delete it to start again") from None
        values = read_array(f, "values", where, bound=f"next_block={next_block}|complete={complete}")
        info = read_array(f, "info", where)
        batch = () if instances is None else (int(instances),)
        if values.shape[:1 + len(batch)] != (next_block,) + batch or values.ndim != 2 + len(batch) \
                or info.shape != (next_block,) + batch + (len(RUN_CHANNELS),):
            rows = ", ".join(map(str, (next_block,) + batch))
            raise ValueError(f"{where}: arrays 'values' {list(values.shape)} and 'info' {list(info.shape)} do not "
                             f"hold the {next_block} blocks run so far ([{rows}, n] and "
                             f"[{rows}, {len(RUN_CHANNELS)}]); the file is damaged")
        leaves, treedef = jax.tree_util.tree_flatten(carry_template)
        group = f["carry"]
        if len(group) != len(leaves):
            raise ValueError(f"{where}: group 'carry' holds {len(group)} arrays, expected {len(leaves)} "
                             "(the run's state); the file is damaged")
        loaded = []
        for i, t in enumerate(leaves):
            a, t = read_array(group, str(i), where), jnp.asarray(t)
            if a.shape != t.shape:
                raise ValueError(f"{where}: array 'carry/{i}' has shape {list(a.shape)}, expected {list(t.shape)} "
                                 "(the run's state); the file is damaged")
            # NaN only where the run's start has it too (the channels a plant never records, as EnergyPlus')
            if np.issubdtype(a.dtype, np.inexact) and not (np.isfinite(a) | np.isnan(np.asarray(t))).all():
                raise ValueError(f"{where}: array 'carry/{i}' holds NaN or inf (the run's state); the file is damaged")
            loaded.append(jnp.asarray(a, dtype=t.dtype))
    return next_block, jax.tree_util.tree_unflatten(treedef, loaded), values, info, complete, reasons


def run_closed_loop(controller: Controller, plant: Plant, weather, *, start, n_blocks: int, warmup_blocks: int = 0,
                    admissible: AdmissibleSet | None = None, u_warmup=None,
                    checkpoint: str | Path | None = None, checkpoint_every: int = 96,
                    progress: bool = False, use_scan: bool | None = None,
                    forecast_error: ForecastError | None = None, forecast_seed: int = 0) -> ClosedLoopResult:
    """Run ``controller`` on ``plant`` over ``n_blocks`` recorded 15-minute blocks from ``start``.

    Args:
      controller: a `jbc.control.protocol.Controller` (a pytree when ``jittable``).
      plant: a `jbc.sims.interface.Plant` (`jbc.sims.plant.JaxPlant`, `jbc.sims.energyplus.EnergyPlusPlant`).
      weather: a `jbc.sims.weather.Weather` or an EPW path, covering the run
        (and the block before it).
      start: start of the first recorded block: local standard time
        (``"02-01"``, ``"2017-02-01 06:00"``; a date without a year takes
        the weather's first year) or UTC POSIX seconds.
      n_blocks: recorded blocks (>= 1).
      warmup_blocks: unrecorded closed-loop blocks before ``start``.
      admissible: where actions are projected (counted per block); default:
        the controller's own ``admissible`` attribute where it has one (the
        paper's rule-based controllers apply their actions within the
        ranges only), else `AdmissibleSet()` (ranges and the tank rule).
      u_warmup: the controls of the plant's own warm-up (`Plant.reset`).
      checkpoint: HDF5 path; resumed from when it exists for the same run.
      checkpoint_every: blocks between checkpoints (and the scan chunk).
      progress: show a progress bar.
      use_scan: force the path (default: the scan when plant and
        controller are both jittable).
      forecast_error: errors of the forecasts the controller sees
        (`jbc.sims.forecast_error.ForecastError`, e.g. ``LEVELS["high"]``;
        the plant always runs on the true weather); ``None`` or a perfect
        one: perfect forecasts.
      forecast_seed: seed of the errors (an int in ``[0, 2**32)``): the
        forecast issued at block start ``t_s`` is drawn with
        ``fold_in(jax.random.key(forecast_seed), round(t_s / 900 s))``, so
        a resumed run sees the same forecasts.

    Returns:
      `ClosedLoopResult`; its trajectory starts at the end of the first
      recorded block.

    Raises:
      ValueError: a bad argument (named), weather that does not cover the
        run, a checkpoint of another run or for a plant that cannot resume,
        or a plant that returned a non-finite value (checked after each
        chunk: the message names the block and the channel, and the
        checkpoint keeps the blocks before that chunk).

    Warns:
      RuntimeWarning: the run computes in float32 (``jax_enable_x64`` off),
        once per run; the result's `ClosedLoopResult.precision` records it.
    """
    n_blocks = check_int("n_blocks", n_blocks, 1, where="run_closed_loop")
    warmup_blocks = check_int("warmup_blocks", warmup_blocks, 0, where="run_closed_loop")
    checkpoint_every = check_int("checkpoint_every", checkpoint_every, 1, where="run_closed_loop")
    if admissible is None:
        admissible = getattr(controller, "admissible", None) or AdmissibleSet()
    if not isinstance(admissible, AdmissibleSet):
        raise ValueError(f"run_closed_loop: admissible: expected a jbc.constraints.AdmissibleSet, got "
                         f"{type(admissible).__name__}")
    jittable = bool(getattr(controller, "jittable", False)) and bool(plant.jittable)
    use_scan = jittable if use_scan is None else bool(use_scan)
    if use_scan and not jittable:
        raise ValueError(f"run_closed_loop: use_scan: {getattr(controller, 'name', 'the controller')} on the "
                         f"{plant.name} cannot run inside lax.scan (both must be jittable)")
    w, t_start, total, t_run = run_period(weather, start, n_blocks, warmup_blocks)
    horizon = int(controller.horizon)
    errors = _seeded_forecast_error(forecast_error, forecast_seed, t_run)
    tic = time.perf_counter()
    bar = Progress(total, f"{getattr(controller, 'name', 'run')} on the {plant.name}", disable=not progress,
                   waiting=f"starting the {plant.name}", warmup=warmup_blocks,
                   warmup_label="closed-loop warm-up, unrecorded")
    try:  # the bar is closed however the run ends
        episode = plant.reset(weather, t_run, total, horizon=horizon, u_warmup=u_warmup)
        _check_forecast(episode, total + horizon, plant.name)
        carry = initial_carry(controller, episode)
        b, values_rows, info_rows, reasons = 0, [], [], {}
        advance = _advance_jit if plant.jittable else (lambda p, *args: p.advance(*args))
        ckpt = Path(checkpoint) if checkpoint is not None else None
        if ckpt is not None:
            # a controller outside the scan may say what identifies it (`fingerprint() -> (pytree, text)`)
            tree, text = controller.fingerprint() if hasattr(controller, "fingerprint") else ((), "")
            trees = (episode.inputs, controller if use_scan else tree, episode.state)
            # a plant that keeps its state outside Python is no pytree: its forecasts and metadata stand in for it
            trees, about = ((plant,) + trees, "") if plant.resumable else \
                (trees + (np.asarray(episode.forecast),), f"|{sorted(plant.metadata().items())}")
            if errors is not None:  # only then: the runs of perfect forecasts keep their fingerprints
                trees, about = trees + (errors.error,), f"{about}|forecast_error {errors.error.level} {forecast_seed}"
            fingerprint = digest(*trees,
                                 extra=f"{getattr(controller, 'name', type(controller).__name__)}|{n_blocks}|"
                                       f"{warmup_blocks}|{checkpoint_every}|{admissible}|{use_scan}|{t_run}|"
                                       f"{text}{about}")
            if ckpt.exists():
                b, carry, v, i, _, reasons = _load_checkpoint(ckpt, fingerprint, carry)
                values_rows, info_rows = list(v), list(i)
                if not plant.resumable and b < total:
                    bar.note(f"replaying {b} recorded blocks")
                    carry = (_replay(plant, episode, values_rows, advance, ckpt),) + tuple(carry[1:])
                bar.bar.update(b)  # resumed: done before, not timed
        bar.note("compiling" if plant.jittable else "running")
        running = RunningKpis(plant.channels)
        for v, i, k in zip(values_rows, info_rows, range(len(values_rows))):  # resumed rows count too
            running.add(np.asarray(v), np.asarray(i), recorded=k >= warmup_blocks)
        chunk = min(checkpoint_every, total)  # every chunk one program: the last one's extra blocks skipped
        while b < total:
            n = min(checkpoint_every, total - b)
            if use_scan:
                t0 = time.perf_counter()
                carry, vals, infos = _run_chunk(unlabelled(controller), plant, episode, carry, b, b + n, errors,
                                                admissible=admissible, n=chunk, types=(type(controller), type(plant)))
                vals, infos = np.asarray(vals)[:n], np.array(infos)[:n]
                # inside the scan nothing can time a step: record the chunk's wall time per block
                infos[:, INFO_CHANNELS.index("solve_time_s")] = (time.perf_counter() - t0) / n
                values_rows.extend(vals)
                info_rows.extend(infos)
                for j in np.flatnonzero(infos[:, _STATUS] != Status.OK):  # no messages inside the scan
                    _note_reason(reasons, infos[j], b + int(j), warmup_blocks)
                bar.update(n)
            else:
                for k in range(b, b + n):
                    carry, (vals, row), message = _python_block(controller, plant, admissible, episode, carry, k,
                                                                advance, errors)
                    values_rows.append(np.asarray(vals))
                    info_rows.append(row)
                    _note_reason(reasons, row, k, warmup_blocks, message)
                    running.add(values_rows[-1], row, recorded=k >= warmup_blocks)
                    bar.update(1)
                    bar.note(running.text())
            _check_finite_chunk(plant, values_rows[b:b + n], b, warmup_blocks, t_run, episode.utc_offset_h)
            b += n
            if ckpt is not None:
                _save_checkpoint(ckpt, fingerprint, b, carry, values_rows, info_rows, complete=b >= total,
                                 reasons=reasons)
    finally:
        bar.close()
    wall = time.perf_counter() - tic
    rec = slice(warmup_blocks, total)
    result = _result(np.asarray(values_rows)[rec], np.asarray(info_rows)[rec], t_start + CONTROL_STEP_S,
                     episode.utc_offset_h, plant.recorded_channels, carry[0], carry[1], wall, admissible, reasons)
    warn_outcomes("run_closed_loop", getattr(controller, "name", type(controller).__name__),
                  np.asarray(info_rows)[:, _STATUS], reasons, warmup_blocks)
    return result


def warn_outcomes(who: str, name: str, status, reasons: dict, warmup_blocks: int) -> None:
    """The end-of-run warnings of a closed loop whose blocks recorded ``status`` (the warm-up's included):
    errors count over the whole run (a broken controller shows in its warm-up too), fallbacks over the
    recorded blocks (an MPC falls back by design while its warm-up fills its past); each with its first
    reason (``reasons``, `ClosedLoopResult.reasons`)."""
    total, n_blocks = len(status), len(status) - warmup_blocks
    n_error, n_fallback = int(np.sum(status == Status.ERROR)), int(np.sum(status[warmup_blocks:] == Status.FALLBACK))
    if n_error:
        warnings.warn(f"{who}: {name}: {n_error} of {total} blocks recorded Status.ERROR "
                      f"({Status.ERROR.message}); {_first_reason(reasons, Status.ERROR, warmup_blocks)}",
                      RuntimeWarning, stacklevel=3)
    if n_fallback:
        warnings.warn(f"{who}: {name}: {n_fallback} of {n_blocks} recorded blocks fell back "
                      f"(Status.FALLBACK: {Status.FALLBACK.message}); "
                      f"{_first_reason(reasons, Status.FALLBACK, warmup_blocks)}", RuntimeWarning, stacklevel=3)


_STATUS, _SOLVER_STATUS = INFO_CHANNELS.index("status"), INFO_CHANNELS.index("solver_status")


def _status_of(code) -> Status | None:
    try:
        return Status(int(code))
    except ValueError:  # a code of a controller outside jbc
        return None


def _note_reason(reasons: dict, row, k: int, warmup_blocks: int, message: str = "") -> None:
    """Keep in ``reasons`` the first block ``k`` of the run of a non-OK status in ``row`` (`RUN_CHANNELS`).

    ``ERROR`` counts from the run's first block, other statuses from the first recorded one (as the run's
    warnings count them); the block is kept as the trajectory's row (negative in the warm-up). Without the
    controller's ``message``, the recorded codes say what they can.
    """
    status = _status_of(row[_STATUS])
    name = status.name if status is not None else f"status {int(row[_STATUS])}"
    if status == Status.OK or name in reasons or (status != Status.ERROR and k < warmup_blocks):
        return
    if not message:
        solver = _status_of(row[_SOLVER_STATUS])
        message = (f"solver status {solver.name}: {solver.message}" if status == Status.FALLBACK and solver
                   else status.message if status is not None else "no message")
    reasons[name] = (k - warmup_blocks, message)


def _first_reason(reasons: dict, status: Status, warmup_blocks: int) -> str:
    """``reasons``' entry for ``status`` in words."""
    if status.name not in reasons:
        return "the first one's reason is not recorded"
    b, message = reasons[status.name]
    where = f"recorded block {b}" if b >= 0 else f"warm-up block {warmup_blocks + b} of {warmup_blocks}"
    return f"the first, at {where}: {message}"


#: What a closed loop in float32 warns, once per run (one text, so Python's default filter shows it once per caller).
FLOAT32_WARNING = ("run_closed_loop: the closed loop runs in float32 (jax_enable_x64 is off), so its results differ "
                   "from a float64 run (on the JAX plant by up to about 1 % in the KPIs over days: its hysteresis "
                   "switches at other steps); ClosedLoopResult.precision records it; for the paper's numbers enable "
                   "float64 (jax.config.update('jax_enable_x64', True) in your entry point)")


def _check_finite_chunk(plant: Plant, rows, b0: int, warmup_blocks: int, t_run: float, utc_offset_h: float) -> None:
    """Raise ``ValueError`` naming the first block and channel where a chunk's recorded values are not finite.

    ``rows``: the chunk's values (``[n, len(plant.channels)]``, blocks ``b0 ..``). Host-side, between jitted
    chunks: inside the scan nothing can raise, and a plant gone non-finite stays so for the rest of the run.
    """
    v = np.asarray(rows)
    cols = [plant.channels.index(c) for c in plant.recorded_channels]  # the others are NaN by design
    bad = ~np.isfinite(v[:, cols])
    if not bad.any():
        return
    i, j = (int(x) for x in np.argwhere(bad)[0])
    k = b0 + i
    where = (f"recorded block {k - warmup_blocks}" if k >= warmup_blocks
             else f"warm-up block {k} of {warmup_blocks}")
    end = calendar.to_datetime64(t_run + (k + 1) * CONTROL_STEP_S, utc_offset_h)
    raise ValueError(f"run_closed_loop: the {plant.name} returned {plant.recorded_channels[j]} = {v[i, cols[j]]} "
                     f"in block {k} of the run ({where}, ending {end} local standard time; {int(bad[i].sum())} of "
                     f"{len(cols)} recorded channels not finite) after finite setpoints: a non-finite value inside "
                     "the plant (a setpoint, parameter or state); the run stops here")


#: replayed values must match the recorded ones to this (relative and absolute): a deterministic plant repeats
#: itself to rounding, while another model, weather or warm-up differs by far more
REPLAY_TOLERANCE = 1e-6


def _replay(plant: Plant, episode: Episode, values_rows, advance, where: Path):
    """Drive a freshly reset plant through the recorded actions; its state after the last one.

    Each block's values are checked against the recorded ones (`REPLAY_TOLERANCE`); a plant that does not
    repeat itself is refused, since the rest of the run would continue another trajectory.
    """
    n_u = len(CONTROLS)
    state = episode.state
    for k, row in enumerate(values_rows):
        state, values = advance(plant, episode.inputs, state, jnp.asarray(row[:n_u]), k)
        values = np.asarray(values, float)
        bad = ~np.isclose(values, row, rtol=REPLAY_TOLERANCE, atol=REPLAY_TOLERANCE, equal_nan=True)
        if bad.any():
            c = int(np.argmax(bad))
            raise ValueError(f"checkpoint {where}: the {plant.name} did not repeat the recorded run: block {k}, "
                             f"{plant.channels[c]} is {values[c]!r}, recorded {row[c]!r}; the plant, its model or "
                             "its weather changed since the checkpoint: delete it to start the run again")
    return state


def _check_forecast(episode: Episode, rows: int, plant_name: str) -> None:
    """Refuse, before the first block, a forecast table a controller could not use (named, with the first bad row)."""
    fc = np.asarray(episode.forecast)
    expected = (rows, len(FORECAST_CHANNELS))
    if fc.shape != expected:
        raise ValueError(f"run_closed_loop: the {plant_name}'s forecast: expected shape {list(expected)} (the run's "
                         f"blocks and the controller's horizon, {', '.join(FORECAST_CHANNELS)}), got {list(fc.shape)}")
    bad = ~np.isfinite(fc)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise ValueError(f"run_closed_loop: the {plant_name}'s forecast: {FORECAST_CHANNELS[c]} of block {r} is "
                         f"{fc[r, c]}; expected finite values")


class RunningKpis:
    """Running means of the recorded blocks for a progress bar: P, P_th, C (as `jbc.eval.kpi`) and step times."""

    def __init__(self, channels):
        self._zones = [channels.index(c) for c in OUTPUTS]
        self._el, self._pv, self._th = (channels.index(c) for c in ("p_el", "p_pv", "p_th"))
        self.n, self.grid, self.thermal, self.comfort = 0, 0.0, 0.0, 0.0
        self.step_s: list[float] = []

    def add(self, values, info_row, *, recorded: bool) -> None:
        if not recorded:
            return
        low, high = COMFORT_BAND_C
        t = values[self._zones]
        self.n += 1
        self.grid += abs(float(values[self._el] - values[self._pv]))
        self.thermal += float(values[self._th])
        self.comfort += float(jnp.sum(band_violation(t, low, high)))
        self.step_s.append(float(info_row[INFO_CHANNELS.index("solve_time_s")]))

    def text(self) -> str:
        if not self.n:
            return ""
        return (f"P {self.grid / self.n:.2f} kW, P_th {self.thermal / self.n:.2f} kW, C {self.comfort / self.n:.3f} K, "
                f"median step {np.median(self.step_s):.2f} s")


def run_period(weather, start, n_blocks: int, warmup_blocks: int):
    """``(weather, first recorded block's start, blocks in all, the run's start)`` (UTC seconds) of a closed
    loop; warns once where it computes in float32."""
    w = as_weather(weather)
    t_start = start_seconds(start, w)
    if jnp.result_type(float) != jnp.float64:
        warnings.warn(FLOAT32_WARNING, RuntimeWarning, stacklevel=3)
    return w, t_start, warmup_blocks + n_blocks, t_start - warmup_blocks * CONTROL_STEP_S


def start_seconds(start, w) -> float:
    """UTC POSIX seconds of ``start`` (local standard time text, a date without a year taking the weather
    ``w``'s first year, or seconds) as `run_closed_loop` reads it."""
    if isinstance(start, str):
        off = float(w.location.utc_offset_h)
        return calendar.parse_local_time(start, year=calendar.year_of(float(w.start_s), off), utc_offset_h=off,
                                         field="start")
    if isinstance(start, bool) or not isinstance(start, (int, float, np.integer, np.floating)) \
            or not np.isfinite(start):
        raise ValueError(f"run_closed_loop: start: expected a local time string ('02-01') or UTC POSIX seconds, "
                         f"got {start!r}")
    return float(start)


def _python_act(controller, admissible, cstate, obs, forecast):
    """Call a controller from Python; a raising controller falls back to `SAFE_ACTION`, never stops the run.

    Any exception is caught, a bug in the controller's code included: the run cannot tell a bug from a
    controller's own failure, a long run keeps its other blocks, and the block is recorded as
    `Status.ERROR` with the exception as its message, which the run's warning repeats.

    Returns the projected action, the new controller state, the info row (`RUN_CHANNELS`) and the
    step's message (`StepInfo.message`, or the exception).
    """
    dtype = jnp.asarray(obs.values).dtype
    tic = time.perf_counter()
    try:
        u, cstate_new, info = controller.act(cstate, obs, forecast)
        said = info.status
        with warnings.catch_warnings():  # counted once at the end of the run
            warnings.simplefilter("ignore", RuntimeWarning)
            u_raw, (u, info) = u, checked_action(u, info, dtype)
        message = info.message
        if int(info.status) == Status.ERROR and int(said) != Status.ERROR:
            shape = list(np.shape(u_raw))
            message = (f"act returned an action of shape {shape}, expected [{len(CONTROLS)}]"
                       if shape != [len(CONTROLS)] else "act returned non-finite setpoints")
    except Exception as err:  # noqa: BLE001 - recorded as Status.ERROR with its message; the loop must go on
        u, cstate_new = jnp.asarray(SAFE_ACTION, dtype), cstate
        info = StepInfo(status=jnp.asarray(Status.ERROR, jnp.int32))
        message = f"act raised {type(err).__name__}: {err}"
    if float(info.solve_time_s) == 0.0:
        info = dataclasses.replace(info, solve_time_s=jnp.asarray(time.perf_counter() - tic))
    u_applied, moved = admissible.project(u)
    row = np.append(np.asarray(info_row(info, jnp.result_type(float))), float(moved))
    return u_applied, cstate_new, row, message


def _python_block(controller, plant, admissible, episode: Episode, carry, b, advance, forecast_error=None):
    """One block with the controller called from Python (``forecast_error`` as `block_step`'s)."""
    pstate, cstate, obs_values, t_obs = carry
    window = episode.forecast[b:b + int(controller.horizon)]
    forecast = Forecast(window if forecast_error is None else _issue_jit(forecast_error, window, b), FORECAST_CHANNELS)
    obs = Observation(jnp.asarray(obs_values), plant.channels, jnp.asarray(t_obs), pstate)
    u_applied, cstate_new, row, message = _python_act(controller, admissible, cstate, obs, forecast)
    pstate, values = advance(plant, episode.inputs, pstate, u_applied, b)
    return (pstate, cstate_new, values, t_obs + CONTROL_STEP_S), (values, row), message


def _result(values, info, start_s, utc_offset_h, channels, plant_state, controller_state,
            wall_s, admissible, reasons=None) -> ClosedLoopResult:
    """The `ClosedLoopResult` of recorded rows.

    ``values`` has the columns `PLANT_CHANNELS`, of which ``channels`` are kept; ``info`` has `RUN_CHANNELS`.
    """
    units = dict(zip(PLANT_CHANNELS, PLANT_UNITS)) | RUN_UNITS
    cols = [PLANT_CHANNELS.index(c) for c in channels]
    names = tuple(channels) + RUN_CHANNELS
    traj = Trajectory(jnp.asarray(np.concatenate([np.asarray(values)[:, cols], info], axis=1)), names,
                      tuple(units[n] for n in names), start_s, CONTROL_STEP_S, utc_offset_h)
    return ClosedLoopResult.of_trajectory(traj, plant_state=plant_state, controller_state=controller_state,
                                          wall_s=wall_s, admissible=admissible, reasons=reasons)
