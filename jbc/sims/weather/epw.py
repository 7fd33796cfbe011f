"""EnergyPlus weather (EPW) files: read into a `Weather`, write one back.

An EPW file has eight header lines (``LOCATION`` first, ``DATA PERIODS``
last) and then one comma-separated row of 35 fields per record, as many
records as the ``DATA PERIODS`` line declares (its start and end dates at
its records per hour). Row times
are local standard time with the hour *ending* at ``Hour`` (1-24); the
irradiance fields hold the energy of the preceding interval (Wh/m2 per hour,
i.e. the interval mean in W/m2), temperature and humidity the value at the
end. Missing values use the EPW codes in `MISSING`.

Reference: EnergyPlus "Auxiliary Programs", chapter "Weather Converter
Program / EnergyPlus Weather File (EPW) Data Dictionary".
"""

from __future__ import annotations

import calendar as _pycalendar
import dataclasses
import datetime
import re
import warnings
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jbc import calendar
from jbc.sims.weather.core import RANGES, Location, Weather

N_FIELDS = 35
N_HEADER = 8
# (weather field, EPW column, EPW name, missing code)
COLUMNS = (
    ("t_out", 6, "dry bulb temperature", 99.9),
    ("rh", 8, "relative humidity", 999.0),
    ("ghi", 13, "global horizontal radiation", 9999.0),
    ("dni", 14, "direct normal radiation", 9999.0),
    ("dhi", 15, "diffuse horizontal radiation", 9999.0),
    ("wind", 21, "wind speed", 999.0),
)
MISSING = {name: code for name, _, _, code in COLUMNS}
_WEEKDAYS = ("monday", "tuesday", "wednesday", "thursday", "friday", "saturday", "sunday")


@dataclasses.dataclass(frozen=True)
class EpwHeader:
    """The header of an EPW file.

    Attributes:
      city, region, country, source, wmo: the ``LOCATION`` text fields.
      location: latitude, longitude, time zone and elevation as a `Location`.
      lines: the eight header lines as read (``write_epw`` reuses lines 2-7).
      records_per_hour: from ``DATA PERIODS``.
      start_weekday: weekday of the first record's day (``"sunday"``...), or ``None``.
      periods: the declared data periods as ``((start month, day), (end month, day))``.
    """

    city: str
    region: str
    country: str
    source: str
    wmo: str
    location: Location
    lines: tuple[str, ...]
    records_per_hour: int
    start_weekday: str | None
    periods: tuple[tuple[tuple[int, int], tuple[int, int]], ...] = ()

    def declared_days(self, leap: bool) -> int:
        """Days the data periods span (``leap``: whether February has 29 days), a period may wrap 31 Dec."""
        year = 2016 if leap else 2017
        days = 0
        for (m0, d0), (m1, d1) in self.periods:
            n = (datetime.date(year, m1, d1) - datetime.date(year, m0, d0)).days + 1
            days += n if n > 0 else n + (366 if leap else 365)
        return days

    def describe_periods(self) -> str:
        return ", ".join(f"{m0}/{d0}-{m1}/{d1}" for (m0, d0), (m1, d1) in self.periods)


def _fail(path, line_no, what) -> ValueError:
    return ValueError(f"{path}: line {line_no}: {what}")


