"""Parameters of the plant: nested frozen pytrees, every default with its source.

Sources: ``[IDF]`` the EnergyPlus model of the paper's building (Energym
``Apartments_heavy_th.idf`` in ``../shared/energym``), read object by object;
``[CAL]`` ``../shared/reference/plant-calibration.md``; ``[FIT]`` fitted to
EnergyPlus runs by gradient descent through this plant
(``benchmarks/plant_doe.py``, `jbc.experiments.calibration`; the IDF value
is given beside the fitted one). Zones are indexed as ``jbc.signals.OUTPUTS`` (zone
``2i`` / ``2i+1`` = day / night area of apartment ``i``, floor ``i``).

Every numeric field is a pytree leaf (so ``vmap`` over stacked parameter
sets works); structural options are static fields.

Fitted values (`FITTED`, multipliers applied by `default_params` to the IDF
values documented on each field, fitted on a design of 24 EnergyPlus runs
from winter to summer in four climates, ``benchmarks/plant_doe.py``):
infiltration x 1.01, window U x 0.92, shading factor x 1.55, fan-coil UA x
0.85, mass capacity x 2.58, air-mass coupling x 0.36, borehole capacity x
0.83 and conductance x 1.18, undisturbed ground x 1.127 (15.1 degC), roof U
x 1.59, the slab over outdoor air x 0.42, the slabs between floors x 1.94
(mass node to mass node, without the air films), and the loop's
EnergyPlus imbalance x 1.02 / 1.05 (share lost / gain). The held-out runs
of that design (other months, controllers, seeds and a -4.5 K climate) and
the tables before and after are in BENCHMARKS.md.
"""

from __future__ import annotations

import dataclasses
from dataclasses import field

import jax
import jax.numpy as jnp
import numpy as np

from jbc._validation import check_array, is_concrete
from jbc.sims import pv as _pv
from jbc.pytree import Struct

_STATIC = dict(static=True)
CP_WATER = 4186.0  # J/(kg K)
RHO_WATER = 988.0  # kg/m3 at ~50 degC (EnergyPlus evaluates water properties at the loop temperature)

_DAY = np.arange(8) % 2 == 0
_AREA = np.where(_DAY, 57.65, 46.64)  # [IDF] floor areas from the zone geometry, m2


def _a(x) -> jax.Array:
    return jnp.asarray(np.asarray(x, dtype=np.float64), dtype=jnp.result_type(float))


def _per_zone(day, night) -> np.ndarray:
    return np.where(_DAY, day, night).astype(np.float64)


#: Shapes of the array leaves of the parts (the rest are scalars) and the leaves that may be negative.
_SHAPES = {**{n: (8,) for n in ("c_air_j_per_k", "c_mass_j_per_k", "h_inf_w_per_k", "h_win_w_per_k",
                               "h_opaque_w_per_k", "h_roof_w_per_k", "h_exposed_floor_w_per_k",
                               "h_air_mass_w_per_k", "window_area_m2", "window_azimuth_deg",
                               "floor_area_m2", "daylit", "ua_w_per_k", "fan_w")},
           "h_day_night_w_per_k": (4,), "h_floor_w_per_k": (6,), "opaque_aperture_m2": (8, 3),
           "cap_coef": (3,), "pow_coef": (3,), "ua_node_w_per_k": (4,), "peak_draw_m3_s": (4,)}
_SIGNED = {"cap_coef", "pow_coef", "t_undisturbed_c", "t_ambient_c"}


def _check_part(part: Struct) -> None:
    """Every leaf of a part of `PlantParams`: its `_SHAPES` shape (else a scalar), finite, >= 0 unless `_SIGNED`."""
    for f in dataclasses.fields(part):
        check_array(type(part).__name__, f.name, getattr(part, f.name), _SHAPES.get(f.name, ()),
                    nonnegative=f.name not in _SIGNED)


