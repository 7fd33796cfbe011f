"""Synthetic Barcelona weather: grid, reproducibility, physics, calibration against IWEC."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbc import calendar
from jbc.sims.clearsky import clear_sky_ghi, ineichen_ghi
from jbc.sims.solar import extraterrestrial_normal, solar_position
from jbc.sims.weather import BARCELONA, Weather
from jbc.sims.weather.climate import BARCELONA_CLIMATE, K_MAX
from jbc.sims.weather.synthetic import KC_MAX, KC_MIN, generate_weather, synthetic_grid, synthetic_weather
from tests.helpers import assert_allclose
from tests.weather_stats import epw_weather, monthly_statistics

SERIES = ("ghi", "dni", "dhi", "t_out", "rh", "wind")
LINKE = BARCELONA_CLIMATE.linke


# ---------------------------------------------------------------------------
# Fixtures: each distinct (years, step) compiles once (~2-3 s), so few of them.
# ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def five_years() -> Weather:
    """Seed 0, 2017-2021 (2020 is a leap year), hourly."""
    return synthetic_weather(seed=0, years=5)


@pytest.fixture(scope="module")
def one_year() -> Weather:
    return synthetic_weather()


@pytest.fixture(scope="module")
def five_clear_sky(five_years) -> np.ndarray:
    """Clear-sky GHI on the grid of `five_years` (W/m2)."""
    return np.asarray(clear_sky_ghi(five_years, LINKE))


@pytest.fixture(scope="module")
def five_stats(five_years):
    return monthly_statistics(five_years)


def _midpoint_zenith(w: Weather) -> np.ndarray:
    """Solar zenith at each interval's midpoint (jitted: the arrays are arguments)."""
    days, secs = calendar.split_days(w.times_s() - 0.5 * w.step_s)
    pos = jax.jit(solar_position)(w.location, jnp.asarray(days), jnp.asarray(secs))
    return np.asarray(pos.zenith_deg)


@pytest.fixture(scope="module")
def iwec(iwec_epw) -> Weather:
    pytest.importorskip("pvlib")
    return epw_weather(iwec_epw)


@pytest.fixture(scope="module")
def iwec_stats(iwec):
    return monthly_statistics(iwec)


# ---------------------------------------------------------------------------
# Grid and calendar
# ---------------------------------------------------------------------------
def test_one_year_is_the_epw_grid(one_year):
    w = one_year
    assert w.n_steps == 8760 and w.step_s == 3600.0
    assert w.location == BARCELONA
    # 01:00 local standard time (UTC+1) on 1 January 2017 is 00:00 UTC.
    assert w.start_s == float(np.datetime64("2017-01-01T00:00", "s").astype(np.int64))
    dt = w.datetimes()
    assert str(dt[0]) == "2017-01-01T01:00:00" and str(dt[-1]) == "2018-01-01T00:00:00"
    assert all(np.asarray(getattr(w, k)).shape == (8760,) for k in SERIES)


def test_multi_year_grid_keeps_leap_days(five_years):
    w = five_years
    days = (np.datetime64("2022-01-01") - np.datetime64("2017-01-01")).astype(int)
    assert w.n_steps == 24 * days == 5 * 8760 + 24
    assert_allclose(np.diff(w.times_s()), 3600.0)
    dt = w.datetimes()
    assert str(dt[-1]) == "2022-01-01T00:00:00"
    assert np.datetime64("2020-02-29T12:00:00") in dt
    assert w.between("2020-02-29", "2020-03-01").n_steps == 24


# ---------------------------------------------------------------------------
# Randomness
# ---------------------------------------------------------------------------
def test_same_seed_same_weather(one_year):
    again = synthetic_weather(seed=0)
    for k in SERIES:
        np.testing.assert_array_equal(np.asarray(getattr(again, k)), np.asarray(getattr(one_year, k)))
    by_key = synthetic_weather(seed=jax.random.key(0))
    np.testing.assert_array_equal(np.asarray(by_key.t_out), np.asarray(one_year.t_out))


def test_different_seeds_differ(one_year):
    other = synthetic_weather(seed=1)
    for k in SERIES:
        a, b = np.asarray(getattr(one_year, k)), np.asarray(getattr(other, k))
        assert not np.allclose(a, b), k
    # ...as whole years, not only hour by hour: their daily irradiation differs day after day
    g0, g1 = (np.asarray(w.ghi).reshape(-1, 24).sum(axis=1) for w in (one_year, other))
    assert np.mean(np.abs(g1 - g0) > 0.05 * g0) > 0.5


def test_no_day_repeats(five_years):
    w = five_years
    days = np.concatenate([np.asarray(w.ghi).reshape(-1, 24), np.asarray(w.t_out).reshape(-1, 24)], axis=1)
    assert np.unique(days, axis=0).shape[0] == days.shape[0]


