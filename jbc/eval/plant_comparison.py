"""The JAX plant against EnergyPlus under identical controls: a table and one figure per run.

Each control set is one open-loop sequence applied to both plants from
the same start, after the same warm-up (the first day under the first
controls): the four rule-based controllers (their setpoints depend only on
the outdoor temperature, so the sequence is the same on both plants) and a
seeded random piecewise-constant excitation
(`jbc.sims.excitation.piecewise_constant`).
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from jbc.eval.tables import format_table

CONTROL_SETS = ("rb19", "rb19_5", "rb20", "rb21", "random")


def comparison_controls(name: str, t_out, n_blocks: int, *, seed: int = 0, substeps: int = 5) -> np.ndarray:
    """The open-loop controls ``[n_blocks, 9]`` of one control set.

    ``t_out`` is the outdoor temperature per plant step from the start
    (what a rule-based controller would observe).
    """
    from jbc.control.rule_based import RULE_BASED, open_loop_controls
    from jbc.sims.excitation import piecewise_constant

    if name == "random":
        return np.asarray(piecewise_constant(jax.random.key(seed), n_blocks))
    if name not in RULE_BASED:
        raise ValueError(f"control set {name!r}: expected one of {CONTROL_SETS}")
    return np.asarray(open_loop_controls(RULE_BASED[name], t_out, substeps))[:n_blocks]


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


def compare_plants(model, weather, *, start: str = "02-01", days: int = 14, control_sets=CONTROL_SETS,
                   seed: int = 0, params=None, out: str | Path | None = None, mapping=None,
                   progress: bool = False) -> tuple[dict, dict]:
    """Drive both plants with each control set; errors of the JAX plant against EnergyPlus.

    Args:
      model: the EnergyPlus model (IDF path or `jbc.sims.energyplus.Idf`).
      weather: EPW path (both plants read it).
      start, days: the period (whole days from local midnight).
      control_sets: names from `CONTROL_SETS`.
      seed: seed of the random excitation.
      params: JAX `PlantParams` (default `jbc.sims.plant.energyplus_params`).
      out: folder for ``<set>_{jax,energyplus}.h5`` and ``<set>.png`` (optional).
      mapping: EnergyPlus mapping (default: Energym apartments).

    Returns:
      ``({set: plant_errors dict}, {set: (jax_traj, ep_traj)})``.
    """
    from jbc import calendar
    from jbc.sims import plant
    from jbc.sims.energyplus import EnergyPlusPlant
    from jbc.sims.plant.fidelity import plant_errors, run_open_loop
    from jbc.sims.weather import read_epw

    params = plant.energyplus_params() if params is None else params
    w = read_epw(weather)
    off = float(w.location.utc_offset_h)
    t0 = calendar.parse_local_time(start, year=calendar.year_of(float(w.start_s), off), utc_offset_h=off,
                                   field="start")
    n = int(days) * 96
    t_out = np.asarray(plant.make_drivers(params, w.between(t0, t0 + n * plant.CONTROL_STEP_S)).t_out)
    out = Path(out) if out is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    errors, runs = {}, {}
    sim = jax.jit(plant.simulate)
    with EnergyPlusPlant(model, mapping=mapping) as ep:
        for name in control_sets:
            u = comparison_controls(name, t_out, n, seed=seed, substeps=plant.SUBSTEPS)
            ep_traj = ep.simulate(u, start, weather, progress=progress)
            jax_traj = run_open_loop(params, u, w, t0, simulate_fn=sim)
            errors[name] = plant_errors(jax_traj, ep_traj)
            runs[name] = (jax_traj, ep_traj)
            if out is not None:
                attrs = {"controls": name, "weather": Path(weather).name, "start": start, "days": int(days),
                         "seed": seed}
                jax_traj.to_hdf5(out / f"{name}_jax.h5", attrs={**attrs, "plant": "jax"})
                ep_traj.to_hdf5(out / f"{name}_energyplus.h5", attrs={**attrs, "plant": "energyplus"})
                plot_comparison(jax_traj, ep_traj, out / f"{name}.png",
                                title=f"{name}: JAX plant (dashed) and EnergyPlus, {days} days from {start}")
    return errors, runs