class EnvelopeParams(Struct):
    """Two nodes per zone (air, envelope/internal mass); W/K, J/K, m2.

    Attributes:
      c_air_j_per_k: air node capacity ``[8]``: 15 x rho c_p V [IDF
        ``ZoneCapacitanceMultiplier`` 15, V = area x 2.5 m] (2.61 / 2.11 MJ/K).
      c_mass_j_per_k: mass node ``[8]``: slabs, partitions, party walls.
      h_inf_w_per_k: infiltration ``[8]``, rho c_p x 0.167 m3/s x 0.5 [IDF
        ``ZoneInfiltration:DesignFlowRate`` with ``ON_VENT`` 0.5 Oct-May].
      h_win_w_per_k: glazing, air node to outdoors ``[8]`` [IDF U 3.4 x 9.72 / 11.17 m2].
      h_opaque_w_per_k: facades, mass node to outdoors ``[8]`` [IDF U 0.98 x
        net areas 5.8 / 29.2 m2].
      h_roof_w_per_k: roof, mass node to outdoors ``[8]`` [IDF U 0.545 on floor 4; 0 below].
      h_exposed_floor_w_per_k: slab over outdoor air, mass node to outdoors
        ``[8]`` [IDF U 2.11 x 35.9 m2 under zone 2 (P1 night); 0 elsewhere].
      h_air_mass_w_per_k: air-to-mass convection ``[8]`` [CAL 18 W/K per m2 floor].
      h_day_night_w_per_k: day-night partition per apartment ``[4]`` [IDF
        ``PARTITIONS`` 27 m2, U 1.87 with films].
      h_floor_w_per_k: slab between zone ``j`` and ``j + 2`` (the zone above),
        mass node to mass node ``[6]`` [IDF ``SLAB_INT`` U 1.91 with films x
        57.65 / 46.64 m2].
      window_area_m2: ``[8]`` [IDF: day zones 9.72 m2 facing west, night 11.17 m2 north].
      window_azimuth_deg: ``[8]`` 270 (W) for day zones, 0 (N) for night zones [IDF].
      shgc: solar heat gain coefficient [IDF ``SimpleGlazingSystem`` 0.79].
      iam: mean angular transmittance factor [CAL 0.85].
      f_shade: share of window irradiance not blocked by the 113 shading surfaces.
      opaque_aperture_m2: ``[8, 3]`` sol-air apertures ``alpha U A / h_out`` of
        the north, west and horizontal (roof) opaque surfaces, m2 (alpha 0.7
        [IDF materials], h_out 25 W/m2K).
      solar_to_mass: share of transmitted solar absorbed by the mass node.
    """

    c_air_j_per_k: jax.Array
    c_mass_j_per_k: jax.Array
    h_inf_w_per_k: jax.Array
    h_win_w_per_k: jax.Array
    h_opaque_w_per_k: jax.Array
    h_roof_w_per_k: jax.Array
    h_exposed_floor_w_per_k: jax.Array
    h_air_mass_w_per_k: jax.Array
    h_day_night_w_per_k: jax.Array
    h_floor_w_per_k: jax.Array
    window_area_m2: jax.Array
    window_azimuth_deg: jax.Array
    shgc: jax.Array
    iam: jax.Array
    f_shade: jax.Array
    opaque_aperture_m2: jax.Array
    solar_to_mass: jax.Array

    def __check_init__(self) -> None:
        _check_part(self)


class GainParams(Struct):
    """Internal gains (`jbc.sims.plant.loads` holds the schedules).

    Attributes:
      people_w: sensible heat per person [IDF activity 110.7 W; EnergyPlus
        polynomial at 20 degC: 84.7 W].
      people_radiant: radiant share of people's heat [EnergyPlus default 0.3].
      lights_w_per_m2: lighting power density [IDF 4 W/m2].
      lights_radiant: radiant + visible share of lighting heat [IDF 0.42 + 0.18].
      appliance_heat: share of appliance power heating the zone [IDF fraction lost 0.7].
      floor_area_m2: ``[8]`` [IDF zone geometry: 57.65 m2 day, 46.64 m2 night].
      daylit: ``[8]`` 1 where daylighting controls dim the lights [IDF
        ``Daylighting:Controls`` in the day zones].
      daylight_cut: largest share of day-zone lighting switched off by daylight.
      daylight_ghi_w_m2: GHI scale of the daylight cut ``cut (1 - exp(-ghi / scale))``
        [FIT to the trace's lighting power; the IDF has stepped daylighting
        controls at 200 lux in the day zones].
    """

    people_w: jax.Array
    people_radiant: jax.Array
    lights_w_per_m2: jax.Array
    lights_radiant: jax.Array
    appliance_heat: jax.Array
    floor_area_m2: jax.Array
    daylit: jax.Array
    daylight_cut: jax.Array
    daylight_ghi_w_m2: jax.Array

    def __check_init__(self) -> None:
        _check_part(self)


