"""Synthetic weather for Barcelona: the library's embedded default (nothing to download).

`synthetic_weather` draws seeded, multi-year weather on the EPW time grid
from a small stochastic model whose monthly parameters
(`jbc.sims.weather.climate`) were fitted to the IWEC file of Barcelona El
Prat (the weather of the paper's building):

1. **Clear sky.** Ineichen-Perez global irradiance with a monthly Linke
   turbidity, averaged over each interval by quadrature of the solar
   position (`jbc.sims.clearsky`), so sunrise and sunset intervals hold their
   true share of energy.
2. **Daily clear-sky index** ``K_d`` (daily GHI / daily clear-sky GHI): a
   two-state (clear / cloudy) Markov chain with persistence ``lambda`` (the
   lag-1 autocorrelation of the state) and a Beta distribution on
   ``[0, K_MAX]`` inside each state. As in a typical-year (TMY) file, each
   month of each year is picked among ``n_candidates`` independent draws: the
   one whose irradiation-weighted mean index is closest to the climatology,
   so one seed-year already has typical monthly irradiation
   (`jbc.sims.weather.processes`).
3. **Hourly clear-sky index** ``k_c``: ``K_d`` plus an AR(1) deviation (lag-1
   ``kc_rho``) with standard deviation ``sigma = kc_scale K_d (K_MAX - K_d)``
   (small on clear and on overcast days), re-centred so each day keeps
   ``K_d``, and clipped to ``[KC_MIN, KC_MAX]``; GHI is ``k_c`` times clear sky.
4. **Diffuse split** by Erbs (`jbc.sims.solar.erbs`) on each interval;
   ``dni = (ghi - dhi) / cos z`` with ``cos z`` the interval mean, zero below
   3 deg of elevation (``dhi = ghi`` there) and at night.
5. **Temperature**: daily mean = monthly climatology (piecewise linear
   between mid-months, with node values chosen so each month keeps its mean)
   + an AR(1) anomaly whose variations slower than a month are removed (a
   31-day running mean is subtracted, here and from the humidity and wind
   anomalies, so each month stays typical, as in a TMY file). Daily minimum
   at sunrise + ``t_min_lag_h``, maximum at ``t_max_hour`` local standard
   time, joined by half-cosines; the amplitude grows with ``K_d``; a small
   hourly AR(1) noise on top.
6. **Humidity** from a dew point: daily mean dew-point depression (monthly
   climatology, larger on clear days, log-normal AR(1) anomaly), the dew
   point following a fraction ``dew_follow`` of the diurnal temperature swing
   (and kept a little below the temperature); RH by the Magnus formula, so
   RH falls as the temperature rises within the day.
7. **Wind**: a Gaussian AR(1) latent (a daily and an hourly part) mapped to a
   Weibull distribution with the monthly mean and a sea-breeze diurnal cycle.

Time grid: UTC POSIX seconds, each stamp the end of its interval (see
`jbc.calendar`); the first stamp is 01:00 local standard time on 1 January
of ``start_year`` and the last is 24:00 on 31 December of the last year.

**Leap years.** The grid covers whole calendar years, uniform in time, so a
leap year keeps its 29 February (8,784 hours) and is drawn like any other
day, its climatology read on a 365-day axis (day ``j`` of a 366-day year sits
at ``(j + 0.5) 365 / 366``); solar geometry uses the true date. A common
year has 8,760 hours, as an EPW/TMY file; the default ``start_year`` 2017
(the year EnergyPlus assigns to this weather file) is one.

Randomness is one ``jax.random`` key; the processes are `lax.scan` and
vectorised draws inside one jitted function, `generate_weather` (vmappable
over keys), compiled once per (years, start year, step).
``benchmarks/calibrate_synthetic_weather.py`` compares the calibration
statistics of IWEC, TMYx and synthetic years and re-fits the parameter table.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from jbc import calendar
from jbc._validation import check_int
from jbc.pytree import Struct, static_field
from jbc.sims.clearsky import clear_sky_interval_means, quadrature_times, year_position
from jbc.sims.solar import erbs, solar_position
from jbc.sims.weather.climate import CLIMATES, K_MAX, SyntheticClimate, daily_climatology
from jbc.sims.weather.core import BARCELONA, Location, Weather
from jbc.sims.weather.processes import GAMMA_TRIES, ar1, daily_clear_sky_index, draw_blocks, running_mean

__all__ = ["SyntheticGrid", "generate_weather", "synthetic_grid", "synthetic_weather"]

#: Bounds of the hourly clear-sky index ``k_c``.
KC_MIN, KC_MAX = 0.02, 1.10
_SUNRISE_GRID = 144  # solar positions per local day (10 min apart) to locate sunrise
_TYPICAL_MONTH_DAYS = 31  # running mean removed from the daily anomalies: nothing slower than a month


# ---------------------------------------------------------------------------
# Calendar
# ---------------------------------------------------------------------------
class SyntheticGrid(Struct):
    """The calendar of one run, computed on the host by `synthetic_grid`.

    Array fields are pytree leaves (so a jitted `generate_weather` takes
    them as arguments instead of folding them as constants); the sizes are
    static.

    Attributes:
      quad_days, quad_secs: UTC ``(days, seconds)`` of the clear-sky
        quadrature points, ``q`` per interval, ``[n_days 24 per_hour q]``.
      quad_pos: their positions on the 365-day climatological axis.
      sun_days, sun_secs: UTC times of a 10-min grid per local day
        ``[n_days 144]`` (to locate sunrise).
      day_pos: local noon of each day on the 365-day axis ``[n_days]``.
      month: calendar month 0..11 of each local day ``[n_days]``.
      seg: (year, month) index ``12 (year - start_year) + month`` ``[n_days]``.
      seg_month: month 0..11 of each (year, month) ``[12 years]``.
      start_s, step_s: first stamp (UTC POSIX s) and step of the output grid.
      n_days, per_hour, q: days, output steps per hour, quadrature points per step.
    """

    quad_days: jax.Array
    quad_secs: jax.Array
    quad_pos: jax.Array
    sun_days: jax.Array
    sun_secs: jax.Array
    day_pos: jax.Array
    month: jax.Array
    seg: jax.Array
    seg_month: jax.Array
    start_s: float = static_field()
    step_s: float = static_field()
    n_days: int = static_field()
    per_hour: int = static_field()
    q: int = static_field()


def _check_step(step_s, where="synthetic_weather") -> float:
    try:
        step = float(step_s)
    except (TypeError, ValueError):
        step = float("nan")
    per_hour = calendar.SECONDS_PER_HOUR / step if step > 0 else float("nan")
    if not (60.0 <= step <= 3600.0 and abs(per_hour - round(per_hour)) < 1e-9):
        raise ValueError(f"{where}: step_s: expected a divisor of 3600 s between 60 and 3600 "
                         f"(e.g. 3600, 900, 180), got {step_s!r}")
    return step


def synthetic_grid(location: Location = BARCELONA, years: int = 1, *, start_year: int = 2017,
                   step_s: float = 3600.0) -> SyntheticGrid:
    """The `SyntheticGrid` of ``years`` calendar years from 1 January ``start_year``.

    Local days follow ``location.utc_offset_h``; the first stamp is
    ``step_s`` after local midnight. Arrays are float64/int32 NumPy arrays
    (JAX casts them to its default dtype). Raises ``ValueError`` naming a
    bad ``years``, ``start_year`` or ``step_s``.
    """
    years = check_int("years", years, 1, 200, where="synthetic_grid")
    start_year = check_int("start_year", start_year, 1900, 2200, where="synthetic_grid")
    step_s = _check_step(step_s, "synthetic_grid")
    utc_offset_h = location.utc_offset_h
    first_day = np.datetime64(f"{start_year:04d}-01-01", "D")
    n_days = int((np.datetime64(f"{start_year + years:04d}-01-01", "D") - first_day).astype(int))
    first_midnight_s = float(calendar.from_datetime64(first_day, utc_offset_h))
    per_hour = round(calendar.SECONDS_PER_HOUR / step_s)
    start_s = first_midnight_s + step_s
    quad_times, q = quadrature_times(start_s, step_s, n_days * 24 * per_hour)
    quad_days, quad_secs = calendar.split_days(quad_times)
    noons = first_midnight_s + calendar.SECONDS_PER_DAY * (np.arange(n_days) + 0.5)
    sun_times = (first_midnight_s + calendar.SECONDS_PER_DAY * np.arange(n_days)[:, None]
                 + calendar.SECONDS_PER_DAY * (np.arange(_SUNRISE_GRID) + 0.5) / _SUNRISE_GRID)
    sun_days, sun_secs = calendar.split_days(sun_times.reshape(-1))
    dates = first_day + np.arange(n_days)
    month = dates.astype("datetime64[M]").astype(int) % 12
    year = dates.astype("datetime64[Y]").astype(int) + 1970 - start_year
    return SyntheticGrid(
        quad_days=quad_days, quad_secs=quad_secs, quad_pos=year_position(quad_times, utc_offset_h),
        sun_days=sun_days, sun_secs=sun_secs, day_pos=year_position(noons, utc_offset_h),
        month=month.astype(np.int32), seg=(year * 12 + month).astype(np.int32),
        seg_month=(np.arange(12 * years) % 12).astype(np.int32),
        start_s=start_s, step_s=step_s, n_days=n_days, per_hour=per_hour, q=q)


# ---------------------------------------------------------------------------
# Generator stages (unbatched, traced inside `generate_weather`)
# ---------------------------------------------------------------------------
def _interp_regular(x, x0, dx, values):
    """Linear interpolation of ``values [n, ...]`` sampled at ``x0 + i dx``, held constant outside."""
    index_pos = (x - x0) / dx
    i = jnp.clip(jnp.floor(index_pos), 0, values.shape[0] - 2).astype(jnp.int32)
    frac = jnp.clip(index_pos - i, 0.0, 1.0)
    frac = frac.reshape(frac.shape + (1,) * (values.ndim - 1))
    return values[i] * (1.0 - frac) + values[i + 1] * frac


def _clear_sky(location, grid: SyntheticGrid, linke):
    """Interval means of clear-sky GHI, ``cos z`` and extraterrestrial DNI ``[N]``; sun elevations ``[n_days, 144]``.

    One solar-position call serves the quadrature points and the sunrise
    grid (one compiled copy of the solar geometry).
    """
    n_quad = grid.quad_days.shape[0]
    position = solar_position(location, jnp.concatenate([grid.quad_days, grid.sun_days]),
                              jnp.concatenate([grid.quad_secs, grid.sun_secs]))
    sun_elevation = position.elevation_deg[n_quad:].reshape(grid.n_days, _SUNRISE_GRID)
    position = jax.tree_util.tree_map(lambda x: x[:n_quad], position)
    ghi, cos_zenith, dni_extra = clear_sky_interval_means(position, location, grid.quad_days, grid.quad_pos,
                                                          linke, grid.q)
    return ghi, cos_zenith, dni_extra, sun_elevation


def _global_irradiance(K_d, latent, clear_sky, clear_sky_hourly, climate: SyntheticClimate, per_hour: int):
    """GHI on the output grid ``[N]``, W/m2, from the daily index and the hourly latent.

    Args:
      K_d: daily clear-sky index ``[n_days]``.
      latent: unit-variance AR(1) of the hourly deviation ``[n_days, 24]``.
      clear_sky: clear-sky GHI on the output grid ``[N]``, W/m2.
      clear_sky_hourly: its hourly means ``[n_days, 24]``, W/m2.
      climate: the model parameters (``kc_scale``).
      per_hour: output steps per hour (static).
    """
    sigma = jnp.maximum(climate.kc_scale * K_d * (K_MAX - K_d), 0.01)
    deviation = sigma[:, None] * latent
    weight = clear_sky_hourly
    deviation = deviation - ((deviation * weight).sum(axis=1, keepdims=True)
                             / jnp.maximum(weight.sum(axis=1, keepdims=True), 1e-9))
    k_c = jnp.clip(K_d[:, None] + deviation, KC_MIN, KC_MAX)  # [n_days, 24]
    ghi_hourly = (k_c * clear_sky_hourly).reshape(-1)
    if per_hour == 1:
        return ghi_hourly
    # k_c interpolated between hour midpoints shapes the hour; each hour keeps its energy.
    n_hours = ghi_hourly.shape[0]
    step_mid_h = (jnp.arange(n_hours * per_hour, dtype=clear_sky.dtype) + 0.5) / per_hour
    shaped = _interp_regular(step_mid_h, 0.5, 1.0, k_c.reshape(-1)) * clear_sky
    shaped_hourly = shaped.reshape(n_hours, per_hour).mean(axis=1)
    hour_scale = jnp.where(shaped_hourly > 0, ghi_hourly / jnp.where(shaped_hourly > 0, shaped_hourly, 1.0), 0.0)
    return shaped * jnp.repeat(hour_scale, per_hour)


def _daily_states(climate: SyntheticClimate, grid: SyntheticGrid, K_d, K_month, e):
    """Daily mean temperature, diurnal amplitude, dew-point depression and wind latent, each ``[n_days]``.

    Args:
      climate: the model parameters.
      grid: the calendar (``month``, ``day_pos``).
      K_d: daily clear-sky index ``[n_days]``.
      K_month: the month's mean index ``k_mean`` on each day ``[n_days]``.
      e: standard normals ``[n_days, 4]``: innovations of the temperature,
        depression and wind anomalies, and the amplitude noise.

    Returns:
      ``(t_day_c, amplitude_k, depression_k, wind_latent)``.
    """
    month = grid.month
    n_days = grid.n_days
    dtype = e.dtype
    phi = jnp.stack([climate.t_anom_phi[month], jnp.full((n_days,), climate.dew_phi, dtype),
                     jnp.full((n_days,), climate.wind_daily_phi, dtype)], axis=1)
    anomalies = ar1(phi, e[:, :3])  # [n_days, 3]: temperature, log depression, wind
    t_anomaly = climate.t_anom_sd_k[month] * anomalies[:, 0]
    # Keep each month typical (as a TMY file): drop the part slower than a month.
    t_anomaly = t_anomaly - running_mean(t_anomaly, _TYPICAL_MONTH_DAYS)
    anomalies = anomalies.at[:, 1:].add(
        -jax.vmap(running_mean, (1, None), 1)(anomalies[:, 1:], _TYPICAL_MONTH_DAYS))
    t_day = daily_climatology(climate.t_mean_c, grid.day_pos) + t_anomaly
    amplitude = (daily_climatology(climate.t_amp_k, grid.day_pos) + climate.t_amp_per_k * (K_d - K_month)
                 + climate.t_amp_sd_k * e[:, 3])
    amplitude = jnp.clip(amplitude, 1.0, 20.0)
    depression = daily_climatology(climate.dew_depression_k, grid.day_pos) * jnp.exp(
        climate.dew_log_per_k * (K_d - K_month) + climate.dew_log_sd * anomalies[:, 1]
        - 0.5 * climate.dew_log_sd**2)
    return t_day, amplitude, depression, anomalies[:, 2]


def _sunrise_hours(elevation_deg):
    """Local sunrise, hours after local midnight, from elevations ``[n_days, 144]`` at 10-min midpoints.

    Linear between the last slot below the horizon and the first above; 6 h
    where the sun does not rise (or is up from midnight).
    """
    up = elevation_deg > 0.0
    first_up = jnp.argmax(up, axis=1)
    rises = up.any(axis=1) & (first_up > 0)
    first_up = jnp.maximum(first_up, 1)
    above = jnp.take_along_axis(elevation_deg, first_up[:, None], axis=1)[:, 0]
    below = jnp.take_along_axis(elevation_deg, (first_up - 1)[:, None], axis=1)[:, 0]
    frac = -below / jnp.where(rises, above - below, 1.0)
    slot_h = 24.0 / _SUNRISE_GRID
    return jnp.where(rises, (first_up - 0.5 + frac) * slot_h, 6.0)


def _diurnal_temperature(t_day, amplitude, sunrise_h, climate: SyntheticClimate, stamp_h):
    """The smooth daily temperature cycle at the output stamps ``[N]``, degC.

    Minimum ``t_day - amplitude / 2`` at sunrise + ``t_min_lag_h``, maximum
    ``t_day + amplitude / 2`` at ``t_max_hour``, half-cosines between them.

    Args:
      t_day, amplitude, sunrise_h: daily mean (degC), amplitude (K) and
        sunrise (h after local midnight), ``[n_days]``.
      climate: the model parameters.
      stamp_h: output stamps, hours since the first local midnight ``[N]``.
    """
    day_start_h = 24.0 * jnp.arange(t_day.shape[0], dtype=t_day.dtype)
    t_min_h = day_start_h + sunrise_h + climate.t_min_lag_h
    t_max_h = day_start_h + climate.t_max_hour
    node_h = jnp.concatenate([(climate.t_max_hour - 24.0)[None].astype(t_day.dtype),
                              jnp.stack([t_min_h, t_max_h], axis=1).reshape(-1), t_min_h[-1:] + 24.0])
    low, high = t_day - 0.5 * amplitude, t_day + 0.5 * amplitude
    node_c = jnp.concatenate([high[:1], jnp.stack([low, high], axis=1).reshape(-1), low[-1:]])
    i = jnp.clip(jnp.searchsorted(node_h, stamp_h, side="right") - 1, 0, node_h.shape[0] - 2)
    frac = (stamp_h - node_h[i]) / (node_h[i + 1] - node_h[i])
    return node_c[i] + (node_c[i + 1] - node_c[i]) * 0.5 * (1.0 - jnp.cos(jnp.pi * frac))


def _saturation_vapour_pressure_hpa(t_c):
    """Saturation vapour pressure over water, hPa (Magnus, Sonntag 1990 coefficients)."""
    return 6.112 * jnp.exp(17.62 * t_c / (243.12 + t_c))


def _relative_humidity(t_out, t_level, depression, climate: SyntheticClimate):
    """RH ``[N]``, %, from the temperature, its daily level and the daily dew-point depression (all ``[N]``)."""
    depression = depression + (1.0 - climate.dew_follow) * (t_out - t_level)  # colder -> closer to the dew point
    depression = climate.dew_soft_k * jax.nn.softplus(depression / climate.dew_soft_k)
    dew_point = t_out - depression
    return jnp.clip(100.0 * _saturation_vapour_pressure_hpa(dew_point) / _saturation_vapour_pressure_hpa(t_out),
                    3.0, 100.0)


def _wind_speed(climate: SyntheticClimate, grid: SyntheticGrid, daily_latent, hourly_latent, stamp_h):
    """Wind speed ``[N]``, m/s: the Gaussian latents mapped to a Weibull law of mean 1, scaled.

    Args:
      climate: the model parameters.
      grid: the calendar (``day_pos``, ``per_hour``).
      daily_latent, hourly_latent: unit-variance latents at the stamps ``[N]``.
      stamp_h: output stamps, hours since the first local midnight ``[N]``.
    """
    z = jnp.sqrt(climate.wind_daily_share) * daily_latent + jnp.sqrt(1.0 - climate.wind_daily_share) * hourly_latent
    u = jnp.clip(jax.scipy.special.ndtr(z), 1e-7, 1.0 - 1e-7)
    shape = climate.wind_shape
    weibull = (-jnp.log1p(-u)) ** (1.0 / shape) / jnp.exp(jax.scipy.special.gammaln(1.0 + 1.0 / shape))
    hour_of_day = jnp.mod(stamp_h, 24.0)
    diurnal = 1.0 + climate.wind_diurnal_amp * jnp.cos(2.0 * jnp.pi * (hour_of_day - climate.wind_peak_hour) / 24.0)
    daily_mean = jnp.repeat(daily_climatology(climate.wind_mean_ms, grid.day_pos), 24 * grid.per_hour)
    return jnp.maximum(daily_mean, 0.0) * diurnal * weibull


# ---------------------------------------------------------------------------
# The jitted core
# ---------------------------------------------------------------------------
@functools.partial(jax.jit, static_argnames=("n_candidates",))
def generate_weather(key, climate: SyntheticClimate, location: Location, grid: SyntheticGrid, *,
                     n_candidates: int = 8) -> Weather:
    """Draw synthetic weather: the pure, jitted core of `synthetic_weather`.

    Write for one draw; for many scenarios ``jax.vmap`` over ``key`` (or
    over ``climate`` leaves). No argument checks here: build ``grid`` with
    `synthetic_grid`.

    Args:
      key: a ``jax.random`` key.
      climate: the model parameters (`SyntheticClimate`).
      location: the site (`Location`) for the solar geometry; its
        ``utc_offset_h`` must be the one ``grid`` was built with.
      grid: the calendar (`SyntheticGrid`).
      n_candidates: draws per month for the typical-month pick (static).

    Returns:
      `Weather` ``[n_days 24 per_hour]`` on ``grid``'s time axis.
    """
    n_days, per_hour = grid.n_days, grid.per_hour
    n_hours = 24 * n_days
    dtype = grid.quad_secs.dtype
    daily_candidates = (n_days, n_candidates)
    draws = draw_blocks(key, {"chain": daily_candidates,
                              "gamma_normal": (GAMMA_TRIES, 4, *daily_candidates),
                              "gamma_uniform": (GAMMA_TRIES, 4, *daily_candidates),
                              "gamma_boost": (4, *daily_candidates),
                              "hourly": (n_hours, 3), "daily": (n_days, 4)},
                        normal=("gamma_normal", "hourly", "daily"), dtype=dtype)

    # -- irradiance -------------------------------------------------------------
    clear_sky, cos_zenith, dni_extra, sun_elevation = _clear_sky(location, grid, climate.linke)
    clear_sky_hourly = clear_sky.reshape(n_hours, per_hour).mean(axis=1).reshape(n_days, 24)
    K_d = daily_clear_sky_index(climate, draws, grid.month, grid.seg, grid.seg_month,
                                clear_sky_hourly.sum(axis=1), grid.seg_month.shape[0])
    K_month = climate.k_mean[grid.month]  # the month's mean index, for each day's departure from it
    # Hourly latents (clear-sky index, temperature noise, wind), unit-variance AR(1).
    rho = jnp.stack([climate.kc_rho, climate.t_noise_rho, climate.wind_rho]).astype(dtype)
    hourly_latents = ar1(jnp.broadcast_to(rho, (n_hours, 3)), draws["hourly"]).reshape(n_days, 24, 3)
    ghi = _global_irradiance(K_d, hourly_latents[..., 0], clear_sky, clear_sky_hourly, climate, per_hour)
    zenith_deg = jnp.rad2deg(jnp.arccos(jnp.clip(cos_zenith, 0.0, 1.0)))
    dni, dhi = erbs(ghi, zenith_deg, dni_extra)

    # -- temperature, humidity, wind ------------------------------------------------
    t_day, amplitude, depression_day, wind_latent_day = _daily_states(climate, grid, K_d, K_month, draws["daily"])
    stamp_h = (jnp.arange(n_hours * per_hour, dtype=dtype) + 1.0) / per_hour  # hours since local midnight
    t_cycle = _diurnal_temperature(t_day, amplitude, _sunrise_hours(sun_elevation), climate, stamp_h)
    # Hourly latents at the output stamps (linear between full hours), daily values between noons.
    hourly = _interp_regular(stamp_h, 1.0, 1.0, hourly_latents.reshape(n_hours, 3))
    t_level, depression_level, wind_latent_daily = _interp_regular(
        stamp_h, 12.0, 24.0, jnp.stack([t_day, depression_day, wind_latent_day], axis=1)).T
    t_out = t_cycle + climate.t_noise_sd_k * hourly[:, 1]
    rh = _relative_humidity(t_out, t_level, depression_level, climate)
    wind = _wind_speed(climate, grid, wind_latent_daily, hourly[:, 2], stamp_h)
    return Weather(ghi=ghi, dni=dni, dhi=dhi, t_out=t_out, rh=rh, wind=wind, location=location,
                   start_s=grid.start_s, step_s=grid.step_s)


# ---------------------------------------------------------------------------
# Front door
# ---------------------------------------------------------------------------
def _is_key(x) -> bool:
    return isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def synthetic_weather(location: str = "barcelona", seed=0, years: int = 1, *, start_year: int = 2017,
                      step_s: float = 3600.0, climate: SyntheticClimate | None = None,
                      n_candidates: int = 8) -> Weather:
    """Seeded synthetic weather of a calibrated climate (see the module docstring).

    Args:
      location: name of a calibrated climate (``CLIMATES``: only
        ``"barcelona"``, El Prat airport, calibrated to its IWEC file).
      seed: an int in ``[0, 2**32)`` (``jax.random.key(seed)``) or a
        ``jax.random`` key. Equal seeds give identical weather (for one
        float dtype), different seeds different weather.
      years: whole calendar years to draw, from 1 January of ``start_year``.
      start_year: first calendar year (2017: the year EnergyPlus gives the
        EPW file). Leap years keep 29 February (8,784 hours).
      step_s: grid step, a divisor of 3600 s in [60, 3600]. Finer steps are
        drawn from the same hourly processes: each hour keeps the irradiation
        of its hourly clear-sky index, and for a given seed the hourly
        irradiation and the states at the full hours do not depend on
        ``step_s`` when it is a multiple of 300 s (otherwise only through the
        clear-sky quadrature, well below 1 %).
      climate: override of the calibrated parameters (`SyntheticClimate`),
        e.g. for sensitivity studies; the location stays the named one.
      n_candidates: draws per month for the typical-month pick (1: no pick,
        the raw Markov chain with its realistic month-to-month spread).

    Returns:
      `Weather` on ``24 days 3600 / step_s`` stamps, the first ``step_s``
      after local midnight of 1 January ``start_year`` (local standard time,
      UTC+1 for Barcelona), in JAX's default float dtype; its ``location`` is
      the named site.

    Raises:
      ValueError: an argument is out of range (the message names it).

    The work happens in `generate_weather` (jitted, compiled once per
    (years, start year, step)); to jit or vmap over seeds, call it with
    `synthetic_grid` and ``CLIMATES[name]``.
    """
    if not isinstance(location, str) or location.strip().lower() not in CLIMATES:
        raise ValueError(f"synthetic_weather: location: expected the name of a calibrated climate, one of "
                         f"{sorted(CLIMATES)}; got {location!r}")
    if not _is_key(seed):
        check_int("seed", seed, 0, 2**32 - 1, where="synthetic_weather")  # without x64, jax.random.key keeps 32 bits
    n_candidates = check_int("n_candidates", n_candidates, 1, 64, where="synthetic_weather")
    years = check_int("years", years, 1, 200, where="synthetic_weather")
    start_year = check_int("start_year", start_year, 1900, 2200, where="synthetic_weather")
    step_s = _check_step(step_s)
    site, default_climate = CLIMATES[location.strip().lower()]
    grid = synthetic_grid(site, years, start_year=start_year, step_s=step_s)
    key = seed if _is_key(seed) else jax.random.key(seed)
    dtype = jnp.result_type(float)

    def as_float(x):  # floating leaves to JAX's default float, integer ones as they are
        return jnp.asarray(x, dtype) if jnp.issubdtype(np.result_type(x), np.floating) else x

    climate = default_climate if climate is None else climate
    weather = generate_weather(key, *(jax.tree_util.tree_map(as_float, x) for x in (climate, site, grid)),
                               n_candidates=n_candidates)
    return dataclasses.replace(weather, location=site)