def test_core_jits_and_vmaps_over_keys(one_year):
    """`generate_weather` is the jitted core; vmap over keys gives the seeds' weathers."""
    grid = synthetic_grid(BARCELONA, 1)
    keys = jnp.stack([jax.random.key(0), jax.random.key(1)])
    w = jax.vmap(lambda k: generate_weather(k, BARCELONA_CLIMATE, BARCELONA, grid))(keys)
    assert w.t_out.shape == (2, 8760) and w.start_s == one_year.start_s and w.step_s == 3600.0
    seed1 = synthetic_weather(seed=1)
    for k in SERIES:
        # batched and single draws compile to different programs: rounding-level differences
        assert_allclose(getattr(w, k)[0], getattr(one_year, k), rtol=1e-9, atol=1e-9, err_msg=k)
        assert_allclose(getattr(w, k)[1], getattr(seed1, k), rtol=1e-9, atol=1e-9, err_msg=k)


# ---------------------------------------------------------------------------
# Physics
# ---------------------------------------------------------------------------
def test_series_are_finite_and_physical(five_years):
    """Every series finite and in Barcelona's physical range; humidity and the diffuse split consistent."""
    w = five_years
    series = {k: np.asarray(getattr(w, k)) for k in SERIES}
    for k, v in series.items():
        assert v.dtype == np.float64 and v.shape == (w.n_steps,) and np.all(np.isfinite(v)), k
    ghi, dni, dhi = series["ghi"], series["dni"], series["dhi"]
    assert ghi.min() >= 0 and dni.min() >= 0 and dhi.min() >= 0
    # the beam cannot exceed its extraterrestrial value; the diffuse part is a share of the global
    days, _ = calendar.split_days(w.times_s() - 0.5 * w.step_s)
    assert np.all(dni <= np.asarray(extraterrestrial_normal(jnp.asarray(days))))
    assert np.all(dhi <= ghi + 1e-9)
    # no beam (sun below 3 deg of elevation, or night): all of the global irradiance is diffuse
    no_beam = dni == 0
    assert 0.4 < no_beam.mean() < 0.6 and np.all(dhi[no_beam] == ghi[no_beam])
    # El Prat records: -10 .. 39 degC; hour-to-hour changes of a few K at most
    t_out = series["t_out"]
    assert -10.0 < t_out.min() and t_out.max() < 39.0
    assert np.abs(np.diff(t_out)).max() < 5.0
    # the dew point stays below the temperature (a soft floor on the depression): never saturated
    rh = series["rh"]
    assert 3.0 <= rh.min() and rh.max() < 100.0
    wind = series["wind"]
    assert wind.min() >= 0.0 and wind.max() < 40.0


def test_irradiance_is_physical(five_years, five_clear_sky):
    w = five_years
    ghi, dni, dhi = (np.asarray(getattr(w, k)) for k in ("ghi", "dni", "dhi"))
    cs = five_clear_sky
    night = cs == 0.0
    assert night.mean() > 0.4
    assert np.all(ghi[night] == 0) and np.all(dni[night] == 0) and np.all(dhi[night] == 0)
    # hourly: GHI is the hourly clear-sky index, in [KC_MIN, KC_MAX], times clear sky
    assert np.all(ghi <= KC_MAX * cs + 1e-9) and np.all(ghi >= KC_MIN * cs - 1e-9)
    k_d = ghi.reshape(-1, 24).sum(axis=1) / cs.reshape(-1, 24).sum(axis=1)
    assert k_d.max() <= K_MAX
    assert dni.max() < 1100.0
    # closure ghi = dhi + dni cos z where the sun is well up (cos z of the hour's midpoint
    # vs the hour's mean cos z used by the generator: < 1 % apart there)
    z = _midpoint_zenith(w)
    up = z < 70.0
    assert_allclose((dhi + dni * np.cos(np.deg2rad(z)))[up], ghi[up], rtol=0.02, atol=2.0)


def test_temperature_and_humidity_cycles(five_years, five_clear_sky):
    w = five_years
    feb = w.datetimes().astype("datetime64[M]").astype(int) % 12 == 1
    T = np.asarray(w.t_out)
    profile = T[feb].reshape(-1, 24).mean(axis=0)  # column j: stamp (j + 1):00
    assert 5 <= np.argmin(profile) + 1 <= 9  # near sunrise (08:10-07:30 local standard time in February)
    assert 13 <= np.argmax(profile) + 1 <= 16
    # RH falls as the temperature rises within the day
    t_dev = T.reshape(-1, 24) - T.reshape(-1, 24).mean(axis=1, keepdims=True)
    rh = np.asarray(w.rh).reshape(-1, 24)
    rh_dev = rh - rh.mean(axis=1, keepdims=True)
    assert np.corrcoef(t_dev.ravel(), rh_dev.ravel())[0, 1] < -0.6
    # amplitude grows with the daily clear-sky index
    cs = five_clear_sky.reshape(-1, 24).sum(axis=1)
    k = np.asarray(w.ghi).reshape(-1, 24).sum(axis=1) / cs
    amp = np.ptp(T.reshape(-1, 24), axis=1)
    assert np.corrcoef(k, amp)[0, 1] > 0.3
    wind = np.asarray(w.wind)
    assert wind.min() >= 0 and 2.5 < wind.mean() < 4.5