class FanCoilParams(Struct):
    """Fan coils, one per zone.

    Attributes:
      ua_w_per_k: ``Q = ua (T_supply - T_air)`` when on ``[8]`` [CAL 130 W/K
        from the EnergyPlus re-run; 116 W/K by epsilon-NTU at the IDF rating].
      fan_w: fan electric power when on ``[8]`` [IDF 0.123 m3/s x 300 Pa / 1.0],
        all of it heating the zone air (motor in the air stream).
      band_on_k: on below setpoint minus this [IDF EMS ``Ttolerance`` 0.5 K].
      band_off_k: off above setpoint minus this [IDF EMS 0.1 K].
    """

    ua_w_per_k: jax.Array
    fan_w: jax.Array
    band_on_k: jax.Array
    band_off_k: jax.Array

    def __check_init__(self) -> None:
        _check_part(self)


class LoopParams(Struct):
    """The hot-water heating loop.

    Attributes:
      c_j_per_k: water capacity [IDF ``PlantLoop`` volume 0.288 m3].
      flow_kg_s: pump flow [IDF EMS ``HWpumpACTUATOR`` 1.916804 kg/s].
      pump_w: loop pump electric power while anything calls [IDF ``Pump:ConstantSpeed`` 1000 W].
      pump_heat: share of pump power heating the water [IDF motor efficiency 0.9,
        EnergyPlus puts the shaft power into the fluid].
      hp_heat_lost, imbalance_gain_w: EnergyPlus' own book of this loop does
        not close. Its output variables give, over 14-day runs from winter
        to summer and from 3 to 22 degC mean outdoor temperature,
        ``q_hp + q_loop_pump - q_coils - q_tanks = hp_heat_lost q_hp -
        imbalance_gain_w [pump on]`` (0.42 and 4.4 kW by least squares on the
        40 runs of ``benchmarks/plant_doe.py``, 0.2 kW rms): the loop loses a share
        of the heat pump's heat and gains heat while its pump runs, neither
        of which reaches a zone, a tank or a meter. The plant books the same
        flow (``q_loop_imbalance``) so that its heat pump runs as long as
        EnergyPlus' does for the same heat to the zones; the gain is at most
        ``imbalance_gain_w`` and never heats the loop past its setpoint
        (`jbc.sims.plant.heatpump.dispatch`). Set both to 0 for a loop that
        conserves energy. [EnergyPlus books, then FIT]
    """

    c_j_per_k: jax.Array
    flow_kg_s: jax.Array
    pump_w: jax.Array
    pump_heat: jax.Array
    hp_heat_lost: jax.Array
    imbalance_gain_w: jax.Array

    def __check_init__(self) -> None:
        _check_part(self)
        # a share of 1 or more would leave the compressor no heat for the loop (or take heat from it)
        if is_concrete(self.hp_heat_lost) and not float(self.hp_heat_lost) < 1.0:
            raise ValueError(f"LoopParams.hp_heat_lost: expected a share in [0, 1), got {float(self.hp_heat_lost)}")


class HeatPumpParams(Struct):
    """Water-to-water heat pump, IDF ``HeatPump:WaterToWater:EquationFit:Heating``.

    Full-load ``Q = q_ref (c0 + c1 w + c2 x)``, ``P = p_ref (d0 + d1 w + d2 x)``
    with ``w = T_load_in / t_ref``, ``x = T_source_in / t_ref`` (kelvin) at the
    rated flows; EnergyPlus runs it at full load for whole 3-minute steps, the
    plant here for the equivalent fraction of each step (power proportional).

    Attributes:
      q_ref_w, p_ref_w: reference capacity and power [IDF 48,580 / 4,260 W].
      cap_coef, pow_coef: ``[3]`` curve coefficients [IDF ``WWHPHeatCapCurve 1``,
        ``WWHPHeatPowCurve 1``].
      t_ref_k: [IDF 283.15 K].
      borehole_pump_w: source pump while the compressor runs [IDF 250 W].
    """

    q_ref_w: jax.Array
    p_ref_w: jax.Array
    cap_coef: jax.Array
    pow_coef: jax.Array
    t_ref_k: jax.Array
    borehole_pump_w: jax.Array

    def __check_init__(self) -> None:
        _check_part(self)