def _number(text: str, path, line_no: int, field: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise _fail(path, line_no, f"{field}: expected a number, got {text!r}") from None
    if not np.isfinite(value):
        raise _fail(path, line_no, f"{field}: expected a finite number, got {text!r}")
    return value


def _parse_header(lines: list[str], path) -> EpwHeader:
    if len(lines) < N_HEADER:
        raise ValueError(f"{path}: expected {N_HEADER} header lines, the file has {len(lines)} lines")
    loc = [f.strip() for f in lines[0].split(",")]
    if loc[0].upper() != "LOCATION" or len(loc) < 10:
        raise _fail(path, 1, f"expected 'LOCATION,city,region,country,source,WMO,lat,lon,tz,elevation', "
                             f"got {lines[0][:80]!r}")
    lat = _number(loc[6], path, 1, "LOCATION latitude")
    lon = _number(loc[7], path, 1, "LOCATION longitude")
    tz = _number(loc[8], path, 1, "LOCATION time zone")
    elev = _number(loc[9], path, 1, "LOCATION elevation")
    try:
        location = Location(lat, lon, elev, utc_offset_h=tz, name=loc[1]).validate()
    except ValueError as err:
        raise _fail(path, 1, str(err)) from None
    periods = [f.strip() for f in lines[N_HEADER - 1].split(",")]
    if periods[0].upper() != "DATA PERIODS" or len(periods) < 5:
        raise _fail(path, N_HEADER, f"expected 'DATA PERIODS,n,records per hour,name,start weekday,...', "
                                    f"got {lines[N_HEADER - 1][:80]!r}")
    rph = _number(periods[2], path, N_HEADER, "DATA PERIODS records per hour")
    if rph < 1 or rph > 60 or rph != int(rph) or 60 % int(rph):
        raise _fail(path, N_HEADER, f"DATA PERIODS records per hour: expected a divisor of 60, got {periods[2]!r}")
    weekday = periods[4].lower() if periods[4].lower() in _WEEKDAYS else None
    n_periods = _number(periods[1], path, N_HEADER, "DATA PERIODS number of periods")
    if n_periods < 1 or n_periods != int(n_periods) or len(periods) < 3 + 4 * int(n_periods):
        raise _fail(path, N_HEADER, f"DATA PERIODS: expected a number of periods >= 1 followed by name, start "
                                    f"weekday, start date and end date for each, got {lines[N_HEADER - 1][:80]!r}")
    spans = tuple((_month_day(periods[5 + 4 * i], path, "start"), _month_day(periods[6 + 4 * i], path, "end"))
                  for i in range(int(n_periods)))
    return EpwHeader(city=loc[1], region=loc[2], country=loc[3], source=loc[4], wmo=loc[5],
                     location=location, lines=tuple(lines[:N_HEADER]), records_per_hour=int(rph),
                     start_weekday=weekday, periods=spans)


def _month_day(text: str, path, which: str) -> tuple[int, int]:
    """``m/d`` (or ``m/d/yyyy``) of a ``DATA PERIODS`` date; the day must exist in a leap year."""
    m = re.fullmatch(r"\s*(\d{1,2})\s*/\s*(\d{1,2})\s*(?:/\s*\d{4}\s*)?", text)
    try:
        month, day = int(m[1]), int(m[2])
        datetime.date(2016, month, day)
    except (TypeError, ValueError):
        raise _fail(path, N_HEADER, f"DATA PERIODS {which} date: expected month/day, got {text!r}") from None
    return month, day


def read_epw_header(path) -> EpwHeader:
    """The header of an EPW file (see `EpwHeader`)."""
    with open(path, encoding="latin-1") as fh:
        lines = [fh.readline().rstrip("\r\n") for _ in range(N_HEADER)]
    return _parse_header(lines, path)


def _default_year(weekday: str | None, has_feb29: bool, first_month: int, first_day: int) -> int:
    """The calendar year EnergyPlus-style tools use for a typical-year file.

    The latest year up to 2017 whose leap status matches the file and whose
    first record's date falls on the weekday of ``DATA PERIODS`` (2017 for
    the Barcelona IWEC file, as EnergyPlus reports).
    """
    for year in range(2017, 1900, -1):
        if _pycalendar.isleap(year) != has_feb29:
            continue
        if weekday is None or _WEEKDAYS[datetime.date(year, first_month, first_day).weekday()] == weekday:
            return year
    raise AssertionError("unreachable: every weekday occurs within 28 years")


def read_epw(path, *, year: int | None = None, fill_missing: bool = True) -> Weather:
    """Read an EPW file into a `Weather` on its own step (hourly for most files).

    Args:
      path: the ``.epw`` file.
      year: calendar year given to the records (typical-year files mix
        source years). Default: the latest year up to 2017 matching the
        file's start weekday and leap day, as EnergyPlus does.
      fill_missing: fill values carrying the EPW missing codes by linear
        interpolation in time (with a warning giving the count); with
        ``False`` a missing value raises.

    Returns:
      `Weather` with ``ghi, dni, dhi`` (W/m2), ``t_out`` (degC), ``rh`` (%),
      ``wind`` (m/s) as float64 NumPy-backed JAX arrays.

    Raises:
      ValueError: naming the file, line and field of anything malformed: a
        data row without exactly 35 fields (a row cut short), a record out of
        sequence, a value out of range, or fewer (or more) rows than the
        ``DATA PERIODS`` line declares (a truncated file; the message gives
        the declared period and the rows found).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"read_epw: no such file {path}")
    with open(path, encoding="latin-1") as fh:
        lines = fh.read().splitlines()
    header = _parse_header(lines, path)
    rows = [(i + 1, ln) for i, ln in enumerate(lines[N_HEADER:], start=N_HEADER) if ln.strip()]
    if not rows:
        raise ValueError(f"{path}: no data rows after the {N_HEADER} header lines")
    step_s = 3600.0 / header.records_per_hour
    n = len(rows)
    data = {name: np.empty(n) for name, *_ in COLUMNS}
    stamps = np.empty((n, 4), dtype=np.int64)  # month, day, hour, minute
    for k, (line_no, line) in enumerate(rows):
        fields = line.split(",")
        if len(fields) != N_FIELDS:
            raise _fail(path, line_no, f"expected {N_FIELDS} comma-separated fields, got {len(fields)}"
                        + (" (the row is cut short)" if len(fields) < N_FIELDS else ""))
        for j, label in enumerate(("month", "day", "hour", "minute")):
            v = _number(fields[1 + j], path, line_no, label)
            if v != int(v):
                raise _fail(path, line_no, f"{label}: expected an integer, got {fields[1 + j]!r}")
            stamps[k, j] = int(v)
        for name, col, label, _ in COLUMNS:
            data[name][k] = _number(fields[col], path, line_no, label)
    month, day, hour = stamps[:, 0], stamps[:, 1], stamps[:, 2]
    for label, v, lo, hi in (("month", month, 1, 12), ("day", day, 1, 31), ("hour", hour, 1, 24)):
        bad = np.flatnonzero((v < lo) | (v > hi))
        if bad.size:
            raise _fail(path, rows[bad[0]][0], f"{label}: expected {lo}-{hi}, got {v[bad[0]]}")
    has_feb29 = bool(np.any((month == 2) & (day == 29)))
    if year is None:
        year = _default_year(header.start_weekday, has_feb29, int(month[0]), int(day[0]))
    try:
        day0 = np.datetime64(f"{year:04d}-{month[0]:02d}-{day[0]:02d}")
    except ValueError:
        raise _fail(path, rows[0][0], f"date {month[0]}/{day[0]} does not exist in {year}") from None
    sub = (np.arange(n) % header.records_per_hour) + 1
    # Expected stamps of a uniform grid: record r of hour h ends at (h-1):00 + r*step.
    first_end = day0.astype("datetime64[s]") + np.timedelta64(int((hour[0] - 1) * 3600 + sub[0] * step_s), "s")
    start_s = float(calendar.from_datetime64(first_end, header.location.utc_offset_h))
    expected = calendar.to_datetime64(start_s + step_s * np.arange(n), header.location.utc_offset_h)
    # The hour-ending convention: a record ending at midnight is hour 24 of the day before.
    ending = expected - np.timedelta64(1, "s")
    exp_day = ending.astype("datetime64[D]")
    exp_month = exp_day.astype("datetime64[M]").astype(int) % 12 + 1
    exp_dom = (exp_day - exp_day.astype("datetime64[M]")).astype(int) + 1
    exp_hour = (ending - exp_day).astype("timedelta64[h]").astype(int) + 1
    off = np.flatnonzero((exp_month != month) | (exp_dom != day) | (exp_hour != hour))
    if off.size:
        k = off[0]
        raise _fail(path, rows[k][0], f"record out of sequence: month/day/hour {month[k]}/{day[k]}/{hour[k]}, "
                                      f"expected {exp_month[k]}/{exp_dom[k]}/{exp_hour[k]} for consecutive "
                                      f"records at {header.records_per_hour} per hour")
    (m0, d0), _ = header.periods[0]
    if (m0, d0) != (month[0], day[0]):
        raise _fail(path, rows[0][0], f"the first record is on {month[0]}/{day[0]}, the DATA PERIODS line "
                                      f"(line {N_HEADER}) declares a start on {m0}/{d0}")
    leap = has_feb29 or any((2, 29) in span for span in header.periods)
    n_declared = header.declared_days(leap) * 24 * header.records_per_hour
    if n != n_declared:
        raise ValueError(
            f"{path}: DATA PERIODS (line {N_HEADER}) declares {header.describe_periods()} "
            f"({calendar.days_text(n_declared // (24 * header.records_per_hour))}, {n_declared} records at "
            f"{header.records_per_hour} per hour), found {n} data rows: "
            + ("the file is truncated" if n < n_declared else "the file holds more than its header declares"))
    for name, col, label, code in COLUMNS:
        v = data[name]
        missing = v >= code - 1e-9
        if name == "wind" and missing.all():
            data["wind"] = None  # files without wind are legal; the plant does not need it
            continue
        if missing.any():
            if not fill_missing or missing.all():
                k = int(np.argmax(missing))
                raise _fail(path, rows[k][0], f"{label}: missing value {v[k]} (EPW code {code})"
                            + ("" if fill_missing else "; pass fill_missing=True to interpolate"))
            good = ~missing
            v[missing] = np.interp(np.flatnonzero(missing), np.flatnonzero(good), v[good])
            warnings.warn(f"{path.name}: filled {int(missing.sum())} missing {label} values by "
                          f"linear interpolation", stacklevel=2)
        lo, hi = RANGES[name]
        bad = np.flatnonzero((v < lo) | (v > hi))
        if bad.size:
            raise _fail(path, rows[bad[0]][0], f"{label}: {v[bad[0]]} is outside the admissible [{lo}, {hi}]")
    return Weather(**{k: None if v is None else jnp.asarray(v) for k, v in data.items()},
                   location=header.location,
                   start_s=start_s, step_s=step_s).validate()


def _dew_point(t, rh):
    """Dew point (degC) from temperature (degC) and RH (%), Magnus-Tetens (Alduchov-Eskridge)."""
    a, b = 17.625, 243.04
    g = np.log(np.clip(rh, 1.0, 100.0) / 100.0) + a * t / (b + t)
    return b * g / (a - g)


def write_epw(path, weather: Weather, *, header: EpwHeader | None = None, city: str | None = None,
              source: str = "jbc") -> None:
    """Write ``weather`` as an EPW file that EnergyPlus and `read_epw` accept.

    The step must divide one hour and the weather must cover whole days.
    Temperature, humidity, irradiance and wind come from ``weather``; dew
    point follows from temperature and humidity, station pressure from the
    elevation (standard atmosphere); the other fields carry their missing
    codes, which EnergyPlus fills with its defaults. ``header`` (from
    `read_epw_header`) keeps the design conditions, ground temperatures and
    comments of an original file (its LOCATION text fields too; the
    coordinates always come from ``weather.location``).
    """
    weather.validate()
    step = float(weather.step_s)
    if not (step <= 3600 and np.isclose(3600 / step, round(3600 / step)) and 60 % round(3600 / step) == 0):
        raise ValueError(f"write_epw: weather.step_s must divide one hour into whole minutes, got {step} s")
    rph = int(round(3600 / step))
    loc = weather.location
    t = weather.times_s()
    ending = calendar.to_datetime64(t, loc.utc_offset_h) - np.timedelta64(1, "s")
    days = ending.astype("datetime64[D]")
    if weather.n_steps % (24 * rph) or (ending[0] - days[0]).astype(int) >= step:
        raise ValueError("write_epw: weather must start at local midnight and cover whole days "
                         f"({weather.n_steps} samples of {step:g} s starting {weather.datetimes()[0]})")
    years = days.astype("datetime64[Y]").astype(int) + 1970
    months = days.astype("datetime64[M]").astype(int) % 12 + 1
    dom = (days - days.astype("datetime64[M]")).astype(int) + 1
    hours = (ending - days).astype("timedelta64[h]").astype(int) + 1
    minutes = np.where(rph == 1, 60, ((np.arange(weather.n_steps) % rph) + 1) * (60 // rph))
    s = {k: np.asarray(v, dtype=np.float64) for k, v in weather.series().items()}
    wind = s.get("wind", np.full(weather.n_steps, MISSING["wind"]))
    dew = _dew_point(s["t_out"], s["rh"])
    pressure = 101325.0 * (1 - 2.25577e-5 * float(loc.elevation_m)) ** 5.25588
    name = city or (header.city if header else (loc.name or "jbc"))
    first = datetime.date(int(years[0]), int(months[0]), int(dom[0]))
    region, country, wmo = (header.region, header.country, header.wmo) if header else ("-", "-", "-")
    source = header.source if header else source
    hdr = [
        f"LOCATION,{name.replace(',', ' ')},{region},{country},{source},{wmo},{float(loc.latitude_deg):.4f},"
        f"{float(loc.longitude_deg):.4f},{loc.utc_offset_h:.1f},{float(loc.elevation_m):.1f}",
        *(header.lines[1:7] if header else (
            "DESIGN CONDITIONS,0", "TYPICAL/EXTREME PERIODS,0", "GROUND TEMPERATURES,0",
            "HOLIDAYS/DAYLIGHT SAVINGS,No,0,0,0", f"COMMENTS 1,written by {source}", "COMMENTS 2,")),
        f"DATA PERIODS,1,{rph},Data,{_WEEKDAYS[first.weekday()].capitalize()},"
        f"{months[0]:2d}/{dom[0]:2d},{months[-1]:2d}/{dom[-1]:2d}",
    ]
    with open(path, "w", encoding="latin-1", newline="\n") as fh:
        fh.write("\n".join(hdr) + "\n")
        for k in range(weather.n_steps):
            fh.write(
                f"{years[k]},{months[k]},{dom[k]},{hours[k]},{minutes[k]},?9?9?9?9E0?9?9?9?9?9?9?9?9?9?9?9?9?9?9*9*9?9*9*9,"
                f"{s['t_out'][k]:.1f},{dew[k]:.1f},{s['rh'][k]:.0f},{pressure:.0f},9999,9999,9999,"
                f"{s['ghi'][k]:.0f},{s['dni'][k]:.0f},{s['dhi'][k]:.0f},999999,999999,999999,9999,999,"
                f"{wind[k]:.1f},99,99,9999,99999,9,999999999,999,.999,0,88,999,999,99\n")
