"""Many closed loops as one program: jittable controllers stacked on a leading axis, the loop under `vmap`.

`run_closed_loops(controllers, plant, weather, ...)` runs each controller on the same JAX plant over the
same period, as `jbc.control.runner.run_closed_loop` would one after another, but as one
``jit(vmap(rollout))`` over the controllers stacked on a leading axis (their pytrees must share one
structure: the same class and static settings; the predictors' arrays differ, as the instances of
`jbc.models.lss_nl.stack`). It returns one `ClosedLoopResult` per controller, equal to the one-by-one
runs' to round-off (``tests/test_mpc_jit.py``). The batch runs in chunks of ``checkpoint_every`` blocks;
after each, the values are checked finite per instance on the host and the batch's state is written to
one HDF5 checkpoint, which a run started again with the same arguments resumes from. A progress bar
shows the blocks done and each instance's running P and C.

With several devices, the stacked controllers and the carry are split over them along the batch axis
(`jbc.sharding.shard_instances`) when the batch is a multiple of their count; on a CPU,
``XLA_FLAGS=--xla_force_host_platform_device_count=N`` makes N devices of its cores, so that a batch uses
them all (measured: 2.0x the throughput of one device's batch on 2 cores, BENCHMARKS.md).

Inside the scan nothing times a step: each instance's ``solve_time_s`` records the chunk's wall time
per block (the batch's, for all its instances together).
"""

from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jbc._progress import Progress
from jbc._validation import check_int
from jbc.constraints import AdmissibleSet
from jbc.control.protocol import INFO_CHANNELS, Status
from jbc.control.runner import (ClosedLoopResult, RunningKpis, _check_finite_chunk, _load_checkpoint, _note_reason,
                                _result, _save_checkpoint, initial_carry, rollout, run_period, unlabelled,
                                warn_outcomes)
from jbc.models.lss_nl import LssNl, padded_to_one_size
from jbc.pytree import digest
from jbc.sharding import shard_instances
from jbc.sims.interface import CONTROL_STEP_S, Plant

__all__ = ["run_closed_loops", "stack_controllers"]

_STATUS = INFO_CHANNELS.index("status")


def stack_controllers(controllers):
    """The controllers' pytrees stacked on a leading axis (one structure: same class, same static settings;
    a ``label`` field, a name, may differ and is dropped). LSS-NL predictors whose ridges hold training sets
    of different sizes are padded to the largest (`jbc.models.lss_nl.padded_to_one_size`: the same predictions)."""
    controllers = list(controllers)
    if not controllers:
        raise ValueError("run_closed_loops: controllers: expected at least one controller")
    for i, c in enumerate(controllers):
        if not getattr(c, "jittable", False):
            raise ValueError(f"run_closed_loops: controllers[{i}] ({getattr(c, 'name', type(c).__name__)}) is not "
                             "jittable (e.g. jbc.control.mpc_jit.JitMpcController, jbc.control.RuleBased)")
    controllers = [unlabelled(c) for c in controllers]
    predictors = [getattr(c, "predictor", None) for c in controllers]
    if all(isinstance(p, LssNl) for p in predictors):  # LSS-NL ridges of different sizes: padded, exactly
        controllers = [dataclasses.replace(c, predictor=p) for c, p in zip(controllers, padded_to_one_size(predictors))]
    defs = [jax.tree_util.tree_structure(c) for c in controllers]
    for i, d in enumerate(defs):
        if d != defs[0]:
            raise ValueError(f"run_closed_loops: controllers[{i}] differs in structure from controllers[0] (class, "
                             "static settings or the predictor's structure): they cannot run as one program")
    shapes = [[jnp.shape(a) for a in jax.tree_util.tree_leaves(c)] for c in controllers]
    for i, s in enumerate(shapes):
        if s != shapes[0]:
            raise ValueError(f"run_closed_loops: controllers[{i}]'s arrays differ in shape from controllers[0]'s "
                             "(predictors of different sizes): they cannot run as one program")
    return jax.tree_util.tree_map(lambda *a: jnp.stack([jnp.asarray(x) for x in a]), *controllers)


