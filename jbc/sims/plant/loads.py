"""Occupancy, lighting, appliance and hot-water schedules of the building; mains water.

Every profile is transcribed from the EnergyPlus model of the paper's
building (Energym ``Apartments_heavy_th.idf``, ``../shared/energym``): the
``Schedule:Day:List`` objects named in each comment, hourly values, the same
on every day of the week and of the year (their ``Schedule:Week:Daily``
objects use one day schedule for all day types; the one exception, lighting
of zone 3 following zone 6's profile in June, is not reproduced). Hour ``h``
of a row holds the value for local standard time ``[h, h+1)``.

Zones are indexed 0..7 as ``jbc.signals.OUTPUTS``: apartment ``i`` (floor
``i``) holds zone ``2i`` (day area) and ``2i+1`` (night area).

The functions take local standard time as fractional hours of the day and
return NumPy arrays (host-side preprocessing for `jbc.sims.plant.make_drivers`).
"""

from __future__ import annotations

import numpy as np

from jbc import calendar

#: Occupants per zone, ``PeopleTz{1..8}day1`` (persons).
PEOPLE = np.array([
    [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 0, 0, 0, 1, 2, 2, 2, 0],
    [2, 2, 2, 2, 2, 2, 2, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 2],
    [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 2, 3, 2, 1, 1, 1, 1, 3, 4, 4, 0],
    [4, 4, 4, 4, 4, 4, 4, 2, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 4],
    [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 2, 2, 1, 1, 0, 1, 1, 2, 3, 3, 0],
    [3, 3, 3, 3, 3, 3, 3, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 3],
    [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 2, 2, 1, 1, 0, 1, 1, 2, 3, 3, 0],
    [3, 3, 3, 3, 3, 3, 3, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 3],
], dtype=np.float64)

#: Lighting fraction of the design level per zone, ``LightTz{1..8}day1``.
LIGHTS = np.zeros((8, 24))
LIGHTS[0] = [0, 0, 0, 0, 0, 0, 0, 0, 0, 0.7, 0.4, 0.15, 0.7, 0.3, 0.15, 0.3, 0.25, 0.25, 0.9, 0.65, 0.35,
             0.7, 0, 0]
LIGHTS[1, 6], LIGHTS[1, 7], LIGHTS[1, 22] = 0.1, 0.05, 0.05
LIGHTS[2] = [0, 0, 0, 0, 0, 0, 0, 0.15, 0.65, 0.35, 0.25, 0.85, 1.0, 0.75, 0.25, 0.2, 0.8, 0.6, 0.35, 0.7,
             0.95, 1.0, 0.4, 0]
LIGHTS[3, 6] = 0.05
LIGHTS[4] = [0, 0, 0, 0, 0, 0, 0, 0, 0.25, 1.0, 0.25, 0.4, 0.8, 0.5, 0.75, 0.8, 0.65, 0.9, 1.0, 0.95, 0.8,
             1.0, 0.4, 0]
LIGHTS[5, 22] = 0.05
LIGHTS[6] = LIGHTS[4]
LIGHTS[7, 22] = 0.05

#: Appliance electric power per zone, W (``ElectricEquipment`` design level 1 W times
#: ``AppliancesTz{1,3,5,7}day1``; night zones use ``AppliancesTzOffday1``, all zero).
#: Daily totals 5.84 / 8.87 / 7.34 / 7.34 kWh per apartment.
APPLIANCES = np.zeros((8, 24))
APPLIANCES[0] = [0, 0, 0, 0, 0, 0, 0, 0, 123.191, 189.552, 228.67, 283.749, 369.841, 377.641, 387.131,
                 437.237, 367.044, 311.45, 355.081, 457.996, 525.709, 605.325, 570.737, 252.73]
APPLIANCES[2] = [0, 0, 0, 0, 0, 0, 0, 0, 318.2495, 320.8896, 278.1528, 387.8308, 540.2839, 564.5926,
                 575.9105, 672.3343, 542.5844, 432.1714, 498.2043, 665.4495, 796.6152, 894.3258, 922.4,
                 455.8588]
APPLIANCES[4] = [0, 0, 0, 0, 0, 0, 0, 0, 151.1674, 206.2047, 265.7058, 346.4129, 457.9145, 490.2793,
                 506.6108, 547.5633, 438.8353, 402.1006, 444.5525, 568.7338, 682.7338, 807.1, 730.0607,
                 290.417]
APPLIANCES[6] = APPLIANCES[4]

#: Hot-water draw fraction of the peak flow per apartment, ``DHWtgn{1..4}day1``.
DHW_FRACTION = np.zeros((4, 24))
_T3 = [0, 0, 0, 0, 0, 0, 0, 0.976593279, 0.220220162, 0, 0.073406721, 0.073406721, 0.219814600, 0.073406721,
       0.073406721, 0.073406721, 0, 0, 0.146813441, 0, 0.512630359, 1.0, 0, 0]
