"""Two plants under identical controls, side by side: the error table and one figure per run.

The runs come from `jbc.experiments.plant_comparison.compare_plants`.
"""

from __future__ import annotations

import numpy as np

from jbc.eval.tables import format_table


def format_comparison_table(rows: dict, *, title: str = "") -> str:
    """Markdown table of `jbc.sims.plant.fidelity.plant_errors` results, one row per control set."""
    header = (["controls"] + [f"MAE z{j} (K)" for j in range(1, 9)]
              + ["P_th JAX / E+ (kW)", "P_th err (%)", "grid JAX / E+ (kW)", "grid err (%)", "supply MAE (K)"])
    body = []
    for name, m in rows.items():
        body.append([name] + [float(x) for x in m["zone_mae_k"]]
                    + [f"{m['p_th_kw']:.2f} / {m['p_th_ep_kw']:.2f}", 100 * m["p_th_rel"],
                       f"{m['grid_kw']:.2f} / {m['grid_ep_kw']:.2f}", 100 * m["grid_rel"], m["supply_mae_k"]])
    return format_table(header, body, digits=[0] + [2] * 8 + [0, 1, 0, 1, 2], title=title)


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
