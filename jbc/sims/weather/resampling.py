"""Resampling weather between uniform grids, conserving irradiation.

Finer grid (the step divides the old one): each old interval is split into
``n`` sub-intervals. Temperatures, humidity and wind are interpolated
linearly between the old stamps. Irradiances go through a monotone cubic
Hermite interpolant of the *cumulative* irradiation, with boundary rates
from the neighbouring means limited as Fritsch and Carlson (1980) prescribe:
every old interval keeps exactly its energy, no value goes negative, and an
interval of zeros (night) stays zero. An interval whose interpolant would
rise above the channel's admissible range is blended towards its flat mean
just enough to stay within it (`split_within_range`), so a valid `Weather`
resamples to a valid one. On a smooth day it comes within about
1 % of the true sub-hourly profile, where repeating the hourly mean errs by
over 10 %.

Coarser grid (the step is a multiple of the old one): irradiances are block
means, the other series are sampled at the block ends.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jbc.sims.weather.core import IRRADIANCE_FIELDS, RANGES, Weather


def _boundary_rates(cum: jnp.ndarray) -> jnp.ndarray:
    """Rates of the cumulative ``cum [N+1]`` at the interval boundaries (unit spacing).

    The rate at a boundary is the mean of the two adjacent interval means,
    limited to ``[0, 3 * min(adjacent means)]``: the Fritsch-Carlson box
    that keeps a cubic Hermite interpolant of monotone data monotone, so no
    sub-interval goes negative and a boundary next to a dark interval has
    rate zero. Ends take the adjacent interval's mean.
    """
    s = jnp.diff(cum)
    inner = jnp.clip(0.5 * (s[:-1] + s[1:]), 0.0, 3.0 * jnp.minimum(s[:-1], s[1:]))
    return jnp.concatenate([jnp.maximum(s[:1], 0.0), inner, jnp.maximum(s[-1:], 0.0)])


def split_interval_means(means: jnp.ndarray, n: int) -> jnp.ndarray:
    """Split interval means ``[T]`` into ``n`` sub-interval means each, ``[T * n]``.

    The mean over each group of ``n`` outputs equals the input mean exactly
    (up to rounding); outputs are non-negative when the inputs are.
    """
    means = jnp.asarray(means)
    cum = jnp.concatenate([jnp.zeros((1,), means.dtype), jnp.cumsum(means)])  # energy / step
    d = _boundary_rates(cum)
    tau = jnp.arange(n + 1, dtype=means.dtype) / n  # [n+1] positions inside each interval
    h00 = 2 * tau**3 - 3 * tau**2 + 1
    h10 = tau**3 - 2 * tau**2 + tau
    h01 = -2 * tau**3 + 3 * tau**2
    h11 = tau**3 - tau**2
    e = (h00 * cum[:-1, None] + h10 * d[:-1, None] + h01 * cum[1:, None] + h11 * d[1:, None])  # [T, n+1]
    # Pin the interval ends to the exact cumulative values so each interval
    # conserves its energy to rounding.
    e = e.at[:, 0].set(cum[:-1]).at[:, -1].set(cum[1:])
    sub = jnp.diff(e, axis=1) * n  # back to means over a sub-interval
    return jnp.where(sub >= 0.0, sub, 0.0).reshape(-1)  # clears rounding noise only


def _interp_states(x: jnp.ndarray, n: int) -> jnp.ndarray:
    """Linear interpolation of stamp values ``[T]`` onto ``n`` sub-stamps per interval.

    Sub-stamp ``j`` of interval ``k`` lies at fraction ``(j + 1) / n`` from
    stamp ``k - 1`` to stamp ``k``; before the first stamp the first value holds.
    """
    prev = jnp.concatenate([x[:1], x[:-1]])
    frac = jnp.arange(1, n + 1, dtype=x.dtype) / n
    return (prev[:, None] + (x - prev)[:, None] * frac).reshape(-1)


def split_within_range(means: jnp.ndarray, n: int, upper: float) -> jnp.ndarray:
    """Split interval means ``[T]`` into ``n`` sub-interval means each, ``[T * n]``, none above ``upper``.

    Starts from the energy-conserving interpolant of
    `split_interval_means` ``s`` (non-negative,
    exact interval means ``m``). An interval whose largest sub-value
    exceeds ``upper`` (an isolated bright hour between dark ones can
    overshoot its mean by 40 %) is replaced by the blend of the interpolant
    with the piecewise-constant hold shape ``m``,

        x_j = m + alpha * (s_j - m),   alpha = (upper - m) / (max_j s_j - m)  in [0, 1],

    the one nearest the interpolant whose peak is ``upper``. The blend is a
    convex combination of two shapes with mean ``m``, so the interval keeps
    its energy exactly and stays in ``[0, upper]`` whenever ``0 <= m <= upper``
    (an input mean above ``upper`` is inadmissible; it is held and clipped).
    Intervals within range are returned unchanged (bit for bit).

    Args:
      means: interval means ``[T]``, W/m2, in ``[0, upper]``.
      n: sub-intervals per interval (static).
      upper: the largest admissible value (e.g. ``RANGES["dni"][1]``).

    Returns:
      ``[T * n]`` sub-interval means in ``[0, upper]``; jittable, differentiable.
    """
    means = jnp.asarray(means)
    s = split_interval_means(means, n).reshape(-1, n)  # [T, n]
    m = means[:, None]
    peak = s.max(axis=1, keepdims=True)
    over = peak > upper
    alpha = jnp.clip((upper - m) / jnp.where(over, peak - m, 1.0), 0.0, 1.0)
    blend = jnp.clip(m + alpha * (s - m), 0.0, upper)
    return jnp.where(over, blend, s).reshape(-1)


def resample(weather: Weather, step_s: float) -> Weather:
    """``weather`` on a grid of ``step_s`` seconds (see the module docstring).

    ``step_s`` must divide the current step or be a whole multiple of it;
    the result covers the same intervals. Pure `jax.numpy` on the series,
    so it runs under ``jit`` (with ``step_s`` static) and is differentiable.
    """
    step_s = float(step_s)
    old = float(weather.step_s)
    if not step_s > 0:
        raise ValueError(f"resample: step_s must be positive, got {step_s}")
    if np.isclose(step_s, old):
        return weather
    if step_s < old:
        n = int(round(old / step_s))
        if not np.isclose(n * step_s, old):
            raise ValueError(f"resample: step_s={step_s} s must divide the current step {old} s")
        series = _finer(weather.series(), n)
        return dataclasses.replace(weather, **series, start_s=weather.start_s - old + step_s, step_s=step_s)
    n = int(round(step_s / old))
    if not np.isclose(n * old, step_s):
        raise ValueError(f"resample: step_s={step_s} s must be a whole multiple of the current step {old} s")
    t = weather.n_steps - weather.n_steps % n
    if t == 0:
        raise ValueError(f"resample: {weather.n_steps} samples are fewer than one block of {n}")
    series = _coarser(weather.series(), n, t)
    return dataclasses.replace(weather, **series, start_s=weather.start_s + (n - 1) * old, step_s=step_s)


# One program per length and factor: run op by op, a year's resampling compiled each primitive anew for
# every new length (seconds of set-up before each simulation).
@functools.partial(jax.jit, static_argnames="n")
def _finer(series: dict, n: int) -> dict:
    return {k: (split_within_range(v, n, RANGES[k][1]) if k in IRRADIANCE_FIELDS else _interp_states(v, n))
            for k, v in series.items()}


@functools.partial(jax.jit, static_argnames=("n", "t"))
def _coarser(series: dict, n: int, t: int) -> dict:
    return {k: (v[:t].reshape(-1, n).mean(axis=1) if k in IRRADIANCE_FIELDS else v[n - 1:t:n])
            for k, v in series.items()}
