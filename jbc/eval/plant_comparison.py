"""Two plants under identical controls, side by side: the error table and one figure per run.

The runs come from `jbc.experiments.plant_comparison.compare_plants`.
"""

from __future__ import annotations

import numpy as np

from jbc.eval.tables import format_table
from jbc.sims.plant.fidelity import BOOK_TERMS, daily_error_slope, energy_book


def format_comparison_table(rows: dict, *, title: str = "") -> str:
    """Markdown table of `jbc.sims.plant.fidelity.plant_errors` results, one row per control set.

    ``slope`` is the daily thermal-power error against the daily mean
    outdoor temperature (kW/K; 0 where the candidate's error does not
    depend on the weather); ``n/a``, with a line under the table saying
    why, where there is none (`jbc.sims.plant.fidelity.daily_error_slope`).
    """
    header = (["controls"] + [f"MAE z{j} (K)" for j in range(1, 9)]
              + ["P_th JAX / E+ (kW)", "P_th err (%)", "slope (kW/K)", "grid JAX / E+ (kW)", "grid err (%)",
                 "supply MAE (K)"])
    body = []
    for name, m in rows.items():
        slope = float(m.get("p_th_slope_kw_per_k", float("nan")))
        body.append([name] + [float(x) for x in m["zone_mae_k"]]
                    + [f"{m['p_th_kw']:.2f} / {m['p_th_ep_kw']:.2f}", 100 * m["p_th_rel"],
                       slope if np.isfinite(slope) else "n/a",
                       f"{m['grid_kw']:.2f} / {m['grid_ep_kw']:.2f}", 100 * m["grid_rel"], m["supply_mae_k"]])
    table = format_table(header, body, digits=[0] + [2] * 8 + [0, 1, 3, 0, 1, 2], title=title)
    if any(row[header.index("slope (kW/K)")] == "n/a" for row in body):
        table += ("\n\nslope n/a: too few days for a slope (it is fitted to daily means and needs at least 3 whole "
                  "days), or no spread in the daily outdoor temperature")
    return table


_BOOK_LABELS = {"q_hp": "heat pump to the loop", "p_hp": "compressor electricity", "q_hp_source": "source side",
                "q_ground": "borehole field to the source loop", "q_loop_pump": "loop pump heat",
                "q_coils": "fan coils to the zones", "q_tanks": "heat-pump coils to the tanks",
                "q_heaters": "tank elements", "q_tank_loss": "tank losses", "q_dhw": "hot water delivered",
                "loop_residual": "loop residual: q_hp + q_loop_pump - q_coils - q_tanks"}


def format_energy_book(runs: dict, *, names: tuple[str, str] = ("JAX", "E+"), title: str = "") -> str:
    """Markdown table of both plants' energy books (`jbc.sims.plant.fidelity.energy_book`, mean kW).

    Args:
      runs: ``{control set: (candidate trajectory, reference trajectory)}``
        (`jbc.experiments.plant_comparison.compare_plants`' second result).
      names: the two plants' names in the column headers.
    """
    books = {k: (energy_book(a), energy_book(b)) for k, (a, b) in runs.items()}
    header = ["term (kW)"] + [f"{k}: {names[0]} / {names[1]}" for k in books]
    body = []
    for term in BOOK_TERMS + ("loop_residual",):
        body.append([f"{term} ({_BOOK_LABELS[term]})"] + [f"{a[term]:.2f} / {b[term]:.2f}" for a, b in books.values()])
    return format_table(header, body, title=title)