def carry_axes(carry):
    """The batch axis of each leaf of a closed loop's carry: 0, or ``None`` for what every instance shares
    (the observation time, and a controller state's fields named in its class's ``shared_in_batch``, e.g.
    the MPC's count of observed blocks). Shared leaves stay unbatched under ``vmap``, so a condition on
    them (the MPC observing its past before it plans) stays a branch instead of computing both sides."""
    pstate, cstate, obs, _ = carry
    zeros = functools.partial(jax.tree_util.tree_map, lambda _: 0)
    c_axes = zeros(cstate)
    shared = getattr(type(cstate), "shared_in_batch", ())
    if shared:
        c_axes = dataclasses.replace(c_axes, **{name: None for name in shared})
    return zeros(pstate), c_axes, zeros(obs), None


def _per_instance(tree, axes, j: int):
    return jax.tree_util.tree_map(lambda a, ax: a if ax is None else a[j], tree, axes,
                                  is_leaf=lambda x: x is None)


@functools.partial(jax.jit, static_argnames=("admissible", "n", "axes"))
def _run_batch_chunk(stacked, plant, episode, carry, b0, stop, *, admissible, n, axes):
    def one(controller, c):
        return rollout(controller, plant, episode, n, first_block=b0, carry=c, admissible=admissible, stop=stop)
    return jax.vmap(one, in_axes=(0, axes), out_axes=(axes, 0, 0))(stacked, carry)


