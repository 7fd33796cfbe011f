"""The admissible controls, in one place: setpoint ranges and ``sp_tank_i <= sp_hp - 5``.

The 9 controls (`jbc.signals.CONTROLS`) each have a range
(`jbc.signals.CHANNELS`: zones [19, 25], tanks [35, 50], supply [40, 55]
degC), and the heat pump must be able to charge the tanks:
``sp_tank_i <= sp_hp - TANK_HP_MARGIN_K`` for each tank. Plants accept any
setpoints within the ranges; what controllers and excitations send obeys
the tank rule as well. Everything that needs the set reads it here:
excitations, plant input checks, the closed-loop runner and the MPC
(`AdmissibleSet.inequalities` gives the rule as linear rows).

Pure JAX: `AdmissibleSet.project` and `AdmissibleSet.contains`. Host-side,
for validation at the boundary: `check_controls`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jbc import signals
from jbc.pytree import Struct, static_field

__all__ = [
    "AdmissibleSet",
    "COMFORT_BAND_C",
    "band_violation",
    "HP_INDEX",
    "LOWER",
    "SAFE_ACTION",
    "TANK_HP_MARGIN_K",
    "TANK_INDICES",
    "TANK_SLICE",
    "UPPER",
    "check_controls",
]

#: The comfort band of the zone temperatures (degC, paper section 3): KPIs and the MPC's soft constraints.
COMFORT_BAND_C = (19.0, 24.0)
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
#: tanks 40, supply 50 degC (admissible).
SAFE_ACTION = np.array([20.0] * 4 + [40.0] * 4 + [50.0])
_N = len(signals.CONTROLS)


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
        if m is not None and not (isinstance(m, (int, float)) and 0.0 <= m <= UPPER[HP_INDEX] - LOWER[TANK_INDICES[0]]):
            raise ValueError(f"AdmissibleSet.tank_hp_margin_k: expected None or a float in [0, 20] K, got {m!r}")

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
        """Nearest admissible controls (per coordinate) and whether anything moved.

        Each setpoint is clipped to its range; a tank setpoint above
        ``sp_hp - margin`` is lowered to it (``sp_hp >= 40`` keeps that within
        the tank range); a non-finite setpoint takes `SAFE_ACTION`'s value.
        Pure JAX; ``u_c [..., 9] -> ([..., 9], bool [...])``.
        """
        u_c = jnp.asarray(u_c)
        u = jnp.clip(u_c, jnp.asarray(LOWER, u_c.dtype), jnp.asarray(UPPER, u_c.dtype))
        if self.tank_hp_margin_k is not None:
            cap = u[..., HP_INDEX:HP_INDEX + 1] - self.tank_hp_margin_k
            u = u.at[..., TANK_SLICE].set(jnp.minimum(u[..., TANK_SLICE], cap))
        moved = jnp.any(jnp.abs(u - u_c) > 1e-9, axis=-1) | jnp.any(~jnp.isfinite(u_c), axis=-1)
        u = jnp.where(jnp.isfinite(u), u, jnp.asarray(SAFE_ACTION, u.dtype))
        return u, moved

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
