"""Photovoltaic power in JAX: plane of array -> cell temperature -> DC -> AC.

A `PVSystem` is a pytree of numbers (tilt, azimuth, albedo) and three small
model objects, each a pytree too: a DC model (`PVWattsDC`, `SimpleDC`), a
cell-temperature model (`SapmTemperature`, `FaimanTemperature`) and an
inverter (`PVWattsInverter`, `ConstantEfficiencyInverter`). Every leaf is
numeric, so systems of one structure stack along a leading axis and
`jax.vmap` runs many at once; every step is differentiable with respect to
irradiance, temperature and the system parameters.

`pv_chain` (every stage) and `pv_ac_power_kw` (AC power only) are the pure
functions of arrays (no checks, jit/vmap/grad-able); `pv_power` is the front
door from a `Weather` and validates its inputs.
Power is in kW, irradiance in W/m2, temperature in degC.

References:
  A. P. Dobos, "PVWatts Version 5 Manual", NREL/TP-6A20-62641, 2014
    (DC model eq. 1-2, losses, inverter eq. 3-4).
  D. L. King, W. E. Boyson, J. A. Kratochvil, "Photovoltaic Array
    Performance Model", SAND2004-3535, 2004 (SAPM cell temperature, eq. 11-12).
  D. Faiman, "Assessing the outdoor operating temperature of photovoltaic
    modules", Progress in Photovoltaics 16(4), 2008.
  U.S. DOE, EnergyPlus Engineering Reference, "Simple Model" of
    photovoltaic performance and "Simple" inverter.
"""

from __future__ import annotations

from dataclasses import field
from typing import Protocol

import jax
import jax.numpy as jnp
import numpy as np

from jbc import calendar
from jbc._validation import check_range as _check_range
from jbc.sims import solar
from jbc.sims.solar import Perez, PoaIrradiance, SolarPosition
from jbc.pytree import Struct

__all__ = [
    "DCModel",
    "InverterModel",
    "CellTemperatureModel",
    "PVWattsDC",
    "SimpleDC",
    "SapmTemperature",
    "FaimanTemperature",
    "PVWattsInverter",
    "ConstantEfficiencyInverter",
    "PVSystem",
    "PVOutput",
    "PAPER_PV",
    "ENERGYPLUS_PV",
    "pv_chain",
    "pv_ac_power_kw",
    "pv_power",
]


# ---------------------------------------------------------------------------
# Model interfaces
# ---------------------------------------------------------------------------
class DCModel(Protocol):
    """DC power from plane-of-array irradiance and cell temperature; a `jbc.pytree.Struct` of parameters."""

    def dc_power_kw(self, poa_w_m2: jax.Array, t_cell_c: jax.Array) -> jax.Array: ...


class InverterModel(Protocol):
    """AC power from DC power; a `jbc.pytree.Struct` of parameters."""

    def ac_power_kw(self, p_dc_kw: jax.Array) -> jax.Array: ...


class CellTemperatureModel(Protocol):
    """Cell temperature from irradiance, air temperature and wind; a `jbc.pytree.Struct` of parameters."""

    def cell_temperature_c(self, poa_w_m2: jax.Array, t_air_c: jax.Array,
                           wind_m_s: jax.Array) -> jax.Array: ...


