"""Solar geometry, decomposition and plane-of-array irradiance vs pvlib (and transformations)."""

from __future__ import annotations

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbc import calendar
from jbc.sims import solar
from jbc.sims.solar import HayDavies, Isotropic, Perez
from jbc.sims.weather import Location, Weather
from tests.helpers import assert_allclose

pvlib = pytest.importorskip("pvlib")
pd = pytest.importorskip("pandas")

# Solar position: the brief's bound vs NREL SPA (our algorithm reaches ~0.001 deg).
ANGLE_TOL_DEG = 0.05
# POA: within 1 % on points with meaningful irradiance (see _meaningful).
POA_RTOL = 0.01


def _posix(index) -> np.ndarray:
    return (index - pd.Timestamp("1970-01-01", tz="UTC")).total_seconds().to_numpy()


def _utc_doy(index) -> np.ndarray:
    """UTC day of year, the convention of `extraterrestrial_normal` (and pvlib's for an index)."""
    return index.tz_convert("UTC").day_of_year.to_numpy()


@functools.lru_cache(maxsize=None)
def _tmy3(coerce_year=None):
    path = os.path.join(os.path.dirname(pvlib.__file__), "data", "723170TYA.CSV")
    df, meta = pvlib.iotools.read_tmy3(path, map_variables=True, coerce_year=coerce_year)
    loc = Location(meta["latitude"], meta["longitude"], meta["altitude"], utc_offset_h=meta["TZ"],
                   name="Greensboro")
    return df, loc


def _angle_diff(a, b):
    return np.abs((np.asarray(a, np.float64) - np.asarray(b, np.float64) + 180.0) % 360.0 - 180.0)


# ---------------------------------------------------------------------------
# Solar position
# ---------------------------------------------------------------------------
def test_spa_paper_example_point():
    # Reda and Andreas (2008), Table A5.1: Golden CO, 2003-10-17 12:30:30 -07:00,
    # 820 mbar, 11 degC; topocentric (refracted) zenith 50.11162, azimuth 194.34024.
    loc = Location(39.742476, -105.1786, 1830.14)
    t = _posix(pd.DatetimeIndex([pd.Timestamp("2003-10-17 12:30:30", tz="-07:00")]))
    p = solar.solar_position_at(loc, t, pressure_hpa=820.0, temperature_c=11.0)
    assert abs(float(p.apparent_zenith_deg[0]) - 50.11162) < 0.002
    assert abs(float(p.azimuth_deg[0]) - 194.34024) < 0.002
    assert_allclose(p.elevation_deg, 90.0 - np.asarray(p.zenith_deg))


def test_position_vs_pvlib_tmy3():
    df, loc = _tmy3()  # original per-month years (1988-2005)
    t = _posix(df.index)
    ref = pvlib.solarposition.get_solarposition(df.index, loc.latitude_deg, loc.longitude_deg,
                                                altitude=loc.elevation_m, method="nrel_numpy")
    p = solar.solar_position_at(loc, t)
    up = ref["zenith"].to_numpy() < 90
    assert np.abs(np.asarray(p.zenith_deg) - ref["zenith"].to_numpy())[up].max() < ANGLE_TOL_DEG
    assert _angle_diff(p.azimuth_deg, ref["azimuth"])[up].max() < ANGLE_TOL_DEG
    app = np.abs(np.asarray(p.apparent_zenith_deg) - ref["apparent_zenith"].to_numpy())
    assert app[up].max() < ANGLE_TOL_DEG


@pytest.mark.parametrize("lat, lon, elev", [(41.28, 2.07, 6.0), (-33.9, 151.2, 50.0), (64.8, -147.7, 130.0)])
def test_position_vs_pvlib_1950_2050(lat, lon, elev):
    rng = np.random.default_rng(0)
    t = rng.uniform(_posix(pd.DatetimeIndex(["1950-01-01"], tz="UTC"))[0],
                    _posix(pd.DatetimeIndex(["2050-12-31"], tz="UTC"))[0], 3000)
    index = pd.to_datetime(t, unit="s", utc=True)
    ref = pvlib.solarposition.get_solarposition(index, lat, lon, altitude=elev, method="nrel_numpy")
    p = solar.solar_position_at(Location(lat, lon, elev), t)
    up = ref["zenith"].to_numpy() < 90
    assert np.abs(np.asarray(p.zenith_deg) - ref["zenith"].to_numpy())[up].max() < ANGLE_TOL_DEG
    assert _angle_diff(p.azimuth_deg, ref["azimuth"])[up].max() < ANGLE_TOL_DEG


