"""Time stamps of jbc: UTC POSIX seconds, shown in local standard time.

Every time axis in jbc (weather, trajectories) is a uniform grid
``t_k = start_s + k * step_s`` of UTC POSIX seconds, each stamp marking the
*end* of its interval (as EnergyPlus weather files and reports do): an
irradiance or power sample is the mean over ``(t_k - step_s, t_k]``, a
temperature the value at ``t_k``. Dates that users type (``"02-01"``,
``"2017-02-01 06:00"``) are local standard time, i.e. UTC plus the
location's fixed offset with no daylight saving, as in EPW files.
"""

from __future__ import annotations

import numpy as np

SECONDS_PER_DAY = 86_400.0
SECONDS_PER_HOUR = 3_600.0


def to_datetime64(t_s, utc_offset_h: float = 0.0) -> np.ndarray:
    """UTC POSIX seconds ``[T]`` to local standard ``datetime64[s]`` ``[T]``."""
    local = np.rint(np.asarray(t_s, dtype=np.float64) + utc_offset_h * SECONDS_PER_HOUR)
    return local.astype("int64").astype("datetime64[s]")


def from_datetime64(dt, utc_offset_h: float = 0.0) -> np.ndarray:
    """Local standard ``datetime64`` to UTC POSIX seconds (float64)."""
    local = np.asarray(dt, dtype="datetime64[s]").astype("int64").astype(np.float64)
    return local - utc_offset_h * SECONDS_PER_HOUR


def parse_local_time(text: str, *, year: int, utc_offset_h: float = 0.0,
                     field: str = "time") -> float:
    """Parse ``MM-DD``, ``MM-DD HH:MM``, ``YYYY-MM-DD`` or ``YYYY-MM-DD HH:MM``.

    A date without a year takes ``year``. Returns UTC POSIX seconds of that
    local standard time. A malformed string raises ``ValueError`` naming
    ``field``.
    """
    s = str(text).strip().replace("T", " ")
    date, _, clock = s.partition(" ")
    parts = date.split("-")
    if len(parts) == 2:
        date = f"{year:04d}-{parts[0]}-{parts[1]}"
    elif len(parts) != 3:
        raise ValueError(f"{field}: expected 'MM-DD', 'YYYY-MM-DD' (optionally ' HH:MM'), got {text!r}")
    try:
        y, m, d = (int(p) for p in date.split("-"))
        iso = f"{y:04d}-{m:02d}-{d:02d}"
        if clock:
            hh, _, mm = clock.partition(":")
            iso += f"T{int(hh):02d}:{int(mm or 0):02d}"
        dt = np.datetime64(iso, "s")
    except ValueError as err:
        raise ValueError(f"{field}: cannot read {text!r} as a local date/time ({err})") from None
    return float(from_datetime64(dt, utc_offset_h))


def days_text(days: float) -> str:
    """A number of days in words: ``"1 day"``, ``"0.5 days"``, ``"59 days"``."""
    return f"{float(days):g} day{'' if float(days) == 1.0 else 's'}"


def year_of(t_s: float, utc_offset_h: float = 0.0) -> int:
    """Calendar year (local standard time) of one time stamp."""
    return int(str(to_datetime64(t_s, utc_offset_h))[:4])


def split_days(t_s) -> tuple[np.ndarray, np.ndarray]:
    """UTC POSIX seconds to (whole days since 1970-01-01, seconds of the day).

    Both parts are exact in float32 (days < 2**24, seconds < 86,400), which
    lets solar geometry run in single precision without the 128 s
    quantisation of float32 POSIX seconds.
    """
    t = np.asarray(t_s, dtype=np.float64)
    days = np.floor(t / SECONDS_PER_DAY)
    return days, t - days * SECONDS_PER_DAY


def interval_range(start_s: float, step_s: float, n: int, start, stop, *,
                   utc_offset_h: float = 0.0, what: str = "between") -> tuple[int, int]:
    """Index range ``[i0, i1)`` of the samples stamped in ``(start, stop]``.

    On the grid ``start_s + k * step_s`` (``k < n``), these are the intervals
    lying inside ``[start, stop]``. ``start``/``stop`` are UTC POSIX seconds
    or local-time strings for `parse_local_time`; a date without a year
    takes the year of the first interval. Raises ``ValueError`` (prefixed
    with ``what``) for an empty or reversed range.
    """
    year = year_of(start_s - step_s, utc_offset_h)

    def as_time(value, name):
        if isinstance(value, str):
            return parse_local_time(value, year=year, utc_offset_h=utc_offset_h, field=f"{what} {name}")
        return float(value)

    t0, t1 = as_time(start, "start"), as_time(stop, "stop")
    if t1 <= t0:
        raise ValueError(f"{what}: stop ({stop!r}) must be after start ({start!r})")
    t = start_s + step_s * np.arange(n, dtype=np.float64)
    i0 = int(np.searchsorted(t, t0 + 1e-6, side="left"))
    i1 = int(np.searchsorted(t, t1 + 1e-6, side="left"))
    if i1 <= i0:
        first, last = to_datetime64(t[[0, -1]], utc_offset_h) if n else ("-", "-")
        raise ValueError(f"{what}: no samples in ({start!r}, {stop!r}]; the data covers the intervals "
                         f"ending {first} to {last} (local standard time)")
    return i0, i1


class UniformTimeAxis:
    """Time-axis methods shared by `jbc.signals.Trajectory` and `jbc.sims.weather.Weather`.

    The class provides ``start_s``, ``step_s``, ``utc_offset_h``, ``n_steps``
    and ``isel(start, stop)``; this mixin adds the stamps and date slicing.
    """

    def times_s(self) -> np.ndarray:
        """UTC POSIX seconds of every sample, float64 ``[T]``."""
        return self.start_s + self.step_s * np.arange(self.n_steps, dtype=np.float64)

    def datetimes(self) -> np.ndarray:
        """Local standard time of every sample, ``datetime64[s]`` ``[T]``."""
        return to_datetime64(self.times_s(), self.utc_offset_h)

    @property
    def end_s(self) -> float:
        """Stamp of the last sample."""
        return self.start_s + (self.n_steps - 1) * self.step_s

    def check_covers(self, t0_s: float, t1_s: float, *, what: str = "weather") -> None:
        """Raise ``ValueError`` unless the intervals span ``[t0_s, t1_s]`` (UTC POSIX s); the message gives both spans."""
        first = float(self.start_s) - float(self.step_s)
        last = float(self.end_s)
        if t0_s < first - 1e-6 or t1_s > last + 1e-6:
            show = lambda t: str(to_datetime64(t, self.utc_offset_h))  # noqa: E731
            raise ValueError(f"{what}: covers {show(first)} to {show(last)} (local standard time); the run needs "
                             f"weather from {show(t0_s)} to {show(t1_s)}")

    def between(self, start, stop):
        """Samples with stamps in ``(start, stop]``: the intervals that lie inside.

        ``start``/``stop`` are UTC POSIX seconds or local-time strings
        (``"02-01"``, ``"2017-02-01 06:00"``; see `parse_local_time`), a date
        without a year taking the year of the first sample. So
        ``between("02-01", "04-01")`` is February and March.
        """
        i0, i1 = interval_range(self.start_s, self.step_s, self.n_steps, start, stop,
                                utc_offset_h=self.utc_offset_h, what=f"{type(self).__name__}.between")
        return self.isel(i0, i1)
