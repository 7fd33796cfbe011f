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

import jax
import jax.numpy as jnp
import numpy as np

from jbc import signals
from jbc.sims.plant.core import initial_state, simulate_chunked
from jbc.sims.plant.drivers import SUBSTEPS, Drivers, make_drivers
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


def _repeat(d: Drivers, n: int) -> Drivers:
    return jax.tree_util.tree_map(lambda x: jnp.concatenate([x] * n), d)


def run_like_trace(params: PlantParams, trace: Trace, weather, *, warmup_days: int = 7,
                   simulate_fn=simulate_chunked):
    """Simulate the trace's period with its controls after an EnergyPlus-style warm-up.

    Args:
      params: `PlantParams` (use `energyplus_params` to compare with EnergyPlus).
      trace: `Trace`.
      weather: the weather file the trace used (`jbc.sims.weather.read_epw`
        with ``year=trace.year``), covering the trace's period.
      warmup_days: times the first day is run under the first controls.
      simulate_fn: `simulate_chunked` (default), `simulate` or a jitted `simulate`.

    Returns:
      The 15-minute `jbc.signals.Trajectory` aligned with the trace's blocks.
    """
    k = trace.u_c.shape[0]
    start = np.datetime64(trace.first.replace(" ", "T")) - np.timedelta64(15, "m")
    stop = np.datetime64(trace.last.replace(" ", "T"))
    w = weather.between(str(start).replace("T", " ")[:16], str(stop).replace("T", " ")[:16])
    drivers = make_drivers(params, w)
    if drivers.n_steps < SUBSTEPS * k:
        raise ValueError(f"run_like_trace: the weather covers {drivers.n_steps} steps of the trace's "
                         f"{SUBSTEPS * k}")
    warm = _repeat(drivers.isel(0, STEPS_PER_DAY), warmup_days)
    state, _ = simulate_fn(params, initial_state(params), np.repeat(trace.u_c[:1], 96 * warmup_days, axis=0), warm)
    _, traj = simulate_fn(params, state, trace.u_c, drivers)
    return traj


def fidelity_metrics(traj, trace: Trace) -> dict:
    """Per-zone MAE (K), relative errors of mean thermal power and grid exchange, supply MAE (K)."""
    c = trace.channels
    v = {n: np.asarray(traj[n]) for n in traj.channels}
    zone_mae = np.array([np.mean(np.abs(v[f"t_zone_{j}"] - c[f"Z0{j}_T"])) for j in range(1, 9)])
    p_th, p_th_ep = v["p_th"].mean(), c["P_th"].mean() * 1e-3
    grid = np.mean(np.abs(v["p_el"] - v["p_pv"]))
    grid_ep = np.mean(np.abs(c["Fa_Pw_All"] - c["Fa_Pw_Prod"])) * 1e-3
    return dict(zone_mae_k=zone_mae, p_th_kw=p_th, p_th_ep_kw=p_th_ep, p_th_rel=p_th / p_th_ep - 1.0,
                grid_kw=grid, grid_ep_kw=grid_ep, grid_rel=grid / grid_ep - 1.0,
                supply_mae_k=np.mean(np.abs(v["t_supply"] - c["Bd_T_HP_supply"])))


def rule_based_controls(drivers: Drivers, sp_zone: float, *, sp_tank: float = 40.0) -> np.ndarray:
    """Controls ``[K, 9]`` of the traces' rule-based controller RB ``sp_zone``, open loop.

    Zone setpoints ``sp_zone``, tank setpoints ``sp_tank``, heat-pump supply
    ``clip(55 - 0.75 t_out, 40, 55)`` from the outdoor temperature at the end
    of the previous block (the drivers' first value for the first block). It
    reads no plant state, so it can be computed from the drivers alone.
    """
    k = drivers.n_steps // SUBSTEPS
    t_out = np.asarray(drivers.t_out)
    t_prev = np.concatenate([t_out[:1], t_out[SUBSTEPS - 1:SUBSTEPS * k - 1:SUBSTEPS]])[:k]
    u = np.empty((k, len(signals.CONTROLS)))
    u[:, 0:4] = sp_zone
    u[:, 4:8] = sp_tank
    u[:, 8] = np.clip(55.0 - 0.75 * t_prev, 40.0, 55.0)
    return u