def test_position_float32_accuracy():
    df, loc = _tmy3()
    ref = pvlib.solarposition.get_solarposition(df.index, loc.latitude_deg, loc.longitude_deg,
                                                altitude=loc.elevation_m, method="nrel_numpy")
    days, secs = calendar.split_days(_posix(df.index))
    p = solar.solar_position(loc, days.astype(np.float32), secs.astype(np.float32))
    for leaf in jax.tree_util.tree_leaves(p):
        assert leaf.dtype == jnp.float32
    up = ref["zenith"].to_numpy() < 90
    assert np.abs(np.asarray(p.zenith_deg, np.float64) - ref["zenith"].to_numpy())[up].max() < ANGLE_TOL_DEG
    assert _angle_diff(p.azimuth_deg, ref["azimuth"])[up].max() < ANGLE_TOL_DEG


def test_position_vmap_over_locations_matches_loop():
    t = _posix(pd.date_range("2017-02-01", periods=48, freq="1h", tz="UTC"))
    days, secs = calendar.split_days(t)
    sites = [Location(41.28, 2.07, 6.0), Location(-33.9, 151.2, 50.0), Location(60.0, -10.0, 300.0)]
    stacked = jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v, jnp.float64) for v in x]), *sites)
    batched = jax.vmap(solar.solar_position, in_axes=(0, None, None))(stacked, days, secs)
    for i, loc in enumerate(sites):
        one = solar.solar_position(loc, days, secs)
        for a, b in zip(jax.tree_util.tree_leaves(batched), jax.tree_util.tree_leaves(one)):
            assert_allclose(a[i], b, rtol=1e-12, atol=1e-9)


def test_position_jit_matches_eager():
    t = _posix(pd.date_range("2017-06-21", periods=24, freq="1h", tz="UTC"))
    days, secs = calendar.split_days(t)
    loc = Location(41.28, 2.07, 6.0)
    eager = solar.solar_position(loc, days, secs)
    jitted = jax.jit(solar.solar_position)(loc, days, secs)
    for a, b in zip(jax.tree_util.tree_leaves(eager), jax.tree_util.tree_leaves(jitted)):
        assert_allclose(a, b, rtol=1e-12, atol=1e-9)


def test_weather_solar_position_uses_midpoints():
    step = 3600.0
    start = _posix(pd.DatetimeIndex(["2017-03-01 01:00"], tz="UTC"))[0]
    n = 24
    z = jnp.zeros(n)
    w = Weather(ghi=z, dni=z, dhi=z, t_out=z + 10.0, rh=z + 50.0, wind=z + 1.0,
                location=Location(41.28, 2.07, 6.0), start_s=start, step_s=step)
    p = solar.weather_solar_position(w)
    ref = solar.solar_position_at(w.location, w.times_s() - step / 2)
    assert_allclose(p.zenith_deg, ref.zenith_deg)
    assert_allclose(p.azimuth_deg, ref.azimuth_deg)


def test_solar_position_at_rejects_bad_time():
    loc = Location(41.28, 2.07, 6.0)
    with pytest.raises(ValueError, match="t_s"):
        solar.solar_position_at(loc, [0.0, np.nan])
    with pytest.raises(ValueError, match="t_s"):
        solar.solar_position_at(loc, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="latitude_deg"):
        solar.solar_position_at(Location(95.0, 0.0), [0.0])


# ---------------------------------------------------------------------------
# Extraterrestrial irradiance and Erbs
# ---------------------------------------------------------------------------
def test_day_of_year_matches_numpy():
    d = np.arange(-30000, 40000)
    dt = d.astype("datetime64[D]")
    doy = (dt - dt.astype("datetime64[Y]")).astype(int) + 1
    np.testing.assert_array_equal(np.asarray(solar.day_of_year(d.astype(np.float64))), doy)
    np.testing.assert_array_equal(np.asarray(solar.day_of_year(d.astype(np.float32))), doy)


@pytest.mark.filterwarnings("ignore:.*dayofyear is deprecated")  # inside pvlib, with pandas >= 3
def test_extraterrestrial_vs_pvlib():
    index = pd.date_range("1999-01-01 12:00", "2001-12-31 12:00", freq="1D", tz="UTC")
    days, _ = calendar.split_days(_posix(index))
    assert_allclose(solar.extraterrestrial_normal(days), pvlib.irradiance.get_extra_radiation(index))


