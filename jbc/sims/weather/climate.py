"""The climate of the synthetic weather: `SyntheticClimate`, Barcelona's calibrated values, daily climatology.

A `SyntheticClimate` holds the parameters of the stochastic weather model of
`jbc.sims.weather.synthetic`: monthly tables ``[12]`` (January to December,
on the 365-day axis of `jbc.sims.clearsky`) and scalars. `BARCELONA_CLIMATE`
is fitted to the IWEC file of Barcelona El Prat; `CLIMATES` names the
calibrated climates. `daily_climatology` reads a monthly table on days so
that each month keeps its mean.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jbc._validation import check_range
from jbc.pytree import Struct
from jbc.sims.clearsky import DAYS_PER_MONTH, MID_MONTH, interp_monthly
from jbc.sims.weather.core import BARCELONA, Location

__all__ = ["BARCELONA_CLIMATE", "CLIMATES", "K_MAX", "SyntheticClimate", "daily_climatology"]

#: Upper end of the daily clear-sky index ``K_d`` (IWEC's highest day: 1.04).
K_MAX = 1.08

_MONTHLY_FIELDS = ("t_mean_c", "t_anom_sd_k", "t_anom_phi", "t_amp_k", "linke", "k_mean", "p_clear",
                   "clear_mean", "clear_sd", "cloudy_mean", "cloudy_sd", "dew_depression_k", "wind_mean_ms")
_AR1 = (-1.0, 1.0, True)  # lag-1 coefficients of stationary AR(1) processes
_NON_NEGATIVE = (0.0, np.inf, False)
_SHARE = (0.0, 1.0, False)
_HOUR = (0.0, 24.0, False)
# Admissible values of every field, (low, high, open at both ends): where the model is defined.
_DOMAINS = {
    "t_mean_c": (-90.0, 60.0, False),
    "t_anom_sd_k": _NON_NEGATIVE,
    "t_anom_phi": _AR1,
    "t_amp_k": _NON_NEGATIVE,
    "linke": (1.0, 10.0, False),
    "k_mean": (0.0, K_MAX, False),
    "p_clear": _SHARE,
    "clear_mean": (0.0, K_MAX, False),
    "clear_sd": _NON_NEGATIVE,
    "cloudy_mean": (0.0, K_MAX, False),
    "cloudy_sd": _NON_NEGATIVE,
    "dew_depression_k": _NON_NEGATIVE,
    "wind_mean_ms": _NON_NEGATIVE,
    "clear_persistence": _SHARE,
    "kc_rho": _AR1,
    "kc_scale": _NON_NEGATIVE,
    "t_amp_per_k": (-np.inf, np.inf, True),
    "t_amp_sd_k": _NON_NEGATIVE,
    "t_noise_sd_k": _NON_NEGATIVE,
    "t_noise_rho": _AR1,
    "t_min_lag_h": (0.0, 12.0, False),
    "t_max_hour": _HOUR,
    "dew_log_per_k": (-np.inf, np.inf, True),
    "dew_log_sd": _NON_NEGATIVE,
    "dew_phi": _AR1,
    "dew_follow": _SHARE,
    "dew_soft_k": (0.0, np.inf, True),
    "wind_shape": (0.0, np.inf, True),
    "wind_daily_share": _SHARE,
    "wind_daily_phi": _AR1,
    "wind_rho": _AR1,
    "wind_diurnal_amp": _SHARE,
    "wind_peak_hour": _HOUR,
}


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

    A leading batch axis on the fields (for ``jax.vmap`` over climates) is
    allowed: monthly fields then hold their 12 values on the last axis.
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

    def __check_init__(self) -> None:
        """Monthly fields hold 12 values on their last axis; every value is finite and in its domain."""
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name in _MONTHLY_FIELDS and np.shape(value)[-1:] != (12,):
                raise ValueError(f"SyntheticClimate.{f.name}: expected 12 monthly values (Jan..Dec) on the "
                                 f"last axis, got shape {np.shape(value)}")
            low, high, open_ends = _DOMAINS[f.name]
            check_range("SyntheticClimate", f.name, value, low, high, lo_open=open_ends, hi_open=open_ends)


# Barcelona El Prat, fitted by `python benchmarks/calibrate_synthetic_weather.py --fit`.
# "IWEC" = a statistic of ESP_Barcelona.081810_IWEC.epw (the paper's weather)
# computed by that script, with the daily clear-sky index K_d = daily GHI /
# daily Ineichen GHI of `jbc.sims.clearsky`; "fit" = then moved by five rounds of
# moment matching on 20 simulated years so the simulated statistic meets the IWEC
# one (first value of each comment: the IWEC statistic); "Linke" = pvlib's bundled
# LinkeTurbidities.h5 at 41.28 N 2.07 E (mid-month); "note" = the calibration
# note (shared/reference/plant-calibration.md, section 1).
BARCELONA_CLIMATE = SyntheticClimate(
    # IWEC monthly mean T: 8.20 9.37 11.13 13.10 17.00 20.89 23.55 24.07 21.62 17.30 12.14 9.86; fit
    t_mean_c=np.array([8.301, 9.377, 11.101, 13.193, 16.879, 20.878, 23.534, 24.117, 21.586, 17.298, 12.093,
                       9.941]),
    # IWEC sd of the daily-mean anomaly about its 15-day running mean:
    # 1.88 1.73 1.05 1.34 1.12 0.96 1.15 1.14 1.40 0.92 1.28 2.92 K; fit (stationary sd before the
    # slow part is removed, hence larger)
    t_anom_sd_k=np.array([2.184, 2.545, 1.535, 1.744, 1.942, 1.653, 1.622, 1.477, 1.913, 1.073, 1.515, 3.677]),
    # IWEC lag-1 of that anomaly, smoothed [1 2 1]/4 over months (one month is a noisy sample):
    # 0.55 0.53 0.56 0.54 0.59 0.62 0.56 0.57 0.52 0.44 0.52 0.60; fit
    t_anom_phi=np.array([0.544, 0.702, 0.763, 0.642, 0.847, 0.860, 0.750, 0.726, 0.699, 0.469, 0.588, 0.696]),
    # IWEC mean daily max - min: 9.14 7.15 8.88 8.17 7.24 6.91 7.29 7.29 8.08 7.63 8.16 8.05 K; fit
    # (the hourly noise and the day-to-day changes add to the smooth cycle's amplitude)
    t_amp_k=np.array([8.923, 6.920, 8.717, 7.967, 6.948, 6.640, 7.064, 6.986, 7.949, 7.300, 7.971, 7.701]),
    # Linke
    linke=np.array([3.050, 3.450, 3.600, 3.800, 4.050, 4.050, 4.250, 4.100, 3.850, 3.400, 3.050, 2.650]),
    # IWEC monthly GHI / monthly clear-sky GHI: 0.76 0.76 0.72 0.75 0.78 0.74 0.88 0.85 0.74 0.74 0.68 0.74;
    # fit
    k_mean=np.array([0.766, 0.768, 0.732, 0.764, 0.781, 0.740, 0.884, 0.850, 0.737, 0.737, 0.683, 0.745]),
    # IWEC share of days with K_d > 0.8
    p_clear=np.array([0.548, 0.607, 0.452, 0.533, 0.548, 0.533, 0.774, 0.806, 0.500, 0.452, 0.433, 0.484]),
    # IWEC mean and sd of K_d on days above 0.8, smoothed [1 2 1]/4 over months
    clear_mean=np.array([0.926, 0.932, 0.939, 0.946, 0.948, 0.948, 0.951, 0.935, 0.923, 0.919, 0.915, 0.921]),
    clear_sd=np.array([0.062, 0.060, 0.053, 0.056, 0.062, 0.055, 0.050, 0.056, 0.061, 0.056, 0.050, 0.055]),
    # so that the mixture has IWEC's mean K_d; fit
    cloudy_mean=np.array([0.579, 0.500, 0.555, 0.543, 0.577, 0.503, 0.660, 0.476, 0.551, 0.592, 0.501, 0.578]),
    # IWEC sd of K_d on days below 0.8, smoothed [1 2 1]/4 over months
    cloudy_sd=np.array([0.155, 0.170, 0.166, 0.158, 0.158, 0.146, 0.141, 0.156, 0.148, 0.153, 0.174, 0.159]),
    # IWEC mean of T - T_dew (5.02 5.67 4.65 4.98 4.65 4.35 6.19 5.55 4.80 3.19 3.66 6.36 K);
    # fit to the IWEC monthly mean RH 72.0 69.5 75.3 73.5 75.3 77.1 69.6 72.4 75.3 82.5 79.7 66.2 %
    dew_depression_k=np.array([4.891, 5.552, 4.449, 4.721, 4.642, 4.276, 6.201, 5.542, 4.643, 3.064, 3.501,
                               6.391]),
    # IWEC monthly mean wind (3.14 4.36 2.40 3.66 3.64 2.57 3.69 3.11 3.57 3.09 2.78 4.43 m/s); fit
    wind_mean_ms=np.array([3.140, 4.455, 2.433, 3.705, 3.703, 2.661, 3.759, 3.160, 3.559, 3.226, 2.756,
                           4.529]),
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
# Daily climatology
# ---------------------------------------------------------------------------
def _mean_preserving_nodes() -> np.ndarray:
    """``A^-1 [12, 12]``: the mid-month node values whose daily interpolation keeps given monthly means.

    ``A [12, 12]`` maps node values to the monthly means of the days
    ``0.5, 1.5, ..., 364.5`` interpolated between them (`interp_monthly`, periodic).
    """
    day_pos = np.arange(365) + 0.5
    day_month = np.repeat(np.arange(12), DAYS_PER_MONTH)
    nodes = np.concatenate([[MID_MONTH[-1] - 365.0], MID_MONTH, [MID_MONTH[0] + 365.0]])
    A = np.zeros((12, 12))
    for j in range(12):
        unit = np.zeros(14)  # node j at 1, with its periodic copy
        unit[j + 1] = 1.0
        if j == 0:
            unit[13] = 1.0
        if j == 11:
            unit[0] = 1.0
        daily = np.interp(day_pos, nodes, unit)
        A[:, j] = np.bincount(day_month, daily) / DAYS_PER_MONTH
    return np.linalg.inv(A)


_MEAN_PRESERVING_NODES = _mean_preserving_nodes()


def daily_climatology(monthly, pos):
    """A monthly table read on days: piecewise linear between mid-months, each month keeping its mean.

    Args:
      monthly: monthly means ``[12]``.
      pos: positions of the days on the 365-day axis ``[n_days]``.

    Returns:
      The daily values ``[n_days]``.
    """
    nodes = jnp.asarray(_MEAN_PRESERVING_NODES, jnp.result_type(monthly)) @ monthly
    return interp_monthly(nodes, pos)
