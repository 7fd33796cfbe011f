"""Calibration statistics of hourly weather, shared by the weather tests and the calibration benchmark.

`monthly_statistics` computes, per calendar month, the climate statistics the
synthetic weather (`jbc.sims.weather.synthetic`) is calibrated to, for any
`Weather` (an EPW file or synthetic years); `epw_weather` reads an EPW file
with pvlib, independently of `jbc.sims.weather.read_epw`.
``benchmarks/calibrate_synthetic_weather.py`` imports this module by path.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jbc.sims.clearsky import clear_sky_ghi
from jbc.sims.weather import Location, Weather
from jbc.sims.weather.climate import BARCELONA_CLIMATE

__all__ = ["epw_weather", "monthly_statistics"]


def epw_weather(path) -> Weather:
    """An EPW file read with pvlib, as a `Weather` (pvlib labels each hour by its start, jbc by its end)."""
    import pvlib

    frame, meta = pvlib.iotools.read_epw(str(path), coerce_year=2017)
    location = Location(float(meta["latitude"]), float(meta["longitude"]), float(meta["altitude"]),
                        utc_offset_h=float(meta["TZ"]), name=str(meta["city"]))
    start_s = float((frame.index[0] + np.timedelta64(1, "h")).timestamp())

    def column(name):
        return jnp.asarray(frame[name].to_numpy(np.float64))

    return Weather(ghi=column("ghi"), dni=column("dni"), dhi=column("dhi"), t_out=column("temp_air"),
                   rh=column("relative_humidity"), wind=column("wind_speed"), location=location,
                   start_s=start_s, step_s=3600.0)


def _segment_means(x, seg):
    return np.bincount(seg, x) / np.maximum(np.bincount(seg), 1)


def _lag1(x, seg) -> float:
    """Lag-1 autocorrelation of ``x [n]`` about its per-segment means, over pairs inside one segment."""
    dev = x - _segment_means(x, seg)[seg]
    same = seg[1:] == seg[:-1]
    total = np.sum(dev**2)
    if total <= 0:
        return 0.0
    return float(np.sum(dev[:-1][same] * dev[1:][same]) / total * len(dev) / max(same.sum(), 1))


def _within_sd(x, seg) -> float:
    """Standard deviation of ``x [n]`` about its per-segment means (one degree of freedom per segment)."""
    n_seg = len(np.unique(seg))
    return float(np.sqrt(np.sum((x - _segment_means(x, seg)[seg]) ** 2) / max(len(x) - n_seg, 1)))


def monthly_statistics(weather: Weather, *, linke=None) -> dict[str, np.ndarray]:
    """Per-calendar-month climate statistics of ``weather`` (the calibration targets).

    Days are local standard days (the 24 hourly stamps 01:00..24:00); a finer
    grid is first averaged to hours, and incomplete days at either end are
    dropped. Statistics of several years pool the same month of every year;
    standard deviations and lag-1 autocorrelations are taken within each
    (year, month) about its own mean.

    Args:
      weather: hourly or finer weather, at least one whole local day.
      linke: monthly Linke turbidity ``[12]`` of the clear sky; default Barcelona's.

    Returns:
      A dict of NumPy arrays ``[12]`` (NaN for an absent month):
      ``t_mean_c``; ``ghi_kwh_m2_day`` (mean daily irradiation); ``k_mean``,
      ``k_sd``, ``k_lag1`` (daily clear-sky index ``K_d`` = daily GHI over the
      Ineichen clear-sky GHI); ``clear_frac`` (``K_d > 0.9``),
      ``overcast_frac`` (``K_d < 0.4``); ``t_anom_sd_k``, ``t_anom_lag1``
      (daily-mean temperature minus its centred 15-day running mean);
      ``t_amp_k`` (mean daily max - min); ``rh_mean``; ``wind_mean_ms``;
      ``diffuse_frac`` (monthly DHI / GHI). Scalars over all months:
      ``k_lag1_all``, ``t_anom_lag1_all``, ``k_sd_all``.
    """
    hourly = weather if np.isclose(weather.step_s, 3600.0) else weather.resample(3600.0)
    local = hourly.datetimes()
    hour = (local.astype("datetime64[h]") - local.astype("datetime64[D]")).astype(int)
    first = int(np.argmax(hour == 1))
    n_days = (hourly.n_steps - first) // 24
    if n_days < 1:
        raise ValueError("monthly_statistics: weather: expected at least one whole local day of hourly data")
    whole_days = slice(first, first + 24 * n_days)

    def by_day(series):  # [n_days, 24]
        return np.asarray(series, np.float64)[whole_days].reshape(n_days, 24)

    t_out, ghi, dhi, rh = by_day(hourly.t_out), by_day(hourly.ghi), by_day(hourly.dhi), by_day(hourly.rh)
    wind = by_day(hourly.wind) if hourly.wind is not None else np.full_like(t_out, np.nan)
    clear_sky = by_day(clear_sky_ghi(hourly, BARCELONA_CLIMATE.linke if linke is None else linke))
    dates = local[whole_days][::24].astype("datetime64[D]")
    month = dates.astype("datetime64[M]").astype(int) % 12
    seg = dates.astype("datetime64[M]").astype(int) - dates[0].astype("datetime64[M]").astype(int)
    ghi_day = ghi.sum(1)
    K_d = ghi_day / np.maximum(clear_sky.sum(1), 1e-9)
    t_day = t_out.mean(1)
    box = np.ones(15)
    t_anomaly = t_day - np.convolve(t_day, box, "same") / np.convolve(np.ones_like(t_day), box, "same")
    amplitude = t_out.max(1) - t_out.min(1)
    out = {k: np.full(12, np.nan) for k in (
        "t_mean_c", "ghi_kwh_m2_day", "k_mean", "k_sd", "k_lag1", "clear_frac", "overcast_frac",
        "t_anom_sd_k", "t_anom_lag1", "t_amp_k", "rh_mean", "wind_mean_ms", "diffuse_frac")}
    for m in range(12):
        days = month == m
        if not days.any():
            continue
        month_seg = np.unique(seg[days], return_inverse=True)[1]
        out["t_mean_c"][m] = t_out[days].mean()
        out["ghi_kwh_m2_day"][m] = ghi_day[days].mean() / 1000.0
        out["k_mean"][m] = K_d[days].mean()
        out["k_sd"][m] = _within_sd(K_d[days], month_seg)
        out["k_lag1"][m] = _lag1(K_d[days], month_seg)
        out["clear_frac"][m] = np.mean(K_d[days] > 0.9)
        out["overcast_frac"][m] = np.mean(K_d[days] < 0.4)
        out["t_anom_sd_k"][m] = _within_sd(t_anomaly[days], month_seg)
        out["t_anom_lag1"][m] = _lag1(t_anomaly[days], month_seg)
        out["t_amp_k"][m] = amplitude[days].mean()
        out["rh_mean"][m] = rh[days].mean()
        out["wind_mean_ms"][m] = wind[days].mean()
        out["diffuse_frac"][m] = dhi[days].sum() / max(ghi[days].sum(), 1e-9)
    out["k_lag1_all"] = _lag1(K_d, seg)
    out["t_anom_lag1_all"] = _lag1(t_anomaly, seg)
    out["k_sd_all"] = _within_sd(K_d, seg)
    return out
