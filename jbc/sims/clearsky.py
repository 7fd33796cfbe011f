"""Clear-sky irradiance: Ineichen-Perez GHI with a monthly Linke turbidity, as interval means.

The clear sky of the synthetic weather (`jbc.sims.weather.synthetic`) and of
the daily clear-sky index it is calibrated with: the global horizontal
irradiance of a cloudless sky, from the solar position (`jbc.sims.solar`),
the site's elevation and a monthly Linke turbidity climatology.

**Monthly climatologies** (the Linke turbidity here, the tables of
`jbc.sims.weather.climate`) hold 12 values, one per calendar month, placed at
the mid-months of a 365-day axis: `year_position` maps local times onto that
axis (a leap year's 366 days are scaled onto it) and `interp_monthly` reads a
table there, piecewise linear and periodic over the year.

**Interval means.** An irradiance on a weather grid is the mean over its
interval ``(t - step_s, t]`` (`jbc.calendar`); here it is the mean over ``q``
equally spaced solar positions at most `QUADRATURE_STEP_S` apart
(`quadrature_times`), so sunrise and sunset intervals keep their share of the
day's energy.

Reference:
  P. Ineichen, R. Perez, "A new airmass independent formulation for the
  Linke turbidity coefficient", Solar Energy 73(3), 2002.
"""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from jbc import calendar
from jbc.sims.solar import SolarPosition, extraterrestrial_normal, relative_airmass, solar_position

if TYPE_CHECKING:
    from jbc.sims.weather.core import Location, Weather

__all__ = [
    "DAYS_PER_MONTH",
    "MID_MONTH",
    "QUADRATURE_STEP_S",
    "clear_sky_ghi",
    "clear_sky_interval_means",
    "ineichen_ghi",
    "interp_monthly",
    "quadrature_times",
    "year_position",
]

#: Days of each month of a common year ``[12]``.
DAYS_PER_MONTH = np.array([31, 28, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31])
#: Mid-month positions on the 365-day climatological axis ``[12]``, days.
MID_MONTH = np.cumsum(DAYS_PER_MONTH) - DAYS_PER_MONTH / 2.0
#: Largest spacing of the solar positions averaged over an interval, s.
QUADRATURE_STEP_S = 300.0


# ---------------------------------------------------------------------------
# Monthly climatologies on a 365-day axis
# ---------------------------------------------------------------------------
def year_position(t_s, utc_offset_h: float) -> np.ndarray:
    """Position of local times on the 365-day climatological axis, days in ``[0, 365)``.

    Args:
      t_s: UTC POSIX seconds ``[T]``.
      utc_offset_h: local standard time minus UTC, h.

    Returns:
      Local time since 1 January 00:00 of its year, in days, scaled by
      ``365 / (days of that year)``, ``[T]`` (NumPy, float64).
    """
    local = calendar.to_datetime64(t_s, utc_offset_h)
    year = local.astype("datetime64[Y]")
    day = (local - year).astype("timedelta64[s]").astype(np.float64) / calendar.SECONDS_PER_DAY
    days_in_year = ((year + 1).astype("datetime64[D]") - year.astype("datetime64[D]")).astype(np.float64)
    return day * 365.0 / days_in_year


def interp_monthly(monthly, pos):
    """A monthly table read at positions of the 365-day axis, linear between mid-months, periodic.

    Args:
      monthly: one value per month at `MID_MONTH` ``[12]``.
      pos: positions on the 365-day axis (`year_position`) ``[T]``.

    Returns:
      The interpolated values ``[T]``, in the dtype of ``pos`` and ``monthly``.
    """
    dtype = jnp.result_type(pos)
    nodes = jnp.asarray(np.concatenate([[MID_MONTH[-1] - 365.0], MID_MONTH, [MID_MONTH[0] + 365.0]]), dtype)
    values = jnp.concatenate([monthly[-1:], monthly, monthly[:1]])
    i = jnp.clip(jnp.searchsorted(nodes, pos, side="right", method="compare_all") - 1, 0, 12)
    frac = (pos - nodes[i]) / (nodes[i + 1] - nodes[i])
    return values[i] * (1.0 - frac) + values[i + 1] * frac


# ---------------------------------------------------------------------------
# Ineichen-Perez
# ---------------------------------------------------------------------------
def _standard_pressure_pa(elevation_m):
    """Standard-atmosphere pressure at ``elevation_m``, Pa (pvlib's ``alt2pres``)."""
    return 100.0 * ((44331.514 - elevation_m) / 11880.516) ** (1.0 / 0.1902632)


