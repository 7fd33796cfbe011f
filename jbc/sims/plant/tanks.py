"""Four stratified hot-water tanks, four nodes each (node 0 on top), operator-split steps.

Per tank [IDF ``WaterHeater:Stratified``, 200 L, 1.3 m, 4 nodes]:

- **Heat-pump coil** (source side): loop water enters node 2 (height
  0.49 m) and leaves from node 3 (0.16 m) at 0.169 kg/s, plug flow through
  the two bottom nodes, solved exactly over the step (exponential), so the
  heat taken from the loop is linear in the supply temperature
  (`coil_coefficients`). EnergyPlus' own source-side control
  (``IndirectHeatAlternateSetpoint``) opens it when the bottom node falls
  below ``sp_tank - 2 K`` and closes it at ``sp_tank``; it flows only while
  the loop pump runs. Separately the EMS program calls the heat pump while
  node 2 (EnergyPlus node 3, the "sensor") is below its setpoint (on below
  ``sp - 2``, off above ``sp - 0.1``).
- **Draws**: the household's hot water leaves from the top, cold mains water
  enters the bottom (upwind plug flow, exact enthalpy balance). A mixing
  valve delivers 60 degC: above it only the share ``(60 - T_c)/(T_top - T_c)``
  comes from the tank.
- **Top element** 4.5 kW at node 0, thermostat on below 58 degC, off at
  60 degC; within a step it stops at 60 degC (as EnergyPlus' sub-stepping).
- **Losses** to a 20 degC ambient, conduction between nodes, and mixing of
  any inverted pair (a warmer node below a cooler one), as EnergyPlus does.
"""

from __future__ import annotations

import jax.numpy as jnp

from jbc.sims.plant import switching
from jbc.sims.plant.params import CP_WATER, RHO_WATER, TankParams

N_TANKS = 4
N_NODES = 4
COIL_IN, COIL_OUT, SENSOR, TOP = 2, 3, 2, 0
#: Design flow of each tank's circulator [IDF ``DHW Loop * Supply Pump``], m3/s.
DHW_PUMP_FLOW_M3_S = 6.71e-5


def flags(p: TankParams, t, sp_tank, call_prev, coil_prev, heater_prev, width: float = 0.0):
    """``(call [4], coil [4], heater [4])`` from node temperatures ``t [4, 4]`` and ``sp_tank [4]``."""
    call = switching.keep_on_below(call_prev, t[:, SENSOR], sp_tank - p.call_on_k, sp_tank - p.call_off_k,
                                   width)
    coil = switching.deadband(coil_prev, t[:, COIL_OUT], sp_tank - p.coil_deadband_k, sp_tank, width)
    heater = switching.deadband(heater_prev, t[:, TOP], p.heater_sp_c - p.heater_deadband_k, p.heater_sp_c,
                                width)
    return call, coil, heater


def _coil_decay(p: TankParams, dt: float):
    lam_dt = p.coil_flow_kg_s / p.node_mass_kg * dt
    return lam_dt, jnp.exp(-lam_dt)


def coil_coefficients(p: TankParams, t, coil_on, dt: float):
    """``(g [4], k [4])`` with coil heat ``Q = g T_supply - k`` (W) over the step.

    From the exact solution of plug flow through nodes 2 and 3 with inlet
    ``T_s``: ``Q dt = M c_p [(2(1-e) - a e) T_s - (1 - e - a e) T_2 - (1 - e) T_3]``
    with ``a = m dt / M``, ``e = exp(-a)``; scaled by the open fraction ``coil_on``.
    """
    lam_dt, e = _coil_decay(p, dt)
    mcp_dt = p.node_mass_kg * CP_WATER / dt
    g = coil_on * mcp_dt * (2.0 * (1.0 - e) - lam_dt * e)
    k = coil_on * mcp_dt * ((1.0 - e - lam_dt * e) * t[:, COIL_IN] + (1.0 - e) * t[:, COIL_OUT])
    return g, k


