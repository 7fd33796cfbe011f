"""PV chain vs pvlib on the Greensboro TMY3 year, plus jit/vmap/grad/dtype and validation."""

from __future__ import annotations

import dataclasses
import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbc import calendar
from jbc.sims import pv, solar
from jbc.sims.pv import (ENERGYPLUS_PV, PAPER_PV, FaimanTemperature, PVSystem, PVWattsDC,
                         PVWattsInverter, SapmTemperature)
from jbc.sims.solar import HayDavies, Perez
from jbc.sims.weather import Location, Weather
from tests.helpers import assert_allclose

pvlib = pytest.importorskip("pvlib")
pd = pytest.importorskip("pandas")

AC_RTOL = 0.01  # the brief's bound; the chains agree to ~1e-5 (solar position differences)


def _posix(index) -> np.ndarray:
    return (index - pd.Timestamp("1970-01-01", tz="UTC")).total_seconds().to_numpy()


@functools.lru_cache(maxsize=None)
def _tmy3():
    path = os.path.join(os.path.dirname(pvlib.__file__), "data", "723170TYA.CSV")
    df, meta = pvlib.iotools.read_tmy3(path, map_variables=True, coerce_year=1990)
    loc = Location(meta["latitude"], meta["longitude"], meta["altitude"], utc_offset_h=meta["TZ"],
                   name="Greensboro")
    col = lambda k: jnp.asarray(df[k].to_numpy(np.float64))  # noqa: E731
    w = Weather(ghi=col("ghi"), dni=col("dni"), dhi=col("dhi"), t_out=col("temp_air"),
                rh=col("relative_humidity"), wind=col("wind_speed"), location=loc,
                start_s=float(_posix(df.index[:1])[0]), step_s=3600.0)
    return df, w


def _pvlib_chain(df, loc, tilt, azimuth, model):
    """pvlib's chain with the same conventions: sun at interval midpoints, UTC day of year."""
    mid = df.index - pd.Timedelta(minutes=30)
    pos = pvlib.solarposition.get_solarposition(mid, loc.latitude_deg, loc.longitude_deg,
                                                altitude=loc.elevation_m, method="nrel_numpy")
    poa = pvlib.irradiance.get_total_irradiance(
        tilt, azimuth, pos["zenith"].to_numpy(), pos["azimuth"].to_numpy(), df["dni"].to_numpy(),
        df["ghi"].to_numpy(), df["dhi"].to_numpy(),
        dni_extra=pvlib.irradiance.get_extra_radiation(mid.tz_convert("UTC").day_of_year.to_numpy()),
        airmass=pvlib.atmosphere.get_relative_airmass(pos["apparent_zenith"]).to_numpy(),
        albedo=0.2, model=model)
    return pos, poa


def _week(w: Weather, start: int = 24 * 180, n: int = 24 * 7) -> Weather:
    return w.isel(start, start + n)


# ---------------------------------------------------------------------------
# Against pvlib
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("sky, model", [(Perez(), "perez"), (HayDavies(), "haydavies")])
def test_paper_pv_ac_vs_pvlib(sky, model):
    df, w = _tmy3()
    s = PAPER_PV
    pos, poa = _pvlib_chain(df, w.location, 40.0, 180.0, model)
    t_cell = pvlib.temperature.sapm_cell(poa["poa_global"], df["temp_air"].to_numpy(),
                                         df["wind_speed"].to_numpy(), a=-3.56, b=-0.075, deltaT=3)
    p_dc = pvlib.pvsystem.pvwatts_dc(poa["poa_global"], t_cell, 10800.0, -0.0037) * (1 - 0.14)
    p_ac = pvlib.inverter.pvwatts(p_dc, 10800.0, eta_inv_nom=0.96) / 1000.0
    ours = np.asarray(pv.pv_power(s, w, sky=sky))
    mask = (poa["poa_global"] > 50.0) & (pos["zenith"].to_numpy() < 85.0)
    assert mask.sum() > 2000
    assert_allclose(ours[mask], p_ac[mask], rtol=AC_RTOL)
    # Everywhere: within 1 % of the rating (night, dawn, dusk included).
    assert np.abs(ours - np.nan_to_num(p_ac)).max() < 0.01 * 10.8
    assert np.all(ours >= 0) and ours.max() <= 0.96 * 10.8