# ---------------------------------------------------------------------------
# DC models
# ---------------------------------------------------------------------------
class PVWattsDC(Struct):
    """PVWatts DC model (Dobos 2014) with lumped system losses.

    ``p_dc = pdc0 * (G / 1000) * (1 + gamma (T_cell - T_ref)) * (1 - losses)``,
    as ``pvlib.pvsystem.pvwatts_dc`` times ``(1 - losses)``. ``G`` is the
    plane-of-array irradiance (no incidence-angle modifier).

    Attributes:
      pdc0_kw: DC rating at standard test conditions (1000 W/m2, 25 degC), kW.
      gamma_pdc_per_k: temperature coefficient of power, 1/K.
      losses: fraction of DC energy lost (soiling, wiring, mismatch, ...), [0, 1).
      t_ref_c: reference cell temperature, degC.
    """

    pdc0_kw: jax.typing.ArrayLike = 10.8
    gamma_pdc_per_k: jax.typing.ArrayLike = -0.0037
    losses: jax.typing.ArrayLike = 0.14
    t_ref_c: jax.typing.ArrayLike = 25.0

    def dc_power_kw(self, poa_w_m2, t_cell_c):
        return (self.pdc0_kw * poa_w_m2 * 1e-3 * (1.0 + self.gamma_pdc_per_k * (t_cell_c - self.t_ref_c))
                * (1.0 - self.losses))

    def __check_init__(self) -> None:
        _check_range("PVWattsDC", "pdc0_kw", self.pdc0_kw, 0.0, 1e6, lo_open=True)
        _check_range("PVWattsDC", "gamma_pdc_per_k", self.gamma_pdc_per_k, -0.02, 0.01)
        _check_range("PVWattsDC", "losses", self.losses, 0.0, 1.0, hi_open=True)
        _check_range("PVWattsDC", "t_ref_c", self.t_ref_c, -50.0, 100.0)


class SimpleDC(Struct):
    """EnergyPlus "PhotovoltaicPerformance:Simple": fixed efficiency, no temperature effect.

    ``p_dc = area * efficiency * G / 1000`` (kW), ``G`` the plane-of-array
    irradiance in W/m2.

    Attributes:
      area_m2: active cell area, m2 (surface area times the active fraction).
      efficiency: cell conversion efficiency, (0, 1].
    """

    area_m2: jax.typing.ArrayLike = 58.1
    efficiency: jax.typing.ArrayLike = 0.158

    def dc_power_kw(self, poa_w_m2, t_cell_c):
        del t_cell_c  # the Simple model has no temperature dependence
        return self.area_m2 * self.efficiency * poa_w_m2 * 1e-3

    def __check_init__(self) -> None:
        _check_range("SimpleDC", "area_m2", self.area_m2, 0.0, 1e6, lo_open=True)
        _check_range("SimpleDC", "efficiency", self.efficiency, 0.0, 1.0, lo_open=True)


# ---------------------------------------------------------------------------
# Cell temperature
# ---------------------------------------------------------------------------
class SapmTemperature(Struct):
    """Sandia (King et al. 2004) cell temperature.

    ``T_m = G exp(a + b v) + T_air``, ``T_cell = T_m + (G / G_ref) dT``
    (``pvlib.temperature.sapm_cell``). Defaults are the open-rack
    glass/polymer module (PVWatts' default mounting).

    Attributes:
      a: ``ln`` of the upper module-temperature rise per W/m2 at low wind.
      b: wind coefficient, s/m.
      delta_t_c: cell-to-module temperature difference at ``G_ref``, K.
      irradiance_ref_w_m2: ``G_ref``, W/m2.
    """

    a: jax.typing.ArrayLike = -3.56
    b: jax.typing.ArrayLike = -0.075
    delta_t_c: jax.typing.ArrayLike = 3.0
    irradiance_ref_w_m2: jax.typing.ArrayLike = 1000.0

    def cell_temperature_c(self, poa_w_m2, t_air_c, wind_m_s):
        t_module = poa_w_m2 * jnp.exp(self.a + self.b * wind_m_s) + t_air_c
        return t_module + poa_w_m2 / self.irradiance_ref_w_m2 * self.delta_t_c

    def __check_init__(self) -> None:
        _check_range("SapmTemperature", "a", self.a, -10.0, 0.0)
        _check_range("SapmTemperature", "b", self.b, -1.0, 0.0)
        _check_range("SapmTemperature", "delta_t_c", self.delta_t_c, 0.0, 30.0)
        _check_range("SapmTemperature", "irradiance_ref_w_m2", self.irradiance_ref_w_m2, 0.0, 2000.0,
                     lo_open=True)


