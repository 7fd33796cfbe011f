"""The channel vocabulary of jbc and the `Trajectory` container.

Channels (DESIGN.md): 9 controls ``u_c``, 3 disturbances ``u_nc``, 8 zone
temperatures ``y``, the thermal electric power ``z`` and a few recorded
powers. Their order is fixed: model inputs are ``u = (u_c, u_nc)``.

A `Trajectory` holds named channels ``[T, n]`` on a uniform time grid whose
stamps mark interval ends (`jbc.calendar`): temperatures are end-of-interval
values, powers interval means.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import h5py
import jax
import jax.numpy as jnp
import numpy as np

from jbc import calendar
from jbc.pytree import Struct
from jbc._hdf5 import atomic_write, check_format, open_checked, read_array, write_array

FORMAT = "jbc.trajectory"
#: 2: ``values`` has a checksum over the array, channels, units and time axis; version 1 groups
#: (no checksum) still load.
FORMAT_VERSION = 2


@dataclass(frozen=True)
class Channel:
    """One named signal: unit, admissible range ``[low, high]``, group."""

    name: str
    unit: str
    low: float
    high: float
    group: str
    description: str


def _channels() -> dict[str, Channel]:
    rows = []
    rows += [(f"sp_zone_{i}", "degC", 19.0, 25.0, "control", f"thermostat setpoint of apartment {i}")
             for i in range(1, 5)]
    rows += [(f"sp_tank_{i}", "degC", 35.0, 50.0, "control", f"bottom setpoint of hot-water tank {i}")
             for i in range(1, 5)]
    rows += [("sp_hp", "degC", 40.0, 55.0, "control", "heat-pump supply water setpoint")]
    rows += [("ghi", "W/m2", 0.0, 1500.0, "disturbance", "global horizontal irradiance"),
             ("t_out", "degC", -90.0, 60.0, "disturbance", "outdoor dry-bulb temperature"),
             ("rh", "%", 0.0, 100.0, "disturbance", "outdoor relative humidity")]
    rows += [(f"t_zone_{j}", "degC", -50.0, 100.0, "output",
              f"air temperature of zone {j} (apartment {(j + 1) // 2}, {'day' if j % 2 else 'night'} zone)")
             for j in range(1, 9)]
    rows += [("p_th", "kW", 0.0, np.inf, "nonlinear",
              "electric power of the thermal systems (heat pump, tank heaters, pumps, fans)")]
    rows += [("p_other", "kW", 0.0, np.inf, "recorded", "appliances and lighting"),
             ("p_pv", "kW", 0.0, np.inf, "recorded", "PV AC production"),
             ("p_el", "kW", 0.0, np.inf, "recorded", "building electric demand, p_th + p_other")]
    return {r[0]: Channel(*r) for r in rows}


#: Every channel of the vocabulary, in the fixed order.
CHANNELS: Mapping[str, Channel] = _channels()
CONTROLS: tuple[str, ...] = tuple(n for n, c in CHANNELS.items() if c.group == "control")
DISTURBANCES: tuple[str, ...] = ("ghi", "t_out", "rh")
OUTPUTS: tuple[str, ...] = tuple(f"t_zone_{j}" for j in range(1, 9))
NONLINEAR: tuple[str, ...] = ("p_th",)
RECORDED: tuple[str, ...] = ("p_other", "p_pv", "p_el")
#: Model input ``u = (u_c, u_nc)``, 12 channels.
MODEL_INPUTS: tuple[str, ...] = CONTROLS + DISTURBANCES


def channel(name: str) -> Channel:
    """The registered `Channel` called ``name``; ``ValueError`` suggesting close names."""
    try:
        return CHANNELS[name]
    except KeyError:
        close = difflib.get_close_matches(name, list(CHANNELS), n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise ValueError(f"unknown channel {name!r}{hint} (known: {', '.join(CHANNELS)})") from None


class Trajectory(Struct, calendar.UniformTimeAxis):
    """Named channels ``values [T, n]`` on a uniform time grid.

    Attributes:
      values: ``[T, n]`` (a batch ``[B, T, n]`` under `vmap`).
      channels: channel names, ``n`` of them (static).
      units: the unit of each channel (static).
      start_s: UTC POSIX time of the first sample, the end of its interval (static).
      step_s: step in seconds (static).
      utc_offset_h: local standard time minus UTC, for display and dates (static).

    Checked when built outside tracing (`jbc.pytree.Struct`): ``values``
    against the channels, unique names, the time grid and finite values;
    a ``ValueError`` names the field (and the first bad channel and sample).
    """

    values: jax.Array
    channels: tuple[str, ...] = field(metadata=dict(static=True))
    units: tuple[str, ...] = field(metadata=dict(static=True))
    start_s: float = field(metadata=dict(static=True))
    step_s: float = field(metadata=dict(static=True))
    utc_offset_h: float = field(default=0.0, metadata=dict(static=True))

    @classmethod
    def from_columns(cls, columns: Mapping[str, jax.typing.ArrayLike], *, start_s: float, step_s: float,
                     utc_offset_h: float = 0.0, units: Mapping[str, str] | None = None) -> "Trajectory":
        """Build from ``{name: [T]}``; units from the registry unless given.

        A channel outside the registry needs its unit in ``units``.
        """
        units = dict(units or {})
        names = tuple(columns)
        us = []
        for n in names:
            if n in units:
                us.append(units[n])
            elif n in CHANNELS:
                us.append(CHANNELS[n].unit)
            else:
                raise ValueError(f"Trajectory.from_columns: channel {n!r} is not registered; give its unit "
                                 f"in units={{{n!r}: ...}}")
        cols = [jnp.asarray(columns[n]) for n in names]
        lengths = {c.shape for c in cols}
        if len(lengths) != 1 or len(next(iter(lengths))) != 1:
            raise ValueError("Trajectory.from_columns: expected every column of shape [T], got "
                             + ", ".join(f"{n}: {c.shape}" for n, c in zip(names, cols)))
        return cls(jnp.stack(cols, axis=-1), names, tuple(us), float(start_s), float(step_s),
                   float(utc_offset_h))

    # -- checks ------------------------------------------------------------
    def __check_init__(self) -> None:
        """Shapes against the channels, unique names, the time grid, finite values (host-side)."""
        v = np.asarray(self.values)
        n = len(self.channels)
        if v.ndim < 2 or v.shape[-1] != n:
            raise ValueError(f"Trajectory.values: expected shape [T, {n}] (or [B, T, {n}]) for channels "
                             f"{self.channels}, got {v.shape}")
        if len(self.units) != n:
            raise ValueError(f"Trajectory.units: expected {n} units, got {len(self.units)}")
        if len(set(self.channels)) != n:
            dup = sorted({c for c in self.channels if self.channels.count(c) > 1})
            raise ValueError(f"Trajectory.channels: expected unique names, got duplicates {dup}")
        if not (self.step_s > 0 and np.isfinite(self.step_s)):
            raise ValueError(f"Trajectory.step_s: expected a positive number of seconds, got {self.step_s}")
        if not np.isfinite(self.start_s):
            raise ValueError(f"Trajectory.start_s: expected finite POSIX seconds, got {self.start_s}")
        bad = ~np.isfinite(v)
        if bad.any():
            where = tuple(int(x) for x in np.argwhere(bad)[0])
            i, j = where[-2:]
            batch = f" of batch member {where[:-2]}" if len(where) > 2 else ""
            raise ValueError(f"Trajectory.values: channel {self.channels[j]!r} is {v[where]} at sample {i}{batch} "
                             f"({self.datetimes()[i]}); expected finite values")

    # -- time axis ---------------------------------------------------------
    @property
    def n_steps(self) -> int:
        return int(np.shape(self.values)[-2])

    # -- access ------------------------------------------------------------
    def index(self, name: str) -> int:
        """Column of channel ``name``; ``ValueError`` listing those present."""
        try:
            return self.channels.index(name)
        except ValueError:
            close = difflib.get_close_matches(name, self.channels, n=3)
            hint = f" (did you mean {', '.join(close)}?)" if close else ""
            raise ValueError(f"Trajectory has no channel {name!r}{hint}; it holds {', '.join(self.channels)}") \
                from None

    def __getitem__(self, name: str) -> jax.Array:
        """Channel ``name`` as ``[T]``."""
        return self.values[..., self.index(name)]

    def __contains__(self, name: str) -> bool:
        return name in self.channels

    def array(self, names: Sequence[str]) -> jax.Array:
        """Channels ``names`` stacked in that order, ``[T, len(names)]``."""
        idx = [self.index(n) for n in names]
        return self.values[..., jnp.asarray(idx)] if idx else self.values[..., :0]

    def select(self, names: Iterable[str]) -> "Trajectory":
        """A trajectory with only ``names``, in that order."""
        names = tuple(names)
        idx = [self.index(n) for n in names]
        return dataclasses.replace(self, values=self.array(names), channels=names,
                                   units=tuple(self.units[i] for i in idx))

    def columns(self) -> dict[str, jax.Array]:
        """``{name: [T]}`` for every channel."""
        return {n: self.values[..., j] for j, n in enumerate(self.channels)}

    def isel(self, start: int, stop: int) -> "Trajectory":
        """Samples ``start:stop`` of the time axis."""
        i0, i1, _ = slice(start, stop).indices(self.n_steps)
        return dataclasses.replace(self, values=self.values[..., i0:i1, :], start_s=self.start_s + i0 * self.step_s)

    # -- files ---------------------------------------------------------------
    def to_hdf5(self, target: str | Path | h5py.Group, name: str = "trajectory",
                attrs: Mapping[str, object] | None = None) -> None:
        """Write as group ``name`` of an HDF5 file (path, replaced atomically) or open group.

        The group holds dataset ``values [T, n]`` and attributes ``format``,
        ``format_version``, ``channels``, ``units``, ``start_s``, ``step_s``,
        ``utc_offset_h``, ``start_local`` and any ``attrs`` given. ``values``
        carries a checksum (`jbc._hdf5.write_array`) over the array, the
        channel names, units and time axis, which `from_hdf5` verifies.

        Raises:
          OSError: the file cannot be written (the message names it).
        """
        if isinstance(target, h5py.Group):
            self._write_group(target, name, attrs)
            return
        with atomic_write(target) as f:
            self._write_group(f, name, attrs)

    def _axis_text(self) -> str:
        """The attributes that give ``values`` its meaning, as the text its checksum covers."""
        return _axis_text(self.channels, self.units, self.start_s, self.step_s, self.utc_offset_h)

    def _write_group(self, parent: h5py.Group, name: str, attrs) -> None:
        if name in parent:
            del parent[name]
        g = parent.create_group(name)
        write_array(g, "values", np.asarray(self.values), bound=self._axis_text(), compression="gzip",
                    compression_opts=4)
        g.attrs.update(format=FORMAT, format_version=FORMAT_VERSION, channels=list(self.channels),
                       units=list(self.units), start_s=self.start_s, step_s=self.step_s,
                       utc_offset_h=self.utc_offset_h,
                       start_local=str(self.datetimes()[0]) if self.n_steps else "")
        for k, v in (attrs or {}).items():
            g.attrs[k] = v

    @classmethod
    def from_hdf5(cls, source: str | Path | h5py.Group, name: str = "trajectory") -> "Trajectory":
        """Read what `to_hdf5` wrote, its checksum verified.

        Raises:
          ValueError: a missing, foreign, damaged or changed file (a checksum
            that does not match), or values that make no valid `Trajectory`;
            the message names the file and the array.
        """
        if isinstance(source, h5py.Group):
            return cls._read_group(source, name, f"Trajectory.from_hdf5: {source.file.filename}")
        with open_checked(source, "Trajectory.from_hdf5") as f:
            return cls._read_group(f, name, f"Trajectory.from_hdf5: {source}")

    @classmethod
    def _read_group(cls, parent: h5py.Group, name: str, where: str) -> "Trajectory":
        if name not in parent or not isinstance(parent[name], h5py.Group):
            raise ValueError(f"{where}: no group {name!r} (has {', '.join(parent) or 'nothing'})")
        g = parent[name]
        version = check_format(g, FORMAT, FORMAT_VERSION, f"{where}/{name}")
        try:
            channels = tuple(str(c) for c in g.attrs["channels"])
            units = tuple(str(u) for u in g.attrs["units"])
            start_s, step_s, utc_offset_h = (float(g.attrs[k]) for k in ("start_s", "step_s", "utc_offset_h"))
        except KeyError as err:
            raise ValueError(f"{where}/{name}: missing attribute {err}; the file is incomplete or corrupt") from None
        except (TypeError, ValueError) as err:
            raise ValueError(f"{where}/{name}: a damaged attribute ({err}); the file is corrupt") from None
        values = read_array(g, "values", where, verify=version >= 2,
                            bound=_axis_text(channels, units, start_s, step_s, utc_offset_h))
        try:
            return cls(jnp.asarray(values), channels, units, start_s, step_s, utc_offset_h)
        except ValueError as err:
            raise ValueError(f"{where}: array '{g.name.lstrip('/')}/values' makes no valid trajectory: {err}") \
                from None

    def to_csv(self, path: str | Path) -> None:
        """Write a CSV: local time, UTC POSIX seconds, then ``name [unit]`` columns."""
        v = np.asarray(self.values)
        stamps = self.datetimes().astype(str)
        head = ["time_local", "time_utc_s"] + [f"{c} [{u}]" for c, u in zip(self.channels, self.units)]
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(",".join(head) + "\n")
            for k in range(self.n_steps):
                fh.write(f"{stamps[k]},{self.start_s + k * self.step_s:.0f},"
                         + ",".join(f"{x:.6g}" for x in v[k]) + "\n")


def _axis_text(channels, units, start_s, step_s, utc_offset_h) -> str:
    """Channel names, units and time axis as canonical text (floats by ``repr``: exact)."""
    return json.dumps({"channels": list(channels), "units": list(units), "start_s": float(start_s),
                       "step_s": float(step_s), "utc_offset_h": float(utc_offset_h)})


def _same_time(a: float, b: float) -> bool:
    """Equal POSIX stamps up to a millisecond (``np.isclose`` is relative: useless here)."""
    return abs(a - b) < 1e-3


def concatenate(parts: Sequence[Trajectory]) -> Trajectory:
    """Join trajectories in time; each must start one step after the previous ends.

    All parts need the same channels, units and step.
    """
    if not parts:
        raise ValueError("concatenate: expected at least one trajectory")
    first = parts[0]
    for k, p in enumerate(parts[1:], start=1):
        if p.channels != first.channels or p.units != first.units:
            raise ValueError(f"concatenate: part {k} has channels {p.channels}, expected {first.channels}")
        if not np.isclose(p.step_s, first.step_s):
            raise ValueError(f"concatenate: part {k} has step {p.step_s} s, expected {first.step_s} s")
        prev = parts[k - 1]
        if not _same_time(p.start_s, prev.end_s + prev.step_s):
            raise ValueError(f"concatenate: part {k} starts at {p.datetimes()[0]}, expected one step after "
                             f"part {k - 1} ends ({prev.datetimes()[-1]})")
    return dataclasses.replace(first, values=jnp.concatenate([p.values for p in parts], axis=-2))


def merge(parts: Sequence[Trajectory]) -> Trajectory:
    """Put the channels of several trajectories on one time axis side by side."""
    if not parts:
        raise ValueError("merge: expected at least one trajectory")
    first = parts[0]
    for k, p in enumerate(parts[1:], start=1):
        if p.n_steps != first.n_steps or not _same_time(p.start_s, first.start_s) \
                or not np.isclose(p.step_s, first.step_s):
            raise ValueError(f"merge: part {k} covers {p.n_steps} samples of {p.step_s} s from "
                             f"{p.datetimes()[0]}, expected the time axis of part 0")
    channels = sum((p.channels for p in parts), ())
    if len(set(channels)) != len(channels):
        raise ValueError(f"merge: channel names collide: {channels}")
    return dataclasses.replace(first, values=jnp.concatenate([p.values for p in parts], axis=-1),
                               channels=channels, units=sum((p.units for p in parts), ()))
