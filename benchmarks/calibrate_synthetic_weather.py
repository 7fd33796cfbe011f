"""Calibration of the synthetic Barcelona weather against the IWEC and TMYx files.

    python benchmarks/calibrate_synthetic_weather.py            # the calibration table
    python benchmarks/calibrate_synthetic_weather.py --fit      # re-derive the parameter table

The table compares, per calendar month, the statistics of
`monthly_statistics` (``tests/weather_stats.py``) for the IWEC file (the
paper's weather, the calibration target), the TMYx file of ``energym/``
(ISD record 1973-2017, typical months from 1977-2015: a second opinion; not
the TMYx 2003-2017 of the calibration note), the synthetic weather averaged
over ``--seeds`` seeds of one year
each, and seed 0 alone. ``--fit`` estimates the model's parameters from
IWEC (direct statistics), then moves the ones whose effect is indirect by
moment matching on simulated years, and prints the `SyntheticClimate` to
paste into ``jbc/sims/weather/climate.py``.

Needs pvlib (test extra) to read the EPW files and the paper's data files
(``jbc data fetch`` or ``$JBC_DATA``, `jbc.data`).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import jax
import numpy as np

from jbc import data
from jbc.sims.clearsky import clear_sky_ghi
from jbc.sims.weather import Weather, synthetic_weather
from jbc.sims.weather.climate import BARCELONA_CLIMATE, SyntheticClimate

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # the calibration statistics live beside the tests that check them
from weather_stats import epw_weather, monthly_statistics  # noqa: E402

ENERGYM = data.data_dir()
IWEC = ENERGYM / "ESP_Barcelona.081810_IWEC.epw"
TMYX = ENERGYM / "ESP_CT_Barcelona-El.Prat.AP.081810_TMYx.epw"
MONTHS = ("Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec")

# (statistic key, label, digits)
ROWS = (
    ("t_mean_c", "mean T (C)", 2),
    ("ghi_kwh_m2_day", "mean daily GHI (kWh/m2/d)", 2),
    ("t_anom_sd_k", "daily T anomaly sd (K)", 2),
    ("t_anom_lag1", "daily T anomaly lag-1", 2),
    ("k_mean", "daily clear-sky index mean", 3),
    ("k_sd", "daily clear-sky index sd", 3),
    ("k_lag1", "daily clear-sky index lag-1", 2),
    ("clear_frac", "clear days (K > 0.9)", 2),
    ("overcast_frac", "overcast days (K < 0.4)", 2),
    ("t_amp_k", "diurnal amplitude (K)", 2),
    ("rh_mean", "mean RH (%)", 1),
    ("wind_mean_ms", "mean wind (m/s)", 2),
    ("diffuse_frac", "diffuse fraction", 3),
)


def mean_stats(stats: list[dict]) -> dict:
    return {k: np.mean([s[k] for s in stats], axis=0) for k in stats[0]}


def synthetic_stats(seeds, years=1, climate=None) -> list[dict]:
    return [monthly_statistics(synthetic_weather(seed=s, years=years, climate=climate)) for s in seeds]


def format_block(title: str, columns: dict[str, np.ndarray], digits: int) -> str:
    names = list(columns)
    head = f"{title:<30}" + "".join(f"{n:>10}" for n in names)
    lines = [head, "-" * len(head)]
    for m in range(12):
        lines.append(f"  {MONTHS[m]:<28}" + "".join(f"{columns[n][m]:>10.{digits}f}" for n in names))
    return "\n".join(lines)


def calibration_table(seeds: int) -> str:
    iwec = monthly_statistics(epw_weather(IWEC))
    tmyx = monthly_statistics(epw_weather(TMYX)) if TMYX.exists() else None
    syn = synthetic_stats(range(seeds))
    syn_mean, syn0 = mean_stats(syn), syn[0]
    out = [f"Synthetic Barcelona vs IWEC / TMYx: synthetic = mean of seeds 0..{seeds - 1} (1 year each), "
           "seed 0 = seed 0 alone (start year 2017)", ""]
    for key, label, digits in ROWS:
        cols = {"IWEC": iwec[key]}
        if tmyx is not None:
            cols["TMYx"] = tmyx[key]
        cols[f"syn x{seeds}"] = syn_mean[key]
        cols["seed 0"] = syn0[key]
        out += [format_block(label, cols, digits), ""]
    pooled = [("k_lag1_all", "daily clear-sky index lag-1, all months"),
              ("t_anom_lag1_all", "daily T anomaly lag-1, all months"),
              ("k_sd_all", "daily clear-sky index sd, all months")]
    out.append(f"{'pooled':<44}{'IWEC':>10}{'TMYx':>10}{f'syn x{seeds}':>10}{'seed 0':>10}")
    for key, label in pooled:
        t = tmyx[key] if tmyx is not None else np.nan
        out.append(f"  {label:<42}{iwec[key]:>10.3f}{t:>10.3f}{syn_mean[key]:>10.3f}{syn0[key]:>10.3f}")
    return "\n".join(out)


# ---------------------------------------------------------------------------
# Fitting
# ---------------------------------------------------------------------------
def _daily(weather: Weather):
    """Daily K, months, daily mean dew-point depression of an hourly weather starting at 01:00 on 1 Jan."""
    n = weather.n_steps // 24
    g = np.asarray(weather.ghi).reshape(n, 24).sum(1)
    cs = np.asarray(clear_sky_ghi(weather, BARCELONA_CLIMATE.linke)).reshape(n, 24).sum(1)
    months = (weather.datetimes()[::24].astype("datetime64[M]").astype(int)) % 12
    return g / cs, g, cs, months


def _smooth12(x):
    """Circular [1, 2, 1] / 4 smoothing over the months (damps one-month sampling noise)."""
    return (np.roll(x, 1) + 2 * x + np.roll(x, -1)) / 4.0


def _anomaly_map(phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For a unit-variance AR(1) of lag-1 ``phi``: sd and lag-1 of the measured anomaly.

    The generator removes a 31-day running mean from the AR(1); the statistic
    takes the anomaly about a 15-day running mean. Both are linear filters,
    so the anomaly's autocovariance is the AR(1)'s filtered by the composite
    kernel's autocorrelation (interior days, no edge effects).
    """
    box = lambda w: np.ones(w) / w  # noqa: E731
    delta = lambda n: np.eye(1, n, n // 2)[0]  # noqa: E731
    h = np.convolve(delta(45) - np.convolve(box(31), delta(15)), delta(15) - box(15))
    r = np.convolve(h, h[::-1])
    lags = np.arange(len(r)) - (len(r) - 1) // 2
    sd, lag1 = [], []
    for p in np.atleast_1d(phi):
        g0 = np.sum(r * p ** np.abs(lags))
        g1 = np.sum(r * p ** np.abs(lags - 1))
        sd.append(np.sqrt(g0))
        lag1.append(g1 / g0)
    return np.array(sd), np.array(lag1)


_PHI_GRID = np.linspace(0.0, 0.9, 91)
_SD_GRID, _LAG_GRID = _anomaly_map(_PHI_GRID)


def _phi_for_lag1(lag1):
    """AR(1) coefficient whose measured anomaly has this lag-1 (clipped to the reachable 0..0.9)."""
    return np.interp(lag1, _LAG_GRID, _PHI_GRID)


def direct_parameters(iwec_path: Path) -> tuple[SyntheticClimate, dict]:
    """Parameters read directly off the IWEC file, and the monthly targets."""
    import pvlib

    w = epw_weather(iwec_path)
    target = monthly_statistics(w)
    K, g, cs, month = _daily(w)
    df, _ = pvlib.iotools.read_epw(str(iwec_path), coerce_year=2017)
    dep = (df.temp_air - df.temp_dew).to_numpy().reshape(-1, 24).mean(1)
    clear = K > 0.8
    p, m1, s1, m0, s0, kw, kd = (np.zeros(12) for _ in range(7))
    for m in range(12):
        s = month == m
        p[m] = clear[s].mean()
        m1[m], s1[m] = K[s & clear].mean(), K[s & clear].std()
        m0[m], s0[m] = K[s & ~clear].mean(), K[s & ~clear].std()
        kw[m] = g[s].sum() / cs[s].sum()
        kd[m] = dep[s].mean()
    # persistence of the state: lag-1 of the indicator within months
    ind = clear.astype(float)
    same = month[1:] == month[:-1]
    dev = ind - np.array([ind[month == m].mean() for m in range(12)])[month]
    lam = float(np.sum(dev[:-1][same] * dev[1:][same]) / np.sum(dev**2))
    m1, s1, s0 = _smooth12(m1), _smooth12(s1), _smooth12(s0)
    m0 = (target["k_mean"] - p * m1) / (1 - p)  # the mixture keeps IWEC's mean daily index
    # An AR(1) anomaly cannot exceed a measured lag-1 of ~0.6; one month of IWEC is a noisy
    # sample (0.30-0.73), so the lag-1 target is smoothed over neighbouring months.
    target["t_anom_lag1"] = _smooth12(target["t_anom_lag1"])
    phi = _phi_for_lag1(target["t_anom_lag1"])
    c = dataclasses.replace(
        BARCELONA_CLIMATE,
        t_mean_c=target["t_mean_c"], t_amp_k=target["t_amp_k"],
        t_anom_sd_k=target["t_anom_sd_k"] / np.interp(phi, _PHI_GRID, _SD_GRID),
        t_anom_phi=phi, k_mean=kw, p_clear=p, clear_mean=m1, clear_sd=s1,
        cloudy_mean=m0, cloudy_sd=s0, dew_depression_k=kd, wind_mean_ms=target["wind_mean_ms"],
        clear_persistence=max(lam, 0.0))
    return c, target


def fit(rounds: int, seeds: int, years: int) -> tuple[SyntheticClimate, dict]:
    """Direct IWEC estimates, then ``rounds`` of moment matching on simulated years."""
    c, target = direct_parameters(IWEC)
    for r in range(rounds):
        sim = mean_stats(synthetic_stats(range(seeds), years, climate=c))
        ratio = target["ghi_kwh_m2_day"] / sim["ghi_kwh_m2_day"]
        print(f"round {r}: |dT| {np.abs(target['t_mean_c'] - sim['t_mean_c']).max():.3f} K, "
              f"GHI ratio {ratio.min():.3f}..{ratio.max():.3f}, "
              f"|dRH| {np.abs(target['rh_mean'] - sim['rh_mean']).max():.2f} %, "
              f"|damp| {np.abs(target['t_amp_k'] - sim['t_amp_k']).max():.2f} K", file=sys.stderr)
        c = dataclasses.replace(
            c,
            t_mean_c=c.t_mean_c + (target["t_mean_c"] - sim["t_mean_c"]),
            t_amp_k=c.t_amp_k + (target["t_amp_k"] - sim["t_amp_k"]),
            t_anom_sd_k=c.t_anom_sd_k * target["t_anom_sd_k"] / sim["t_anom_sd_k"],
            t_anom_phi=_phi_for_lag1(np.interp(c.t_anom_phi, _PHI_GRID, _LAG_GRID)
                                     + target["t_anom_lag1"] - sim["t_anom_lag1"]),
            k_mean=np.clip(c.k_mean * ratio, 0.1, 1.0),
            cloudy_mean=np.clip(c.cloudy_mean + (ratio - 1) * sim["k_mean"] / (1 - c.p_clear), 0.1, 0.85),
            dew_depression_k=np.maximum(c.dew_depression_k + (sim["rh_mean"] - target["rh_mean"]) / 4.7, 0.0),
            wind_mean_ms=c.wind_mean_ms * target["wind_mean_ms"] / sim["wind_mean_ms"],
            clear_persistence=float(np.clip(c.clear_persistence
                                            + (target["k_lag1_all"] - sim["k_lag1_all"]) / 0.73, 0.0, 0.9)),
        )
    return c, target


def climate_source(c: SyntheticClimate) -> str:
    lines = ["BARCELONA_CLIMATE = SyntheticClimate("]
    for f in dataclasses.fields(c):
        v = getattr(c, f.name)
        if np.ndim(v):
            lines.append(f"    {f.name}=np.array([{', '.join(f'{x:.3f}' for x in np.asarray(v))}]),")
        else:
            lines.append(f"    {f.name}={float(v):.3f},")
    return "\n".join(lines + [")"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="synthetic years averaged in the table (default 5)")
    ap.add_argument("--fit", action="store_true", help="re-derive the parameter table from IWEC")
    ap.add_argument("--rounds", type=int, default=5, help="moment-matching rounds of --fit (default 5)")
    args = ap.parse_args(argv)
    if not IWEC.exists():
        print(f"needs {IWEC} (run `jbc data fetch` or set JBC_DATA)", file=sys.stderr)
        return 2
    jax.config.update("jax_enable_x64", True)
    t0 = time.perf_counter()
    if args.fit:
        c, _ = fit(args.rounds, seeds=5, years=4)
        print(climate_source(c))
    else:
        print(calibration_table(args.seeds))
    print(f"\n({time.perf_counter() - t0:.1f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