class FaimanTemperature(Struct):
    """Faiman (2008) cell temperature: ``T_cell = T_air + G / (u0 + u1 v)``.

    As ``pvlib.temperature.faiman``; defaults are its values.

    Attributes:
      u0: constant heat-loss coefficient, W/(m2 K).
      u1: wind heat-loss coefficient, W s/(m3 K).
    """

    u0: jax.typing.ArrayLike = 25.0
    u1: jax.typing.ArrayLike = 6.84

    def cell_temperature_c(self, poa_w_m2, t_air_c, wind_m_s):
        return t_air_c + poa_w_m2 / (self.u0 + self.u1 * wind_m_s)

    def __check_init__(self) -> None:
        _check_range("FaimanTemperature", "u0", self.u0, 0.0, 500.0, lo_open=True)
        _check_range("FaimanTemperature", "u1", self.u1, 0.0, 500.0)


# ---------------------------------------------------------------------------
# Inverters
# ---------------------------------------------------------------------------
class PVWattsInverter(Struct):
    """PVWatts inverter (Dobos 2014), as ``pvlib.inverter.pvwatts``.

    With ``zeta = p_dc / pdc0``: ``eta = (eta_nom / eta_ref) (-0.0162 zeta -
    0.0059 / zeta + 0.9858)`` and ``p_ac = clip(eta p_dc, 0, eta_nom pdc0)``.
    ``eta p_dc`` is evaluated as the equivalent quadratic
    ``(eta_nom/eta_ref)(0.9858 p_dc - 0.0162 p_dc^2/pdc0 - 0.0059 pdc0)``,
    so there is no division by ``p_dc`` (gradients stay finite at night).

    Attributes:
      pdc0_kw: DC input limit, kW (AC limit ``eta_inv_nom * pdc0_kw``).
      eta_inv_nom: nominal efficiency.
      eta_inv_ref: reference efficiency of the CEC curve.
    """

    pdc0_kw: jax.typing.ArrayLike = 10.8
    eta_inv_nom: jax.typing.ArrayLike = 0.96
    eta_inv_ref: jax.typing.ArrayLike = 0.9637

    def ac_power_kw(self, p_dc_kw):
        p = (self.eta_inv_nom / self.eta_inv_ref) * (
            0.9858 * p_dc_kw - 0.0162 * p_dc_kw**2 / self.pdc0_kw - 0.0059 * self.pdc0_kw)
        return jnp.clip(p, 0.0, self.eta_inv_nom * self.pdc0_kw)

    def __check_init__(self) -> None:
        _check_range("PVWattsInverter", "pdc0_kw", self.pdc0_kw, 0.0, 1e6, lo_open=True)
        _check_range("PVWattsInverter", "eta_inv_nom", self.eta_inv_nom, 0.0, 1.0, lo_open=True)
        _check_range("PVWattsInverter", "eta_inv_ref", self.eta_inv_ref, 0.0, 1.0, lo_open=True)


class ConstantEfficiencyInverter(Struct):
    """EnergyPlus "ElectricLoadCenter:Inverter:Simple": ``p_ac = eta max(p_dc, 0)``."""

    efficiency: jax.typing.ArrayLike = 0.95

    def ac_power_kw(self, p_dc_kw):
        return self.efficiency * jnp.maximum(p_dc_kw, 0.0)

    def __check_init__(self) -> None:
        _check_range("ConstantEfficiencyInverter", "efficiency", self.efficiency, 0.0, 1.0, lo_open=True)


