"""What the plant reports: the per-step record `StepOut` and the 15-minute channels.

`PLANT_CHANNELS` (with `PLANT_UNITS`) orders the values of `advance` and
the columns of `simulate`'s trajectory: the 9 controls applied, ``ghi``
(block mean), ``t_out`` and ``rh`` (block end), ``t_zone_1..8`` (block end),
``p_th``, ``p_other``, ``p_pv``, ``p_el`` (block means, kW), then the
`DIAGNOSTICS`: heat-pump on-fraction, enable fraction and full-load COP,
heat and compressor power, supply / return / loop temperatures (block end),
tank temperatures (bottom node, EnergyPlus' sensor node, top node; block
end), fan-coil heat per zone, heat to the tanks and to the households' hot
water, tank elements, pumps, fans, source temperature, block-mean zone
temperatures, the heat-pump loop's energy book (`ENERGY_BOOK`), and the
plant's own energy check (net heat across the plant's boundary and the sum
of the absolute flows; kW).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jbc import signals
from jbc.sims.plant import tanks
from jbc.sims.plant.drivers import Drivers
from jbc.pytree import Struct


class StepOut(Struct):
    """What one step reports (W; degC; fractions in [0, 1]); totals are properties.

    Per-zone fields are ``[8]``, per-tank ``[4]`` (with a leading time axis
    when stacked by a scan). Attributes: ``t_air``, ``t_mass``, ``fc_on``,
    ``q_fc_w`` (fan-coil heat), ``p_fan_w``, ``q_inf_w`` (summer extra
    infiltration), ``hp_frac`` (compressor share of the step), ``hp_enabled``
    (EMS enable = loop pump), ``q_hp_w``, ``p_hp_w``, ``cop`` (full-load COP
    now), ``t_supply`` (mean over the step), ``t_return``, ``t_loop`` (end),
    ``t_tank [4, 4]``, ``q_coil_w``, ``q_heater_w``, ``p_heater_w``,
    ``q_dhw_w``, ``q_loss_w``, ``p_dhw_pump_w``, ``p_loop_pump_w``,
    ``q_pump_heat_w``, ``q_imbalance_w`` (EnergyPlus' loop imbalance),
    ``p_borehole_w``, ``q_ground_w`` (from the far field), ``t_source``,
    ``q_envelope_w`` (from outdoors through the envelope), and the drivers'
    ``p_other_kw``, ``p_pv_kw``, ``q_solar_w``, ``q_int_w``.
    """

    t_air: jax.Array
    t_mass: jax.Array
    fc_on: jax.Array
    q_fc_w: jax.Array
    p_fan_w: jax.Array
    q_inf_w: jax.Array
    hp_frac: jax.Array
    hp_enabled: jax.Array
    q_hp_w: jax.Array
    p_hp_w: jax.Array
    cop: jax.Array
    t_supply: jax.Array
    t_return: jax.Array
    t_loop: jax.Array
    t_tank: jax.Array
    q_coil_w: jax.Array
    q_heater_w: jax.Array
    p_heater_w: jax.Array
    q_dhw_w: jax.Array
    q_loss_w: jax.Array
    p_dhw_pump_w: jax.Array
    p_loop_pump_w: jax.Array
    q_pump_heat_w: jax.Array
    q_imbalance_w: jax.Array
    p_borehole_w: jax.Array
    q_ground_w: jax.Array
    t_source: jax.Array
    q_envelope_w: jax.Array
    p_other_kw: jax.Array
    p_pv_kw: jax.Array
    q_solar_w: jax.Array
    q_int_w: jax.Array

    @property
    def p_pumps_w(self):
        return self.p_loop_pump_w + self.p_borehole_w + jnp.sum(self.p_dhw_pump_w, axis=-1)

    @property
    def p_th_kw(self):
        """Thermal systems' electricity: compressor, pumps, fans, tank elements, kW."""
        return (self.p_hp_w + self.p_pumps_w + jnp.sum(self.p_fan_w, axis=-1)
                + jnp.sum(self.p_heater_w, axis=-1)) * 1e-3

    @property
    def p_el_kw(self):
        return self.p_th_kw + self.p_other_kw

    def boundary_flows_w(self) -> jax.Array:
        """Heat flows into the plant (zones, loop, tanks, borehole) across its boundary ``[..., 12]``, W.

        Envelope (conduction, infiltration, glazing), summer extra
        infiltration, solar, internal gains, fan heat, pump heat, compressor
        electricity, far-field ground, tank elements, minus tank losses and
        hot water delivered, and the loop's imbalance (EnergyPlus' book,
        `jbc.sims.plant.params.LoopParams`). Their sum equals the change of
        `stored_heat_j`.
        """
        s = lambda x: jnp.sum(x, axis=-1)  # noqa: E731
        return jnp.stack([self.q_envelope_w, s(self.q_inf_w), s(self.q_solar_w), s(self.q_int_w),
                          s(self.p_fan_w), self.q_pump_heat_w, self.p_hp_w, self.q_ground_w,
                          s(self.q_heater_w), -s(self.q_loss_w), -s(self.q_dhw_w), self.q_imbalance_w], axis=-1)


# ---------------------------------------------------------------------------
# Channels of the 15-minute output
# ---------------------------------------------------------------------------
_TANK_NODES = (("bottom", tanks.COIL_OUT), ("sensor", tanks.SENSOR), ("top", tanks.TOP))
#: The heat-pump loop's energy book beyond ``q_hp``, ``p_hp``, ``q_tanks`` and ``q_dhw`` (block means,
#: kW), named alike in EnergyPlus' mapping: heat from the source side, the loop pump's heat to the
#: water, the fan coils' heat to the zones, the tank elements' heat, the tanks' losses and the heat
#: the borehole field gives the source loop, and the loop's imbalance (heat into the loop water from
#: no component; EnergyPlus reports none, `jbc.sims.plant.fidelity.energy_book` derives its own).
ENERGY_BOOK: tuple[str, ...] = ("q_hp_source", "q_loop_pump", "q_coils", "q_heaters", "q_tank_loss", "q_ground",
                                "q_loop_imbalance")
DIAGNOSTICS: tuple[str, ...] = (
    ("hp_on_frac", "hp_enabled_frac", "hp_cop", "q_hp", "p_hp", "t_supply", "t_return", "t_loop")
    + tuple(f"t_tank_{i}_{n}" for i in range(1, 5) for n, _ in _TANK_NODES)
    + tuple(f"q_fc_{j}" for j in range(1, 9))
    + ("q_tanks", "q_dhw", "p_heaters", "p_pumps", "p_fans", "t_source")
    + tuple(f"t_zone_mean_{j}" for j in range(1, 9))
    + ENERGY_BOOK
    + ("heat_in", "heat_through"))
#: Channels of `advance` values and `simulate` trajectories, in order.
PLANT_CHANNELS: tuple[str, ...] = (signals.CONTROLS + signals.DISTURBANCES + signals.OUTPUTS
                                   + ("p_th", "p_other", "p_pv", "p_el") + DIAGNOSTICS)


def _unit(name: str) -> str:
    if name in signals.CHANNELS:
        return signals.CHANNELS[name].unit
    if name.startswith("t_"):
        return "degC"
    if name.startswith(("q_", "p_", "heat_")):
        return "kW"
    return "1"  # on-fractions, COP


PLANT_UNITS: tuple[str, ...] = tuple(_unit(c) for c in PLANT_CHANNELS)


def block_values(u_c, d: Drivers, o: StepOut) -> jax.Array:
    """Aggregate 5 stacked `StepOut` rows into the `PLANT_CHANNELS` vector."""
    mean = lambda x: jnp.mean(x, axis=0)  # noqa: E731
    tank_nodes = jnp.stack([o.t_tank[-1][:, n] for _, n in _TANK_NODES], axis=1).reshape(-1)
    flows = mean(o.boundary_flows_w())
    q_source = mean(o.q_hp_w - o.p_hp_w)  # the source side's heat; the borehole node gives the same
    parts = [u_c, jnp.stack([mean(d.ghi), d.t_out[-1], d.rh[-1]]), o.t_air[-1],
             jnp.stack([mean(o.p_th_kw), mean(o.p_other_kw), mean(o.p_pv_kw), mean(o.p_el_kw),
                        mean(o.hp_frac), mean(o.hp_enabled), mean(o.cop), mean(o.q_hp_w) * 1e-3,
                        mean(o.p_hp_w) * 1e-3, o.t_supply[-1], o.t_return[-1], o.t_loop[-1]]),
             tank_nodes, mean(o.q_fc_w) * 1e-3,
             jnp.stack([jnp.sum(mean(o.q_coil_w)) * 1e-3, jnp.sum(mean(o.q_dhw_w)) * 1e-3,
                        jnp.sum(mean(o.p_heater_w)) * 1e-3, mean(o.p_pumps_w) * 1e-3,
                        jnp.sum(mean(o.p_fan_w)) * 1e-3, o.t_source[-1]]),
             mean(o.t_air),
             jnp.stack([q_source, mean(o.q_pump_heat_w), jnp.sum(mean(o.q_fc_w)), jnp.sum(mean(o.q_heater_w)),
                        jnp.sum(mean(o.q_loss_w)), q_source, mean(o.q_imbalance_w)]) * 1e-3,
             jnp.stack([jnp.sum(flows), jnp.sum(jnp.abs(flows))]) * 1e-3]
    return jnp.concatenate([jnp.atleast_1d(p) for p in parts])
