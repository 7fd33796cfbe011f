"""Figures of closed-loop runs and of controllers against each other (matplotlib, Agg backend, imported lazily).

- `plot_closed_loop`: one run over time (zone temperatures with the comfort
  band, supply and outdoor temperatures, powers).
- `plot_controller_comparison`: every run as one labelled point, grid
  exchange against comfort violation (and violation rate against deviation
  per violation), as the paper's control-results figure.

Legends name channels in words with their units (`channel_label`), never by
their raw channel names. Every function writes a PNG and returns the
(closed) ``matplotlib.figure.Figure`` so that callers and tests can read its
artists.
"""

from __future__ import annotations

import re
from collections.abc import Mapping

import numpy as np

from jbc import calendar, signals
from jbc.eval.kpi import COMFORT_BAND_C, ControlKPIs
from jbc.signals import Trajectory

__all__ = ["aggregate", "channel_label", "comfort_band", "plot_closed_loop", "plot_controller_comparison",
           "plot_training", "pyplot"]

# Short names of the channels for legends and axis labels (the registry's
# descriptions, `jbc.signals.CHANNELS`, are sentences).
_SHORT = {
    **{f"t_zone_{j}": f"zone {j} air" for j in range(1, 9)},
    **{f"sp_zone_{i}": f"apartment {i} thermostat setpoint" for i in range(1, 5)},
    **{f"sp_tank_{i}": f"tank {i} bottom setpoint" for i in range(1, 5)},
    "sp_hp": "heat-pump supply setpoint",
    "ghi": "global horizontal irradiance",
    "t_out": "outdoor air",
    "rh": "outdoor relative humidity",
    "p_th": "thermal systems' electric power",
    "p_other": "appliances and lighting",
    "p_pv": "PV production",
    "p_el": "building electric demand",
    "t_supply": "heat-pump supply water",
    "t_return": "heat-pump return water",
    "t_loop": "loop water",
}


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (files only, no display), imported on first use."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def channel_label(name: str, unit: str | None = None, *, suffix: str = "") -> str:
    """A readable legend label with the unit: ``"t_zone_1" -> "zone 1 air (degC)"``.

    ``unit`` defaults to the registry's (`jbc.signals.CHANNELS`); ``suffix``
    goes before the unit (``", hourly mean"``). A channel with neither a short
    name nor a registry entry keeps its name.
    """
    reg = signals.CHANNELS.get(name)
    text = _SHORT.get(name) or (reg.description if reg is not None else name)
    unit = unit if unit is not None else (reg.unit if reg is not None else None)
    return f"{text}{suffix} ({unit})" if unit else f"{text}{suffix}"


def comfort_band(ax, comfort_c: tuple[float, float] = COMFORT_BAND_C) -> None:
    """Shade the comfort band on ``ax`` (labelled ``"comfort band 19-24 degC"``) with dashed red edges."""
    low, high = comfort_c
    ax.axhspan(low, high, color="tab:green", alpha=0.10, lw=0, label=f"comfort band {low:g}-{high:g} degC")
    for bound in (low, high):
        ax.axhline(bound, color="tab:red", ls="--", lw=1.0)