def test_erbs_vs_pvlib_tmy3():
    df, loc = _tmy3()
    t = _posix(df.index)
    ref_pos = pvlib.solarposition.get_solarposition(df.index, loc.latitude_deg, loc.longitude_deg,
                                                    altitude=loc.elevation_m, method="nrel_numpy")
    ghi = df["ghi"].to_numpy(np.float64)
    # Add the edge cases: negative ghi, zenith beyond 87 deg, kt clipped at 1.
    zen = np.concatenate([ref_pos["zenith"].to_numpy(), [30.0, 88.0, 10.0, 86.9]])
    ghi = np.concatenate([ghi, [-5.0, 20.0, 1400.0, 50.0]])
    index = df.index.append(df.index[:4])
    days, _ = calendar.split_days(np.concatenate([t, t[:4]]))
    ref = pvlib.irradiance.erbs(ghi, zen, _utc_doy(index))
    dni, dhi = solar.erbs(ghi, zen, solar.extraterrestrial_normal(days))
    assert_allclose(dni, ref["dni"], atol=1e-8)
    assert_allclose(dhi, ref["dhi"], atol=1e-8)


def test_erbs_gradient_finite_at_night():
    g = jax.grad(lambda ghi: sum(jnp.sum(x) for x in solar.erbs(ghi, jnp.array([95.0, 120.0, 45.0]),
                                                                  jnp.full(3, 1361.0))))
    assert np.all(np.isfinite(np.asarray(g(jnp.array([0.0, 0.0, 300.0])))))


# ---------------------------------------------------------------------------
# Plane of array
# ---------------------------------------------------------------------------
def _meaningful(ref_poa, zenith):
    """Points where a 1 % comparison means something: POA > 50 W/m2, zenith < 85 deg."""
    return (ref_poa > 50.0) & (zenith < 85.0)


@pytest.mark.parametrize("sky, name", [(Isotropic(), "isotropic"), (HayDavies(), "haydavies"),
                                       (Perez(), "perez")])
@pytest.mark.parametrize("tilt, azimuth", [(40.0, 180.0), (90.0, 250.0)])
def test_poa_vs_pvlib_tmy3(sky, name, tilt, azimuth):
    df, loc = _tmy3(1990)
    mid = df.index - pd.Timedelta(minutes=30)  # hour-ending TMY3 means: the sun at midpoints
    t = _posix(mid)
    days, _ = calendar.split_days(t)
    ref_pos = pvlib.solarposition.get_solarposition(mid, loc.latitude_deg, loc.longitude_deg,
                                                    altitude=loc.elevation_m, method="nrel_numpy")
    dni_extra_ref = pvlib.irradiance.get_extra_radiation(_utc_doy(mid))
    airmass = pvlib.atmosphere.get_relative_airmass(ref_pos["apparent_zenith"])
    ref = pvlib.irradiance.get_total_irradiance(
        tilt, azimuth, ref_pos["zenith"], ref_pos["azimuth"], df["dni"].to_numpy(),
        df["ghi"].to_numpy(), df["dhi"].to_numpy(), dni_extra=dni_extra_ref, airmass=airmass,
        albedo=0.2, model=name)
    pos = solar.solar_position_at(loc, t)
    ours = solar.poa_irradiance(tilt, azimuth, pos, df["dni"].to_numpy(), df["ghi"].to_numpy(),
                                df["dhi"].to_numpy(), dni_extra=solar.extraterrestrial_normal(days),
                                sky=sky, albedo=0.2)
    mask = _meaningful(ref["poa_global"].to_numpy(), ref_pos["zenith"].to_numpy())
    assert mask.sum() > 1000
    for key in ("poa_global", "poa_direct", "poa_sky_diffuse", "poa_ground_diffuse"):
        r = ref[key].to_numpy()[mask]
        # components can be ~0 where the global is not: absolute slack of 1 % of the global.
        assert np.all(np.abs(np.asarray(getattr(ours, key))[mask] - r)
                      <= POA_RTOL * ref["poa_global"].to_numpy()[mask]), key
    assert_allclose(np.asarray(ours.poa_global)[mask], ref["poa_global"].to_numpy()[mask], rtol=POA_RTOL)
    aoi_ref = pvlib.irradiance.aoi(tilt, azimuth, ref_pos["zenith"], ref_pos["azimuth"]).to_numpy()
    assert np.abs(np.asarray(ours.aoi_deg) - aoi_ref)[mask].max() < ANGLE_TOL_DEG
    # The whole year stays finite and non-negative (night, dhi = 0, sun below the horizon).
    assert np.all(np.isfinite(np.asarray(ours.poa_global))) and np.all(np.asarray(ours.poa_global) >= 0)