def test_energyplus_pv_vs_pvlib_poa():
    df, w = _tmy3()
    pos, poa = _pvlib_chain(df, w.location, 32.0, 180.0, "perez")
    p_ac = 0.95 * 58.1 * 0.158 * poa["poa_global"] / 1000.0
    ours = np.asarray(pv.pv_power(ENERGYPLUS_PV, w, sky=Perez()))
    mask = (poa["poa_global"] > 50.0) & (pos["zenith"].to_numpy() < 85.0)
    assert_allclose(ours[mask], p_ac[mask], rtol=AC_RTOL)


def test_cell_temperature_vs_pvlib():
    rng = np.random.default_rng(0)
    g, ta, v = rng.uniform(0, 1200, 500), rng.uniform(-20, 45, 500), rng.uniform(0, 15, 500)
    assert_allclose(SapmTemperature().cell_temperature_c(g, ta, v),
                    pvlib.temperature.sapm_cell(g, ta, v, a=-3.56, b=-0.075, deltaT=3))
    gg = SapmTemperature(a=-3.47, b=-0.0594, delta_t_c=3.0)
    assert_allclose(gg.cell_temperature_c(g, ta, v), pvlib.temperature.sapm_cell(g, ta, v, -3.47, -0.0594, 3))
    assert_allclose(FaimanTemperature().cell_temperature_c(g, ta, v), pvlib.temperature.faiman(g, ta, v))
    assert_allclose(FaimanTemperature(20.0, 5.0).cell_temperature_c(g, ta, v),
                    pvlib.temperature.faiman(g, ta, v, u0=20.0, u1=5.0))


def test_dc_and_inverter_vs_pvlib():
    rng = np.random.default_rng(1)
    g, tc = rng.uniform(0, 1300, 500), rng.uniform(-20, 75, 500)
    dc = PVWattsDC(pdc0_kw=5.0, gamma_pdc_per_k=-0.004, losses=0.0)
    assert_allclose(dc.dc_power_kw(g, tc), pvlib.pvsystem.pvwatts_dc(g, tc, 5000.0, -0.004) / 1000.0)
    p_dc = np.concatenate([rng.uniform(0, 6.0, 500), [0.0, 1e-4, 5.5, 7.0]])  # kW, with clipping
    inv = PVWattsInverter(pdc0_kw=5.0, eta_inv_nom=0.96)
    assert_allclose(inv.ac_power_kw(p_dc), pvlib.inverter.pvwatts(p_dc * 1e3, 5000.0, 0.96) / 1e3, atol=1e-12)


# ---------------------------------------------------------------------------
# Transformations
# ---------------------------------------------------------------------------
def test_pv_power_jit_matches_eager():
    _, w = _tmy3()
    wk = _week(w)
    eager = pv.pv_power(PAPER_PV, wk)
    f = jax.jit(pv.pv_power)
    jitted = f(PAPER_PV, wk)
    # A second call on new data of the same shape reuses the compiled program.
    f(PAPER_PV.replace(surface_tilt_deg=30.0), dataclasses.replace(wk, ghi=wk.ghi * 0.5))
    assert f._cache_size() == 1
    # float32 small corrections inside solar_position: fusion order moves the last bits
    assert_allclose(jitted, eager, rtol=1e-6, atol=1e-9)


def _stack(trees):
    return jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v, jnp.float64) for v in x]), *trees)


def _inputs(wk: Weather):
    pos = solar.weather_solar_position(wk)
    days, _ = calendar.split_days(wk.times_s() - wk.step_s / 2)
    return pos, solar.extraterrestrial_normal(days)


def test_vmap_over_systems_matches_loop():
    _, w = _tmy3()
    wk = _week(w)
    pos, e0 = _inputs(wk)
    systems = [PAPER_PV,
               PAPER_PV.replace(surface_tilt_deg=20.0, surface_azimuth_deg=135.0),
               PAPER_PV.replace(surface_tilt_deg=90.0, surface_azimuth_deg=250.0,
                                dc=PVWattsDC(pdc0_kw=4.0, gamma_pdc_per_k=-0.005, losses=0.1),
                                inverter=PVWattsInverter(pdc0_kw=3.5))]

    def f(s):
        return pv.pv_chain(s, pos, wk.dni, wk.ghi, wk.dhi, wk.t_out, wk.wind, e0, sky=Perez()).p_ac_kw

    batched = jax.vmap(f)(_stack(systems))
    via_pv_power = jax.vmap(lambda s: pv.pv_power(s, wk))(_stack(systems))
    for i, s in enumerate(systems):
        assert_allclose(batched[i], f(s), rtol=1e-12, atol=1e-12)
        assert_allclose(via_pv_power[i], pv.pv_power(s, wk), rtol=1e-12, atol=1e-12)


