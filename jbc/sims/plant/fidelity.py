"""Driving the plant like an EnergyPlus trace of the same building, and scoring the match.

The traces in ``../shared/energym/traces/*.npz`` (see that folder's README)
hold 15-minute blocks of an EnergyPlus 25.2 co-simulation of the IDF: the
9 controls applied (key ``u``, named in ``u_names``, an order different
from `jbc.signals.CONTROLS`), zone temperatures at block ends, powers as
block means in W. `run_like_trace` reproduces the run with the JAX plant:
the same weather file (its year set to the trace's), EnergyPlus' warm-up
(the first day repeated under the first block's controls), then the
trace's controls block by block; `fidelity_metrics` scores the result.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jbc import calendar, signals
from jbc.sims.plant.core import initial_state, simulate_chunked
from jbc.sims.plant.drivers import CONTROL_STEP_S, SUBSTEPS, make_drivers
from jbc.sims.plant.outputs import PLANT_CHANNELS, PLANT_UNITS
from jbc.sims.plant.params import PlantParams

#: Trace control names, by `jbc.signals.CONTROLS` channel.
TRACE_CONTROLS = {
    **{f"sp_zone_{i}": f"P{i}_T_Thermostat_sp" for i in range(1, 5)},
    **{f"sp_tank_{i}": f"P{i}_T_Tank_sp" for i in range(1, 5)},
    "sp_hp": "Bd_T_HP_sp",
}
STEPS_PER_DAY = 480


@dataclass(frozen=True)
class Trace:
    """An EnergyPlus trace: controls in `CONTROLS` order and the recorded channels.

    Attributes:
      u_c: ``[K, 9]`` controls (degC).
      channels: ``{name: [K]}`` as stored (powers in W, temperatures in degC).
      first: the first block's end, local time text (``YYYY-MM-DD HH:MM``).
      last: the last block's end.
    """

    u_c: np.ndarray
    channels: dict
    first: str
    last: str

    @property
    def year(self) -> int:
        return int(self.first[:4])


def load_trace(path) -> Trace:
    """Read a trace ``.npz``; ``ValueError`` naming a missing key or control."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"load_trace: no such file {path}")
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    for key in ("u", "u_names", "time"):
        if key not in data:
            raise ValueError(f"load_trace: {path} has no {key!r} array")
    names = [str(n) for n in data["u_names"]]
    try:
        order = [names.index(TRACE_CONTROLS[c]) for c in signals.CONTROLS]
    except ValueError as err:
        raise ValueError(f"load_trace: {path}: control {err} not in u_names {names}") from None
    times = [str(t) for t in data["time"]]
    return Trace(u_c=np.asarray(data["u"], dtype=np.float64)[:, order], channels=data, first=times[0],
                 last=times[-1])


def run_open_loop(params: PlantParams, u_c, weather, start_s: float, *, warmup_days: int = 7,
                  simulate_fn=simulate_chunked):
    """Controls ``u_c [K, 9]`` from ``start_s`` after an EnergyPlus-style warm-up; the 15-minute trajectory.

    The warm-up runs the first day ``warmup_days`` times under ``u_c[0]``, as
    EnergyPlus does before its run period, so both plants start alike.

    Args:
      params: `PlantParams` (use `energyplus_params` to compare with EnergyPlus).
      u_c: ``[K, 9]`` controls, one row per 15-minute block.
      weather: a `jbc.sims.weather.Weather` covering the period.
      start_s: UTC POSIX start of the first block.
      warmup_days: times the first day is run under the first controls.
      simulate_fn: `simulate_chunked` (default), `simulate` or a jitted `simulate`.
    """
    u_c = np.asarray(u_c, dtype=np.float64)
    k = u_c.shape[0]
    w = weather.between(start_s, start_s + k * CONTROL_STEP_S)
    drivers = make_drivers(params, w)
    if drivers.n_steps < SUBSTEPS * k:
        raise ValueError(f"run_open_loop: the weather covers {drivers.n_steps} plant steps of the "
                         f"{SUBSTEPS * k} the controls need")
    drivers = drivers.isel(0, SUBSTEPS * k)
    warm = drivers.isel(0, min(STEPS_PER_DAY, drivers.n_steps)).tile(warmup_days)
    n_warm = warm.n_steps // SUBSTEPS
    state, _ = simulate_fn(params, initial_state(params), np.repeat(u_c[:1], n_warm, axis=0), warm)
    _, traj = simulate_fn(params, state, u_c, drivers)
    return traj


def run_like_trace(params: PlantParams, trace: Trace, weather, *, warmup_days: int = 7,
                   simulate_fn=simulate_chunked):
    """Simulate the trace's period with its controls after an EnergyPlus-style warm-up.

    Args:
      params: `PlantParams` (use `energyplus_params` to compare with EnergyPlus).
      trace: `Trace`.
      weather: the weather file the trace used (`jbc.sims.weather.read_epw`
        with ``year=trace.year``), covering the trace's period.
      warmup_days, simulate_fn: as `run_open_loop`.

    Returns:
      The 15-minute `jbc.signals.Trajectory` aligned with the trace's blocks.
    """
    start = np.datetime64(trace.first.replace(" ", "T")) - np.timedelta64(15, "m")
    start_s = calendar.from_datetime64(start, weather.location.utc_offset_h)
    return run_open_loop(params, trace.u_c, weather, float(start_s), warmup_days=warmup_days,
                         simulate_fn=simulate_fn)


