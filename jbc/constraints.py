"""The admissible controls, in one place: setpoint ranges and ``sp_tank_i <= sp_hp - 5``.

The 9 controls (`jbc.signals.CONTROLS`) each have a range
(`jbc.signals.CHANNELS`: zones [19, 25], tanks [35, 50], supply [40, 55]
degC), and the heat pump must be able to charge the tanks:
``sp_tank_i <= sp_hp - TANK_HP_MARGIN_K`` for each tank. Plants accept any
setpoints within the ranges; what controllers and excitations send obeys
the tank rule as well. Everything that needs the set reads it here:
excitations, plant input checks, the closed-loop runner and the MPC
(`AdmissibleSet.inequalities` gives the rule as linear rows).

Pure JAX: `AdmissibleSet.project` (the exact Euclidean nearest point of the
set, in closed form) and `AdmissibleSet.contains`. Host-side, for validation
at the boundary: `check_controls`. Margins that leave the set empty (above
`MAX_TANK_HP_MARGIN_K`) are refused when the set is built.
"""

from __future__ import annotations

import numbers

import jax
import jax.numpy as jnp
import numpy as np

from jbc import signals
from jbc._limits import COMFORT_BAND_C  # defined without JAX: the CLI checks --backoff
from jbc.pytree import Struct, static_field

__all__ = [
    "AdmissibleSet",
    "COMFORT_BAND_C",
    "band_violation",
    "HP_INDEX",
    "LOWER",
    "MAX_TANK_HP_MARGIN_K",
    "SAFE_ACTION",
    "TANK_HP_MARGIN_K",
    "TANK_INDICES",
    "TANK_SLICE",
    "UPPER",
    "check_controls",
]

#: ``sp_tank_i <= sp_hp - TANK_HP_MARGIN_K`` (K).
TANK_HP_MARGIN_K = 5.0
#: Lower and upper setpoint bounds ``[9]`` (degC), `jbc.signals.CONTROLS` order.
LOWER = np.array([signals.CHANNELS[c].low for c in signals.CONTROLS])
UPPER = np.array([signals.CHANNELS[c].high for c in signals.CONTROLS])
#: Positions of ``sp_tank_1..4`` and ``sp_hp`` in the control vector.
TANK_INDICES = np.array([signals.CONTROLS.index(f"sp_tank_{k}") for k in range(1, 5)])
HP_INDEX = signals.CONTROLS.index("sp_hp")
#: The same positions as a slice, for indexing JAX arrays (an index array keeps the int width of the
#: moment it became a JAX constant, which breaks a process that turns float64 off after using it).
TANK_SLICE = slice(int(TANK_INDICES[0]), int(TANK_INDICES[-1]) + 1)
assert np.array_equal(np.arange(len(signals.CONTROLS))[TANK_SLICE], TANK_INDICES)
#: The action a runner applies before a controller has an observation, when it
#: raises or returns something unusable, and for non-finite controls: zones 20,
#: tanks 40, supply 50 degC (admissible for tank margins up to 10 K; `AdmissibleSet.project` maps it into
#: a set with a wider margin).
SAFE_ACTION = np.array([20.0] * 4 + [40.0] * 4 + [50.0])
_N = len(signals.CONTROLS)
_TANK_LOW = float(np.max(LOWER[TANK_INDICES]))
#: The largest tank margin (K) that leaves the set non-empty: the lowest tank setpoint under the highest supply.
MAX_TANK_HP_MARGIN_K = float(UPPER[HP_INDEX]) - _TANK_LOW


def band_violation(y, low: float, high: float) -> jax.Array:
    """``max(0, low - y) + max(0, y - high)`` elementwise (K): how far each temperature is outside ``[low, high]``.

    Pure JAX; the KPIs, the MPC's comfort penalty and the runner's running KPIs read it here.
    """
    y = jnp.asarray(y)
    return jnp.maximum(low - y, 0.0) + jnp.maximum(y - high, 0.0)