def aggregate(t, x, per: int):
    """Means, minima and maxima of ``x [T]`` or ``[T, n]`` over consecutive groups of ``per`` samples.

    The last partial group is dropped; each group is stamped with its middle
    sample's time. Returns ``(t [G], mean, min, max)`` (each ``[G]`` or ``[G, n]``).
    """
    x = np.asarray(x)
    g = len(x) // per
    xs = x[:g * per].reshape((g, per) + x.shape[1:])
    return np.asarray(t)[per // 2:g * per:per], xs.mean(axis=1), xs.min(axis=1), xs.max(axis=1)


def _hourly(t, x, per_hour):
    """Hourly means of ``x`` (last partial hour dropped) on the hour stamps of ``t``."""
    n = len(x) - len(x) % per_hour
    return t[per_hour - 1:n:per_hour], np.asarray(x)[:n].reshape(-1, per_hour).mean(axis=1)


def _unit(traj: Trajectory, name: str) -> str:
    return traj.units[traj.index(name)]


def _panels(axes, traj: Trajectory, sl: slice, per_hour: int, supply_channel: str) -> None:
    t = traj.datetimes()[sl]
    zones = np.asarray(traj.array(signals.OUTPUTS))[sl]
    ax = axes[0]
    comfort_band(ax)
    ax.fill_between(t, zones.min(axis=1), zones.max(axis=1), color="tab:blue", alpha=0.3, lw=0,
                    label="zone air, 8 zones: min-max (degC)")
    ax.plot(t, zones.mean(axis=1), color="tab:blue", lw=0.8, label="zone air, 8 zones: mean (degC)")
    if "sp_zone_1" in traj:
        sps = np.asarray(traj.array([f"sp_zone_{k}" for k in range(1, 5)]))[sl]
        ax.step(t, sps.mean(axis=1), where="pre", color="k", lw=0.8, ls=":",
                label="thermostat setpoint, 4 apartments: mean (degC)")
    ax.set_ylabel("zone air temperature (degC)")
    ax = axes[1]
    if "sp_hp" in traj:
        ax.step(t, np.asarray(traj["sp_hp"])[sl], where="pre", color="tab:purple", lw=0.8,
                label=channel_label("sp_hp", _unit(traj, "sp_hp")))
    if supply_channel in traj:
        ax.plot(t, np.asarray(traj[supply_channel])[sl], color="tab:pink", lw=0.6,
                label=channel_label(supply_channel, _unit(traj, supply_channel)))
    ax.plot(t, np.asarray(traj["t_out"])[sl], color="tab:cyan", lw=0.8,
            label=channel_label("t_out", _unit(traj, "t_out")))
    ax.set_ylabel("temperature (degC)")
    ax = axes[2]
    for name, color in (("p_el", "k"), ("p_th", "tab:red"), ("p_pv", "tab:orange")):
        if name in traj:
            th, xh = _hourly(t, np.asarray(traj[name])[sl], per_hour)
            ax.plot(th, xh, lw=0.7, color=color, label=channel_label(name, _unit(traj, name), suffix=", hourly mean"))
    ax.set_ylabel("power (kW)")
    for a in axes:
        a.grid(alpha=0.3)


def plot_closed_loop(traj: Trajectory, path, *, title: str = "", supply_channel: str = "t_supply",
                     zoom_days: float = 7.0):
    """A PNG of one run: the whole period (left) and its first ``zoom_days`` (right).

    Rows: zone temperatures (band over the 8 zones, mean, setpoint, comfort
    band), heat-pump supply setpoint and water with the outdoor temperature,
    and hourly electric demand, thermal power and PV. Legends (right column)
    name each line in words with its unit.

    Returns:
      the ``Figure`` (closed: its artists can be read, it is not shown).
    """
    plt = pyplot()
    per_hour = max(1, int(round(3600 / traj.step_s)))
    zoom = min(traj.n_steps, int(round(zoom_days * 86400 / traj.step_s)))
    fig, axes = plt.subplots(3, 2, figsize=(15, 9), sharex="col", sharey="row",
                             gridspec_kw=dict(width_ratios=(2, 1)), constrained_layout=True)
    _panels(axes[:, 0], traj, slice(None), per_hour, supply_channel)
    _panels(axes[:, 1], traj, slice(0, zoom), per_hour, supply_channel)
    axes[0, 0].set_title("whole run")
    axes[0, 1].set_title(f"first {calendar.days_text(zoom * traj.step_s / 86400)}")  # the run may be shorter
    for row in range(3):
        axes[row, 1].legend(fontsize=7, loc="upper right")
    for ax in axes[-1]:
        ax.tick_params(axis="x", labelrotation=30)
    fig.suptitle(title)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return fig


def _family(name: str) -> str:
    """``"RB 19.5" -> "RB"``, ``"LSS-NL3" -> "LSS-NL"``: the name without its trailing number."""
    return re.sub(r"[\s_-]*\d+(\.\d+)?\s*(degC|C)?$", "", name) or name


def plot_controller_comparison(kpis: Mapping[str, ControlKPIs], path, *, title: str = ""):
    """Controllers against each other: one labelled point per run, as the paper's control-results figure.

    Left: mean grid exchange ``P`` (kW) against mean comfort violation ``C``
    (K); right: violation rate (% of zone samples outside the comfort band)
    against mean deviation per violation ``Delta`` (K). Points share a
    marker and colour per family (the name without its number: ``RB``,
    ``LSS-NL``, ``ENC-DEC``); each is annotated with its name.

    Args:
      kpis: `jbc.eval.kpi.ControlKPIs` by controller name (at least one).
      path: the PNG to write.

    Returns:
      the ``Figure`` (closed).
    """
    if not kpis:
        raise ValueError("plot_controller_comparison: kpis: expected at least one controller's KPIs, got none")
    plt = pyplot()
    low, high = COMFORT_BAND_C
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.5), constrained_layout=True)
    families = list(dict.fromkeys(_family(n) for n in kpis))
    markers = "soD^v<>P*X"
    panels = (
        (lambda k: float(k.comfort_violation_k), lambda k: float(k.grid_exchange_kw),
         "mean comfort violation C (K, summed over the 8 zones)", "mean grid exchange P = mean |p_el - p_pv| (kW)",
         "grid exchange vs comfort violation"),
        (lambda k: float(k.deviation_per_violation_k), lambda k: 100.0 * float(k.violation_rate),
         "mean deviation per violating point Delta (K)",
         f"violation rate: zone samples outside {low:g}-{high:g} degC (%)",
         "violation rate vs deviation per violation"),
    )
    for ax, (fx, fy, xlabel, ylabel, subtitle) in zip(axes, panels):
        xy = {n: (fx(k), fy(k)) for n, k in kpis.items()}
        span = [max(np.ptp([p[d] for p in xy.values()]), 1e-12) for d in (0, 1)]
        seen: dict[tuple[int, int], int] = {}
        for i, fam in enumerate(families):
            names = [n for n in kpis if _family(n) == fam]
            ax.scatter([xy[n][0] for n in names], [xy[n][1] for n in names], s=45,
                       marker=markers[i % len(markers)], color=f"C{i % 10}", zorder=3, label=fam)
            for n in names:
                cell = (round(50 * xy[n][0] / span[0]), round(50 * xy[n][1] / span[1]))
                stack = seen[cell] = seen.get(cell, -1) + 1  # points on top of each other: labels stacked
                ax.annotate(n, xy[n], xytext=(5, 4 + 10 * stack), textcoords="offset points", fontsize=8)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(subtitle)
        ax.margins(0.15)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best", title="controllers")
    fig.suptitle(title or "controllers compared (lower left is better)")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return fig


def plot_training(history: Mapping, path, *, labels=None, title: str = "") -> None:
    """Training and validation loss against iterations, one colour per instance (log scale).

    ``history``: `jbc.models.enc_dec_training.Trained.history` (``iteration [E]``, ``train_loss`` and
    ``val_loss [E, I]``).
    """
    plt = pyplot()
    it = np.asarray(history["iteration"])
    train, val = (np.asarray(history[k]).reshape(len(it), -1) for k in ("train_loss", "val_loss"))
    labels = labels or [f"instance {i + 1}" for i in range(train.shape[1])]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i, label in enumerate(labels):
        line, = ax.plot(it, val[:, i], label=f"{label} validation")
        ax.plot(it, train[:, i], color=line.get_color(), alpha=0.5, linestyle="--", label=f"{label} training")
    ax.set_yscale("log")
    ax.set_xlabel("iteration (batch)")
    ax.set_ylabel("mean squared error (standardised y, p_th)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