def step(p: TankParams, t, t_supply, coil_on, heater_on, draw_m3_s, t_mains, dt: float):
    """Advance all tanks one step after the loop solve.

    Args:
      t: node temperatures ``[4, 4]`` (degC, node 0 on top).
      t_supply: loop supply temperature over the step (degC).
      coil_on: coil open fraction ``[4]`` (zero where the loop pump is off).
      heater_on: top element state ``[4]``.
      draw_m3_s: draw at the 60 degC target ``[4]`` (m3/s).
      t_mains: cold water temperature (degC).

    Returns:
      ``(t_new [4, 4], out)`` with ``out`` a dict of per-tank flows (W):
      ``q_coil`` (from the loop), ``q_heater`` (heat into the water),
      ``p_heater`` (electric), ``q_dhw`` (delivered to the households above
      mains), ``q_loss`` (to the ambient), ``p_pump`` (circulator, W).
    """
    M = p.node_mass_kg
    mcp = M * CP_WATER
    # Node columns as separate [4] vectors: every operation below is elementwise (fuses well).
    n = [t[:, i] for i in range(N_NODES)]
    # 1. Heat-pump coil: exact plug flow through nodes 2 -> 3.
    lam_dt, e = _coil_decay(p, dt)
    d2 = (t_supply - n[COIL_IN]) * (1.0 - e)
    d3 = (t_supply - n[COIL_OUT]) * (1.0 - e) - lam_dt * e * (t_supply - n[COIL_IN])
    n[COIL_IN] = n[COIL_IN] + coil_on * d2
    n[COIL_OUT] = n[COIL_OUT] + coil_on * d3
    q_coil = coil_on * mcp * (d2 + d3) / dt
    # 2. Draws: hot water out of the top, mains into the bottom (upwind).
    t_top = n[TOP]
    hot_share = jnp.clip((p.draw_target_c - t_mains) / jnp.maximum(t_top - t_mains, 1e-3), 0.0, 1.0)
    m_draw = RHO_WATER * draw_m3_s * hot_share  # kg/s
    frac = m_draw * dt / M
    below = n[1:] + [t_mains]
    n = [ni + frac * (bi - ni) for ni, bi in zip(n, below)]
    q_dhw = m_draw * CP_WATER * (t_top - t_mains)
    # 3. Losses and conduction (explicit: dt g / M c_p ~ 1e-3).
    q_loss = [p.ua_node_w_per_k[i] * (n[i] - p.t_ambient_c) for i in range(N_NODES)]
    q_up = [p.g_cond_w_per_k * (n[i + 1] - n[i]) for i in range(N_NODES - 1)]  # node i+1 -> i
    flux = [-q_loss[i] + (q_up[i] if i < N_NODES - 1 else 0.0) - (q_up[i - 1] if i > 0 else 0.0)
            for i in range(N_NODES)]
    n = [ni + fi * (dt / mcp) for ni, fi in zip(n, flux)]
    # 4. Top element, stopping at its setpoint within the step.
    q_heater = heater_on * jnp.clip(mcp * (p.heater_sp_c - n[TOP]) / dt, 0.0, p.heater_w)
    n[TOP] = n[TOP] + q_heater * (dt / mcp)
    # 5. Mix inverted neighbours (equal masses: the pair takes its mean), one pass from the
    # bottom up (inversions are rare and small: the coil heats the lower half below the top).
    for i in range(N_NODES - 2, -1, -1):
        up, lo = n[i], n[i + 1]
        mean = 0.5 * (up + lo)
        inv = lo > up
        n[i], n[i + 1] = jnp.where(inv, mean, up), jnp.where(inv, mean, lo)
    t = jnp.stack(n, axis=1)
    q_loss = sum(q_loss)
    out = dict(q_coil=q_coil, q_heater=q_heater, p_heater=q_heater / p.heater_eff, q_dhw=q_dhw,
               q_loss=q_loss,
               p_pump=p.dhw_pump_w * draw_m3_s * hot_share / DHW_PUMP_FLOW_M3_S)
    return t, out
