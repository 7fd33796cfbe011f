"""Seeded control excitations for identification and test data, ``[K, 9]`` in `jbc.signals.CONTROLS` order.

Three designs, one per data set of the paper (section 2.3, section 4, appendix A.2):

- `multisine`: random-phase multisines (Schoukens) for the N4SID training
  data of the LSS-NL models;
- `piecewise_constant`: random levels held for random durations, for the
  seven-year training set of the encoder-decoder models;
- `test_profile`: segments of sine, square and triangle waves of random
  period and amplitude, the January-April evaluation profile.

Every signal respects the setpoint ranges of `jbc.signals.CHANNELS` and the
rule ``sp_tank_i <= sp_hp - 5``: each design draws a *position* in
``[0, 1]`` per channel and block; a zone or heat-pump setpoint is
``low + position (high - low)``, a tank setpoint a position within
``[low, min(high, sp_hp - 5)]``, so the rule holds by construction and the
tanks stay excited whatever the heat-pump setpoint (the final projection on
`jbc.constraints.AdmissibleSet.project` only removes rounding). Pure JAX,
seeded by a `jax.random` key: jittable with the lengths and the design
options static, vmappable over keys. Each function checks its options on
the host, then runs one jitted program per static configuration (a plain
call compiles once; under an outer ``jit`` or ``vmap`` it traces through).
Time is counted in 15-minute control blocks (frequencies in cycles per
block: 1/96 is one cycle a day).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from jbc import _random, constraints, signals
from jbc._validation import check_int, is_concrete
from jbc.pytree import Struct

__all__ = [
    "DEFAULT_BAND",
    "DEFAULT_PERIODS",
    "ProfileSegments",
    "SINE",
    "SQUARE",
    "TRIANGLE",
    "WAVEFORMS",
    "control_bounds",
    "multisine",
    "multisine_lines",
    "piecewise_constant",
    "positions_to_controls",
    "profile_segments",
    "render_profile",
    "test_profile",
    "waveform",
]

_TANKS = constraints.TANK_SLICE
_HP = constraints.HP_INDEX
_N = len(signals.CONTROLS)

#: Default `multisine` band, cycles per 15-minute block: periods from 2 days (192 blocks) to 2 hours (8 blocks).
DEFAULT_BAND = (1.0 / 192.0, 1.0 / 8.0)
#: Default `test_profile` periods, blocks: 2 hours to 2 days.
DEFAULT_PERIODS = (8.0, 192.0)
#: Waveform codes of `ProfileSegments.kind`.
SINE, SQUARE, TRIANGLE = 0, 1, 2
WAVEFORMS = ("sine", "square", "triangle")


def control_bounds(dtype=None) -> tuple[jax.Array, jax.Array]:
    """Lower and upper setpoint bounds ``[9]`` (degC)."""
    return constraints.AdmissibleSet().bounds(dtype)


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
    h0, h1 = _pair(hold_blocks, "hold_blocks", minimum=1, integer=True)
    lo, hi = _channel_bounds(low, high)
    return _piecewise_constant(key, lo, hi, n_blocks=check_int("n_blocks", n_blocks, 1), h0=h0, h1=h1)


@functools.partial(jax.jit, static_argnames=("n_blocks", "h0", "h1"))
def _piecewise_constant(key, lo, hi, *, n_blocks: int, h0: int, h1: int) -> jax.Array:
    n_seg = n_blocks // h0 + 1
    k_len, k_val = jax.random.split(key)
    lengths = _random.randint(k_len, (n_seg, _N), h0, h1 + 1)
    ends = jnp.cumsum(lengths, axis=0)  # [n_seg, 9], block where each segment ends
    levels = _random.uniform(k_val, (n_seg, _N), lo.dtype)  # positions in [0, 1]
    t = jnp.arange(n_blocks)
    seg = _segment_at(ends, t)
    return positions_to_controls(jnp.take_along_axis(levels, seg, axis=0), lo, hi)


def _segment_at(ends: jax.Array, t: jax.Array) -> jax.Array:
    """Per channel, the segment holding each block: ``ends [S, 9]`` (exclusive) and ``t [K]`` give ``[K, 9]``."""
    return jax.vmap(lambda e: jnp.searchsorted(e, t, side="right"), in_axes=1, out_axes=1)(ends)


# -- shared helpers -------------------------------------------------------------------------------------


def _pair(value, name: str, *, minimum: float, maximum: float = math.inf, integer: bool = False):
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a pair (shortest, longest), got {value!r}") from None
    if not (minimum <= a <= b <= maximum) or (integer and (a != int(a) or b != int(b))):
        kind = "ints" if integer else "numbers"
        raise ValueError(f"{name}: expected {kind} with {minimum:g} <= first <= second <= {maximum:g}, got {value!r}")
    return (int(a), int(b)) if integer else (a, b)


def _channel_bounds(low, high) -> tuple[jax.Array, jax.Array]:
    lo_r, hi_r = control_bounds()
    lo = lo_r if low is None else jnp.broadcast_to(jnp.asarray(low, lo_r.dtype), lo_r.shape)
    hi = hi_r if high is None else jnp.broadcast_to(jnp.asarray(high, hi_r.dtype), hi_r.shape)
    if is_concrete(lo, hi):
        l, h, lr, hr = (np.asarray(x, np.float64) for x in (lo, hi, lo_r, hi_r))
        bad = ~(np.isfinite(l) & np.isfinite(h) & (lr <= l) & (l < h) & (h <= hr))
        if bad.any():
            j = int(np.argmax(bad))
            raise ValueError(f"low/high: {signals.CONTROLS[j]} bounds [{l[j]}, {h[j]}] must satisfy "
                             f"{lr[j]} <= low < high <= {hr[j]} degC")
    return lo, hi


def _per_channel(value, name: str, dtype) -> jax.Array:
    v = jnp.asarray(value, dtype)
    if v.ndim > 1 or (v.ndim == 1 and v.shape[0] != _N):
        raise ValueError(f"{name}: expected a scalar or [{_N}] values in the order {signals.CONTROLS}, got "
                         f"shape {v.shape}")
    return jnp.broadcast_to(v, (_N,))


def positions_to_controls(pos: jax.Array, low=None, high=None) -> jax.Array:
    """Map positions ``[K, 9]`` in ``[0, 1]`` to admissible setpoints ``[K, 9]`` (degC).

    A zone or heat-pump setpoint is ``low + pos (high - low)``; a tank setpoint
    is ``low + pos (top - low)`` with ``top = min(high, sp_hp - 5)``, so
    ``sp_tank_i <= sp_hp - 5`` holds by construction. Positions outside
    ``[0, 1]`` are clipped by the final projection. Pure JAX.
    """
    lo, hi = _channel_bounds(low, high)
    u = lo + pos * (hi - lo)
    top = jnp.minimum(hi[_TANKS], u[:, _HP:_HP + 1] - constraints.TANK_HP_MARGIN_K)
    u = u.at[:, _TANKS].set(lo[_TANKS] + pos[:, _TANKS] * jnp.maximum(top - lo[_TANKS], 0.0))
    return constraints.AdmissibleSet().project(u)[0]


# -- multisine --------------------------------------------------------------------------------------------


def multisine_lines(n_blocks: int, *, period_blocks: int | None = None, band=DEFAULT_BAND,
                    n_lines: int | None = None, random_odd: bool = False) -> np.ndarray:
    """Candidate harmonics ``k`` of a `multisine` (frequency ``k / period_blocks`` cycles per block).

    Host-side and static: every harmonic with ``band[0] <= k / P <= band[1]``
    (``P = period_blocks``, default ``n_blocks``); with ``n_lines``, that many
    of them spread quasi-logarithmically over the band; with ``random_odd``,
    the odd ones only (of which `multisine` then drops one per group at
    random).
    """
    n = check_int("n_blocks", n_blocks, 2)
    p = n if period_blocks is None else check_int("period_blocks", period_blocks, 2)
    f_lo, f_hi = _pair(band, "band", minimum=0.0, maximum=0.5)
    if f_lo <= 0.0:
        raise ValueError(f"band: expected 0 < f_lo <= f_hi <= 0.5 cycles per block, got {band!r}")
    k_lo = max(1, math.ceil(f_lo * p - 1e-9))
    k_hi = min(p // 2, math.floor(f_hi * p + 1e-9))
    lines = np.arange(k_lo, k_hi + 1)
    if random_odd:
        if n_lines is not None:
            raise ValueError("n_lines and random_odd: expected one of them (random_odd excites every odd "
                             "line of the band but one per group)")
        lines = lines[lines % 2 == 1]
    if lines.size == 0:
        raise ValueError(f"band: no {'odd ' if random_odd else ''}harmonic of the period {p} blocks "
                         f"(resolution 1/{p} cycles per block) lies in {band!r}; lengthen period_blocks "
                         f"or widen the band")
    if n_lines is not None:
        m = check_int("n_lines", n_lines, 1)
        if m > lines.size:
            raise ValueError(f"n_lines: {m} requested but the band holds only {lines.size} harmonics of the "
                             f"period {p} blocks; lower n_lines or lengthen period_blocks")
        target = np.rint(np.geomspace(lines[0], lines[-1], m)).astype(int)
        chosen = np.empty(m, int)
        for i in range(m):  # distinct lines nearest to a geometric sequence
            chosen[i] = max(target[i], chosen[i - 1] + 1 if i else lines[0])
        for i in range(m - 1, -1, -1):
            chosen[i] = min(chosen[i], lines[-1] - (m - 1 - i))
        lines = chosen
    return lines


def multisine(key: jax.Array, n_blocks: int, *, period_blocks: int | None = None, band=DEFAULT_BAND,
              n_lines: int | None = None, random_odd: bool = False, odd_group: int = 4,
              amplitude=0.9, center=0.5, crest_iterations: int = 0, low=None, high=None) -> jax.Array:
    """Random-phase multisine setpoints ``[n_blocks, 9]``, independent per channel (Schoukens).

    Per channel, with period ``P`` blocks and excited harmonics ``k`` in the band,

        x(t) = sum_k cos(2 pi k t / P + phi_k),   phi_k ~ U[0, 2 pi) independent,

    a flat amplitude spectrum on the excited lines and none elsewhere. ``x``
    is scaled by its peak over one period to ``[-1, 1]``, and the position
    ``center + amplitude x / 2`` (fractions of ``[low, high]``) is mapped to
    setpoints by `positions_to_controls`: the signal spans
    ``center +- amplitude / 2`` of each range and needs no clipping (tanks
    move within ``[low, min(high, sp_hp - 5)]``, which mixes the heat-pump
    signal into theirs).

    Defaults for 15-minute building data: one period over the record
    (``P = n_blocks``, resolution ``1 / n_blocks``), every harmonic with a
    period from 2 days to 2 hours (``band = (1/192, 1/8)`` cycles per block:
    480 lines for 4000 blocks, 90 for 750), 90 % of each range around its
    middle, plain random phases (crest factor about 3 to 3.5 for hundreds of
    lines: the values concentrate near the middle, roughly Gaussian).

    Args:
      key: `jax.random` key.
      n_blocks: length in 15-minute blocks (static).
      period_blocks: period ``P`` (static); shorter than ``n_blocks`` repeats
        the period (steady-state periods for averaging), longer truncates it.
      band: ``(f_lo, f_hi)`` excited band, cycles per block, ``0 < f_lo <=
        f_hi <= 0.5`` (static).
      n_lines: excite only this many harmonics, spread quasi-logarithmically
        over the band (more power at the slow end, where a building's
        dynamics are; static). Default: every harmonic in the band.
      random_odd: a random-odd multisine (static): only odd harmonics, and in
        each group of ``odd_group`` consecutive odd harmonics one, drawn at
        random per channel, left out (as in Pintelon & Schoukens); the even
        and the left-out lines then show even and odd nonlinear distortion.
      odd_group: group size of ``random_odd`` (static, >= 2).
      amplitude: peak-to-peak span as a fraction of each range, in (0, 1];
        scalar or ``[9]``.
      center: middle of the span as a fraction of each range; scalar or
        ``[9]``; ``center +- amplitude / 2`` must stay within ``[0, 1]``.
      crest_iterations: iterations of crest-factor reduction by clipping at
        80 % of the peak and restoring the flat amplitude spectrum, keeping
        the new phases (van der Ouderaa et al. 1988); 0 keeps the plain random
        phases, 30 bring the crest factor from about 3.3 to 2, 100 to 1.7
        (480 lines), which fills the ranges more evenly (static).
      low, high: per-channel bounds ``[9]`` within the admissible ranges
        (default: the ranges).

    Returns:
      ``[n_blocks, 9]`` setpoints in `jbc.signals.CONTROLS` order (degC),
      admissible (`jbc.constraints.check_controls`).
    """
    n = check_int("n_blocks", n_blocks, 2)
    p = n if period_blocks is None else check_int("period_blocks", period_blocks, 2)
    lines = multisine_lines(n, period_blocks=p, band=band, n_lines=n_lines, random_odd=random_odd)
    iters = check_int("crest_iterations", crest_iterations, 0)
    lo, hi = _channel_bounds(low, high)
    dtype = lo.dtype
    amp = _per_channel(amplitude, "amplitude", dtype)
    mid = _per_channel(center, "center", dtype)
    if is_concrete(amp, mid):
        a, c = np.asarray(amp, np.float64), np.asarray(mid, np.float64)
        if not (np.all(a > 0) and np.all(a <= 1)):
            raise ValueError(f"amplitude: expected fractions of each range in (0, 1], got {a}")
        if not (np.all(c - a / 2 >= -1e-12) and np.all(c + a / 2 <= 1 + 1e-12)):
            raise ValueError(f"center: center +- amplitude / 2 must stay within [0, 1] of each range, got "
                             f"center {c} with amplitude {a}")

    g = check_int("odd_group", odd_group, 2)
    return _multisine(key, mid, amp, lo, hi, n=n, p=p, lines=tuple(int(k) for k in lines),
                      random_odd=bool(random_odd), odd_group=g, iters=iters)


@functools.partial(jax.jit, static_argnames=("n", "p", "lines", "random_odd", "odd_group", "iters"))
def _multisine(key, mid, amp, lo, hi, *, n: int, p: int, lines: tuple[int, ...], random_odd: bool, odd_group: int,
               iters: int) -> jax.Array:
    dtype = lo.dtype
    lines = np.asarray(lines)
    k_phase, k_odd = jax.random.split(key)
    n_bins = p // 2 + 1
    mag = jnp.zeros((n_bins, _N), dtype).at[lines].set(1.0)
    if random_odd:
        g = odd_group
        n_groups = lines.size // g  # an incomplete last group stays fully excited
        if n_groups:
            drop = _random.randint(k_odd, (n_groups, _N), 0, g)  # left-out member of each group
            i = np.arange(lines.size)
            member = jnp.asarray(i % g)[:, None]
            in_group = jnp.asarray(i < n_groups * g)[:, None]
            dropped = in_group & (member == drop[jnp.asarray(np.minimum(i // g, n_groups - 1))])
            mag = mag.at[lines].set(jnp.where(dropped, 0.0, 1.0).astype(dtype))
    phi = 2.0 * jnp.pi * _random.uniform(k_phase, (n_bins, _N), dtype)

    def spectrum(phases):
        return mag * jnp.exp(1j * phases)

    def clip_once(_, phases):
        x = jnp.fft.irfft(spectrum(phases), n=p, axis=0)
        c = 0.8 * jnp.max(jnp.abs(x), axis=0)
        return jnp.angle(jnp.fft.rfft(jnp.clip(x, -c, c), axis=0))

    if iters:
        phi = jax.lax.fori_loop(0, iters, clip_once, phi)
    x = jnp.fft.irfft(spectrum(phi), n=p, axis=0)  # [P, 9]
    x = x / jnp.max(jnp.abs(x), axis=0)
    x = x[jnp.arange(n) % p]
    return positions_to_controls(mid + 0.5 * amp * x, lo, hi)


# -- test profile -----------------------------------------------------------------------------------------


class ProfileSegments(Struct):
    """The segments of a `test_profile`, per channel ``[S, 9]`` (S static).

    Attributes:
      kind: waveform per segment: `SINE`, `SQUARE` or `TRIANGLE`.
      start: first block of the segment.
      length: blocks (a whole number of periods, rounded).
      period_blocks: period of the wave, blocks.
      phase: phase at the segment's first block, cycles in ``[0, 1)``.
      amplitude: peak-to-peak span, fraction of the channel's range.
      center: middle of the span, fraction of the range.
    """

    kind: jax.Array
    start: jax.Array
    length: jax.Array
    period_blocks: jax.Array
    phase: jax.Array
    amplitude: jax.Array
    center: jax.Array


def profile_segments(key: jax.Array, n_blocks: int, *, period_blocks=DEFAULT_PERIODS, cycles=(1, 4),
                     amplitude=(0.2, 0.9)) -> ProfileSegments:
    """Draw the segments of `test_profile` (same key, same draws); see there for the arguments."""
    n = check_int("n_blocks", n_blocks, 1)
    p0, p1 = _pair(period_blocks, "period_blocks", minimum=2.0)
    c0, c1 = _pair(cycles, "cycles", minimum=1, integer=True)
    a0, a1 = _pair(amplitude, "amplitude", minimum=0.0, maximum=1.0)
    return _profile_segments(key, n=n, p0=p0, p1=p1, c0=c0, c1=c1, a0=a0, a1=a1)


@functools.partial(jax.jit, static_argnames=("n", "p0", "p1", "c0", "c1", "a0", "a1"))
def _profile_segments(key, *, n, p0, p1, c0, c1, a0, a1) -> ProfileSegments:
    dtype = control_bounds()[0].dtype
    n_seg = n // max(1, math.floor(c0 * p0)) + 1
    shape = (n_seg, _N)
    kk, kp, kc, kph, ka, km = jax.random.split(key, 6)
    kind = _random.randint(kk, shape, 0, 3)
    period = jnp.exp(_random.uniform(kp, shape, dtype, math.log(p0), math.log(p1)))
    n_cyc = _random.randint(kc, shape, c0, c1 + 1)
    length = jnp.maximum(1, jnp.rint(n_cyc * period).astype(jnp.int32))
    phase = _random.uniform(kph, shape, dtype)
    amp = _random.uniform(ka, shape, dtype, a0, a1)
    center = 0.5 * amp + (1.0 - amp) * _random.uniform(km, shape, dtype)
    start = jnp.cumsum(length, axis=0) - length
    return ProfileSegments(kind=kind, start=start, length=length, period_blocks=period, phase=phase,
                           amplitude=amp, center=center)


def waveform(kind: jax.Array, theta: jax.Array) -> jax.Array:
    """Unit waveforms in ``[-1, 1]`` at phase ``theta`` (cycles), selected by ``kind``.

    Sine ``sin(2 pi theta)``; square +1 on the first half-cycle, -1 on the
    second; triangle -1 at 0, +1 at 1/2.
    """
    theta = theta - jnp.floor(theta)
    sine = jnp.sin(2.0 * jnp.pi * theta)
    square = jnp.where(theta < 0.5, 1.0, -1.0).astype(sine.dtype)
    triangle = 1.0 - 4.0 * jnp.abs(theta - 0.5)
    return jnp.where(kind == SINE, sine, jnp.where(kind == SQUARE, square, triangle))


def render_profile(segments: ProfileSegments, n_blocks: int, *, low=None, high=None) -> jax.Array:
    """Setpoints ``[n_blocks, 9]`` of drawn `ProfileSegments` (blocks past the last segment repeat it)."""
    n = check_int("n_blocks", n_blocks, 1)
    lo, hi = _channel_bounds(low, high)
    return _render_profile(segments, lo, hi, n=n)


@functools.partial(jax.jit, static_argnames=("n",))
def _render_profile(segments: ProfileSegments, lo, hi, *, n: int) -> jax.Array:
    t = jnp.arange(n)
    ends = segments.start + segments.length
    seg = _segment_at(ends, t)
    seg = jnp.minimum(seg, ends.shape[0] - 1)

    def pick(a):
        return jnp.take_along_axis(a, seg, axis=0)

    tau = (t[:, None] - pick(segments.start)).astype(segments.phase.dtype)
    theta = tau / pick(segments.period_blocks) + pick(segments.phase)
    pos = pick(segments.center) + 0.5 * pick(segments.amplitude) * waveform(pick(segments.kind), theta)
    return positions_to_controls(pos, lo, hi)


def test_profile(key: jax.Array, n_blocks: int, *, period_blocks=DEFAULT_PERIODS, cycles=(1, 4),
                 amplitude=(0.2, 0.9), low=None, high=None) -> jax.Array:
    """The paper's evaluation profile: sine, square and triangle segments of varying period, ``[n_blocks, 9]``.

    Each channel, independently, is a sequence of segments. A segment's
    waveform is sine, square or triangle with equal probability; its period
    is log-uniform in ``period_blocks`` (default 8 to 192 blocks: 2 hours to
    2 days, so the frequency varies over time); it lasts a whole number of
    periods drawn uniformly from ``cycles`` (default 1 to 4: from 2 hours to
    8 days) and starts at a random phase; its peak-to-peak span is uniform
    in ``amplitude`` (fractions of the range, default 0.2 to 0.9) around a
    centre drawn so the span stays inside the range. Positions map to
    setpoints as in `positions_to_controls` (so a tank's wave is scaled by
    the room ``sp_hp`` leaves it). The draws are `profile_segments` of the
    same key; `render_profile` turns them into setpoints.

    Args:
      key: `jax.random` key.
      n_blocks: length in 15-minute blocks (static).
      period_blocks: ``(shortest, longest)`` period, blocks (static).
      cycles: ``(fewest, most)`` whole periods per segment (static ints).
      amplitude: ``(smallest, largest)`` span, fractions of each range (static).
      low, high: per-channel bounds ``[9]`` within the admissible ranges.

    Returns:
      ``[n_blocks, 9]`` admissible setpoints in `jbc.signals.CONTROLS` order (degC).
    """
    seg = profile_segments(key, n_blocks, period_blocks=period_blocks, cycles=cycles, amplitude=amplitude)
    return render_profile(seg, n_blocks, low=low, high=high)


test_profile.__test__ = False  # not a pytest test, whatever imports it
