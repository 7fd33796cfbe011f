"""The `Weather` pytree: outdoor conditions on a uniform time grid.

Conventions (see `jbc.calendar`): sample ``k`` belongs to the interval
``(t_k - step_s, t_k]`` with ``t_k = start_s + k * step_s`` in UTC POSIX
seconds. Irradiances (``ghi``, ``dni``, ``dhi``, W/m2) are interval means,
``t_out`` (degC), ``rh`` (%) and ``wind`` (m/s) are values at ``t_k``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import field

import jax
import numpy as np

from jbc import calendar
from jbc._validation import check_range
from jbc.pytree import Struct

_STATIC = dict(static=True)

IRRADIANCE_FIELDS = ("ghi", "dni", "dhi")
STATE_FIELDS = ("t_out", "rh", "wind")
SERIES_FIELDS = IRRADIANCE_FIELDS + STATE_FIELDS
UNITS = {"ghi": "W/m2", "dni": "W/m2", "dhi": "W/m2", "t_out": "degC", "rh": "%", "wind": "m/s"}
# Admissible ranges, for validation at the boundary (physical extremes on Earth).
RANGES = {
    "ghi": (0.0, 1500.0),
    "dni": (0.0, 1400.0),
    "dhi": (0.0, 1000.0),
    "t_out": (-90.0, 60.0),
    "rh": (0.0, 100.0),
    "wind": (0.0, 120.0),
}


class Location(Struct):
    """A site. Angles in degrees (north and east positive), elevation in m.

    ``latitude_deg``, ``longitude_deg`` and ``elevation_m`` are pytree leaves,
    so functions of a location can be vmapped over many sites;
    ``utc_offset_h`` (local standard time minus UTC) and ``name`` are static.
    """

    latitude_deg: jax.typing.ArrayLike
    longitude_deg: jax.typing.ArrayLike
    elevation_m: jax.typing.ArrayLike = 0.0
    utc_offset_h: float = field(default=0.0, metadata=_STATIC)
    name: str = field(default="", metadata=_STATIC)

    def __check_init__(self) -> None:
        """Coordinates in range; the UTC offset in [-14, 14] h."""
        check_range("Location", "latitude_deg", self.latitude_deg, -90, 90)
        check_range("Location", "longitude_deg", self.longitude_deg, -180, 180)
        check_range("Location", "elevation_m", self.elevation_m, -500, 9000)
        check_range("Location", "utc_offset_h", self.utc_offset_h, -14, 14)


#: The paper's site: the Barcelona El Prat weather station of the IWEC file.
BARCELONA = Location(41.28, 2.07, 6.0, utc_offset_h=1.0, name="Barcelona El Prat (WMO 081810)")


class Weather(Struct, calendar.UniformTimeAxis):
    """Outdoor conditions, each series ``[T]`` on one uniform grid.

    Attributes:
      ghi, dni, dhi: global horizontal, direct normal and diffuse horizontal
        irradiance, W/m2, mean over each interval.
      t_out: dry-bulb temperature, degC, at the interval end.
      rh: relative humidity, %, at the interval end.
      wind: wind speed, m/s, at the interval end (``None`` where unknown).
      location: the site (`Location`).
      start_s: UTC POSIX time of the first sample (static).
      step_s: grid step in seconds (static).

    Checked when built outside tracing (`jbc.pytree.Struct`): one length
    ``T >= 1``, finite values within `RANGES`; a ``ValueError`` names the
    field and the first bad sample.
    """

    ghi: jax.Array
    dni: jax.Array
    dhi: jax.Array
    t_out: jax.Array
    rh: jax.Array
    wind: jax.Array | None
    location: Location
    start_s: float = field(metadata=_STATIC)
    step_s: float = field(metadata=_STATIC)

    # -- time axis -------------------------------------------------------
    @property
    def n_steps(self) -> int:
        return int(np.shape(self.t_out)[-1])

    @property
    def utc_offset_h(self) -> float:
        """The location's offset of local standard time from UTC (h)."""
        return self.location.utc_offset_h

    def series(self) -> dict[str, jax.Array]:
        """The known series by name (``wind`` left out when ``None``)."""
        return {k: getattr(self, k) for k in SERIES_FIELDS if getattr(self, k) is not None}

    # -- checks ------------------------------------------------------------
    def __check_init__(self) -> None:
        """The grid, a `Location`, and each series ``[T]``: one length, finite, in `RANGES`.

        Messages name the field and the first bad sample with its local time.
        """
        if not isinstance(self.location, Location):
            raise ValueError(f"Weather.location: expected a Location, got {type(self.location).__name__}")
        if not (self.step_s > 0 and np.isfinite(self.step_s)):
            raise ValueError(f"Weather.step_s: expected a positive number of seconds, got {self.step_s}")
        if not np.isfinite(self.start_s):
            raise ValueError(f"Weather.start_s: expected finite POSIX seconds, got {self.start_s}")
        n = None
        for name, v in self.series().items():
            a = np.asarray(v)
            if a.ndim != 1:
                raise ValueError(f"Weather.{name}: expected shape [T], got {a.shape}")
            if n is None:
                n = a.shape[0]
            elif a.shape[0] != n:
                raise ValueError(f"Weather.{name}: expected {n} samples like t_out/ghi, got {a.shape[0]}")
            bad = ~np.isfinite(a)
            if bad.any():
                i = int(np.argmax(bad))
                raise ValueError(f"Weather.{name}: sample {i} ({self.datetimes()[i]}) is {a[i]}; expected finite")
            lo, hi = RANGES[name]
            out = (a < lo) | (a > hi)
            if out.any():
                i = int(np.argmax(out))
                raise ValueError(
                    f"Weather.{name}: sample {i} ({self.datetimes()[i]}) is {a[i]} {UNITS[name]}, "
                    f"outside the admissible [{lo}, {hi}]")
        if n == 0:
            raise ValueError("Weather.t_out: expected at least one sample, got 0")

    # -- slicing -----------------------------------------------------------
    def isel(self, start: int, stop: int) -> "Weather":
        """Samples ``start:stop`` (Python slice semantics on the time axis)."""
        idx = slice(*slice(start, stop).indices(self.n_steps)[:2])
        arrays = {k: v[idx] for k, v in self.series().items()}
        first = idx.start or 0
        return dataclasses.replace(self, **arrays, start_s=self.start_s + first * self.step_s)

    def resample(self, step_s: float) -> "Weather":
        """The same weather on a finer or coarser grid, energy conserved and kept admissible; see `resample`."""
        from jbc.sims.weather.resampling import resample

        return resample(self, step_s)
