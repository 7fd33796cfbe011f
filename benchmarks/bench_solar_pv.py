"""Benchmark: a year of PV power at 3-minute steps, jbc (JAX) against pvlib.

The chain, the same on both sides: solar position (jbc: Meeus + VSOP87
perturbations; pvlib: NREL SPA ``nrel_numpy``) at interval midpoints,
extraterrestrial irradiance, Perez plane-of-array irradiance, SAPM cell
temperature, PVWatts DC with 14 % losses and the PVWatts inverter, for the
paper's array (`jbc.sims.pv.PAPER_PV`). Input: pvlib's Greensboro TMY3 year
resampled to 3 minutes (175,200 points) with `Weather.resample`.

jbc is timed after compilation (the first call, with tracing and
compilation, is reported apart) through its front door `pv_power` (input
validation, host-side split of the time stamps, then its jitted stages), and
also as one jitted program of the same chain, the way it runs inside a
user's ``jit``: on CPU that is slower, because XLA:CPU recomputes shared
intermediates in every fusion that reads them. Both answers are checked
against pvlib before anything is timed.
Run: ``python benchmarks/bench_solar_pv.py``.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def _load_weather():
    import jax.numpy as jnp
    import pandas as pd
    import pvlib

    from jbc.sims.weather import Location, Weather

    path = os.path.join(os.path.dirname(pvlib.__file__), "data", "723170TYA.CSV")
    df, meta = pvlib.iotools.read_tmy3(path, map_variables=True, coerce_year=1990)
    loc = Location(meta["latitude"], meta["longitude"], meta["altitude"], utc_offset_h=meta["TZ"])
    t0 = (df.index[0] - pd.Timestamp("1970-01-01", tz="UTC")).total_seconds()
    col = lambda k: jnp.asarray(df[k].to_numpy(np.float64))  # noqa: E731
    hourly = Weather(ghi=col("ghi"), dni=col("dni"), dhi=col("dhi"), t_out=col("temp_air"),
                     rh=col("relative_humidity"), wind=col("wind_speed"), location=loc,
                     start_s=float(t0), step_s=3600.0)
    return hourly.resample(180.0)


def _pvlib_chain(index_mid, loc, dni, ghi, dhi, t_air, wind):
    """pvlib's chain for PAPER_PV: returns AC power in kW."""
    import pvlib

    pos = pvlib.solarposition.get_solarposition(index_mid, loc.latitude_deg, loc.longitude_deg,
                                                altitude=loc.elevation_m, method="nrel_numpy")
    dni_extra = pvlib.irradiance.get_extra_radiation(index_mid).to_numpy()
    airmass = pvlib.atmosphere.get_relative_airmass(pos["apparent_zenith"].to_numpy())
    poa = pvlib.irradiance.get_total_irradiance(
        40.0, 180.0, pos["zenith"].to_numpy(), pos["azimuth"].to_numpy(), dni, ghi, dhi,
        dni_extra=dni_extra, airmass=airmass, albedo=0.2, model="perez")
    t_cell = pvlib.temperature.sapm_cell(poa["poa_global"], t_air, wind, a=-3.56, b=-0.075, deltaT=3)
    p_dc = pvlib.pvsystem.pvwatts_dc(poa["poa_global"], t_cell, 10800.0, -0.0037) * (1.0 - 0.14)
    return pvlib.inverter.pvwatts(p_dc, 10800.0, eta_inv_nom=0.96) / 1000.0, pos, poa


def _median_time(fn, repeats: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), times


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats-jbc", type=int, default=20)
    parser.add_argument("--repeats-pvlib", type=int, default=5)
    args = parser.parse_args(argv)

    import warnings

    import jax

    jax.config.update("jax_enable_x64", True)
    # pvlib 0.16 calls DatetimeIndex.dayofyear, which pandas 3 deprecates.
    warnings.filterwarnings("ignore", message=".*dayofyear is deprecated")
    import jax.numpy as jnp
    import pandas as pd

    from jbc import calendar
    from jbc.sims import pv, solar

    w = _load_weather()
    n = w.n_steps
    t_mid = w.times_s() - 0.5 * w.step_s
    index_mid = pd.to_datetime(np.rint(t_mid).astype("int64"), unit="s", utc=True)
    dni, ghi, dhi, t_air, wind = (np.asarray(getattr(w, k)) for k in ("dni", "ghi", "dhi", "t_out", "wind"))
    system, sky = pv.PAPER_PV, solar.Perez()

    def run_jbc():
        """The front door: validation, host time split, solar position, PV chain."""
        return pv.pv_power(system, w, sky=sky).block_until_ready()

    @jax.jit
    def one_program(system, location, days, seconds, dni, ghi, dhi, t_air, wind):
        position = solar.solar_position(location, days, seconds)
        dni_extra = solar.extraterrestrial_normal(days)
        return pv.pv_ac_power_kw(system, position, dni, ghi, dhi, t_air, wind, dni_extra, sky=sky)

    def run_jbc_one_program():
        """The same chain traced into one jitted program (as inside a user's jit)."""
        days, seconds = calendar.split_days(t_mid)
        return one_program(system, w.location, days, seconds, w.dni, w.ghi, w.dhi, w.t_out,
                           w.wind).block_until_ready()

    t0 = time.perf_counter()
    p_jbc = np.asarray(run_jbc())  # first call: tracing and compilation of its jitted stages
    first_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    run_jbc_one_program()
    first_one_s = time.perf_counter() - t0
    p_ref, pos, poa = _pvlib_chain(index_mid, w.location, dni, ghi, dhi, t_air, wind)

    # Check the answers agree before timing anything.
    mask = (poa["poa_global"] > 50.0) & (pos["zenith"].to_numpy() < 85.0)
    rel = np.abs(p_jbc[mask] - p_ref[mask]) / p_ref[mask]
    abs_err = np.abs(p_jbc - np.nan_to_num(p_ref))
    one_err = np.abs(np.asarray(run_jbc_one_program()) - p_jbc).max()
    print(f"points: {n:,} (3-minute steps, one year), PAPER_PV, Perez sky, SAPM, PVWatts DC + inverter")
    print(f"agreement: max relative AC error {rel.max():.2e} on {mask.sum():,} points with "
          f"POA > 50 W/m2 and zenith < 85 deg; max absolute {abs_err.max() * 1e3:.3f} W over all points")
    if rel.max() > 0.01 or one_err > 1e-9:
        raise SystemExit("jbc and pvlib disagree by more than 1 %: not timing")

    t_jbc, _ = _median_time(run_jbc, args.repeats_jbc)
    t_one, _ = _median_time(run_jbc_one_program, args.repeats_jbc)
    t_pvlib, _ = _median_time(lambda: _pvlib_chain(index_mid, w.location, dni, ghi, dhi, t_air, wind),
                              args.repeats_pvlib)
    print(f"jbc first call (trace + compile + run): pv_power {first_s:.3f} s, "
          f"one program {first_one_s:.3f} s")
    print(f"jbc pv_power          median of {args.repeats_jbc}: {t_jbc * 1e3:8.1f} ms")
    print(f"jbc one jitted program median of {args.repeats_jbc}: {t_one * 1e3:8.1f} ms")
    print(f"pvlib                 median of {args.repeats_pvlib}: {t_pvlib * 1e3:8.1f} ms")
    print(f"ratio pvlib / jbc pv_power: {t_pvlib / t_jbc:.1f}x (one program: {t_pvlib / t_one:.1f}x)")


if __name__ == "__main__":
    main()
