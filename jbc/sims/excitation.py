"""Seeded control excitations for identification data, ``[K, 9]`` in `jbc.signals.CONTROLS` order.

Every signal respects the setpoint ranges of `jbc.signals.CHANNELS` and the
rule ``sp_tank_i <= sp_hp - 5`` (tank setpoints are lowered where the
heat-pump setpoint would break it, `jbc.control.admissible.AdmissibleSet`). Pure JAX: jittable, vmappable over keys.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jbc import signals
from jbc.control.admissible import AdmissibleSet

_TANKS = jnp.asarray([signals.CONTROLS.index(f"sp_tank_{i}") for i in range(1, 5)])
_HP = signals.CONTROLS.index("sp_hp")


def control_bounds(dtype=None) -> tuple[jax.Array, jax.Array]:
    """Lower and upper setpoint bounds ``[9]`` (degC)."""
    lo = jnp.asarray([signals.CHANNELS[c].low for c in signals.CONTROLS], dtype)
    hi = jnp.asarray([signals.CHANNELS[c].high for c in signals.CONTROLS], dtype)
    return lo, hi


def piecewise_constant(key: jax.Array, n_blocks: int, *, hold_blocks: tuple[int, int] = (4, 96),
                       low=None, high=None) -> jax.Array:
    """Random piecewise-constant setpoints ``[n_blocks, 9]`` with random hold times and levels.

    Each channel holds a level drawn uniformly from ``[low, high]`` for a
    number of 15-minute blocks drawn uniformly from ``hold_blocks``
    (inclusive), independently of the other channels. A tank's level is a
    position within ``[low, min(high, sp_hp - 5)]``, so the tank rule holds
    and the tanks stay excited whatever the heat-pump setpoint.

    Args:
      key: `jax.random` key.
      n_blocks: length (static).
      hold_blocks: shortest and longest hold, blocks (static).
      low, high: per-channel bounds ``[9]`` within the admissible ranges
        (default: the ranges).
    """
    h0, h1 = int(hold_blocks[0]), int(hold_blocks[1])
    if not 1 <= h0 <= h1:
        raise ValueError(f"hold_blocks: expected 1 <= shortest <= longest, got {hold_blocks}")
    lo_r, hi_r = control_bounds()
    lo = lo_r if low is None else jnp.asarray(low, lo_r.dtype)
    hi = hi_r if high is None else jnp.asarray(high, hi_r.dtype)
    n_seg = n_blocks // h0 + 1
    k_len, k_val = jax.random.split(key)
    lengths = jax.random.randint(k_len, (n_seg, len(signals.CONTROLS)), h0, h1 + 1)
    ends = jnp.cumsum(lengths, axis=0)  # [n_seg, 9], block where each segment ends
    levels = lo + (hi - lo) * jax.random.uniform(k_val, (n_seg, len(signals.CONTROLS)), lo_r.dtype)
    t = jnp.arange(n_blocks)
    seg = jax.vmap(lambda e: jnp.searchsorted(e, t, side="right"), in_axes=1, out_axes=1)(ends)
    u = jnp.take_along_axis(levels, seg, axis=0)
    # tank levels are positions within [low, min(high, sp_hp - 5)], so they keep varying when sp_hp is low
    frac = (u[:, _TANKS] - lo[_TANKS]) / (hi[_TANKS] - lo[_TANKS])
    top = jnp.minimum(hi[_TANKS], u[:, _HP:_HP + 1] - signals.TANK_HP_MARGIN_K)
    u = u.at[:, _TANKS].set(lo[_TANKS] + frac * jnp.maximum(top - lo[_TANKS], 0.0))
    return AdmissibleSet().project(u)[0]