def ineichen_ghi(apparent_zenith_deg, dni_extra, linke, elevation_m):
    """Ineichen-Perez clear-sky global horizontal irradiance, W/m2.

    ``cg1 I0 cos z exp(-cg2 AM (fh1 + fh2 (TL - 1)))`` with the altitude
    factors ``fh1 = exp(-h / 8000)``, ``fh2 = exp(-h / 1250)``,
    ``cg1 = 5.09e-5 h + 0.868``, ``cg2 = 3.92e-5 h + 0.0387`` of the elevation
    ``h`` (m) and ``AM`` the Kasten-Young air mass of the apparent zenith
    scaled by the standard pressure at ``h`` (as ``pvlib.clearsky.ineichen``
    without the Perez enhancement). Zero when the sun is down. Elementwise.

    Args:
      apparent_zenith_deg: refraction-corrected solar zenith ``z``, deg ``[T]``.
      dni_extra: extraterrestrial normal irradiance ``I0``, W/m2 ``[T]``.
      linke: Linke turbidity ``TL`` ``[T]``.
      elevation_m: site elevation ``h``, m.

    Returns:
      Clear-sky GHI, W/m2 ``[T]``.
    """
    AM = relative_airmass(apparent_zenith_deg) * _standard_pressure_pa(elevation_m) / 101325.0
    fh1 = jnp.exp(-elevation_m / 8000.0)
    fh2 = jnp.exp(-elevation_m / 1250.0)
    cg1 = 5.09e-05 * elevation_m + 0.868
    cg2 = 3.92e-05 * elevation_m + 0.0387
    cos_z = jnp.maximum(jnp.cos(jnp.deg2rad(apparent_zenith_deg)), 0.0)
    return cg1 * dni_extra * cos_z * jnp.exp(-cg2 * AM * (fh1 + fh2 * (linke - 1.0)))


# ---------------------------------------------------------------------------
# Interval means
# ---------------------------------------------------------------------------
def quadrature_times(start_s: float, step_s: float, n_steps: int) -> tuple[np.ndarray, int]:
    """Solar sample times of a grid: the midpoints of ``q`` equal parts of each interval.

    Args:
      start_s: first stamp of the grid (the end of its first interval), UTC POSIX s.
      step_s: grid step, s.
      n_steps: number of stamps.

    Returns:
      ``(times, q)``: UTC POSIX seconds ``[n_steps q]`` (interval by interval)
      and ``q = ceil(step_s / QUADRATURE_STEP_S)``.
    """
    q = max(1, math.ceil(step_s / QUADRATURE_STEP_S - 1e-9))
    ends = start_s + step_s * np.arange(n_steps, dtype=np.float64)
    offsets = step_s * (np.arange(q) + 0.5) / q - step_s
    return (ends[:, None] + offsets).reshape(-1), q


def clear_sky_interval_means(position: SolarPosition, location: Location, days, pos, linke, q: int):
    """Interval means of the clear-sky GHI, of ``max(cos z, 0)`` and of the extraterrestrial DNI.

    Args:
      position: solar position at the quadrature points ``[N q]``.
      location: the site (its ``elevation_m``).
      days: UTC days of the quadrature points ``[N q]``.
      pos: their positions on the 365-day axis ``[N q]``.
      linke: monthly Linke turbidity ``[12]``.
      q: quadrature points per interval (static).

    Returns:
      ``(ghi, cos_zenith, dni_extra)``, each ``[N]``: W/m2, -, W/m2.
    """
    dni_extra = extraterrestrial_normal(days)
    ghi = ineichen_ghi(position.apparent_zenith_deg, dni_extra, interp_monthly(linke, pos), location.elevation_m)
    cos_zenith = jnp.maximum(jnp.cos(jnp.deg2rad(position.zenith_deg)), 0.0)

    def interval_mean(x):
        return x.reshape(-1, q).mean(axis=1)

    return interval_mean(ghi), interval_mean(cos_zenith), interval_mean(dni_extra)


@functools.partial(jax.jit, static_argnames=("q",))
def _clear_sky_ghi(location, days, secs, pos, linke, q):
    position = solar_position(location, days, secs)
    return clear_sky_interval_means(position, location, days, pos, linke, q)[0]


def clear_sky_ghi(weather: Weather, linke) -> jax.Array:
    """Ineichen-Perez clear-sky GHI on the grid of ``weather``, interval means, W/m2 ``[T]``.

    The quadrature of the synthetic weather (`quadrature_times`), in JAX's
    default float dtype.

    Args:
      weather: gives the grid and the location (its series are not used).
      linke: monthly Linke turbidity ``[12]`` (Barcelona's:
        ``jbc.sims.weather.climate.BARCELONA_CLIMATE.linke``).
    """
    times, q = quadrature_times(weather.start_s, weather.step_s, weather.n_steps)
    days, secs = calendar.split_days(times)
    pos = year_position(times, weather.location.utc_offset_h)
    dtype = jnp.result_type(float)

    def as_float(x):
        return jnp.asarray(x, dtype)

    return _clear_sky_ghi(jax.tree_util.tree_map(as_float, weather.location), as_float(days), as_float(secs),
                          as_float(pos), as_float(linke), q)
