"""Synthetic weather for Barcelona: the library's embedded default (nothing to download).

`synthetic_weather` draws seeded, multi-year weather on the EPW time grid
from a small stochastic model whose monthly parameters were fitted to the
IWEC file of Barcelona El Prat (the weather of the paper's building):

1. **Clear sky.** Ineichen-Perez global irradiance with a monthly Linke
   turbidity, averaged over each interval by quadrature of the solar
   position (`jbc.sims.solar`), so sunrise and sunset intervals hold their
   true share of energy.
2. **Daily clear-sky index** ``K_d`` (daily GHI / daily clear-sky GHI): a
   two-state (clear / cloudy) Markov chain with persistence ``lambda`` (the
   lag-1 autocorrelation of the state) and a Beta distribution on
   ``[0, K_MAX]`` inside each state. As in a typical-year (TMY) file, each
   month of each year is picked among ``n_candidates`` independent draws: the
   one whose irradiation-weighted mean index is closest to the climatology,
   so one seed-year already has typical monthly irradiation.
3. **Hourly clear-sky index**: ``K_d`` plus an AR(1) deviation (lag-1
   ``kc_rho``) with standard deviation ``kc_scale K_d (K_MAX - K_d)`` (small
   on clear and on overcast days), re-centred so each day keeps ``K_d``, and
   clipped to ``[KC_MIN, KC_MAX]`` times clear sky.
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
over keys), compiled once per (years, start year, step). `monthly_statistics`
computes the calibration statistics of any hourly `Weather` (EPW or
synthetic); ``benchmarks/calibrate_synthetic_weather.py`` prints them for
IWEC, TMYx and synthetic years, and re-fits the parameter table.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from jbc import calendar
from jbc._validation import check_int
from jbc.sims.solar import erbs, extraterrestrial_normal, relative_airmass, solar_position
from jbc.sims.weather.core import BARCELONA, Location, Weather
from jbc.pytree import Struct

__all__ = [
    "SyntheticClimate",
    "SyntheticGrid",
    "BARCELONA_CLIMATE",
    "CLIMATES",
    "synthetic_weather",
    "synthetic_grid",
    "generate_weather",
    "clear_sky_ghi",
    "ineichen_ghi",
    "monthly_statistics",
]

K_MAX = 1.08  # upper end of the daily clear-sky index (IWEC's highest day: 1.04)
KC_MIN, KC_MAX = 0.02, 1.10  # bounds of the hourly clear-sky index
_DAYS_365 = np.array([31, 28, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31])
_MID_MONTH = np.cumsum(_DAYS_365) - _DAYS_365 / 2.0  # [12] mid-month positions on a 365-day axis
_QUAD_S = 300.0  # clear-sky quadrature: at most 300 s between solar positions
_SUNRISE_GRID = 144  # solar positions per day (10 min) to locate sunrise


class SyntheticClimate(Struct):
    """Parameters of the synthetic-weather model; monthly fields are ``[12]`` (Jan..Dec).

    Monthly fields:
      t_mean_c: mean dry-bulb temperature, degC.
      t_anom_sd_k, t_anom_phi: stationary sd (K) and lag-1 coefficient of the
        daily-mean temperature anomaly, an AR(1) before its slow part (> 1
        month) is removed.
      t_amp_k: diurnal amplitude (daily max - min of the smooth cycle), K, on a
        day of the month's mean clear-sky index.
      linke: Linke turbidity of the clear-sky model.
      k_mean: monthly clear-sky index, monthly GHI / monthly clear-sky GHI,
        the target of the typical-month pick.
      p_clear: stationary share of days in the clear state.
      clear_mean, clear_sd, cloudy_mean, cloudy_sd: mean and sd of ``K_d``
        inside each state (Beta on ``[0, K_MAX]``).
      dew_depression_k: mean daily dew-point depression ``T - T_dew``, K.
      wind_mean_ms: mean wind speed, m/s.

    Scalar fields:
      clear_persistence: lag-1 autocorrelation of the clear/cloudy state.
      kc_rho, kc_scale: hourly AR(1) coefficient and spread factor of the
        hourly clear-sky index.
      t_amp_per_k, t_amp_sd_k: amplitude gain per unit of ``K_d`` (K) and the
        sd of its day-to-day noise (K).
      t_noise_sd_k, t_noise_rho: hourly temperature noise, sd and AR(1)
        coefficient.
      t_min_lag_h, t_max_hour: daily minimum this long after sunrise, maximum
        at this local standard hour.
      dew_log_per_k, dew_log_sd, dew_phi, dew_follow, dew_soft_k: the daily
        depression is log-normal about the monthly mean: gain of its log per
        unit of ``K_d``, sd and lag-1 of its log anomaly; share of the diurnal
        temperature swing followed by the dew point; scale (K) of the soft
        floor on the hourly depression (dew and fog keep RH below ~96 %).
      wind_shape, wind_daily_share, wind_daily_phi, wind_rho,
      wind_diurnal_amp, wind_peak_hour: Weibull shape; share of variance and
        lag-1 of the daily latent; lag-1 of the hourly latent; relative
        amplitude and local hour of the diurnal (sea-breeze) maximum.
    """

    t_mean_c: jax.Array
    t_anom_sd_k: jax.Array
    t_anom_phi: jax.Array
    t_amp_k: jax.Array
    linke: jax.Array
    k_mean: jax.Array
    p_clear: jax.Array
    clear_mean: jax.Array
    clear_sd: jax.Array
    cloudy_mean: jax.Array
    cloudy_sd: jax.Array
    dew_depression_k: jax.Array
    wind_mean_ms: jax.Array
    clear_persistence: float
    kc_rho: float
    kc_scale: float
    t_amp_per_k: float
    t_amp_sd_k: float
    t_noise_sd_k: float
    t_noise_rho: float
    t_min_lag_h: float
    t_max_hour: float
    dew_log_per_k: float
    dew_log_sd: float
    dew_phi: float
    dew_follow: float
    dew_soft_k: float
    wind_shape: float
    wind_daily_share: float
    wind_daily_phi: float
    wind_rho: float
    wind_diurnal_amp: float
    wind_peak_hour: float


def _a(*values) -> np.ndarray:
    return np.array(values, dtype=np.float64)


# Barcelona El Prat, fitted by `python benchmarks/calibrate_synthetic_weather.py --fit`.
# "IWEC" = a statistic of ESP_Barcelona.081810_IWEC.epw (the paper's weather)
# computed by that script, with the daily clear-sky index K_d = daily GHI /
# daily Ineichen GHI of this module; "fit" = then moved by five rounds of moment
# matching on 20 simulated years so the simulated statistic meets the IWEC one
# (first value of each comment: the IWEC statistic); "Linke" = pvlib's bundled
# LinkeTurbidities.h5 at 41.28 N 2.07 E (mid-month); "note" = the calibration
# note (shared/reference/plant-calibration.md, section 1).
BARCELONA_CLIMATE = SyntheticClimate(
    # IWEC monthly mean T: 8.20 9.37 11.13 13.10 17.00 20.89 23.55 24.07 21.62 17.30 12.14 9.86; fit
    t_mean_c=_a(8.301, 9.377, 11.101, 13.193, 16.879, 20.878, 23.534, 24.117, 21.586, 17.298, 12.093, 9.941),
    # IWEC sd of the daily-mean anomaly about its 15-day running mean:
    # 1.88 1.73 1.05 1.34 1.12 0.96 1.15 1.14 1.40 0.92 1.28 2.92 K; fit (stationary sd before the
    # slow part is removed, hence larger)
    t_anom_sd_k=_a(2.184, 2.545, 1.535, 1.744, 1.942, 1.653, 1.622, 1.477, 1.913, 1.073, 1.515, 3.677),
    # IWEC lag-1 of that anomaly, smoothed [1 2 1]/4 over months (one month is a noisy sample):
    # 0.55 0.53 0.56 0.54 0.59 0.62 0.56 0.57 0.52 0.44 0.52 0.60; fit
    t_anom_phi=_a(0.544, 0.702, 0.763, 0.642, 0.847, 0.860, 0.750, 0.726, 0.699, 0.469, 0.588, 0.696),
    # IWEC mean daily max - min: 9.14 7.15 8.88 8.17 7.24 6.91 7.29 7.29 8.08 7.63 8.16 8.05 K; fit
    # (the hourly noise and the day-to-day changes add to the smooth cycle's amplitude)
    t_amp_k=_a(8.923, 6.920, 8.717, 7.967, 6.948, 6.640, 7.064, 6.986, 7.949, 7.300, 7.971, 7.701),
    # Linke
    linke=_a(3.050, 3.450, 3.600, 3.800, 4.050, 4.050, 4.250, 4.100, 3.850, 3.400, 3.050, 2.650),
    # IWEC monthly GHI / monthly clear-sky GHI: 0.76 0.76 0.72 0.75 0.78 0.74 0.88 0.85 0.74 0.74 0.68 0.74;
    # fit
    k_mean=_a(0.766, 0.768, 0.732, 0.764, 0.781, 0.740, 0.884, 0.850, 0.737, 0.737, 0.683, 0.745),
    # IWEC share of days with K_d > 0.8
    p_clear=_a(0.548, 0.607, 0.452, 0.533, 0.548, 0.533, 0.774, 0.806, 0.500, 0.452, 0.433, 0.484),
    # IWEC mean and sd of K_d on days above 0.8, smoothed [1 2 1]/4 over months
    clear_mean=_a(0.926, 0.932, 0.939, 0.946, 0.948, 0.948, 0.951, 0.935, 0.923, 0.919, 0.915, 0.921),
    clear_sd=_a(0.062, 0.060, 0.053, 0.056, 0.062, 0.055, 0.050, 0.056, 0.061, 0.056, 0.050, 0.055),
    # so that the mixture has IWEC's mean K_d; fit
    cloudy_mean=_a(0.579, 0.500, 0.555, 0.543, 0.577, 0.503, 0.660, 0.476, 0.551, 0.592, 0.501, 0.578),
    # IWEC sd of K_d on days below 0.8, smoothed [1 2 1]/4 over months
    cloudy_sd=_a(0.155, 0.170, 0.166, 0.158, 0.158, 0.146, 0.141, 0.156, 0.148, 0.153, 0.174, 0.159),
    # IWEC mean of T - T_dew (5.02 5.67 4.65 4.98 4.65 4.35 6.19 5.55 4.80 3.19 3.66 6.36 K);
    # fit to the IWEC monthly mean RH 72.0 69.5 75.3 73.5 75.3 77.1 69.6 72.4 75.3 82.5 79.7 66.2 %
    dew_depression_k=_a(4.891, 5.552, 4.449, 4.721, 4.642, 4.276, 6.201, 5.542, 4.643, 3.064, 3.501, 6.391),
    # IWEC monthly mean wind (3.14 4.36 2.40 3.66 3.64 2.57 3.69 3.11 3.57 3.09 2.78 4.43 m/s); fit
    wind_mean_ms=_a(3.140, 4.455, 2.433, 3.705, 3.703, 2.661, 3.759, 3.160, 3.559, 3.226, 2.756, 4.529),
    clear_persistence=0.221,  # fit to IWEC's lag-1 of K_d within months, 0.125 (the note: 0.14 Jan-Apr)
    kc_rho=0.8,  # IWEC: hourly lag-1 of kc - K_d, 0.74-0.85 by class of K_d
    kc_scale=0.6,  # IWEC: sd of kc - K_d, 0.05 (K_d ~ 1) to 0.19 (K_d ~ 0.5)
    t_amp_per_k=5.0,  # IWEC: slope of the daily amplitude on K_d by month, 2.6-7.2 K (note: 5.5)
    t_amp_sd_k=1.5,  # IWEC: residual sd of that regression, 1.3-2.2 K
    t_noise_sd_k=0.4,  # hour-to-hour wiggle of the EPW temperature (assumed)
    t_noise_rho=0.8,
    t_min_lag_h=0.5,  # note: minimum at sunrise + ~0.5 h
    t_max_hour=15.0,  # note: warmest ~14-15 h (IWEC mean profiles)
    dew_log_per_k=0.7,  # IWEC: correlation 0.38 of the daily depression with K_d
    dew_log_sd=0.42,  # IWEC: sd of the log daily depression 0.45 (skewness 1.2), less the K_d part
    dew_phi=0.5,  # IWEC: lag-1 of the log daily depression
    dew_follow=0.3,  # IWEC: regression of the dew point's diurnal cycle on the temperature's
    dew_soft_k=0.7,  # IWEC: hourly RH 99 % quantile 96 %
    wind_shape=1.7,  # typical of coastal hourly winds (IWEC: median 3.1, 90 % 6.2 m/s)
    wind_daily_share=0.5,  # with the next two: IWEC hourly lag-1 0.78, daily-mean lag-1 0.43
    wind_daily_phi=0.45,
    wind_rho=0.8,
    wind_diurnal_amp=0.3,  # IWEC: sea breeze, mean profile ~1.4x higher at 12-16 h than at night
    wind_peak_hour=14.0,
)

#: The calibrated climates by name (the names `synthetic_weather` accepts).
CLIMATES: dict[str, tuple[Location, SyntheticClimate]] = {"barcelona": (BARCELONA, BARCELONA_CLIMATE)}


# ---------------------------------------------------------------------------
# Clear sky
# ---------------------------------------------------------------------------
def _pressure_pa(elevation_m):
    """Standard-atmosphere pressure, Pa (pvlib's ``alt2pres``)."""
    return 100.0 * ((44331.514 - elevation_m) / 11880.516) ** (1.0 / 0.1902632)


def ineichen_ghi(apparent_zenith_deg, dni_extra, linke, elevation_m):
    """Ineichen-Perez clear-sky global horizontal irradiance, W/m2.

    Ineichen and Perez (2002), Solar Energy 73(3), with the Kasten-Young air
    mass of the apparent zenith scaled by the standard pressure at
    ``elevation_m`` (as ``pvlib.clearsky.ineichen`` without the Perez
    enhancement). Zero when the sun is down. Elementwise over ``[T]``.
    """
    am = relative_airmass(apparent_zenith_deg) * _pressure_pa(elevation_m) / 101325.0
    fh1 = jnp.exp(-elevation_m / 8000.0)
    fh2 = jnp.exp(-elevation_m / 1250.0)
    cg1 = 5.09e-05 * elevation_m + 0.868
    cg2 = 3.92e-05 * elevation_m + 0.0387
    cos_z = jnp.maximum(jnp.cos(jnp.deg2rad(apparent_zenith_deg)), 0.0)
    return cg1 * dni_extra * cos_z * jnp.exp(-cg2 * am * (fh1 + fh2 * (linke - 1.0)))


def _interp_uniform(x, x0, dx, v):
    """Linear interpolation of ``v [n, ...]`` sampled at ``x0 + i dx``, held constant outside."""
    t = (x - x0) / dx
    i = jnp.clip(jnp.floor(t), 0, v.shape[0] - 2).astype(jnp.int32)
    f = jnp.clip(t - i, 0.0, 1.0)
    f = f.reshape(f.shape + (1,) * (v.ndim - 1))
    return v[i] * (1.0 - f) + v[i + 1] * f


def _interp_periodic(monthly, pos):
    """Piecewise-linear, periodic interpolation of ``[12]`` mid-month values at ``pos`` (0..365)."""
    dtype = jnp.result_type(pos)
    x = jnp.asarray(np.concatenate([[_MID_MONTH[-1] - 365.0], _MID_MONTH, [_MID_MONTH[0] + 365.0]]), dtype)
    v = jnp.concatenate([monthly[-1:], monthly, monthly[:1]])
    i = jnp.clip(jnp.searchsorted(x, pos, side="right", method="compare_all") - 1, 0, 12)
    f = (pos - x[i]) / (x[i + 1] - x[i])
    return v[i] * (1.0 - f) + v[i + 1] * f


def _mean_preserving_matrix() -> np.ndarray:
    """``M [12, 12]`` with ``nodes = M @ means``: linear interpolation keeping monthly means."""
    pos = np.arange(365) + 0.5
    month = np.repeat(np.arange(12), _DAYS_365)
    x = np.concatenate([[_MID_MONTH[-1] - 365.0], _MID_MONTH, [_MID_MONTH[0] + 365.0]])
    A = np.zeros((12, 12))
    for j in range(12):
        e = np.zeros(14)
        e[j + 1] = 1.0
        if j == 0:
            e[13] = 1.0
        if j == 11:
            e[0] = 1.0
        w = np.interp(pos, x, e)
        A[:, j] = np.bincount(month, w) / _DAYS_365
    return np.linalg.inv(A)


_MEAN_PRESERVING = _mean_preserving_matrix()


def _smooth_monthly(monthly, pos):
    """Daily values at ``pos`` of a monthly climatology, keeping each month's mean."""
    return _interp_periodic(jnp.asarray(_MEAN_PRESERVING, jnp.result_type(monthly)) @ monthly, pos)


def _year_position(t_s, utc_offset_h: float) -> np.ndarray:
    """Position on the 365-day climatological axis (0..365) of local times ``t_s``."""
    local = calendar.to_datetime64(t_s, utc_offset_h)
    year = local.astype("datetime64[Y]")
    day = (local - year).astype("timedelta64[s]").astype(np.float64) / calendar.SECONDS_PER_DAY
    n = ((year + 1).astype("datetime64[D]") - year.astype("datetime64[D]")).astype(np.float64)
    return day * 365.0 / n


def _quadrature_times(start_s: float, step_s: float, n_steps: int) -> tuple[np.ndarray, int]:
    """Solar sample times ``[n_steps * q]`` (midpoints of ``q`` equal parts of each interval) and ``q``."""
    q = max(1, math.ceil(step_s / _QUAD_S - 1e-9))
    ends = start_s + step_s * np.arange(n_steps, dtype=np.float64)
    offs = step_s * (np.arange(q) + 0.5) / q - step_s
    return (ends[:, None] + offs).reshape(-1), q


def _clear_sky_parts(sp, location, days, pos, linke, q):
    """Interval means of clear-sky GHI, of ``max(cos z, 0)`` and of the extraterrestrial DNI.

    ``sp``, ``days``, ``pos``: solar position, UTC day and position in the
    year of the ``q`` quadrature points of every interval, ``[N q]``.
    """
    i0 = extraterrestrial_normal(days)
    tl = _interp_periodic(linke, pos)
    cs = ineichen_ghi(sp.apparent_zenith_deg, i0, tl, location.elevation_m)
    cos_z = jnp.maximum(jnp.cos(jnp.deg2rad(sp.zenith_deg)), 0.0)
    mean = lambda x: x.reshape(-1, q).mean(axis=1)  # noqa: E731
    return mean(cs), mean(cos_z), mean(i0)


@functools.partial(jax.jit, static_argnames=("q",))
def _clear_sky_grid(location, days, secs, pos, linke, q):
    sp = solar_position(location, days, secs)
    return _clear_sky_parts(sp, location, days, pos, linke, q)[0]


def clear_sky_ghi(weather: Weather, linke=None) -> jax.Array:
    """Ineichen-Perez clear-sky GHI on the grid of ``weather``, interval means, W/m2 ``[T]``.

    The same quadrature as the generator (solar positions at most 300 s
    apart inside each interval).

    Args:
      weather: gives the grid and the location (its series are not used).
      linke: monthly Linke turbidity ``[12]``; default Barcelona's.
    """
    linke = BARCELONA_CLIMATE.linke if linke is None else linke
    tq, q = _quadrature_times(weather.start_s, weather.step_s, weather.n_steps)
    days, secs = calendar.split_days(tq)
    pos = _year_position(tq, weather.location.utc_offset_h)
    dtype = jnp.result_type(float)
    as_f = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    return _clear_sky_grid(jax.tree_util.tree_map(as_f, weather.location), as_f(days), as_f(secs), as_f(pos),
                           as_f(linke), q)


# ---------------------------------------------------------------------------
# Stochastic processes
# ---------------------------------------------------------------------------
def _ar1(phi, e):
    """Unit-variance AR(1) ``x_t = phi_t x_{t-1} + sqrt(1 - phi_t^2) e_t``, ``x_0 = e_0``; ``[T, m]``."""
    def step(x, inp):
        p, n = inp
        x = p * x + jnp.sqrt(1.0 - p**2) * n
        return x, x

    _, xs = jax.lax.scan(step, e[0], (phi[1:], e[1:]))
    return jnp.concatenate([e[:1], xs])


def _beta_params(mean, sd):
    """Beta ``(a, b)`` on ``[0, K_MAX]`` with the given mean and sd (sd capped to stay valid)."""
    mu = jnp.clip(mean / K_MAX, 0.02, 0.98)
    var = jnp.minimum((sd / K_MAX) ** 2, 0.9 * mu * (1.0 - mu))
    nu = mu * (1.0 - mu) / var - 1.0
    return mu * nu, (1.0 - mu) * nu


_GAMMA_TRIES = 6


def _gamma(x, u, u_boost, alpha):
    """Gamma(alpha, 1) draws from given normals and uniforms, without a rejection loop.

    Marsaglia and Tsang (2000) for ``alpha + 1 >= 1`` with ``_GAMMA_TRIES``
    proposals side by side (each accepted with probability >= 0.95, so all
    fail with probability < 2e-8; then the last one is kept), scaled by
    ``u_boost^(1/alpha)`` to reach ``alpha`` (their boost, valid for any
    ``alpha > 0``). ``x``, ``u``: ``[tries, *shape]``; ``u_boost``, ``alpha``:
    ``[*shape]``. (``jax.random.gamma`` draws the same law inside a
    ``while_loop`` with its own key splits, which costs seconds of compilation.)
    """
    d = alpha + 1.0 - 1.0 / 3.0
    cc = 1.0 / jnp.sqrt(9.0 * d)
    v = 1.0 + cc * x
    v3 = jnp.maximum(v, 1e-12) ** 3
    ok = (v > 0) & (jnp.log(u) < 0.5 * x**2 + d - d * v3 + d * jnp.log(v3))
    first = jnp.where(ok.any(axis=0), jnp.argmax(ok, axis=0), x.shape[0] - 1)
    g = d * jnp.take_along_axis(v3, first[None], axis=0)[0]
    return g * u_boost ** (1.0 / alpha)


def _draws(key, shapes: dict[str, tuple[int, ...]], normal: tuple[str, ...], dtype) -> dict[str, jax.Array]:
    """Named blocks of independent uniform (or, for ``normal``, standard normal) draws.

    All come from one ``jax.random.uniform`` call, sliced: one threefry
    kernel instead of one per draw keeps the jitted generator quick to
    compile. Normals by the inverse CDF; the uniforms lie in ``(0, 1)``.
    """
    names = [n for n in shapes if n in normal] + [n for n in shapes if n not in normal]
    sizes = [math.prod(shapes[n]) for n in names]
    tiny = float(jnp.finfo(dtype).eps) / 4.0
    u = jax.random.uniform(key, (sum(sizes),), dtype, minval=tiny, maxval=1.0)
    n_norm = sum(sz for n, sz in zip(names, sizes) if n in normal)
    u = jnp.concatenate([jax.scipy.special.ndtri(u[:n_norm]), u[n_norm:]])
    out, i = {}, 0
    for n, sz in zip(names, sizes):
        out[n] = u[i:i + sz].reshape(shapes[n])
        i += sz
    return out


def _running_mean(x, width: int):
    """Centred running mean of ``x [T]`` over ``width`` samples, shortened at the ends."""
    kern = jnp.ones((width,), x.dtype)
    return jnp.convolve(x, kern, mode="same") / jnp.convolve(jnp.ones_like(x), kern, mode="same")


def _daily_clear_sky_index(r, c: SyntheticClimate, month, seg, seg_month, cs_day, n_segments):
    """Daily clear-sky index ``K_d [n_days]``: Markov chain + Beta, typical month of the candidates.

    ``r``: the draws ``chain [n_days, C]``, ``gamma_x``, ``gamma_u``
    ``[tries, 4, n_days, C]`` and ``gamma_boost [4, n_days, C]`` of `_draws`.
    """
    p = c.p_clear[month]
    lam = c.clear_persistence
    p_cc = p + (1.0 - p) * lam  # P(clear | clear yesterday)
    p_oc = p * (1.0 - lam)  # P(clear | cloudy yesterday)
    u = r["chain"]

    def step(s, inp):
        u_d, pcc, poc = inp
        s = u_d < jnp.where(s, pcc, poc)
        return s, s

    s0 = u[0] < p[0]
    _, states = jax.lax.scan(step, s0, (u[1:], p_cc[1:], p_oc[1:]))
    states = jnp.concatenate([s0[None], states])
    # Beta(a, b) = G_a / (G_a + G_b), both states at once: alpha = (a1, b1, a0, b0).
    a1, b1 = _beta_params(c.clear_mean[month], c.clear_sd[month])
    a0, b0 = _beta_params(c.cloudy_mean[month], c.cloudy_sd[month])
    alpha = jnp.broadcast_to(jnp.stack([a1, b1, a0, b0])[..., None], r["gamma_boost"].shape)
    g = _gamma(r["gamma_x"], r["gamma_u"], r["gamma_boost"], alpha)
    beta = lambda ga, gb: jnp.where(ga + gb > 0, ga / jnp.maximum(ga + gb, 1e-30), 0.5)  # noqa: E731
    k = K_MAX * jnp.where(states, beta(g[0], g[1]), beta(g[2], g[3]))
    # Typical month: per (year, month), the candidate whose irradiation-weighted index is closest.
    num = jax.ops.segment_sum(k * cs_day[:, None], seg, n_segments)
    den = jax.ops.segment_sum(cs_day, seg, n_segments)
    score = jnp.abs(num / den[:, None] - c.k_mean[seg_month][:, None])
    best = jnp.argmin(score, axis=1)
    return jnp.take_along_axis(k, best[seg][:, None], axis=1)[:, 0]


def _sunrise_hours(elev):
    """Local sunrise, hours after local midnight, from elevations ``[n_days, 144]`` at 10-min midpoints."""
    up = elev > 0.0
    i = jnp.argmax(up, axis=1)
    ok = up.any(axis=1) & (i > 0)
    i = jnp.maximum(i, 1)
    e1 = jnp.take_along_axis(elev, i[:, None], axis=1)[:, 0]
    e0 = jnp.take_along_axis(elev, (i - 1)[:, None], axis=1)[:, 0]
    frac = -e0 / jnp.where(ok, e1 - e0, 1.0)
    slot_h = 24.0 / _SUNRISE_GRID
    return jnp.where(ok, (i - 0.5 + frac) * slot_h, 6.0)


def _magnus_es(t_c):
    """Saturation vapour pressure over water, hPa (Magnus, Sonntag 1990 coefficients)."""
    return 6.112 * jnp.exp(17.62 * t_c / (243.12 + t_c))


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
    start_s: float = field(metadata=dict(static=True))
    step_s: float = field(metadata=dict(static=True))
    n_days: int = field(metadata=dict(static=True))
    per_hour: int = field(metadata=dict(static=True))
    q: int = field(metadata=dict(static=True))


def _check_step(step_s, where="synthetic_weather") -> float:
    try:
        s = float(step_s)
    except (TypeError, ValueError):
        s = float("nan")
    n = calendar.SECONDS_PER_HOUR / s if s > 0 else float("nan")
    if not (60.0 <= s <= 3600.0 and abs(n - round(n)) < 1e-9):
        raise ValueError(f"{where}: step_s: expected a divisor of 3600 s between 60 and 3600 "
                         f"(e.g. 3600, 900, 180), got {step_s!r}")
    return s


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
    off = location.utc_offset_h
    first = np.datetime64(f"{start_year:04d}-01-01", "D")
    n_days = int((np.datetime64(f"{start_year + years:04d}-01-01", "D") - first).astype(int))
    midnight0 = float(calendar.from_datetime64(first, off))
    per_hour = int(round(calendar.SECONDS_PER_HOUR / step_s))
    start_s = midnight0 + step_s
    tq, q = _quadrature_times(start_s, step_s, n_days * 24 * per_hour)
    qd, qs = calendar.split_days(tq)
    day_mid = midnight0 + calendar.SECONDS_PER_DAY * (np.arange(n_days) + 0.5)
    ts = (midnight0 + calendar.SECONDS_PER_DAY * np.arange(n_days)[:, None]
          + calendar.SECONDS_PER_DAY * (np.arange(_SUNRISE_GRID) + 0.5) / _SUNRISE_GRID)
    sd, ss = calendar.split_days(ts.reshape(-1))
    dates = first + np.arange(n_days)
    month = dates.astype("datetime64[M]").astype(int) % 12
    year = dates.astype("datetime64[Y]").astype(int) + 1970 - start_year
    i32 = lambda x: np.asarray(x, np.int32)  # noqa: E731
    return SyntheticGrid(qd, qs, _year_position(tq, off), sd, ss, _year_position(day_mid, off), i32(month),
                         i32(year * 12 + month), i32(np.arange(12 * years) % 12), start_s, step_s, n_days,
                         per_hour, q)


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
    g = grid
    c = climate
    n_days, per_hour, q = g.n_days, g.per_hour, g.q
    dtype = g.quad_secs.dtype
    n_hours = n_days * 24
    C = n_candidates
    r = _draws(key, {"chain": (n_days, C), "gamma_x": (_GAMMA_TRIES, 4, n_days, C),
                     "gamma_u": (_GAMMA_TRIES, 4, n_days, C), "gamma_boost": (4, n_days, C),
                     "hourly": (n_hours, 3), "daily": (n_days, 4)},
               normal=("gamma_x", "hourly", "daily"), dtype=dtype)
    month = g.month

    # -- irradiance -------------------------------------------------------
    # One solar-position call for the quadrature points and the sunrise grid (one compiled copy).
    n_q = g.quad_days.shape[0]
    sp = solar_position(location, jnp.concatenate([g.quad_days, g.sun_days]),
                        jnp.concatenate([g.quad_secs, g.sun_secs]))
    sun_elev = sp.elevation_deg[n_q:].reshape(n_days, _SUNRISE_GRID)
    sp = jax.tree_util.tree_map(lambda x: x[:n_q], sp)
    cs, cos_z, i0 = _clear_sky_parts(sp, location, g.quad_days, g.quad_pos, c.linke, q)  # [N]
    cs_hour = cs.reshape(n_hours, per_hour).mean(axis=1).reshape(n_days, 24)
    kd = _daily_clear_sky_index(r, c, month, g.seg, g.seg_month, cs_hour.sum(axis=1), g.seg_month.shape[0])
    km = c.k_mean[month]  # the month's mean index, for the day's departure from it

    # Hourly latents (clear-sky index, temperature noise, wind), unit-variance AR(1).
    rho = jnp.stack([c.kc_rho, c.t_noise_rho, c.wind_rho]).astype(dtype)
    x_h = _ar1(jnp.broadcast_to(rho, (n_hours, 3)), r["hourly"]).reshape(n_days, 24, 3)

    sig = jnp.maximum(c.kc_scale * kd * (K_MAX - kd), 0.01)
    dev = sig[:, None] * x_h[..., 0]
    w = cs_hour
    dev = dev - (dev * w).sum(axis=1, keepdims=True) / jnp.maximum(w.sum(axis=1, keepdims=True), 1e-9)
    kc = jnp.clip(kd[:, None] + dev, KC_MIN, KC_MAX)  # [n_days, 24]
    ghi_hour = (kc * cs_hour).reshape(-1)
    if per_hour == 1:
        ghi = ghi_hour
    else:  # kc interpolated between hour midpoints shapes the hour; each hour keeps its energy
        t_mid = (jnp.arange(n_hours * per_hour, dtype=dtype) + 0.5) / per_hour
        kc_f = _interp_uniform(t_mid, 0.5, 1.0, kc.reshape(-1))
        raw = kc_f * cs
        raw_h = raw.reshape(n_hours, per_hour).mean(axis=1)
        scale = jnp.where(raw_h > 0, ghi_hour / jnp.where(raw_h > 0, raw_h, 1.0), 0.0)
        ghi = raw * jnp.repeat(scale, per_hour)
    zen = jnp.rad2deg(jnp.arccos(jnp.clip(cos_z, 0.0, 1.0)))
    dni, dhi = erbs(ghi, zen, i0)

    # -- daily temperature, dew-point depression, wind latents ------------------
    phi_d = jnp.stack([c.t_anom_phi[month], jnp.full((n_days,), c.dew_phi, dtype),
                       jnp.full((n_days,), c.wind_daily_phi, dtype)], axis=1)
    x_d = _ar1(phi_d, r["daily"][:, :3])
    anom = c.t_anom_sd_k[month] * x_d[:, 0]
    # Keep each month typical (as a TMY file): drop the part slower than a month.
    anom = anom - _running_mean(anom, 31)
    x_d = x_d.at[:, 1:].add(-jax.vmap(_running_mean, (1, None), 1)(x_d[:, 1:], 31))
    t_day = _smooth_monthly(c.t_mean_c, g.day_pos) + anom
    amp = (_smooth_monthly(c.t_amp_k, g.day_pos) + c.t_amp_per_k * (kd - km)
           + c.t_amp_sd_k * r["daily"][:, 3])
    amp = jnp.clip(amp, 1.0, 20.0)
    dep = _smooth_monthly(c.dew_depression_k, g.day_pos) * jnp.exp(
        c.dew_log_per_k * (kd - km) + c.dew_log_sd * x_d[:, 1] - 0.5 * c.dew_log_sd**2)

    # -- hourly temperature: half-cosines between daily extremes ------------------
    day0 = 24.0 * jnp.arange(n_days, dtype=dtype)
    t_min_h = day0 + _sunrise_hours(sun_elev) + c.t_min_lag_h
    t_max_h = day0 + c.t_max_hour
    node_t = jnp.concatenate([(c.t_max_hour - 24.0)[None].astype(dtype),
                              jnp.stack([t_min_h, t_max_h], axis=1).reshape(-1), t_min_h[-1:] + 24.0])
    lo, hi = t_day - 0.5 * amp, t_day + 0.5 * amp
    node_v = jnp.concatenate([hi[:1], jnp.stack([lo, hi], axis=1).reshape(-1), lo[-1:]])
    stamp_h = (jnp.arange(n_hours * per_hour, dtype=dtype) + 1.0) / per_hour  # hours since local midnight
    i = jnp.clip(jnp.searchsorted(node_t, stamp_h, side="right") - 1, 0, node_t.shape[0] - 2)
    f = (stamp_h - node_t[i]) / (node_t[i + 1] - node_t[i])
    cycle = node_v[i] + (node_v[i + 1] - node_v[i]) * 0.5 * (1.0 - jnp.cos(jnp.pi * f))
    # Hourly latents at the output stamps (linear between full hours), daily ones between noons.
    hourly = _interp_uniform(stamp_h, 1.0, 1.0, x_h.reshape(n_hours, 3))
    level, dep_s, wind_d = _interp_uniform(stamp_h, 12.0, 24.0, jnp.stack([t_day, dep, x_d[:, 2]], axis=1)).T
    t_out = cycle + c.t_noise_sd_k * hourly[:, 1]

    # -- humidity ---------------------------------------------------------
    dep_h = dep_s + (1.0 - c.dew_follow) * (t_out - level)  # T - T_dew, colder -> closer
    dep_h = c.dew_soft_k * jax.nn.softplus(dep_h / c.dew_soft_k)
    rh = jnp.clip(100.0 * _magnus_es(t_out - dep_h) / _magnus_es(t_out), 3.0, 100.0)

    # -- wind ---------------------------------------------------------------
    z = jnp.sqrt(c.wind_daily_share) * wind_d + jnp.sqrt(1.0 - c.wind_daily_share) * hourly[:, 2]
    u = jnp.clip(jax.scipy.special.ndtr(z), 1e-7, 1.0 - 1e-7)
    k_w = c.wind_shape
    weib = (-jnp.log1p(-u)) ** (1.0 / k_w) / jnp.exp(jax.scipy.special.gammaln(1.0 + 1.0 / k_w))  # mean 1
    hour_of_day = jnp.mod(stamp_h, 24.0)
    diurnal = 1.0 + c.wind_diurnal_amp * jnp.cos(2.0 * jnp.pi * (hour_of_day - c.wind_peak_hour) / 24.0)
    wind_day = jnp.repeat(_smooth_monthly(c.wind_mean_ms, g.day_pos), 24 * per_hour)
    wind = jnp.maximum(wind_day, 0.0) * diurnal * weib
    return Weather(ghi=ghi, dni=dni, dhi=dhi, t_out=t_out, rh=rh, wind=wind, location=location,
                   start_s=g.start_s, step_s=g.step_s)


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
    site, default = CLIMATES[location.strip().lower()]
    grid = synthetic_grid(site, years, start_year=start_year, step_s=step_s)
    key = seed if _is_key(seed) else jax.random.key(seed)
    dtype = jnp.result_type(float)
    def as_f(x):  # floating leaves to JAX's default float, integer ones as they are
        return jnp.asarray(x, dtype) if jnp.issubdtype(np.result_type(x), np.floating) else x

    c = jax.tree_util.tree_map(as_f, default if climate is None else climate)
    w = generate_weather(key, c, jax.tree_util.tree_map(as_f, site), jax.tree_util.tree_map(as_f, grid),
                         n_candidates=n_candidates)
    return dataclasses.replace(w, location=site)


# ---------------------------------------------------------------------------
# Calibration statistics
# ---------------------------------------------------------------------------
def _lag1(x, seg):
    """Lag-1 autocorrelation of ``x`` about its per-segment means, pairs inside one segment."""
    means = np.bincount(seg, x) / np.maximum(np.bincount(seg), 1)
    a = x - means[seg]
    same = seg[1:] == seg[:-1]
    den = np.sum(a**2)
    return float(np.sum(a[:-1][same] * a[1:][same]) / den * len(a) / max(same.sum(), 1)) if den > 0 else 0.0


def _within_sd(x, seg):
    means = np.bincount(seg, x) / np.maximum(np.bincount(seg), 1)
    n_seg = len(np.unique(seg))
    return float(np.sqrt(np.sum((x - means[seg]) ** 2) / max(len(x) - n_seg, 1)))


def monthly_statistics(weather: Weather, *, linke=None) -> dict[str, np.ndarray]:
    """Per-calendar-month climate statistics of ``weather`` (the calibration targets).

    Days are local standard days (the 24 hourly stamps 01:00..24:00); a finer
    grid is first averaged to hours, and incomplete days at either end are
    dropped. Statistics of several years pool the same month of every year;
    standard deviations and lag-1 autocorrelations are taken within each
    (year, month) about its own mean.

    Returns:
      A dict of NumPy arrays ``[12]`` (NaN for an absent month):
      ``t_mean_c``; ``ghi_kwh_m2_day`` (mean daily irradiation); ``k_mean``,
      ``k_sd``, ``k_lag1`` (daily clear-sky index ``K_d`` = daily GHI over the
      Ineichen clear-sky GHI with Linke turbidity ``linke`` [12], default
      Barcelona's); ``clear_frac`` (``K_d > 0.9``), ``overcast_frac``
      (``K_d < 0.4``); ``t_anom_sd_k``, ``t_anom_lag1`` (daily-mean
      temperature minus its centred 15-day running mean); ``t_amp_k`` (mean
      daily max - min); ``rh_mean``; ``wind_mean_ms``; ``diffuse_frac``
      (monthly DHI / GHI). Scalars over all months: ``k_lag1_all``,
      ``t_anom_lag1_all``, ``k_sd_all``.
    """
    w = weather if np.isclose(weather.step_s, 3600.0) else weather.resample(3600.0)
    local = w.datetimes()
    hour = (local.astype("datetime64[h]") - local.astype("datetime64[D]")).astype(int)
    first = int(np.argmax(hour == 1))
    n_days = (w.n_steps - first) // 24
    if n_days < 1:
        raise ValueError("monthly_statistics: weather: expected at least one whole local day of hourly data")
    sl = slice(first, first + 24 * n_days)
    day = lambda v: np.asarray(v, np.float64)[sl].reshape(n_days, 24)  # noqa: E731
    T, G, DH, RH = day(w.t_out), day(w.ghi), day(w.dhi), day(w.rh)
    WS = day(w.wind) if w.wind is not None else np.full_like(T, np.nan)
    CS = day(clear_sky_ghi(w, linke))
    dates = local[sl][::24].astype("datetime64[D]")
    month = dates.astype("datetime64[M]").astype(int) % 12
    seg = dates.astype("datetime64[M]").astype(int) - dates[0].astype("datetime64[M]").astype(int)
    g_day, cs_day = G.sum(1), CS.sum(1)
    K = g_day / np.maximum(cs_day, 1e-9)
    t_day = T.mean(1)
    box = np.ones(15)
    anom = t_day - np.convolve(t_day, box, "same") / np.convolve(np.ones_like(t_day), box, "same")
    amp = T.max(1) - T.min(1)
    out = {k: np.full(12, np.nan) for k in (
        "t_mean_c", "ghi_kwh_m2_day", "k_mean", "k_sd", "k_lag1", "clear_frac", "overcast_frac",
        "t_anom_sd_k", "t_anom_lag1", "t_amp_k", "rh_mean", "wind_mean_ms", "diffuse_frac")}
    for m in range(12):
        s = month == m
        if not s.any():
            continue
        sg = np.unique(seg[s], return_inverse=True)[1]
        out["t_mean_c"][m] = T[s].mean()
        out["ghi_kwh_m2_day"][m] = g_day[s].mean() / 1000.0
        out["k_mean"][m] = K[s].mean()
        out["k_sd"][m] = _within_sd(K[s], sg)
        out["k_lag1"][m] = _lag1(K[s], sg)
        out["clear_frac"][m] = np.mean(K[s] > 0.9)
        out["overcast_frac"][m] = np.mean(K[s] < 0.4)
        out["t_anom_sd_k"][m] = _within_sd(anom[s], sg)
        out["t_anom_lag1"][m] = _lag1(anom[s], sg)
        out["t_amp_k"][m] = amp[s].mean()
        out["rh_mean"][m] = RH[s].mean()
        out["wind_mean_ms"][m] = WS[s].mean()
        out["diffuse_frac"][m] = DH[s].sum() / max(G[s].sum(), 1e-9)
    out["k_lag1_all"] = _lag1(K, seg)
    out["t_anom_lag1_all"] = _lag1(anom, seg)
    out["k_sd_all"] = _within_sd(K, seg)
    return out