def test_finer_step_keeps_the_hours(one_year):
    fine = synthetic_weather(step_s=900.0)
    fine.validate()
    assert fine.n_steps == 4 * 8760 and fine.step_s == 900.0
    assert str(fine.datetimes()[0]) == "2017-01-01T00:15:00"
    # each hour keeps its irradiation; states agree at the full hours
    for k in ("ghi",):
        assert_allclose(np.asarray(getattr(fine, k)).reshape(-1, 4).mean(axis=1), getattr(one_year, k),
                        rtol=1e-9, atol=1e-9)
    for k in ("t_out", "rh", "wind"):
        assert_allclose(np.asarray(getattr(fine, k))[3::4], getattr(one_year, k), rtol=1e-9, atol=1e-9,
                        err_msg=k)
    # zero while the sun is down at the finer resolution too
    cs = np.asarray(clear_sky_ghi(fine, LINKE))
    assert np.all(np.asarray(fine.ghi)[cs == 0] == 0)
    # the diffuse split follows the finer geometry: closure at each quarter hour
    z = _midpoint_zenith(fine)
    up = z < 70.0
    g, d, b = (np.asarray(getattr(fine, k)) for k in ("ghi", "dhi", "dni"))
    assert_allclose((d + b * np.cos(np.deg2rad(z)))[up], g[up], rtol=0.01, atol=1.0)


def test_ineichen_matches_pvlib():
    pvlib = pytest.importorskip("pvlib")
    z = np.linspace(0.0, 89.5, 60)
    tl = np.linspace(2.0, 5.0, 60)
    i0 = np.full(60, 1380.0)
    am = pvlib.atmosphere.get_absolute_airmass(pvlib.atmosphere.get_relative_airmass(z, "kastenyoung1989"),
                                               pvlib.atmosphere.alt2pres(6.0))
    ref = pvlib.clearsky.ineichen(z, am, tl, altitude=6.0, dni_extra=i0)["ghi"]
    ours = jax.jit(ineichen_ghi)(jnp.asarray(z), jnp.asarray(i0), jnp.asarray(tl), 6.0)
    assert_allclose(ours, ref, rtol=1e-9)


def test_clear_sky_reaches_the_noted_totals(one_year):
    # calibration note, section 1: pvlib Ineichen with its Linke climatology, mid-month
    # daily clear-sky GHI 2.44 / 3.52 / 4.98 / 6.50 kWh/m2 (Jan-Apr)
    cs = np.asarray(clear_sky_ghi(one_year, LINKE)).reshape(-1, 24).sum(axis=1) / 1000.0
    for day, ref in ((14, 2.44), (45, 3.52), (73, 4.98), (104, 6.50)):
        assert_allclose(cs[day], ref, rtol=0.03)  # note rounds and takes other days of the month


# ---------------------------------------------------------------------------
# Calibration against IWEC (all 12 months)
# ---------------------------------------------------------------------------
def test_statistics_oracle(iwec, iwec_stats):
    """`monthly_statistics` against a direct computation on the IWEC series."""
    month = (iwec.datetimes() - np.timedelta64(1, "s")).astype("datetime64[M]").astype(int) % 12
    T, G = np.asarray(iwec.t_out), np.asarray(iwec.ghi)
    for m in range(12):
        s = month == m
        assert_allclose(iwec_stats["t_mean_c"][m], T[s].mean())
        assert_allclose(iwec_stats["ghi_kwh_m2_day"][m], G[s].sum() / 1000.0 / (s.sum() / 24))
    assert_allclose(iwec_stats["t_mean_c"][:4], [8.2, 9.4, 11.1, 13.1], atol=0.06)  # the note's table
    assert_allclose(iwec_stats["ghi_kwh_m2_day"][:4], [1.92, 2.72, 3.68, 4.96], atol=0.006)