#: Trace keys (W or degC) of the channels `plant_errors` compares, with the factor to jbc units.
TRACE_CHANNELS = {**{f"t_zone_{j}": (f"Z0{j}_T", 1.0) for j in range(1, 9)}, "t_out": ("Ext_T", 1.0),
                  "p_th": ("P_th", 1e-3), "p_el": ("Fa_Pw_All", 1e-3), "p_pv": ("Fa_Pw_Prod", 1e-3),
                  "t_supply": ("Bd_T_HP_supply", 1.0)}


def trace_trajectory(trace: Trace, *, utc_offset_h: float = 1.0) -> signals.Trajectory:
    """The trace's `TRACE_CHANNELS` as a 15-minute `Trajectory` in jbc's names and units."""
    first = calendar.from_datetime64(np.datetime64(trace.first.replace(" ", "T")), utc_offset_h)
    names = tuple(TRACE_CHANNELS)
    values = np.stack([np.asarray(trace.channels[k], np.float64) * f for k, f in TRACE_CHANNELS.values()], axis=1)
    unit = dict(zip(PLANT_CHANNELS, PLANT_UNITS))
    units = tuple(unit[n] for n in names)
    return signals.Trajectory(values, names, units, float(first), CONTROL_STEP_S, utc_offset_h)


#: The energy-book terms `energy_book` reports (block-mean channels, kW), in the loop's order.
BOOK_TERMS = ("q_hp", "p_hp", "q_hp_source", "q_ground", "q_loop_pump", "q_coils", "q_tanks", "q_heaters",
              "q_tank_loss", "q_dhw")


def energy_book(traj) -> dict:
    """Mean of each `BOOK_TERMS` channel over ``traj`` (kW; NaN where it lacks one) and the loop's residual.

    ``loop_residual = q_hp + q_loop_pump - q_coils - q_tanks``: the heat the
    heating loop takes in and does not deliver to the zones or the tanks
    (its storage change plus whatever else the plant books there: for the
    JAX plant ``-q_loop_imbalance``, 0 with a conserving loop).
    """
    have = set(traj.channels)
    out = {n: float(np.mean(np.asarray(traj[n]))) if n in have else float("nan") for n in BOOK_TERMS}
    out["loop_residual"] = out["q_hp"] + out["q_loop_pump"] - out["q_coils"] - out["q_tanks"]
    return out


def daily_error_slope(traj, ref, channel: str = "p_th") -> tuple[float, np.ndarray, np.ndarray]:
    """Slope of the daily mean error of ``channel`` against the daily mean outdoor temperature.

    Days are whole groups of 96 blocks from the first (a last partial day
    is left out); the outdoor temperature is ``ref``'s ``t_out``.

    Returns:
      ``(slope, t_out_day [D], error_day [D])``: the least-squares slope
      (``channel``'s unit per K; NaN with fewer than 3 days or no spread in
      temperature), the daily mean temperatures (degC) and errors
      ``traj - ref``.
    """
    per_day = int(round(86400.0 / ref.step_s))
    d = ref.n_steps // per_day
    day = lambda x: np.asarray(x, np.float64)[:d * per_day].reshape(d, per_day).mean(axis=1)  # noqa: E731
    t = day(ref["t_out"])
    e = day(traj[channel]) - day(ref[channel])
    if d < 3 or np.ptp(t) < 1e-6:
        return float("nan"), t, e
    return float(np.polyfit(t, e, 1)[0]), t, e


def plant_errors(traj, ref) -> dict:
    """How ``traj`` departs from ``ref`` (two 15-minute trajectories of the same blocks).

    Returns per-zone MAE and mean difference (K, ``[8]``), mean thermal power
    and grid exchange ``|p_el - p_pv|`` of both (kW) with their relative
    errors, the slope of the daily thermal-power error against the daily
    mean outdoor temperature (kW/K, `daily_error_slope`), and the heat-pump
    supply temperature MAE (K).
    """
    if traj.n_steps != ref.n_steps:
        raise ValueError(f"plant_errors: {traj.n_steps} blocks against {ref.n_steps}")
    a = {n: np.asarray(traj[n]) for n in ("p_th", "p_el", "p_pv", "t_supply")}
    b = {n: np.asarray(ref[n]) for n in ("p_th", "p_el", "p_pv", "t_supply")}
    dz = np.stack([np.asarray(traj[f"t_zone_{j}"]) - np.asarray(ref[f"t_zone_{j}"]) for j in range(1, 9)], 1)
    grid, grid_ref = np.mean(np.abs(a["p_el"] - a["p_pv"])), np.mean(np.abs(b["p_el"] - b["p_pv"]))
    slope = daily_error_slope(traj, ref)[0] if "t_out" in ref.channels else float("nan")
    return dict(zone_mae_k=np.mean(np.abs(dz), 0), zone_bias_k=np.mean(dz, 0),
                p_th_kw=a["p_th"].mean(), p_th_ep_kw=b["p_th"].mean(), p_th_rel=a["p_th"].mean() / b["p_th"].mean() - 1,
                p_th_slope_kw_per_k=slope,
                grid_kw=grid, grid_ep_kw=grid_ref, grid_rel=grid / grid_ref - 1.0,
                supply_mae_k=np.mean(np.abs(a["t_supply"] - b["t_supply"])))


def fidelity_metrics(traj, trace: Trace) -> dict:
    """`plant_errors` of ``traj`` against an EnergyPlus trace."""
    return plant_errors(traj, trace_trajectory(trace, utc_offset_h=traj.utc_offset_h))
