"""Figures of closed-loop runs (matplotlib, Agg backend, imported lazily)."""

from __future__ import annotations

import numpy as np

from jbc import signals
from jbc.eval.kpi import COMFORT_BAND_C
from jbc.signals import Trajectory


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (files only, no display), imported on first use."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _hourly(t, x, per_hour):
    """Hourly means of ``x`` (last partial hour dropped) on the hour stamps of ``t``."""
    n = len(x) - len(x) % per_hour
    return t[per_hour - 1:n:per_hour], np.asarray(x)[:n].reshape(-1, per_hour).mean(axis=1)


def _panels(axes, traj: Trajectory, sl: slice, per_hour: int, supply_channel: str) -> None:
    t = traj.datetimes()[sl]
    zones = np.asarray(traj.array(signals.OUTPUTS))[sl]
    ax = axes[0]
    ax.fill_between(t, zones.min(axis=1), zones.max(axis=1), color="tab:blue", alpha=0.3, lw=0,
                    label="zones: min-max")
    ax.plot(t, zones.mean(axis=1), color="tab:blue", lw=0.8, label="zones: mean")
    if "sp_zone_1" in traj:
        sps = np.asarray(traj.array([f"sp_zone_{k}" for k in range(1, 5)]))[sl]
        ax.step(t, sps.mean(axis=1), where="pre", color="k", lw=0.8, ls=":", label="setpoint (mean)")
    for bound in COMFORT_BAND_C:
        ax.axhline(bound, color="tab:red", ls="--", lw=1.0)
    ax.set_ylabel("zone temperature (C)")
    ax = axes[1]
    if "sp_hp" in traj:
        ax.step(t, np.asarray(traj["sp_hp"])[sl], where="pre", color="tab:purple", lw=0.8, label="sp_hp")
    if supply_channel in traj:
        ax.plot(t, np.asarray(traj[supply_channel])[sl], color="tab:pink", lw=0.6, label="supply water")
    ax.plot(t, np.asarray(traj["t_out"])[sl], color="tab:cyan", lw=0.8, label="t_out")
    ax.set_ylabel("temperature (C)")
    ax = axes[2]
    for name, color in (("p_el", "k"), ("p_th", "tab:red"), ("p_pv", "tab:orange")):
        if name in traj:
            th, xh = _hourly(t, np.asarray(traj[name])[sl], per_hour)
            ax.plot(th, xh, lw=0.7, color=color, label=f"{name} (hourly mean)")
    ax.set_ylabel("power (kW)")
    for a in axes:
        a.grid(alpha=0.3)


def plot_closed_loop(traj: Trajectory, path, *, title: str = "", supply_channel: str = "t_supply",
                     zoom_days: float = 7.0) -> None:
    """A PNG of one run: the whole period (left) and its first ``zoom_days`` (right).

    Rows: zone temperatures (band over the 8 zones, mean, setpoint, comfort
    band), heat-pump supply setpoint and water with the outdoor temperature,
    and hourly electric demand, thermal power and PV.
    """
    plt = pyplot()
    per_hour = max(1, int(round(3600 / traj.step_s)))
    zoom = min(traj.n_steps, int(round(zoom_days * 86400 / traj.step_s)))
    fig, axes = plt.subplots(3, 2, figsize=(15, 9), sharex="col", sharey="row",
                             gridspec_kw=dict(width_ratios=(2, 1)), constrained_layout=True)
    _panels(axes[:, 0], traj, slice(None), per_hour, supply_channel)
    _panels(axes[:, 1], traj, slice(0, zoom), per_hour, supply_channel)
    axes[0, 0].set_title("whole run")
    axes[0, 1].set_title(f"first {zoom_days:g} days")
    for row in range(3):
        axes[row, 1].legend(fontsize=7, loc="upper right")
    for ax in axes[-1]:
        ax.tick_params(axis="x", labelrotation=30)
    fig.suptitle(title)
    fig.savefig(path, dpi=100)
    plt.close(fig)