def test_monthly_means_meet_iwec(five_stats, iwec_stats):
    s, t = five_stats, iwec_stats
    assert np.all(np.abs(s["t_mean_c"] - t["t_mean_c"]) < 0.5), s["t_mean_c"] - t["t_mean_c"]
    assert np.all(np.abs(s["ghi_kwh_m2_day"] / t["ghi_kwh_m2_day"] - 1) < 0.05)
    assert np.all(np.abs(s["rh_mean"] - t["rh_mean"]) < 3.0), s["rh_mean"] - t["rh_mean"]
    assert np.all(np.abs(s["t_amp_k"] - t["t_amp_k"]) < 0.75), s["t_amp_k"] - t["t_amp_k"]
    assert np.all(np.abs(s["wind_mean_ms"] / t["wind_mean_ms"] - 1) < 0.2)


def test_one_year_is_typical(one_year, iwec_stats):
    """A single seed-year already meets the monthly targets (typical months)."""
    s, t = monthly_statistics(one_year), iwec_stats
    assert np.all(np.abs(s["t_mean_c"] - t["t_mean_c"]) < 1.0)
    assert np.all(np.abs(s["ghi_kwh_m2_day"] / t["ghi_kwh_m2_day"] - 1) < 0.10)
    assert np.all(np.abs(s["rh_mean"] - t["rh_mean"]) < 6.0)


def test_day_to_day_variability_is_iwec_like(five_stats, iwec_stats):
    # One IWEC month is a sample of ~30 days: the per-month bounds are wide, the pooled tight.
    s, t = five_stats, iwec_stats
    ratio = s["t_anom_sd_k"] / t["t_anom_sd_k"]
    assert np.all((ratio > 0.7) & (ratio < 1.4)), ratio
    assert abs(s["t_anom_sd_k"].mean() / t["t_anom_sd_k"].mean() - 1) < 0.1
    assert np.all(np.abs(s["t_anom_lag1"] - t["t_anom_lag1"]) < 0.3)
    assert abs(s["t_anom_lag1_all"] - t["t_anom_lag1_all"]) < 0.08
    assert np.all(np.abs(s["k_mean"] - t["k_mean"]) < 0.03)
    assert np.all(np.abs(s["k_sd"] - t["k_sd"]) < 0.07)
    assert abs(s["k_sd_all"] - t["k_sd_all"]) < 0.02
    assert abs(s["k_lag1_all"] - t["k_lag1_all"]) < 0.08
    assert np.all(np.abs(s["clear_frac"] - t["clear_frac"]) < 0.2)
    assert abs(s["clear_frac"].mean() - t["clear_frac"].mean()) < 0.05
    assert np.all(np.abs(s["overcast_frac"] - t["overcast_frac"]) < 0.15)
    assert abs(s["overcast_frac"].mean() - t["overcast_frac"].mean()) < 0.04


def test_custom_climate_is_used():
    warm = dataclasses.replace(BARCELONA_CLIMATE, t_mean_c=BARCELONA_CLIMATE.t_mean_c + 2.0)
    a, b = synthetic_weather(), synthetic_weather(climate=warm)
    assert_allclose(np.mean(b.t_out) - np.mean(a.t_out), 2.0, atol=0.01)


@pytest.mark.parametrize("changes, name", [
    (dict(t_mean_c=BARCELONA_CLIMATE.t_mean_c[:11]), "t_mean_c"),
    (dict(p_clear=BARCELONA_CLIMATE.p_clear + 0.5), "p_clear"),
    (dict(linke=np.full(12, np.nan)), "linke"),
    (dict(kc_rho=1.0), "kc_rho"),
    (dict(wind_shape=0.0), "wind_shape"),
    (dict(t_noise_sd_k=-0.1), "t_noise_sd_k"),
])
def test_climate_refuses_values_outside_the_model(changes, name):
    with pytest.raises(ValueError, match=f"SyntheticClimate.{name}"):
        BARCELONA_CLIMATE.replace(**changes)


# ---------------------------------------------------------------------------
# Arguments
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, name", [
    (dict(location="madrid"), "location"),
    (dict(location=BARCELONA), "location"),
    (dict(seed=-1), "seed"),
    (dict(seed=1.5), "seed"),
    (dict(years=0), "years"),
    (dict(years=2.0), "years"),
    (dict(start_year=1800), "start_year"),
    (dict(step_s=7.0), "step_s"),
    (dict(step_s=1000.0), "step_s"),
    (dict(step_s=7200.0), "step_s"),
    (dict(step_s=-900.0), "step_s"),
    (dict(step_s="hourly"), "step_s"),
    (dict(n_candidates=0), "n_candidates"),
    (dict(seed=jnp.asarray(3)), "seed"),
])
def test_bad_arguments(kwargs, name):
    with pytest.raises(ValueError, match=name):
        synthetic_weather(**kwargs)


def test_unknown_location_lists_the_known_ones():
    with pytest.raises(ValueError, match="barcelona"):
        synthetic_weather("paris")
    assert synthetic_weather(" Barcelona ", years=1).n_steps == 8760