class AdmissibleSet(Struct):
    """Setpoint ranges and ``sp_tank_i <= sp_hp - margin``.

    Attributes:
      tank_hp_margin_k: the margin of the tank rule (5 K); ``None`` keeps the
        ranges only, as the paper's EnergyPlus set-up applied the
        rule-based controls (static).
    """

    tank_hp_margin_k: float | None = static_field(default=TANK_HP_MARGIN_K)

    def __check_init__(self) -> None:
        m = self.tank_hp_margin_k
        top = MAX_TANK_HP_MARGIN_K
        ok = m is None or (isinstance(m, numbers.Real) and not isinstance(m, bool) and 0.0 <= m <= top)
        if not ok:
            raise ValueError(f"AdmissibleSet.tank_hp_margin_k: expected None or a margin in [0, {top:g}] K (above"
                             f" {top:g} no tank setpoint >= {_TANK_LOW:g} fits under "
                             f"sp_hp - margin <= {UPPER[HP_INDEX]:g} - margin: the set is empty; below 0 a tank "
                             f"setpoint would exceed the supply), got {m!r}")

    def bounds(self, dtype=None) -> tuple[jax.Array, jax.Array]:
        """Lower and upper bounds ``[9]`` (degC)."""
        return jnp.asarray(LOWER, dtype), jnp.asarray(UPPER, dtype)

    def inequalities(self, dtype=None) -> tuple[jax.Array, jax.Array]:
        """The tank rule as ``G u <= h``: ``G [4, 9]``, ``h [4]`` (no rows without the rule: ``[0, 9]``, ``[0]``)."""
        if self.tank_hp_margin_k is None:
            return jnp.zeros((0, _N), dtype), jnp.zeros((0,), dtype)
        g = np.zeros((4, _N))
        g[np.arange(4), TANK_INDICES] = 1.0
        g[:, HP_INDEX] = -1.0
        return jnp.asarray(g, dtype), jnp.full((4,), -self.tank_hp_margin_k, dtype)

    def project(self, u_c: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The nearest admissible controls (Euclidean) and whether anything moved.

        A non-finite setpoint first takes `SAFE_ACTION`'s value; the result is
        then the exact nearest point of the set (`_nearest_under_tank_rule`):
        zones clipped to their range, and the supply and the tanks moved
        together, so that a tank above ``sp_hp - margin`` may raise the supply
        as well as be lowered, and a supply too low for the tank floor
        (``sp_hp < 35 + margin``) is raised. A point in the set comes back
        unchanged, bit for bit (so ``project`` is idempotent). ``moved``: some
        setpoint moved by more than 1e-9 degC or was not finite.
        Pure JAX, jit/vmap-able, in the input's float dtype;
        ``u_c [..., 9] -> ([..., 9], bool [...])``.
        """
        return _project(self, u_c)

    def contains(self, u_c: jax.Array, *, tol: float = 1e-9) -> jax.Array:
        """Whether each control vector is admissible (within ``tol`` degC): ``[..., 9] -> bool [...]``. Pure JAX."""
        u = jnp.asarray(u_c)
        ok = jnp.all(jnp.isfinite(u) & (u >= jnp.asarray(LOWER, u.dtype) - tol)
                     & (u <= jnp.asarray(UPPER, u.dtype) + tol), axis=-1)
        if self.tank_hp_margin_k is not None:
            gap = u[..., HP_INDEX:HP_INDEX + 1] - self.tank_hp_margin_k - u[..., TANK_SLICE]
            ok = ok & jnp.all(gap >= -tol, axis=-1)
        return ok

    def violation(self, u_c) -> float:
        """The largest violation (degC, 0 when admissible) of the ranges and the tank rule by controls ``[..., 9]``.

        Host-side (a float), for reporting a solution's feasibility.
        """
        u = np.asarray(u_c, dtype=np.float64).reshape(-1, _N)
        parts = [np.max(LOWER - u), np.max(u - UPPER)]
        if self.tank_hp_margin_k is not None:
            parts.append(np.max(u[:, TANK_INDICES] - (u[:, [HP_INDEX]] - self.tank_hp_margin_k)))
        return max(0.0, *map(float, parts))

    def check(self, u_c, *, name: str = "u_c") -> None:
        """Host-side `check_controls` under this set's rule."""
        check_controls(u_c, name=name, tank_rule=self.tank_hp_margin_k is not None,
                       margin_k=self.tank_hp_margin_k or 0.0)


@jax.jit  # one XLA program: host-side callers (the SQP, a Python-loop closed loop) call it per step
def _project(admissible: AdmissibleSet, u_c) -> tuple[jax.Array, jax.Array]:
    """`AdmissibleSet.project`."""
    u_c = jnp.asarray(u_c)
    if not jnp.issubdtype(u_c.dtype, jnp.floating):
        u_c = u_c.astype(jnp.result_type(float))
    finite = jnp.isfinite(u_c)
    x = jnp.where(finite, u_c, jnp.asarray(SAFE_ACTION, u_c.dtype))
    margin = admissible.tank_hp_margin_k
    if margin is None:
        u = jnp.clip(x, jnp.asarray(LOWER, x.dtype), jnp.asarray(UPPER, x.dtype))
    else:
        inside = admissible.contains(x, tol=0.0)[..., None]
        u = jnp.where(inside, x, _nearest_under_tank_rule(x, margin))
    moved = jnp.any(jnp.abs(u - u_c) > 1e-9, axis=-1) | jnp.any(~finite, axis=-1)
    return u, moved


def _hp_floor(dtype, margin: float):
    """The least ``sp_hp`` (in ``dtype``) whose cap ``sp_hp - margin``, rounded as in ``dtype``, reaches the tank floor.

    ``35 + margin`` in exact arithmetic; one rounding of the sum can leave the cap an ulp short of 35,
    which `AdmissibleSet.contains` (``tol=0``) would refuse. Host-side (the margin is static).
    """
    dt = np.dtype(dtype).type
    m, floor = dt(margin), dt(_TANK_LOW)
    low = np.maximum(dt(LOWER[HP_INDEX]), dt(floor + m))
    while dt(low - m) < floor:  # at most an ulp or two; 55 - margin >= 35 ends it (margin <= 20)
        low = np.nextafter(low, dt(np.inf))
    return low


def _nearest_under_tank_rule(x: jax.Array, margin: float) -> jax.Array:
    """The Euclidean nearest point of the admissible set (ranges and tank rule) to finite ``x [..., 9]``.

    Zones decouple (a clip). For the supply ``h`` and the tanks ``t_i`` (point ``a``, ``b_i``; ranges
    ``[hl, hu]``, ``[tl_i, tu_i]``, margin ``m``) the nearest tanks under a fixed ``h`` are
    ``t_i(h) = min(clip(b_i, tl_i, tu_i), h - m)``, admissible for ``h >= L = max(hl, max_i tl_i + m)``.
    What remains is one convex function of ``h``,
    ``g(h) = (h - a)^2 + sum_i (min(h - m, e_i) - b_i)^2`` up to a constant, ``e_i = min(b_i, tu_i)``,
    minimised over ``[L, hu]`` by clipping its root. ``g'/2 = (h - a) + sum_{i: h - m < e_i} (h - m - b_i)``
    is piecewise linear with slope >= 1 and breaks at ``e_i + m``; with the ``e_i`` in descending order,
    on the ``j``-th piece (the ``j`` largest active) the stationary point is
    ``h_j = (a + sum_{top j} (b_i + m)) / (1 + j)``. The root is one of the five ``h_j`` clipped to their
    pieces: the one where ``g'`` changes sign (its one-sided values bracket 0), chosen as the candidate
    with the least bracket violation, which is at least the distance to the root (slope >= 1), so
    rounding moves the choice by no more than it moves ``g'``. Pure JAX; exact up to rounding.
    """
    dtype = x.dtype
    big = jnp.finfo(dtype).max / 64  # keeps every sum below finite max: no inf - inf for huge inputs
    x = jnp.clip(x, -big, big)
    lo, hi = jnp.asarray(LOWER, dtype), jnp.asarray(UPPER, dtype)
    t_lo, t_hi = lo[TANK_SLICE], hi[TANK_SLICE]
    a, b = x[..., HP_INDEX], x[..., TANK_SLICE]
    e = jnp.minimum(b, t_hi)
    neg_e, b_by_e = jax.lax.sort((-e, b), dimension=-1, num_keys=1)  # descending e
    breaks = -neg_e + margin
    j = jnp.arange(5, dtype=dtype)
    sums = jnp.concatenate([jnp.zeros_like(a)[..., None], jnp.cumsum(b_by_e, axis=-1)], axis=-1)
    h_j = (a[..., None] + sums + j * margin) / (1.0 + j)
    inf = jnp.full_like(a, jnp.inf)[..., None]
    c = jnp.clip(h_j, jnp.concatenate([breaks, -inf], axis=-1), jnp.concatenate([inf, breaks], axis=-1))
    cap = c[..., :, None] - margin  # [..., 5, 1]
    d = cap - b[..., None, :]
    g_right = c - a[..., None] + jnp.sum(jnp.where(cap < e[..., None, :], d, 0.0), axis=-1)
    g_left = c - a[..., None] + jnp.sum(jnp.where(cap <= e[..., None, :], d, 0.0), axis=-1)
    bracket = jnp.maximum(g_left, 0.0) + jnp.maximum(-g_right, 0.0)
    root = jnp.take_along_axis(c, jnp.argmin(bracket, axis=-1)[..., None], axis=-1)[..., 0]
    h = jnp.clip(root, jnp.asarray(_hp_floor(dtype, margin), dtype), hi[HP_INDEX])
    t = jnp.minimum(jnp.clip(b, t_lo, t_hi), h[..., None] - margin)
    u = jnp.clip(x, lo, hi).at[..., TANK_SLICE].set(t)
    return u.at[..., HP_INDEX].set(h)


def check_controls(u_c, *, name: str = "u_c", tank_rule: bool = True, margin_k: float = TANK_HP_MARGIN_K) -> None:
    """Check controls ``[..., 9]`` (order `jbc.signals.CONTROLS`) against the ranges and (with ``tank_rule``) the tank rule.

    Raises ``ValueError`` naming ``name``, the channel, the first offending
    index and the expected range. Host-side (not for jitted code).
    """
    u = np.asarray(u_c, dtype=np.float64)
    if u.ndim < 1 or u.shape[-1] != _N:
        raise ValueError(f"{name}: expected shape [..., {_N}] in the order {signals.CONTROLS}, got {u.shape}")
    flat = u.reshape(-1, _N)
    for j, ch in enumerate(signals.CONTROLS):
        c = signals.CHANNELS[ch]
        bad = ~np.isfinite(flat[:, j]) | (flat[:, j] < c.low) | (flat[:, j] > c.high)
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"{name}: {ch} at index {i} is {flat[i, j]}; expected [{c.low}, {c.high}] {c.unit}")
    if not tank_rule:
        return
    hp = flat[:, HP_INDEX]
    for k, j in enumerate(TANK_INDICES, start=1):
        bad = flat[:, j] > hp - margin_k + 1e-9
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"{name}: sp_tank_{k} at index {i} is {flat[i, j]} but sp_hp is {hp[i]}; "
                             f"expected sp_tank_{k} <= sp_hp - {margin_k:g}")
