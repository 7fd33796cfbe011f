"""Fan coils: the EMS thermostat of each zone and the coil's heat output.

Each zone has one four-pipe fan coil [IDF ``ZoneHVAC:FourPipeFanCoil``]
that the EMS program ``HeatingControlStrategy2`` switches on when the zone
air is below ``setpoint - 0.5 K`` and off above ``setpoint - 0.1 K``
(`jbc.sims.plant.switching.keep_on_below`), reading the zone temperature of
the previous step. While on, fan and water valve run at full flow and the
coil delivers

    Q = UA_eff (T_supply - T_air),

an effectiveness law (epsilon-NTU at fixed flows reduces to a constant
``UA_eff``), so a low supply temperature caps the heat a zone can get: the
saturation the study depends on. The plant solves the loop with ``Q``
linear in ``T_supply`` (`heat_coefficients`); coils whose zone is warmer
than the loop water at the start of the step are left out for the step
(no cooling by a heating coil).
"""

from __future__ import annotations

import jax.numpy as jnp

from jbc.sims.plant import switching
from jbc.sims.plant.params import FanCoilParams


def thermostat(p: FanCoilParams, prev_on, t_air, sp_zone, width: float = 0.0):
    """New on-state ``[8]`` from the previous one and the zone air ``[8]`` (degC).

    ``sp_zone [8]``: the setpoint of each zone (its apartment's).
    """
    return switching.keep_on_below(prev_on, t_air, sp_zone - p.band_on_k, sp_zone - p.band_off_k, width)


def heat_coefficients(p: FanCoilParams, on, t_air, t_loop):
    """``(g [8], k [8])`` with ``Q = g T_supply - k`` (W) for this step.

    ``g = on UA [T_loop > T_air]``, ``k = g T_air``.
    """
    active = on * (t_loop > t_air).astype(t_air.dtype)
    g = active * p.ua_w_per_k
    return g, g * t_air


def fan_power_w(p: FanCoilParams, on):
    """Fan electric power ``[8]`` (W); all of it ends up as heat in the zone air."""
    return on * p.fan_w


def zone_setpoints(sp_apartment):
    """Apartment setpoints ``[4]`` to zone setpoints ``[8]`` (zones ``2i``, ``2i+1``)."""
    return jnp.repeat(sp_apartment, 2, axis=-1)