def test_vmap_over_locations_matches_loop():
    _, w = _tmy3()
    wk = _week(w)
    # Stacked locations share their static fields (utc_offset_h, name).
    sites = [dataclasses.replace(w.location, latitude_deg=lat, longitude_deg=lon, elevation_m=el)
             for lat, lon, el in ((36.1, -79.95, 273.0), (41.28, 2.07, 6.0), (-33.9, 151.2, 50.0))]
    at = lambda loc: pv.pv_power(PAPER_PV, dataclasses.replace(wk, location=loc))  # noqa: E731
    batched = jax.vmap(at)(_stack(sites))
    for i, loc in enumerate(sites):
        # float32 corrections inside solar_position: batching may reorder their last bits
        assert_allclose(batched[i], at(loc), rtol=1e-6, atol=1e-9)


def _central_fd(f, x, h):
    return (f(x + h) - f(x - h)) / (2 * h)


def test_grad_vs_finite_differences():
    _, w = _tmy3()
    wk = _week(w, n=48)
    pos, e0 = _inputs(wk)
    sky = HayDavies()  # smooth in dni/dhi (Perez has piecewise-constant clearness bins)

    def total(dni, ghi, t_out, tilt, pdc0):
        s = PAPER_PV.replace(surface_tilt_deg=tilt,
                             dc=dataclasses.replace(PAPER_PV.dc, pdc0_kw=pdc0),
                             inverter=dataclasses.replace(PAPER_PV.inverter, pdc0_kw=pdc0))
        return jnp.sum(pv.pv_chain(s, pos, dni, ghi, wk.dhi, t_out, wk.wind, e0, sky=sky).p_ac_kw)

    args = (wk.dni, wk.ghi, wk.t_out, 40.0, 10.8)
    grads = jax.jit(jax.grad(total, argnums=(0, 1, 2, 3, 4)))(*args)
    total = jax.jit(total)
    rng = np.random.default_rng(0)
    for k, h in ((0, 1e-3), (1, 1e-3), (2, 1e-4), (3, 1e-5), (4, 1e-6)):
        if np.ndim(args[k]):  # directional derivative along a random direction
            u = jnp.asarray(rng.standard_normal(np.shape(args[k])))
            fd = _central_fd(lambda e: total(*[a + e * u if i == k else a for i, a in enumerate(args)]),
                             0.0, h)
            ad = jnp.vdot(grads[k], u)
        else:
            fd = _central_fd(lambda e: total(*[a + e if i == k else a for i, a in enumerate(args)]), 0.0, h)
            ad = grads[k]
        assert abs(float(ad)) > 1e-6, k
        assert_allclose(ad, fd, rtol=1e-5, atol=1e-7, err_msg=f"argument {k}")


@pytest.mark.parametrize("sky", [HayDavies(), Perez()])  # all three skies: test_solar.py
def test_no_nan_gradients_at_night(sky):
    _, w = _tmy3()
    wk = _week(w, start=24 * 10, n=24)  # a winter day: mostly night, sun below the horizon
    pos, e0 = _inputs(wk)
    assert np.any(np.asarray(pos.zenith_deg) > 90) and np.any(np.asarray(pos.zenith_deg) < 90)

    def total(dni, ghi, dhi, t_out, system):
        return jnp.sum(pv.pv_chain(system, pos, dni, ghi, dhi, t_out, wk.wind, e0, sky=sky).p_ac_kw)

    g = jax.jit(jax.grad(total, argnums=(0, 1, 2, 3, 4)))(wk.dni, wk.ghi, wk.dhi, wk.t_out, PAPER_PV)
    for leaf in jax.tree_util.tree_leaves(g):
        assert np.all(np.isfinite(np.asarray(leaf)))


def test_float32_in_float32_out():
    _, w = _tmy3()
    wk = _week(w)
    w32 = dataclasses.replace(wk, **{k: v.astype(jnp.float32) for k, v in wk.series().items()})
    p32 = pv.pv_power(PAPER_PV, w32)
    assert p32.dtype == jnp.float32
    assert_allclose(p32, pv.pv_power(PAPER_PV, wk), rtol=1e-4, atol=1e-4)  # float32 rounding


