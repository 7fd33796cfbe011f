"""The ground-source heat pump, its dispatch on the heating loop, and the borehole field.

**Machine** [IDF ``HeatPump:WaterToWater:EquationFit:Heating``]: full-load
capacity and power from the IDF's linear curves in ``w = T_load_in / T_ref``
and ``x = T_source_in / T_ref`` (kelvin). The COP ``Q / P`` falls as the
load-side (loop) temperature rises: 4.9 at 30 degC, 3.1 at 50 degC, 2.5 at
55 degC with a 10 degC source.

**Dispatch.** The EMS program enables the heat pump and the loop pump
whenever any fan coil or tank calls; EnergyPlus then runs the machine at
full load for whole 3-minute steps while the loop is below the supply
setpoint. The plant runs it for the fraction ``f`` of each step that brings
the loop water to the setpoint (deadbeat, within capacity): the same energy
and electricity as EnergyPlus' on/off steps averaged, but smooth. Loop
water (one node, capacity ``C``) with backward Euler over ``dt``::

    C (T' - T) / dt = (1 - eta) f Q_cap + P_pump + G_imb - (g T_s - k),    T_s = T' + f dT_cap,

where ``g T_s - k`` is the total draw of the fan coils and tank coils
(linear in the supply temperature ``T_s``), ``dT_cap = Q_cap / (m c_p)``
the rise across the condenser at full load, and ``- eta f Q_cap + G_imb``
(up to ``G_max`` while the pump runs) the imbalance of EnergyPlus' own book
of this loop (`jbc.sims.plant.params.LoopParams`; 0 for a conserving loop).
With ``T' = setpoint`` the equation gives the heat the loop needs; ``G_imb``
covers it first (between 0 and ``G_max``: it never heats the loop past the
setpoint), then the compressor: ``f`` is clipped to ``[0, enabled]``.

**Borehole field**: one slow node ``T_g`` relaxing to the undisturbed
ground temperature and cooled by the extraction ``f (Q_cap - P_full)``;
its temperature is the source inlet.
"""

from __future__ import annotations

import jax.numpy as jnp

from jbc.sims.plant.params import CP_WATER, GroundParams, HeatPumpParams, LoopParams


def full_load(hp: HeatPumpParams, t_load_in_c, t_source_in_c):
    """Full-load heating capacity and compressor power, W, at the rated flows.

    Capacity is floored at 0 and power at 1 W for inputs far outside the
    curves' range (loop above ~85 degC), so the plant stays finite.
    """
    w = (t_load_in_c + 273.15) / hp.t_ref_k
    x = (t_source_in_c + 273.15) / hp.t_ref_k
    q = hp.q_ref_w * (hp.cap_coef[0] + hp.cap_coef[1] * w + hp.cap_coef[2] * x)
    p = hp.p_ref_w * (hp.pow_coef[0] + hp.pow_coef[1] * w + hp.pow_coef[2] * x)
    return jnp.maximum(q, 0.0), jnp.maximum(p, 1.0)


def cop(hp: HeatPumpParams, t_load_in_c, t_source_in_c):
    """Coefficient of performance at full load, ``Q / P``."""
    q, p = full_load(hp, t_load_in_c, t_source_in_c)
    return q / p


def dispatch(loop: LoopParams, t_loop, enabled, q_cap_w, g_w_per_k, k_w, sp_hp, dt: float):
    """Heat-pump fraction of the step and the loop's new state.

    Args:
      loop: `LoopParams`.
      t_loop: loop water temperature at the start of the step (degC).
      enabled: EMS enable (pump running) in [0, 1].
      q_cap_w: full-load capacity now (W).
      g_w_per_k, k_w: loads ``g T_s - k`` of all coils (W), already zero
        where the pump does not run.
      sp_hp: supply setpoint (degC).
      dt: step (s).

    Returns:
      ``(f, t_loop_new, t_supply, p_pump_w, q_pump_heat_w, q_imbalance_w)``:
      compressor fraction in ``[0, enabled]``; the loop temperature at the
      end of the step; the mean supply temperature over the step; the loop
      pump's electric power and the heat it puts into the water; the
      imbalance flow into the loop ``G_imb - eta f Q_cap``.
    """
    m_cp = loop.flow_kg_s * CP_WATER
    dT = q_cap_w / m_cp
    cdt = loop.c_j_per_k / dt
    p_pump = enabled * loop.pump_w
    q_pump = p_pump * loop.pump_heat
    q_eff = (1.0 - loop.hp_heat_lost) * q_cap_w
    # heat the loop needs to end the step at the setpoint without the compressor; the imbalance's
    # gain covers it first, up to its size (it never heats the loop past the setpoint), then the compressor
    need = (cdt + g_w_per_k) * sp_hp - cdt * t_loop - q_pump - k_w
    q_gain = jnp.clip(need, 0.0, enabled * loop.imbalance_gain_w)
    den = jnp.maximum(q_eff - g_w_per_k * dT, 1.0)
    f = jnp.clip((need - q_gain) / den, 0.0, enabled)
    t_new = (cdt * t_loop + f * (q_eff - g_w_per_k * dT) + q_pump + q_gain + k_w) / (cdt + g_w_per_k)
    return f, t_new, t_new + f * dT, p_pump, q_pump, q_gain - loop.hp_heat_lost * f * q_cap_w


def ground_step(g: GroundParams, t_ground, q_extract_w, dt: float):
    """Backward-Euler step of the borehole node; returns ``(t_new, heat from the far field W)``."""
    cdt = g.c_j_per_k / dt
    t_new = (cdt * t_ground + g.h_w_per_k * g.t_undisturbed_c - q_extract_w) / (cdt + g.h_w_per_k)
    return t_new, g.h_w_per_k * (g.t_undisturbed_c - t_new)