def plot_error_against_outdoor(runs: dict, path, *, channel: str = "p_th", title: str = "",
                               names: tuple[str, str] = ("JAX", "EnergyPlus")):
    """Daily mean error of ``channel`` against the daily mean outdoor temperature, one colour per run.

    Each run's points carry its least-squares line; the legend gives its
    slope (`jbc.sims.plant.fidelity.daily_error_slope`). A plant whose
    errors do not depend on the weather shows flat lines around 0.

    Args:
      runs: ``{name: (candidate trajectory, reference trajectory)}``.
      path: where to write the figure (PNG).

    Returns:
      the ``Figure`` (closed).
    """
    from jbc.eval.figures import channel_label, pyplot

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 5), constrained_layout=True)
    first_ref = next(iter(runs.values()))[1]
    unit = first_ref.units[first_ref.index(channel)]
    for i, (name, (cand, ref)) in enumerate(runs.items()):
        slope, t, e = daily_error_slope(cand, ref, channel)
        ax.scatter(t, e, color=f"C{i % 10}", s=18)
        if np.isfinite(slope):  # the least-squares line passes through the points' mean
            x = np.array([t.min(), t.max()])
            ax.plot(x, e.mean() + slope * (x - t.mean()), color=f"C{i % 10}", lw=1.2,
                    label=f"{name}: slope {slope:+.3f} {unit}/K")
        else:
            ax.scatter([], [], color=f"C{i % 10}", label=f"{name}: too few days for a slope")
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("daily mean outdoor temperature (degC)")
    ax.set_ylabel(f"daily mean error, {names[0]} - {names[1]} ({unit})")
    ax.set_title(title or f"{channel_label(channel, unit='')}: daily error against outdoor temperature", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return fig


def _period(n_steps: int, step_s: float) -> tuple[int, str]:
    """Samples per group and its name: days when the run has at least 4 of them, else hours."""
    per_day = max(1, int(round(86400 / step_s)))
    if n_steps >= 4 * per_day:
        return per_day, "daily"
    return max(1, int(round(3600 / step_s))), "hourly"


def plot_comparison(jax_traj, ep_traj, path, *, title: str = "", names: tuple[str, str] = ("JAX", "EnergyPlus")):
    """Both plants under the same controls, on one figure that shows where they differ.

    Rows: the zone air temperature (mean of the 8 zones) of each plant with
    the comfort band; the error ``JAX - EnergyPlus`` per zone (the legend
    gives each zone's MAE); the heat-pump supply water of each plant with
    its setpoint; the thermal systems' electric power of each plant. Each
    plant's line is its daily mean (hourly for runs under 4 days) and its
    shading the range of the samples within the day (hour), so two fast
    traces never overlap into one unreadable band.

    Args:
      jax_traj, ep_traj: 15-minute trajectories of the same blocks (the
        candidate, dashed, and the reference).
      names: how the two plants are named in the legends.

    Returns:
      the ``Figure`` (closed).
    """
    from jbc.eval.figures import aggregate, channel_label, comfort_band, pyplot

    if jax_traj.n_steps != ep_traj.n_steps:
        raise ValueError(f"plot_comparison: {jax_traj.n_steps} blocks against {ep_traj.n_steps}")
    plt = pyplot()
    per, period = _period(jax_traj.n_steps, jax_traj.step_s)
    t = jax_traj.datetimes()
    cand, ref = names
    zones = [f"t_zone_{j}" for j in range(1, 9)]
    fig, ax = plt.subplots(4, 1, figsize=(12, 12), sharex=True, constrained_layout=True)

    def two_plants(a, x_jax, x_ep, what, unit):
        for x, name, color, ls in ((x_ep, ref, "tab:blue", "-"), (x_jax, cand, "tab:orange", "--")):
            tg, mean, lo, hi = aggregate(t, x, per)
            a.fill_between(tg, lo, hi, color=color, alpha=0.2, lw=0, step="mid", label=f"{name}: {period} min-max")
            a.plot(tg, mean, color=color, ls=ls, lw=1.2, drawstyle="steps-mid",
                   label=f"{name}: {what}, {period} mean ({unit})")

    zj = np.stack([np.asarray(jax_traj[z]) for z in zones], axis=1)
    ze = np.stack([np.asarray(ep_traj[z]) for z in zones], axis=1)
    two_plants(ax[0], zj.mean(axis=1), ze.mean(axis=1), "zone air, mean of the 8 zones", "degC")
    lims = ax[0].get_ylim()  # fit the plants, not the band: it shows where it overlaps them
    comfort_band(ax[0])
    ax[0].set_ylim(*lims)
    ax[0].set_ylabel("zone air (degC)")

    err = zj - ze
    tg, mean, _, _ = aggregate(t, err, per)
    for j in range(8):
        ax[1].plot(tg, mean[:, j], color=f"C{j}", lw=1.0, drawstyle="steps-mid",
                   label=f"zone {j + 1} (MAE {np.mean(np.abs(err[:, j])):.2f} K)")
    ax[1].axhline(0.0, color="k", lw=0.6)
    ax[1].set_ylabel(f"{cand} - {ref} (K)")
    ax[1].set_title(f"zone air error {cand} - {ref}, {period} mean per zone", fontsize=9)

    if "t_supply" in jax_traj and "t_supply" in ep_traj:
        two_plants(ax[2], np.asarray(jax_traj["t_supply"]), np.asarray(ep_traj["t_supply"]),
                   channel_label("t_supply", unit=""), "degC")
    tg, sp, _, _ = aggregate(t, np.asarray(jax_traj["sp_hp"]), per)
    ax[2].plot(tg, sp, color="k", lw=0.8, ls=":", drawstyle="steps-mid",
               label=channel_label("sp_hp", suffix=f", {period} mean"))
    ax[2].set_ylabel("water (degC)")

    two_plants(ax[3], np.asarray(jax_traj["p_th"]), np.asarray(ep_traj["p_th"]), channel_label("p_th", unit=""),
               "kW")
    ax[3].set_ylabel("power (kW)")
    for a, ncol in zip(ax, (3, 4, 3, 2)):
        a.grid(alpha=0.3)
        a.legend(loc="best", fontsize=7, ncol=ncol)
    ax[0].set_title(title)
    ax[-1].tick_params(axis="x", labelrotation=30)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return fig
