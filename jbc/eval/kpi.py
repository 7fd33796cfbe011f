"""Control KPIs of the paper (section 5) and energy totals.

With ``N`` samples, zone temperatures ``T_r`` (8 zones) and comfort band
``[19, 24]`` degC:

- ``P = mean |p_el - p_pv|``: mean grid exchange, kW;
- ``P_th = mean p_th``: mean electric power of the thermal systems, kW;
- ``C = (1/N) sum_n sum_r max(T_r - 24, 0) + max(19 - T_r, 0)``: mean comfort
  violation, K (summed over zones, averaged over time, as the paper);
- ``Delta = N C / N_out``: mean deviation per violating (zone, sample) point, K
  (0 when nothing violates).
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jbc import signals
from jbc.constraints import COMFORT_BAND_C, band_violation
from jbc.eval.tables import format_table
from jbc.signals import Trajectory
from jbc.pytree import Struct



class ControlKPIs(Struct):
    """KPIs of one run (each a scalar array).

    Attributes:
      grid_exchange_kw: P, kW.
      thermal_kw: P_th, kW.
      comfort_violation_k: C, K.
      deviation_per_violation_k: Delta, K.
      violation_rate: fraction of (zone, sample) points outside the band.
      discomfort_kh: degree-hours outside the band, summed over zones, K h.
      electricity_kwh, thermal_kwh, pv_kwh, import_kwh, export_kwh: energy totals, kWh.
      pv_self_consumption: share of PV energy used in the building (1 - export / PV).
    """

    grid_exchange_kw: jax.Array
    thermal_kw: jax.Array
    comfort_violation_k: jax.Array
    deviation_per_violation_k: jax.Array
    violation_rate: jax.Array
    discomfort_kh: jax.Array
    electricity_kwh: jax.Array
    thermal_kwh: jax.Array
    pv_kwh: jax.Array
    import_kwh: jax.Array
    export_kwh: jax.Array
    pv_self_consumption: jax.Array


def control_kpis_from_arrays(t_zone, p_el, p_pv, p_th, *, step_s: float = 900.0,
                             comfort_c: tuple[float, float] = COMFORT_BAND_C) -> ControlKPIs:
    """KPIs from ``t_zone [N, 8]`` degC and powers ``[N]`` kW (block means).

    Pure JAX: jittable, vmappable over runs, differentiable almost everywhere.
    """
    low, high = comfort_c
    excess = band_violation(t_zone, low, high)  # [N, 8]
    n = t_zone.shape[0]
    c = excess.sum(axis=1).mean()
    n_out = jnp.sum((t_zone > high) | (t_zone < low))
    delta = jnp.where(n_out > 0, excess.sum() / jnp.maximum(n_out, 1), 0.0)
    h = step_s / 3600.0
    net = p_el - p_pv
    imp = jnp.maximum(net, 0.0).sum() * h
    exp = jnp.maximum(-net, 0.0).sum() * h
    pv = p_pv.sum() * h
    return ControlKPIs(
        grid_exchange_kw=jnp.abs(net).mean(), thermal_kw=p_th.mean(), comfort_violation_k=c,
        deviation_per_violation_k=delta, violation_rate=n_out / (n * t_zone.shape[1]),
        discomfort_kh=excess.sum() * h, electricity_kwh=p_el.sum() * h, thermal_kwh=p_th.sum() * h,
        pv_kwh=pv, import_kwh=imp, export_kwh=exp,
        pv_self_consumption=jnp.where(pv > 0, 1.0 - exp / jnp.maximum(pv, 1e-12), 0.0))


def control_kpis(traj: Trajectory, *, comfort_c: tuple[float, float] = COMFORT_BAND_C) -> ControlKPIs:
    """KPIs of a 15-minute run trajectory (channels ``t_zone_1..8``, ``p_el``, ``p_pv``, ``p_th``)."""
    return control_kpis_from_arrays(traj.array(signals.OUTPUTS), traj["p_el"], traj["p_pv"], traj["p_th"],
                                    step_s=traj.step_s, comfort_c=comfort_c)


def format_kpi_table(rows: dict[str, ControlKPIs], *, extra: dict[str, dict[str, object]] | None = None,
                     title: str | None = None) -> str:
    """The paper's Table 2 columns plus energy totals, one row per run.

    ``extra`` adds columns per row (e.g. ``{"RB 20": {"projected": 12}}``).
    """
    extra = extra or {}
    extra_cols = sorted({k for v in extra.values() for k in v})
    header = ["controller", "P (kW)", "P_th (kW)", "C (K)", "Delta (K)", "out (%)", "discomfort (Kh)",
              "E_el (kWh)", "PV self-cons. (%)"] + extra_cols
    body = []
    for name, k in rows.items():
        body.append([name, float(k.grid_exchange_kw), float(k.thermal_kw), f"{float(k.comfort_violation_k):.2e}",
                     f"{float(k.deviation_per_violation_k):.2e}", 100 * float(k.violation_rate),
                     float(k.discomfort_kh), float(k.electricity_kwh), 100 * float(k.pv_self_consumption)]
                    + [extra.get(name, {}).get(c, "") for c in extra_cols])
    return format_table(header, body, digits=[0, 2, 2, 0, 0, 2, 1, 0, 1] + [0] * len(extra_cols), title=title)


def kpis_as_dict(k: ControlKPIs) -> dict[str, float]:
    """Plain floats by field name (for JSON/CSV/HDF5 attributes)."""
    return {f.name: float(np.asarray(getattr(k, f.name))) for f in fields(k)}


def kpi_table_of_files(paths, *, skip_days: float = 0.0, days: float | None = None) -> str:
    """The KPI table (with its legend) of closed-loop trajectory files, one row per file.

    Args:
      paths: trajectory files (``jbc simulate`` / ``jbc mpc`` / ``jbc reproduce``); each row is named by the
        file's ``controller`` attribute (the file's name where two share it).
      skip_days: recorded days left out first; days: recorded days scored (``None``: the rest).

    A run with solver iterations (an MPC) adds its median step time and its solver statuses.

    Raises:
      ValueError: a file that is no trajectory, or one shorter than the window (both lengths named).
    """
    import collections

    from jbc._hdf5 import open_checked
    from jbc.eval.tables import with_kpi_legend
    from jbc.status import Status

    rows, extra, seen = {}, {}, collections.Counter()
    for path in map(Path, paths):
        with open_checked(path, "kpi_table_of_files") as f:
            traj = Trajectory.from_hdf5(f, "trajectory")
            name = str(f["trajectory"].attrs.get("controller", path.stem))
        per_day = 86400.0 / float(traj.step_s)
        first, n = int(round(skip_days * per_day)), None if days is None else int(round(days * per_day))
        if traj.n_steps < first + (n if n is not None else 1):
            raise ValueError(f"{path}: {traj.n_steps} recorded blocks ({traj.n_steps / per_day:g} days), fewer "
                             f"than --skip-days {skip_days:g}{'' if n is None else f' + --days {days:g}'} ask for")
        traj = traj.isel(first, traj.n_steps if n is None else first + n)
        seen[name] += 1
        name = name if seen[name] == 1 else f"{name} ({path})"
        rows[name] = control_kpis(traj)
        if "iterations" in traj and float(np.max(np.asarray(traj["iterations"]))) > 0:
            status = collections.Counter(Status(int(v)).name for v in np.asarray(traj["solver_status"]))
            extra[name] = {"median step (s)": f"{float(np.median(np.asarray(traj['solve_time_s']))):.2f}",
                           "solver statuses": ", ".join(f"{c} {k}" for k, c in status.most_common())}
    window = (f"{days:g} days" if days is not None else "every recorded block") + \
        (f" after the first {skip_days:g} recorded days" if skip_days else "")
    return with_kpi_legend(format_kpi_table(rows, extra=extra, title=f"Closed-loop KPIs, {window}"),
                           describe_sets=False)