def run_closed_loops(controllers, plant: Plant, weather, *, start, n_blocks: int, warmup_blocks: int = 0,
                     admissible: AdmissibleSet | None = None, u_warmup=None, checkpoint: str | Path | None = None,
                     checkpoint_every: int = 96, progress: bool = False, devices=None) -> list[ClosedLoopResult]:
    """Run every controller of ``controllers`` on ``plant`` over the same period, as one program.

    Args:
      controllers: jittable controllers of one structure (module docstring), e.g. `JitMpcController`
        over the instances of one model family.
      plant: a jittable plant (`jbc.sims.plant.JaxPlant`); the others as `run_closed_loop`'s.
      devices: where the batch runs, split along its axis (default: all of `jax.devices`); one device, or a
        batch that is not a multiple of their count, runs on the default device.

    Returns:
      One `ClosedLoopResult` per controller, in order.

    Raises:
      ValueError: as `run_closed_loop`'s (a plant's non-finite value names the instance too), or
        controllers that cannot be stacked (named).
    """
    stacked = stack_controllers(controllers)
    count = len(controllers)
    n_blocks = check_int("n_blocks", n_blocks, 1, where="run_closed_loops")
    warmup_blocks = check_int("warmup_blocks", warmup_blocks, 0, where="run_closed_loops")
    checkpoint_every = check_int("checkpoint_every", checkpoint_every, 1, where="run_closed_loops")
    if not plant.jittable:
        raise ValueError(f"run_closed_loops: plant: the {plant.name} cannot run inside lax.scan; expected a "
                         "jittable plant (the JAX plant)")
    if admissible is None:
        admissible = getattr(controllers[0], "admissible", None) or AdmissibleSet()
    if not isinstance(admissible, AdmissibleSet):
        raise ValueError(f"run_closed_loops: admissible: expected a jbc.constraints.AdmissibleSet, got "
                         f"{type(admissible).__name__}")
    _, t_start, total, t_run = run_period(weather, start, n_blocks, warmup_blocks)
    names = [getattr(c, "name", type(c).__name__) for c in controllers]
    tic = time.perf_counter()
    bar = Progress(total, f"{count} closed loops on the {plant.name}", disable=not progress,
                   waiting=f"starting the {plant.name}", warmup=warmup_blocks,
                   warmup_label="closed-loop warm-up, unrecorded")
    try:
        episode = plant.reset(weather, t_run, total, horizon=int(controllers[0].horizon), u_warmup=u_warmup)
        axes = carry_axes(initial_carry(controllers[0], episode))
        carry = jax.vmap(lambda c: initial_carry(c, episode), out_axes=axes)(stacked)
        devices = list(jax.devices() if devices is None else devices)
        if len(devices) > 1 and count % len(devices) == 0:
            stacked, carry = shard_instances(stacked, devices), shard_instances(carry, devices, axes=axes)
        b, values_rows, info_rows, reasons = 0, [], [], [{} for _ in controllers]
        ckpt = Path(checkpoint) if checkpoint is not None else None
        if ckpt is not None:
            fingerprint = digest(plant, episode.inputs, stacked, episode.state,
                                 extra=f"batch|{'|'.join(names)}|{n_blocks}|{warmup_blocks}|{checkpoint_every}|"
                                       f"{admissible}|{t_run}")
            if ckpt.exists():
                b, carry, v, i, _, _ = _load_checkpoint(ckpt, fingerprint, carry, instances=count)
                values_rows, info_rows = list(v), list(i)
                for k, row in enumerate(info_rows):
                    for j in np.flatnonzero(row[:, _STATUS] != Status.OK):
                        _note_reason(reasons[j], row[j], k, warmup_blocks)
                bar.bar.update(b)
        bar.note("compiling")
        running = [RunningKpis(plant.channels) for _ in controllers]
        for k, (v, i) in enumerate(zip(values_rows, info_rows)):
            for j in range(count):
                running[j].add(np.asarray(v[j]), np.asarray(i[j]), recorded=k >= warmup_blocks)
        chunk = min(checkpoint_every, total)  # one program for every chunk, as `run_closed_loop`'s
        while b < total:
            n = min(checkpoint_every, total - b)
            t0 = time.perf_counter()
            carry, vals, infos = _run_batch_chunk(stacked, plant, episode, carry, b, b + n, admissible=admissible,
                                                  n=chunk, axes=axes)
            vals = np.swapaxes(np.asarray(vals)[:, :n], 0, 1)  # [n, instances, channels]
            infos = np.swapaxes(np.array(infos)[:, :n], 0, 1)
            infos[:, :, INFO_CHANNELS.index("solve_time_s")] = (time.perf_counter() - t0) / n
            for j in range(count):
                try:
                    _check_finite_chunk(plant, vals[:, j], b, warmup_blocks, t_run, episode.utc_offset_h)
                except ValueError as err:
                    raise ValueError(f"run_closed_loops: instance {j} ({names[j]}): {err}") from None
                for k in np.flatnonzero(infos[:, j, _STATUS] != Status.OK):
                    _note_reason(reasons[j], infos[k, j], b + int(k), warmup_blocks)
                for k in range(n):
                    running[j].add(vals[k, j], infos[k, j], recorded=b + k >= warmup_blocks)
            values_rows.extend(vals)
            info_rows.extend(infos)
            b += n
            bar.update(n)
            bar.note("; ".join(r.text().split(", median")[0] for r in running if r.n)[:200])
            if ckpt is not None:
                _save_checkpoint(ckpt, fingerprint, b, carry, values_rows, info_rows, complete=b >= total)
    finally:
        bar.close()
    wall = time.perf_counter() - tic
    rec = slice(warmup_blocks, total)
    values, info = np.asarray(values_rows), np.asarray(info_rows)
    results = []
    for j, name in enumerate(names):
        pstate, cstate = _per_instance(carry[:2], axes[:2], j)
        results.append(_result(values[rec, j], info[rec, j], t_start + CONTROL_STEP_S, episode.utc_offset_h,
                               plant.recorded_channels, pstate, cstate, wall, admissible, reasons[j]))
        warn_outcomes("run_closed_loops", name, info[:, j, _STATUS], reasons[j], warmup_blocks)
    return results