class GroundParams(Struct):
    """Borehole field as one slow node: ``C dT/dt = H (T_undisturbed - T) - Q_extract``.

    Attributes:
      t_undisturbed_c: [IDF Kusuda-Achenbach mean 13.375 degC; the annual
        swing of 3.2 K vanishes at the 76 m borehole depth].
      c_j_per_k, h_w_per_k: 2.4 GJ/K and 2.8 kW/K estimated from the source
        temperatures implied by the trace's COP (10.3-12.9 degC in Feb-Mar,
        falling ~2 K over three weeks of ~7 kW extraction), then [FIT].
    """

    t_undisturbed_c: jax.Array
    c_j_per_k: jax.Array
    h_w_per_k: jax.Array

    def __check_init__(self) -> None:
        _check_part(self)


class TankParams(Struct):
    """Four stratified 200 L tanks of 4 nodes, node 0 on top [IDF ``WaterHeater:Stratified``].

    Attributes:
      node_mass_kg: 0.2 m3 / 4 nodes.
      ua_node_w_per_k: ``[4]`` losses per node to ``t_ambient_c``: skin 0.846 W/m2K
        on 2.12 m2 of a 1.3 m cylinder + 0.1 W/K per node [IDF].
      t_ambient_c: [IDF ``Heating_20_degrees``].
      g_cond_w_per_k: conduction between nodes: (0.6 + 0.1 destratification)
        W/mK x 0.154 m2 / 0.325 m [IDF].
      heater_w, heater_eff: top element [IDF 4,500 W at node 1, efficiency 0.98].
      heater_sp_c, heater_deadband_k: [IDF ``60degrees``, deadband 2 K].
      coil_flow_kg_s: heat-pump coil flow, in at node 2, out at node 3 [IDF 0.000171 m3/s].
      coil_deadband_k: the tank's own source-side request (EnergyPlus
        ``IndirectHeatAlternateSetpoint``): on when the bottom node is below
        ``sp - deadband``, off at ``sp`` [IDF heater-1 deadband 2 K].
      call_on_k, call_off_k: the EMS call to the heat pump, on node 2 (E+ node 3):
        on below ``sp - 2``, off above ``sp - 0.1`` [IDF EMS].
      peak_draw_m3_s: ``[4]`` hot-water peak flow per apartment [IDF ``WaterUse:Equipment``].
      draw_target_c: mixed delivery temperature [IDF ``60degrees``].
      dhw_pump_w: each tank's circulator at full flow 6.71e-5 m3/s, power
        proportional to flow [IDF ``Pump:VariableSpeed`` 50 W].
    """

    node_mass_kg: jax.Array
    ua_node_w_per_k: jax.Array
    t_ambient_c: jax.Array
    g_cond_w_per_k: jax.Array
    heater_w: jax.Array
    heater_eff: jax.Array
    heater_sp_c: jax.Array
    heater_deadband_k: jax.Array
    coil_flow_kg_s: jax.Array
    coil_deadband_k: jax.Array
    call_on_k: jax.Array
    call_off_k: jax.Array
    peak_draw_m3_s: jax.Array
    draw_target_c: jax.Array
    dhw_pump_w: jax.Array

    def __check_init__(self) -> None:
        _check_part(self)


class PlantParams(Struct):
    """All plant parameters (a pytree; ``vmap`` over stacked instances).

    Each part checks its leaves when it is built (shape, finite, >= 0 but
    for the curve coefficients and the two ambient temperatures; an object
    with a traced leaf is not checked); ``validate()`` runs every part's
    check again, e.g. after a ``tree_map``.

    Attributes:
      envelope, gains, fan_coils, loop, heat_pump, ground, tanks: the parts.
      pv: the PV system (`jbc.sims.pv.PVSystem`), or ``None`` where the
        drivers already hold the PV power (the plant step never reads it).
      switch_width_k: static. 0 (default): the fan-coil thermostats switch
        exactly. > 0: each is replaced by its mean duty cycle, a logistic of
        this width (K) around the middle of its band (a proportional
        controller), so zone heat is smooth in the parameters; used by the
        fit. Tank and element switches are exact unless ``tank_switch_width_k`` says otherwise.
      tank_switch_width_k: static. 0 (default): the tank calls, coil valves
        and top elements switch exactly. > 0: each is a logistic of this
        width (K) around the middle of its band, as the thermostats; the
        oracle predictor's relaxation (`jbc.control.oracle`). A 3-minute
        step moves a tank node by up to 5 K, so a width below about 1 K
        makes the tangent dynamics of long runs blow up.
    """

    envelope: EnvelopeParams
    gains: GainParams
    fan_coils: FanCoilParams
    loop: LoopParams
    heat_pump: HeatPumpParams
    ground: GroundParams
    tanks: TankParams
    pv: _pv.PVSystem
    switch_width_k: float = field(default=0.0, metadata=_STATIC)
    tank_switch_width_k: float = field(default=0.0, metadata=_STATIC)

    def __check_init__(self) -> None:
        """The static switch widths; each part checks its own leaves (`validate` runs them all)."""
        for name in ("switch_width_k", "tank_switch_width_k"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and v >= 0):
                raise ValueError(f"PlantParams.{name}: expected a float >= 0, got {v!r}")