# ---------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------
def test_bad_weather_raises():
    _, w = _tmy3()
    wk = _week(w)
    with pytest.raises(ValueError, match="Weather.ghi"):
        pv.pv_power(PAPER_PV, dataclasses.replace(wk, ghi=wk.ghi.at[3].set(jnp.nan)))
    with pytest.raises(ValueError, match="Weather.dni"):
        pv.pv_power(PAPER_PV, dataclasses.replace(wk, dni=wk.dni[:-1]))
    with pytest.raises(ValueError, match="wind"):
        pv.pv_power(PAPER_PV, dataclasses.replace(wk, wind=None))
    with pytest.raises(ValueError, match="wind_m_s"):
        pv.pv_power(PAPER_PV, wk, wind_m_s=jnp.ones(5))
    assert pv.pv_power(PAPER_PV, dataclasses.replace(wk, wind=None), wind_m_s=1.0).shape == (wk.n_steps,)


@pytest.mark.parametrize("make, field", [
    (lambda: PAPER_PV.replace(surface_tilt_deg=95.0), "PVSystem.surface_tilt_deg"),
    (lambda: PAPER_PV.replace(surface_tilt_deg=float("nan")), "PVSystem.surface_tilt_deg"),
    (lambda: PAPER_PV.replace(surface_azimuth_deg=-10.0), "PVSystem.surface_azimuth_deg"),
    (lambda: PAPER_PV.replace(albedo=1.5), "PVSystem.albedo"),
    (lambda: PAPER_PV.replace(dc=PVWattsDC(pdc0_kw=-1.0)), "PVWattsDC.pdc0_kw"),
    (lambda: PAPER_PV.replace(dc=PVWattsDC(losses=1.0)), "PVWattsDC.losses"),
    (lambda: PAPER_PV.replace(inverter=PVWattsInverter(eta_inv_nom=1.2)), "PVWattsInverter.eta_inv_nom"),
    (lambda: PAPER_PV.replace(temperature=FaimanTemperature(u0=0.0)), "FaimanTemperature.u0"),
    (lambda: ENERGYPLUS_PV.replace(dc=pv.SimpleDC(efficiency=0.0)), "SimpleDC.efficiency"),
    (lambda: PAPER_PV.replace(dc=PVWattsInverter()), "PVSystem.dc: expected a model with dc_power_kw"),
])
def test_bad_system_raises(make, field):
    # Refused where it is built (`__check_init__`), before pv_power sees it.
    _, w = _tmy3()
    with pytest.raises(ValueError, match=field):
        pv.pv_power(make(), _week(w, n=24))


def test_system_rebuilt_from_leaves_is_validated_by_pv_power():
    _, w = _tmy3()
    flat, treedef = jax.tree_util.tree_flatten_with_path(PAPER_PV)
    leaves = [-x if jax.tree_util.keystr(path) == ".surface_tilt_deg" else x for path, x in flat]
    flipped = jax.tree_util.tree_unflatten(treedef, leaves)  # no __init__, no checks
    with pytest.raises(ValueError, match="PVSystem.surface_tilt_deg"):
        pv.pv_power(flipped, _week(w, n=24))
    nested = PAPER_PV.replace(inverter=jax.tree_util.tree_map(lambda x: 2.0 * x, PAPER_PV.inverter))
    with pytest.raises(ValueError, match="PVWattsInverter.eta_inv_nom"):
        pv.pv_power(nested, _week(w, n=24))


def test_not_a_system_raises():
    _, w = _tmy3()
    with pytest.raises(ValueError, match="system"):
        pv.pv_power({"tilt": 30.0}, _week(w, n=24))


def test_model_classes_have_distinct_treedefs():
    # Same leaf count (4), different classes: they must never share a jit-cache entry.
    ts = jax.tree_util.tree_structure
    assert ts(SapmTemperature()) != ts(PVWattsDC())
    assert ts(FaimanTemperature()) != ts(pv.SimpleDC())
    assert ts(PAPER_PV) != ts(ENERGYPLUS_PV)
    assert ts(PAPER_PV) == ts(PAPER_PV.replace(surface_tilt_deg=10.0))


def test_defaults():
    assert PAPER_PV.dc.pdc0_kw == 10.8 and PAPER_PV.surface_tilt_deg == 40.0
    assert PAPER_PV.surface_azimuth_deg == 180.0 and PAPER_PV.inverter.eta_inv_nom == 0.96
    assert ENERGYPLUS_PV.surface_tilt_deg == 32.0 and ENERGYPLUS_PV.dc.area_m2 == 58.1
    assert isinstance(PVSystem().validate(), PVSystem)
