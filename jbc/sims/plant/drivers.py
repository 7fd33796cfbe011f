"""Exogenous inputs of the plant, one row per 3-minute step, precomputed outside the scan.

`make_drivers` resamples the weather to the plant step (irradiation
conserved, `jbc.sims.weather.resample`), and evaluates vectorised: solar
gains per zone through the windows and opaque surfaces, internal gains from
the IDF's schedules (`jbc.sims.plant.loads`, read at each interval's
midpoint in local standard time), appliance and lighting power, PV power
(`jbc.sims.pv.pv_power`), hot-water draws and the mains temperature. The
plant step reads one row; the 15-minute view for forecasts is
`drivers_to_blocks`.

Time: row ``n`` is the interval ``(t_n - 180 s, t_n]`` with
``t_n = start_s + n * step_s`` (UTC POSIX seconds): irradiance, gains and
powers are its means, ``t_out`` and ``rh`` the values at ``t_n``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import field

import jax
import jax.numpy as jnp
import numpy as np

from jbc import signals
from jbc.sims import pv as _pv
from jbc.sims.plant import envelope, loads
from jbc.sims.plant.params import PlantParams
from jbc.pytree import Struct

PLANT_STEP_S = 180.0
CONTROL_STEP_S = 900.0
SUBSTEPS = 5
_STATIC = dict(static=True)


class Drivers(Struct):
    """Everything exogenous per plant step; leaves ``[N, ...]`` (or one step without the axis).

    Attributes:
      t_out: outdoor temperature ``[N]``, degC.
      rh: outdoor relative humidity ``[N]``, %.
      ghi: global horizontal irradiance ``[N]``, W/m2.
      q_solar_w: solar heat per zone (windows + opaque surfaces) ``[N, 8]``, W.
      q_int_w: internal sensible heat per zone (people, lights, appliances) ``[N, 8]``, W.
      q_int_rad_w: its radiant part, to the mass node ``[N, 8]``, W.
      p_other_kw: appliances and lighting electricity ``[N]``, kW.
      p_pv_kw: PV AC power ``[N]``, kW.
      dhw_m3_s: hot-water draw per tank at the 60 degC target ``[N, 4]``, m3/s.
      t_mains_c: cold-water temperature ``[N]``, degC.
      inf_extra: infiltration above the winter rate, as a multiple of it ``[N]``
        (1 at summer nights, else 0).
      start_s: UTC POSIX end of the first interval (static, so it keys jit caches: a
        jitted consumer of slices with different starts recompiles; the step never reads
        it, so give slices one common value, as `simulate_chunked` does).
      step_s: 180 (static).
      utc_offset_h: local standard time minus UTC (static).
    """

    t_out: jax.Array
    rh: jax.Array
    ghi: jax.Array
    q_solar_w: jax.Array
    q_int_w: jax.Array
    q_int_rad_w: jax.Array
    p_other_kw: jax.Array
    p_pv_kw: jax.Array
    dhw_m3_s: jax.Array
    t_mains_c: jax.Array
    inf_extra: jax.Array
    start_s: float = field(metadata=_STATIC)
    step_s: float = field(default=PLANT_STEP_S, metadata=_STATIC)
    utc_offset_h: float = field(default=0.0, metadata=_STATIC)

    @property
    def n_steps(self) -> int:
        return int(np.shape(self.t_out)[0])

    def check_shapes(self, *, what: str = "Drivers", steps: int | None = None, time_axis: bool = True) -> None:
        """Raise ``ValueError`` unless every leaf is ``[N, *trailing]`` with one ``N`` (``steps`` if given).

        Shapes are static: this works on traced drivers, so the plant's entry
        points call it under ``jit`` too. ``time_axis=False``: one step
        (`at`), leaves without the ``N`` axis.
        """
        n = None
        for name, trailing in _TRAILING.items():
            shape = tuple(jnp.shape(getattr(self, name)))
            lead = shape[:len(shape) - len(trailing)] if len(shape) >= len(trailing) else None
            ok = lead is not None and shape[len(lead):] == trailing and len(lead) == (1 if time_axis else 0)
            if ok and time_axis:
                n = lead[0] if n is None else n
                ok = lead[0] == n and (steps is None or n == steps)
            if not ok:
                want = ("[" + ", ".join([str(steps) if steps is not None else "N"] * time_axis
                                        + [str(t) for t in trailing]) + "]")
                got = f"{list(shape)}" + (f" (other leaves have {n} steps)" if n is not None else "")
                raise ValueError(f"{what}.{name}: expected shape {want}, got {got}")

    def __check_init__(self) -> None:
        self.check_shapes()
        for name, (lo, hi) in _RANGES.items():
            a = np.asarray(getattr(self, name), dtype=np.float64)
            bad = ~np.isfinite(a) | (a < lo) | (a > hi)
            if bad.any():
                i = np.unravel_index(int(np.argmax(bad)), a.shape)
                raise ValueError(f"Drivers.{name}: expected finite values in [{lo:g}, {hi:g}], got {a[i]} at "
                                 f"step {i[0] if i else 0} of {a.shape[0] if a.ndim else 1}")

    def times_s(self) -> np.ndarray:
        """UTC POSIX interval ends ``[N]`` (float64)."""
        return self.start_s + self.step_s * np.arange(self.n_steps, dtype=np.float64)

    def isel(self, start: int, stop: int) -> "Drivers":
        """Steps ``start:stop`` (Python slice semantics)."""
        i0, i1, _ = slice(start, stop).indices(self.n_steps)
        arrays = {f.name: getattr(self, f.name)[i0:i1] for f in dataclasses.fields(self)
                  if not f.metadata.get("static")}
        return dataclasses.replace(self, **arrays, start_s=self.start_s + i0 * self.step_s)

    def tile(self, n: int) -> "Drivers":
        """The steps repeated ``n`` times end to end (same ``start_s``): EnergyPlus-style warm-up days."""
        return jax.tree_util.tree_map(lambda x: jnp.concatenate([x] * n), self)

    def at(self, i) -> "Drivers":
        """One step (leaves without the time axis), as `jbc.sims.plant.step` takes it."""
        return jax.tree_util.tree_map(lambda x: x[i], self)


#: Trailing shape of each leaf after the time axis.
_TRAILING = dict(t_out=(), rh=(), ghi=(), q_solar_w=(8,), q_int_w=(8,), q_int_rad_w=(8,), p_other_kw=(),
                 p_pv_kw=(), dhw_m3_s=(4,), t_mains_c=(), inf_extra=())
#: What `Drivers` accept: the weather channels' ranges, non-negative gains and powers.
_RANGES = dict(t_out=(signals.CHANNELS["t_out"].low, signals.CHANNELS["t_out"].high),
               rh=(signals.CHANNELS["rh"].low, signals.CHANNELS["rh"].high),
               ghi=(signals.CHANNELS["ghi"].low, signals.CHANNELS["ghi"].high),
               q_solar_w=(0.0, np.inf), q_int_w=(0.0, np.inf), q_int_rad_w=(0.0, np.inf), p_other_kw=(0.0, np.inf),
               p_pv_kw=(0.0, np.inf), dhw_m3_s=(0.0, np.inf), t_mains_c=(0.0, 100.0), inf_extra=(0.0, np.inf))


def _checked_weather(weather) -> int:
    """Check ``weather`` for `make_drivers`; how many plant steps it gives."""
    if not hasattr(weather, "resample") or not hasattr(weather, "t_out"):
        raise ValueError(f"make_drivers: weather: expected a jbc.sims.weather.Weather, got {type(weather).__name__}")
    weather.validate()
    if not (weather.step_s % PLANT_STEP_S == 0 or PLANT_STEP_S % weather.step_s == 0):
        raise ValueError(f"make_drivers: weather step {weather.step_s} s must divide or be a multiple of "
                         f"{PLANT_STEP_S:g} s")
    if weather.wind is None:
        raise ValueError("make_drivers: weather.wind is None; the PV cell temperature needs wind "
                         "(replace it with a constant series, e.g. dataclasses.replace(w, wind=...))")
    ratio = weather.step_s / PLANT_STEP_S
    n = weather.n_steps * int(round(ratio)) if ratio >= 1 else weather.n_steps // int(round(1 / ratio))
    if n == 0:
        raise ValueError(f"make_drivers: weather: {weather.n_steps} samples of {weather.step_s:g} s are fewer "
                         f"than one plant step of {PLANT_STEP_S:g} s")
    return n


def make_drivers(params: PlantParams, weather) -> Drivers:
    """Drivers for every 3-minute step of ``weather`` (host-side, vectorised).

    Args:
      params: `PlantParams` (solar apertures, gains, PV, draws).
      weather: `jbc.sims.weather.Weather` on any step dividing or divided by
        180 s; resampled with ``weather.resample(180.0)``.

    Returns:
      `Drivers` with ``N`` rows, the resampled weather's time axis.

    Raises:
      ValueError: malformed parameters or weather (shape, NaN, range), an
        incompatible step, or no wind series.
    """
    if not isinstance(params, PlantParams):
        raise ValueError(f"make_drivers: params: expected a PlantParams, got {type(params).__name__}")
    params.validate()
    n_out = _checked_weather(weather)
    w = _edge_padded(weather).resample(PLANT_STEP_S)
    dtype = jnp.result_type(w.ghi)
    utc = float(w.location.utc_offset_h)
    t_mid = w.times_s() - 0.5 * w.step_s
    hour, month, doy = loads.local_hours(t_mid, utc)
    ghi = jnp.asarray(w.ghi, dtype)
    q_win, q_opaque = envelope.solar_gains_w(params.envelope, w)
    schedules = [jnp.asarray(loads.hourly(p, hour), dtype)
                 for p in (loads.PEOPLE, loads.LIGHTS, loads.APPLIANCES, loads.DHW_FRACTION)]
    q_int, q_rad, p_other_kw, dhw = _internal_gains(params.gains, params.tanks.peak_draw_m3_s, ghi, *schedules)
    inf = loads.infiltration_schedule(hour, month) / loads.INFILTRATION_WINTER - 1.0
    arrays = dict(
        t_out=jnp.asarray(w.t_out, dtype), rh=jnp.asarray(w.rh, dtype), ghi=ghi,
        q_solar_w=q_win + q_opaque, q_int_w=q_int, q_int_rad_w=q_rad, p_other_kw=p_other_kw,
        p_pv_kw=jnp.asarray(_pv.pv_power(params.pv, w), dtype),
        dhw_m3_s=dhw, t_mains_c=jnp.asarray(loads.mains_temperature_c(doy), dtype),
        inf_extra=jnp.asarray(inf, dtype),
    )
    return Drivers(**{k: v[:n_out] for k, v in arrays.items()}, start_s=float(w.start_s), step_s=PLANT_STEP_S,
                   utc_offset_h=utc)


def _edge_padded(weather):
    """``weather`` with its last sample repeated up to a power-of-two length (at least 64 samples).

    Every stage of `make_drivers` is one compiled program per length, about 3 s of compilation in all;
    on these few lengths a process compiles them once for runs of any length. The padding changes none
    of the returned values beyond rounding (1e-11 relative, measured): the stages act sample by sample,
    and the resampling's end rule (the last boundary's rate is the last interval's mean) is what a
    repeated last interval gives.
    """
    n = weather.n_steps
    extra = max(64, 1 << (n - 1).bit_length()) - n
    if extra == 0:
        return weather
    series = {k: jnp.concatenate([v, jnp.repeat(v[-1:], extra, axis=0)]) for k, v in weather.series().items()}
    return dataclasses.replace(weather, **series)


@jax.jit
def _internal_gains(g, peak_draw_m3_s, ghi, people, lights, appliances, dhw_fraction):
    """Heat to the zones (all, radiant), W ``[N, 8]``, other electricity, kW ``[N]``, and hot-water draws,
    m3/s ``[N, 4]``, from the hourly schedules read at each step (one program per length: op by op these
    compiled anew for every length)."""
    people = people * g.people_w
    dim = 1.0 - g.daylit[None, :] * g.daylight_cut * (1.0 - jnp.exp(-ghi / g.daylight_ghi_w_m2))[:, None]
    lights = lights * (g.lights_w_per_m2 * g.floor_area_m2) * dim
    q_int = people + lights + g.appliance_heat * appliances
    q_rad = g.people_radiant * people + g.lights_radiant * lights
    p_other_kw = (jnp.sum(lights, axis=1) + jnp.sum(appliances, axis=1)) * 1e-3
    return q_int, q_rad, p_other_kw, dhw_fraction * peak_draw_m3_s


def to_blocks(x, n_blocks: int):
    """``[N, ...]`` -> ``[n_blocks, 5, ...]`` (the first ``5 n_blocks`` rows)."""
    return x[: n_blocks * SUBSTEPS].reshape((n_blocks, SUBSTEPS) + x.shape[1:])


BLOCK_CHANNELS = ("ghi", "t_out", "rh", "p_pv", "p_other")


def drivers_to_blocks(drivers: Drivers) -> signals.Trajectory:
    """The 15-minute view of the exogenous channels, as perfect forecasts.

    ``ghi``, ``p_pv`` and ``p_other`` are block means, ``t_out`` and ``rh``
    the values at each block's end; block ``k`` covers steps ``5k..5k+4``
    and is stamped at the end of step ``5k+4``. Channels `BLOCK_CHANNELS`.
    """
    k = drivers.n_steps // SUBSTEPS
    if k == 0:
        raise ValueError(f"drivers_to_blocks: {drivers.n_steps} steps are fewer than one block of {SUBSTEPS}")
    cols = [to_blocks(drivers.ghi, k).mean(axis=1), to_blocks(drivers.t_out, k)[:, -1],
            to_blocks(drivers.rh, k)[:, -1], to_blocks(drivers.p_pv_kw, k).mean(axis=1),
            to_blocks(drivers.p_other_kw, k).mean(axis=1)]
    return signals.Trajectory(values=jnp.stack(cols, axis=-1), channels=BLOCK_CHANNELS,
                              units=tuple(signals.CHANNELS[c].unit for c in BLOCK_CHANNELS),
                              start_s=drivers.start_s + (SUBSTEPS - 1) * drivers.step_s,
                              step_s=CONTROL_STEP_S, utc_offset_h=drivers.utc_offset_h)