def _envelope() -> EnvelopeParams:
    rho_cp_air = 1.2 * 1005.0
    c_air = 15.0 * rho_cp_air * _AREA * 2.5
    h_inf = 1227.0 * 0.167 * 0.5 * np.ones(8)
    opaque = 0.98 * _per_zone(5.78, 29.21)
    roof = np.zeros(8)
    roof[6:] = 0.545 * _AREA[6:]  # roof over floor 4
    exposed = np.zeros(8)
    exposed[1] = 2.11 * 35.9  # P1 night zone over outdoor air
    floor = 1.91 * np.tile(_AREA[:2], 3)  # zone j <-> j + 2
    aperture = np.zeros((8, 3))
    k = 0.7 / 25.0
    aperture[:, 0] = k * 0.98 * _per_zone(0.0, 17.08)  # north facade, net of windows
    aperture[:, 1] = k * 0.98 * _per_zone(4.66, 10.5)  # west facade
    aperture[6:, 2] = k * 0.545 * _AREA[6:]  # roof
    return EnvelopeParams(
        c_air_j_per_k=_a(c_air),
        c_mass_j_per_k=_a(300e3 * _AREA),
        h_inf_w_per_k=_a(h_inf),
        h_win_w_per_k=_a(3.4 * _per_zone(9.72, 11.17)),
        h_opaque_w_per_k=_a(opaque),
        h_roof_w_per_k=_a(roof),
        h_exposed_floor_w_per_k=_a(exposed),
        h_air_mass_w_per_k=_a(18.0 * _AREA),
        h_day_night_w_per_k=_a(1.87 * 27.0 * np.ones(4)),
        h_floor_w_per_k=_a(floor),
        window_area_m2=_a(_per_zone(9.72, 11.17)),
        window_azimuth_deg=_a(_per_zone(270.0, 0.0)),
        shgc=_a(0.79), iam=_a(0.85), f_shade=_a(0.35),
        opaque_aperture_m2=_a(aperture),
        solar_to_mass=_a(1.0),
    )


def _base() -> PlantParams:
    """The IDF values before the fit (see `default_params`)."""
    return PlantParams(
        envelope=_envelope(),
        gains=GainParams(people_w=_a(84.7), people_radiant=_a(0.3), lights_w_per_m2=_a(4.0),
                         lights_radiant=_a(0.6), appliance_heat=_a(0.3), floor_area_m2=_a(_AREA),
                         daylit=_a(_DAY.astype(float)), daylight_cut=_a(0.256),
                         daylight_ghi_w_m2=_a(49.0)),
        fan_coils=FanCoilParams(ua_w_per_k=_a(130.0 * np.ones(8)), fan_w=_a(36.9 * np.ones(8)),
                                band_on_k=_a(0.5), band_off_k=_a(0.1)),
        loop=LoopParams(c_j_per_k=_a(0.288 * RHO_WATER * CP_WATER), flow_kg_s=_a(1.916804),
                        pump_w=_a(1000.0), pump_heat=_a(0.9), hp_heat_lost=_a(0.42),
                        imbalance_gain_w=_a(4400.0)),
        heat_pump=HeatPumpParams(q_ref_w=_a(48580.0), p_ref_w=_a(4260.0),
                                 cap_coef=_a([-2.30157, -2.33359, 5.65714]),
                                 pow_coef=_a([-12.12273, 12.0128, 1.15514]),
                                 t_ref_k=_a(283.15), borehole_pump_w=_a(250.0)),
        ground=GroundParams(t_undisturbed_c=_a(13.375), c_j_per_k=_a(2.4e9), h_w_per_k=_a(2800.0)),
        tanks=TankParams(
            node_mass_kg=_a(0.05 * RHO_WATER),
            ua_node_w_per_k=_a(0.846 * np.array([0.452 + 0.154, 0.452, 0.452, 0.452 + 0.154]) + 0.1),
            t_ambient_c=_a(20.0), g_cond_w_per_k=_a(0.7 * 0.1539 / 0.325),
            heater_w=_a(4500.0), heater_eff=_a(0.98), heater_sp_c=_a(60.0), heater_deadband_k=_a(2.0),
            coil_flow_kg_s=_a(0.000171 * RHO_WATER), coil_deadband_k=_a(2.0),
            call_on_k=_a(2.0), call_off_k=_a(0.1),
            peak_draw_m3_s=_a([6.71e-6, 6.944e-6, 6.71e-6, 6.71e-6]), draw_target_c=_a(60.0),
            dhw_pump_w=_a(50.0)),
        pv=_pv.PAPER_PV,
    )