# ---------------------------------------------------------------------------
# System and chain
# ---------------------------------------------------------------------------
class PVSystem(Struct):
    """A fixed-tilt PV array and its inverter; a pytree of numeric leaves.

    Stack several systems of one structure (same model classes) with
    ``jax.tree.map(lambda *x: jnp.stack(x), *systems)`` and ``vmap``.

    Attributes:
      surface_tilt_deg: tilt from horizontal, deg, [0, 90].
      surface_azimuth_deg: azimuth of the normal, clockwise from north, deg
        (180 = south), [0, 360].
      dc: DC model (`PVWattsDC` or `SimpleDC`).
      temperature: cell-temperature model (`SapmTemperature`, `FaimanTemperature`).
      inverter: inverter model (`PVWattsInverter`, `ConstantEfficiencyInverter`).
      albedo: ground reflectance seen by the array, [0, 1].
    """

    surface_tilt_deg: jax.typing.ArrayLike = 40.0
    surface_azimuth_deg: jax.typing.ArrayLike = 180.0
    dc: DCModel = field(default_factory=PVWattsDC)
    temperature: CellTemperatureModel = field(default_factory=SapmTemperature)
    inverter: InverterModel = field(default_factory=PVWattsInverter)
    albedo: jax.typing.ArrayLike = 0.2

    def __check_init__(self) -> None:
        """Ranges of the array's own leaves; each model has the methods of its role (its checks are its own)."""
        _check_range("PVSystem", "surface_tilt_deg", self.surface_tilt_deg, 0.0, 90.0)
        _check_range("PVSystem", "surface_azimuth_deg", self.surface_azimuth_deg, 0.0, 360.0)
        _check_range("PVSystem", "albedo", self.albedo, 0.0, 1.0)
        for name, method, examples in (("dc", "dc_power_kw", "PVWattsDC, SimpleDC"),
                                       ("temperature", "cell_temperature_c", "SapmTemperature, FaimanTemperature"),
                                       ("inverter", "ac_power_kw", "PVWattsInverter, ConstantEfficiencyInverter")):
            model = getattr(self, name)
            if not callable(getattr(model, method, None)):
                raise ValueError(f"PVSystem.{name}: expected a model with {method} ({examples}), got {model!r}")


#: The paper's array: 10.8 kWp on 58 m2 (18.6 % STC efficiency), south,
#: tilt 40 deg; PVWatts DC with gamma -0.37 %/K and 14 % losses, SAPM open-rack
#: temperature, PVWatts inverter of 96 % nominal efficiency sized to the array.
PAPER_PV = PVSystem(
    surface_tilt_deg=40.0,
    surface_azimuth_deg=180.0,
    dc=PVWattsDC(pdc0_kw=10.8, gamma_pdc_per_k=-0.0037, losses=0.14),
    temperature=SapmTemperature(),
    inverter=PVWattsInverter(pdc0_kw=10.8, eta_inv_nom=0.96),
    albedo=0.2,
)

#: The EnergyPlus model's own array (Energym "Apartments"): Simple model with
#: 58.1 m2 of active cells at 15.8 % efficiency, simple inverter at 95 %,
#: south, tilt 32 deg. The temperature model is carried but not used.
ENERGYPLUS_PV = PVSystem(
    surface_tilt_deg=32.0,
    surface_azimuth_deg=180.0,
    dc=SimpleDC(area_m2=58.1, efficiency=0.158),
    temperature=SapmTemperature(),
    inverter=ConstantEfficiencyInverter(efficiency=0.95),
    albedo=0.2,
)


class PVOutput(Struct):
    """Every stage of the PV chain, each ``[T]``.

    Attributes:
      poa: `PoaIrradiance` on the array, W/m2.
      t_cell_c: cell temperature, degC.
      p_dc_kw: DC power after losses, kW.
      p_ac_kw: AC power out of the inverter, kW.
    """

    poa: PoaIrradiance
    t_cell_c: jax.Array
    p_dc_kw: jax.Array
    p_ac_kw: jax.Array


@jax.jit
def pv_chain(system: PVSystem, position: SolarPosition, dni, ghi, dhi, t_air_c, wind_m_s,
             dni_extra, *, sky=Perez()) -> PVOutput:
    """Pure PV chain on arrays: POA -> cell temperature -> DC -> AC.

    No checks (call it inside ``jit``, ``vmap``, ``grad``); `pv_power` is the
    validated front door. Unbatched: ``vmap`` over systems, scenarios or
    locations at the call site. Jitted; ``sky`` is an ordinary argument (a
    pytree without leaves whose class keys the compiled program).

    Args:
      system: `PVSystem` (scalar leaves).
      position: `SolarPosition` ``[T]`` (interval midpoints for interval means).
      dni, ghi, dhi: irradiance, W/m2, ``[T]``.
      t_air_c: air temperature, degC, ``[T]`` or scalar.
      wind_m_s: wind speed, m/s, ``[T]`` or scalar.
      dni_extra: extraterrestrial normal irradiance, W/m2, ``[T]`` (used by
        `HayDavies` and `Perez`; may be ``None`` with `Isotropic`).
      sky: sky diffuse model object.

    Returns:
      `PVOutput`; ``p_ac_kw`` is the AC power, kW, ``[T]``.
    """
    poa = solar.poa_irradiance(system.surface_tilt_deg, system.surface_azimuth_deg, position,
                               dni, ghi, dhi, dni_extra=dni_extra, sky=sky, albedo=system.albedo)
    t_cell = system.temperature.cell_temperature_c(poa.poa_global, t_air_c, wind_m_s)
    p_dc = system.dc.dc_power_kw(poa.poa_global, t_cell)
    return PVOutput(poa=poa, t_cell_c=t_cell, p_dc_kw=p_dc, p_ac_kw=system.inverter.ac_power_kw(p_dc))


