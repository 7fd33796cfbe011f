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


def plot_comparison(jax_traj, ep_traj, path, *, title: str = "") -> None:
    """Both plants on one figure: zone temperatures (apartment 1 and 4), supply temperature, thermal power."""
    from jbc.eval.figures import pyplot

    plt = pyplot()

    t = jax_traj.datetimes()
    fig, ax = plt.subplots(4, 1, figsize=(12, 10), sharex=True)
    for a, zones in zip(ax[:2], ((1, 2), (7, 8))):
        for j, color in zip(zones, ("C0", "C1")):
            a.plot(t, np.asarray(ep_traj[f"t_zone_{j}"]), color=color, lw=0.8, label=f"zone {j} EnergyPlus")
            a.plot(t, np.asarray(jax_traj[f"t_zone_{j}"]), color=color, lw=0.8, ls="--", label=f"zone {j} JAX")
        a.plot(t, np.asarray(jax_traj[f"sp_zone_{(zones[0] + 1) // 2}"]), color="k", lw=0.6, label="setpoint")
        a.set_ylabel("degC")
        a.legend(loc="upper right", fontsize=7, ncol=5)
    ax[2].plot(t, np.asarray(ep_traj["t_supply"]), lw=0.6, label="supply EnergyPlus")
    ax[2].plot(t, np.asarray(jax_traj["t_supply"]), lw=0.6, ls="--", label="supply JAX")
    ax[2].plot(t, np.asarray(jax_traj["sp_hp"]), color="k", lw=0.6, label="sp_hp")
    ax[2].set_ylabel("degC")
    ax[2].legend(loc="upper right", fontsize=7, ncol=3)
    hourly = lambda x: np.convolve(np.asarray(x), np.ones(4) / 4, mode="same")  # noqa: E731
    ax[3].plot(t, hourly(ep_traj["p_th"]), lw=0.8, label="p_th EnergyPlus (hourly mean)")
    ax[3].plot(t, hourly(jax_traj["p_th"]), lw=0.8, ls="--", label="p_th JAX (hourly mean)")
    ax[3].set_ylabel("kW")
    ax[3].legend(loc="upper right", fontsize=7, ncol=2)
    ax[0].set_title(title)
    fig.autofmt_xdate()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