def default_params() -> PlantParams:
    """The paper's building (PV: `jbc.sims.pv.PAPER_PV`) with the fitted values."""
    return _apply_fit(_base())


def energyplus_params() -> PlantParams:
    """`default_params` with the EnergyPlus model's own PV (`jbc.sims.pv.ENERGYPLUS_PV`)."""
    return default_params().replace(pv=_pv.ENERGYPLUS_PV)


#: Multipliers on the IDF values (and on the loop's EnergyPlus imbalance) found by
#: ``benchmarks/plant_doe.py fit`` [FIT]: the 24 fitted EnergyPlus runs of its design (14 days in
#: January, March and July, IWEC and shifted by -6, -3 and +3 K, RB 20 and random controls) together,
#: Adam, 100 iterations, lr 0.03, switching relaxed to 0.2 K.
FITTED = {
    "infiltration": 1.0076,
    "window_u": 0.9152,
    "f_shade": 1.5461,
    "fan_coil_ua": 0.8513,
    "mass_capacity": 2.584,
    "air_mass_coupling": 0.3555,
    "ground_c": 0.8314,
    "ground_h": 1.1786,
    "roof_u": 1.5905,
    "exposed_floor_u": 0.424,
    "interfloor_u": 1.9378,
    "ground_t": 1.1266,
    "loop_loss": 1.0235,
    "loop_gain": 1.0501,
}


def scale(params: PlantParams, factors: dict) -> PlantParams:
    """``params`` with the fit's multipliers applied (keys as `FITTED`; values may be traced)."""
    e, fc = params.envelope, params.fan_coils
    e = dataclasses.replace(
        e,
        h_inf_w_per_k=e.h_inf_w_per_k * factors.get("infiltration", 1.0),
        f_shade=e.f_shade * factors.get("f_shade", 1.0),
        c_mass_j_per_k=e.c_mass_j_per_k * factors.get("mass_capacity", 1.0),
        h_air_mass_w_per_k=e.h_air_mass_w_per_k * factors.get("air_mass_coupling", 1.0),
        h_win_w_per_k=e.h_win_w_per_k * factors.get("window_u", 1.0),
        h_roof_w_per_k=e.h_roof_w_per_k * factors.get("roof_u", 1.0),
        h_exposed_floor_w_per_k=e.h_exposed_floor_w_per_k * factors.get("exposed_floor_u", 1.0),
        h_floor_w_per_k=e.h_floor_w_per_k * factors.get("interfloor_u", 1.0),
    )
    fc = dataclasses.replace(fc, ua_w_per_k=fc.ua_w_per_k * factors.get("fan_coil_ua", 1.0))
    g = dataclasses.replace(params.ground, c_j_per_k=params.ground.c_j_per_k * factors.get("ground_c", 1.0),
                            h_w_per_k=params.ground.h_w_per_k * factors.get("ground_h", 1.0),
                            t_undisturbed_c=params.ground.t_undisturbed_c * factors.get("ground_t", 1.0))
    lp = dataclasses.replace(params.loop, hp_heat_lost=params.loop.hp_heat_lost * factors.get("loop_loss", 1.0),
                             imbalance_gain_w=params.loop.imbalance_gain_w * factors.get("loop_gain", 1.0))
    return params.replace(envelope=e, fan_coils=fc, ground=g, loop=lp)


def _apply_fit(params: PlantParams) -> PlantParams:
    return scale(params, FITTED)