@jax.jit
def pv_ac_power_kw(system: PVSystem, position: SolarPosition, dni, ghi, dhi, t_air_c, wind_m_s,
                   dni_extra, *, sky=Perez()) -> jax.Array:
    """AC power only, kW ``[T]``: `pv_chain` without the diagnostics.

    Same arguments as `pv_chain`. Prefer it where only the power is needed:
    on CPU, XLA recomputes shared intermediates once per output array, so
    the single-output program runs about twice as fast as `pv_chain`.
    """
    return pv_chain(system, position, dni, ghi, dhi, t_air_c, wind_m_s, dni_extra, sky=sky).p_ac_kw


def pv_power(system: PVSystem, weather, *, sky=Perez(), wind_m_s=None) -> jax.Array:
    """AC power of ``system`` under ``weather``, kW, ``[T]`` (interval means).

    The sun is placed at each interval's midpoint (`weather_solar_position`),
    ``dni``/``ghi``/``dhi`` come from the weather, cell temperature from
    ``t_out`` and the wind. Jittable (``jax.jit(pv_power)(system, weather,
    sky=HayDavies())``) and vmappable over stacked systems or locations;
    validation runs only on concrete inputs. Called outside
    ``jit`` it runs its jitted stages (solar position, extraterrestrial
    irradiance, `pv_ac_power_kw`) as separate programs, which on CPU is about
    1.5x faster than one fused program (XLA:CPU recomputes intermediates that
    several fusions read).

    Args:
      system: `PVSystem`.
      weather: `jbc.sims.weather.Weather` ``[T]``.
      sky: sky diffuse model (`Perez` by default, as EnergyPlus; `HayDavies`
        and `Isotropic` are smooth in ``dni``/``dhi``), a pytree without
        leaves.
      wind_m_s: wind speed, m/s, scalar or ``[T]``; overrides the weather's
        wind and is required where ``weather.wind`` is ``None``.

    Returns:
      AC power, kW, ``[T]``.

    Raises:
      ValueError: a system parameter is out of range, the weather is malformed
        (shape, NaN, range) or there is no wind.
    """
    if not isinstance(system, PVSystem):
        raise ValueError(f"pv_power: system: expected a PVSystem, got {type(system).__name__}")
    system.validate()
    weather.validate()
    if wind_m_s is None:
        if weather.wind is None:
            raise ValueError("pv_power: Weather.wind is None; pass wind_m_s= (a constant such as 1.0 m/s, "
                             "or a [T] series) for the cell temperature")
        wind_m_s = weather.wind
    elif not isinstance(wind_m_s, jax.core.Tracer):
        w = np.asarray(wind_m_s, dtype=np.float64)
        if w.ndim > 1 or (w.ndim == 1 and w.shape[0] != weather.n_steps):
            raise ValueError(f"pv_power: wind_m_s: expected a scalar or shape [{weather.n_steps}], "
                             f"got {w.shape}")
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError("pv_power: wind_m_s: expected finite, non-negative m/s")
    position = solar.weather_solar_position(weather)
    days, _ = calendar.split_days(weather.times_s() - 0.5 * weather.step_s)
    dni_extra = solar.extraterrestrial_normal(jnp.asarray(days, position.zenith_deg.dtype))
    return pv_ac_power_kw(system, position, weather.dni, weather.ghi, weather.dhi, weather.t_out,
                          wind_m_s, dni_extra, sky=sky)
