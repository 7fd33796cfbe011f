"""The admissible set of the 9 setpoints and the projection onto it."""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from jbc import signals

_LOW = np.array([signals.CHANNELS[c].low for c in signals.CONTROLS])
_HIGH = np.array([signals.CHANNELS[c].high for c in signals.CONTROLS])
_TANKS = np.array([signals.CONTROLS.index(f"sp_tank_{k}") for k in range(1, 5)])
_HP = signals.CONTROLS.index("sp_hp")


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class AdmissibleSet:
    """Setpoint ranges of `jbc.signals.CHANNELS` and ``sp_tank_i <= sp_hp - margin``.

    Attributes:
      tank_hp_margin_k: the margin of the tank rule (DESIGN.md: 5 K); ``None``
        keeps the ranges only, as the paper's EnergyPlus set-up applied the
        rule-based controls (static).
    """

    tank_hp_margin_k: float | None = field(default=signals.TANK_HP_MARGIN_K, metadata=dict(static=True))

    def project(self, u_c: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Nearest admissible controls (per coordinate) and whether anything moved.

        Each setpoint is clipped to its range; a tank setpoint above
        ``sp_hp - margin`` is lowered to it (``sp_hp >= 40`` keeps that within
        the tank range). Pure JAX; ``u_c [..., 9] -> ([..., 9], bool [...])``.
        """
        u = jnp.clip(u_c, jnp.asarray(_LOW, u_c.dtype), jnp.asarray(_HIGH, u_c.dtype))
        if self.tank_hp_margin_k is not None:
            cap = u[..., _HP:_HP + 1] - self.tank_hp_margin_k
            u = u.at[..., _TANKS].set(jnp.minimum(u[..., _TANKS], cap))
        moved = jnp.any(jnp.abs(u - u_c) > 1e-9, axis=-1) | jnp.any(~jnp.isfinite(u_c), axis=-1)
        u = jnp.where(jnp.isfinite(u), u, jnp.asarray(_fallback(), u.dtype))
        return u, moved


def _fallback() -> np.ndarray:
    """A safe action for non-finite controls: RB 20 with a mid supply setpoint."""
    return np.array([20.0] * 4 + [40.0] * 4 + [50.0])


#: The action the runner applies before the controller has an observation,
#: and when a controller raises: zones 20, tanks 40, supply 50 degC.
SAFE_ACTION = _fallback()