def test_sky_models_are_leafless_pytrees_with_their_own_programs():
    skies = (Perez(), HayDavies(), Isotropic())
    assert all(jax.tree_util.tree_leaves(sky) == [] for sky in skies)
    assert len({jax.tree_util.tree_structure(sky) for sky in skies}) == 3
    # Equal by class and hashable, so a static argument works too.
    assert Perez() == Perez() and hash(Perez()) == hash(Perez()) and Perez() != HayDavies()
    pos = solar.solar_position_at(Location(41.28, 2.07), [1.5e9 + 3600 * k for k in range(4)])
    x, e0 = jnp.array([700.0, 650.0, 600.0, 550.0]), jnp.full(4, 1361.0)
    traces = []

    @jax.jit
    def sky_diffuse(sky, dni):
        traces.append(type(sky).__name__)
        return solar.poa_irradiance(30.0, 180.0, pos, dni, x, 0.3 * x, dni_extra=e0, sky=sky).poa_sky_diffuse

    results = [sky_diffuse(sky, x) for sky in (Perez(), HayDavies(), Isotropic(), Perez())]
    assert traces == ["Perez", "HayDavies", "Isotropic"]  # the second Perez reuses its program
    for sky, r in zip((Perez(), HayDavies(), Isotropic(), Perez()), results):
        eager = solar.poa_irradiance(30.0, 180.0, pos, x, x, 0.3 * x, dni_extra=e0, sky=sky).poa_sky_diffuse
        assert_allclose(r, eager)
    assert not np.allclose(results[0], results[1]) and not np.allclose(results[1], results[2])
    static = jax.jit(lambda dni, sky: solar.poa_irradiance(30.0, 180.0, pos, dni, x, 0.3 * x, dni_extra=e0,
                                                           sky=sky).poa_sky_diffuse, static_argnames="sky")
    assert_allclose(static(x, sky=HayDavies()), results[1])


def test_poa_needs_dni_extra():
    pos = solar.solar_position_at(Location(41.28, 2.07), [1.5e9])
    with pytest.raises(ValueError, match="dni_extra"):
        solar.poa_irradiance(30.0, 180.0, pos, 500.0, 600.0, 100.0, sky=Perez())


def test_poa_rejects_bad_inputs():
    pos = solar.solar_position_at(Location(41.28, 2.07), [1.5e9, 1.5e9 + 3600])
    x = jnp.array([500.0, 400.0])
    with pytest.raises(ValueError, match="surface_tilt_deg"):
        solar.poa_irradiance(190.0, 180.0, pos, x, x, x)
    with pytest.raises(ValueError, match="dhi"):
        solar.poa_irradiance(30.0, 180.0, pos, x, x, jnp.array([np.nan, 1.0]))
    with pytest.raises(ValueError, match="ghi"):
        solar.poa_irradiance(30.0, 180.0, pos, x, jnp.ones(3), x)


@pytest.mark.parametrize("sky", [Isotropic(), HayDavies(), Perez()])
def test_poa_gradients_finite_at_night_and_overhead(sky):
    # Sun below the horizon, exactly overhead, at the horizon, and normal to the plane.
    pos = solar.SolarPosition(zenith_deg=jnp.array([120.0, 0.0, 90.0, 40.0]),
                              apparent_zenith_deg=jnp.array([120.0, 0.0, 89.5, 39.99]),
                              azimuth_deg=jnp.array([0.0, 180.0, 90.0, 180.0]),
                              elevation_deg=jnp.array([-30.0, 90.0, 0.0, 50.0]))

    def f(x, tilt):
        dni, ghi, dhi = x
        out = solar.poa_irradiance(tilt, 180.0, pos, dni, ghi, dhi, dni_extra=jnp.full(4, 1361.0), sky=sky)
        return jnp.sum(out.poa_global) + jnp.sum(out.aoi_deg)

    x = (jnp.array([0.0, 800.0, 0.0, 700.0]), jnp.array([0.0, 900.0, 0.0, 600.0]),
         jnp.array([0.0, 100.0, 0.0, 100.0]))
    g = jax.grad(f, argnums=(0, 1))(x, 40.0)
    assert all(np.all(np.isfinite(np.asarray(leaf))) for leaf in jax.tree_util.tree_leaves(g))