DHW_FRACTION[0] = [0, 0, 0, 0, 0, 0, 0, 0.146813441, 0.146813441, 0, 0.073406721, 0.073406721, 0, 0.073406721,
                   0.073406721, 0.073406721, 0, 0, 0.073406721, 0, 0.512630359, 1.0, 0, 0]
DHW_FRACTION[1] = [0, 0, 0, 0, 0, 0, 0, 0.946908, 0.199214, 0.066405, 0.066405, 0.330189, 0.462264, 0,
                   0.066405, 0.066405, 0.066405, 0, 0.265618, 0.126485, 0.528669, 1.0, 0, 0]
DHW_FRACTION[2] = _T3
DHW_FRACTION[3] = _T3

#: Peak hot-water flow at the 60 degC target per apartment, m3/s (``WaterUse:Equipment``
#: of the day zones: 6.71e-6 for apartments 1, 3, 4 and 6.944e-6 for apartment 2), i.e.
#: 54 / 105 / 83 / 83 L/day.
DHW_PEAK_M3_S = np.array([6.71e-6, 6.944e-6, 6.71e-6, 6.71e-6])

#: Infiltration schedule ``ON_VENT_YEARLY``: 0.5 all day in Jan-May and Sep-Dec
#: (``ON_VENT``); 1.0 at night (22-07 h) and 0.5 by day in Jun-Aug (``ON_VENT_nightcooling``).
INFILTRATION_WINTER = 0.5
_NIGHT_FLUSH_HOURS = np.array([h < 7 or h >= 22 for h in range(24)])


def local_hours(t_mid_s, utc_offset_h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local standard (hour index 0..23, month 1..12, day of year 1..366) of UTC stamps ``[N]``."""
    dt = calendar.to_datetime64(np.asarray(t_mid_s, dtype=np.float64), utc_offset_h)
    day = dt.astype("datetime64[D]")
    hour = ((dt - day).astype("timedelta64[s]").astype(np.int64) // 3600).astype(np.int64)
    month = day.astype("datetime64[M]").astype(np.int64) % 12 + 1
    doy = (day - day.astype("datetime64[Y]")).astype(np.int64) + 1
    return hour, month, doy


def hourly(profile: np.ndarray, hour: np.ndarray) -> np.ndarray:
    """Profile ``[k, 24]`` read at hour indices ``[N]`` -> ``[N, k]``."""
    return np.asarray(profile)[:, hour].T


def infiltration_schedule(hour: np.ndarray, month: np.ndarray) -> np.ndarray:
    """``ON_VENT_YEARLY`` multiplier of the design infiltration flow, ``[N]``."""
    summer = (month >= 6) & (month <= 8)
    return np.where(summer & _NIGHT_FLUSH_HOURS[hour], 1.0, INFILTRATION_WINTER)


def mains_temperature_c(doy: np.ndarray, t_annual_mean_c: float = 10.0, max_diff_k: float = 20.0,
                        latitude_deg: float = 41.28) -> np.ndarray:
    """Cold-water mains temperature, degC, by the EnergyPlus correlation.

    ``Site:WaterMainsTemperature, Correlation`` with the IDF's annual mean
    outdoor temperature 10 degC and maximum difference of monthly means 20 K
    (Hendron et al. 2004, NREL, as EnergyPlus implements it, in degF):
    ``T = (Tavg + 6) + ratio (dT/2) sin(0.986 (doy - 15 - lag) - 90 deg)``
    with ``ratio = 0.4 + 0.01 (Tavg - 44)`` and ``lag = 35 - (Tavg - 44)``;
    shifted half a year south of the equator. Gives 8.7-10.1 degC in Feb-Mar.
    """
    t_avg_f = t_annual_mean_c * 1.8 + 32.0
    d_f = max_diff_k * 1.8
    ratio = 0.4 + 0.01 * (t_avg_f - 44.0)
    lag = 35.0 - (t_avg_f - 44.0)
    shift = 0.0 if latitude_deg >= 0 else 183.0
    ang = np.deg2rad(0.986 * (np.asarray(doy, dtype=np.float64) + shift - 15.0 - lag) - 90.0)
    t_f = t_avg_f + 6.0 + ratio * (d_f / 2.0) * np.sin(ang)
    return (t_f - 32.0) / 1.8


def people_sensible_w(activity_w: float = 110.7, t_zone_c: float = 20.0) -> float:
    """Sensible heat per person, W: EnergyPlus' polynomial in activity and zone temperature.

    84.7 W at the IDF's activity level ``Activity_level_110.7`` and 20 degC.
    """
    a, t = activity_w, t_zone_c
    return float(6.461927 + .946892 * a + .0000255737 * a**2 + 7.139322 * t - .0627909 * t * a
                 + .0000589172 * t * a**2 - .198550 * t**2 + .000940018 * t**2 * a - .00000149532 * t**2 * a**2)
