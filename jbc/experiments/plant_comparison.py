"""The JAX plant against EnergyPlus (or any two plants) under identical controls.

Each control set is one open-loop sequence applied to both plants from
the same start, each after its warm-up (the first day under the first
controls): the four rule-based controllers (their setpoints depend only on
the outdoor temperature, so the sequence is the same on both plants) and a
seeded random piecewise-constant excitation
(`jbc.sims.excitation.piecewise_constant`). Tables and figures:
`jbc.eval.plant_comparison`.
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from jbc import calendar
from jbc.control.rule_based import RULE_BASED, open_loop_controls
from jbc.eval.plant_comparison import plot_comparison, plot_error_against_outdoor
from jbc.sims import plant as jplant
from jbc.sims.excitation import piecewise_constant
from jbc.sims.interface import Plant
from jbc.sims.plant.fidelity import plant_errors
from jbc.sims.plant.jax_plant import as_weather
from jbc.sims.weather import Weather

__all__ = ["CONTROL_SETS", "compare_plants", "comparison_controls", "comparison_period"]

CONTROL_SETS = ("rb19", "rb19_5", "rb20", "rb21", "random")


def comparison_controls(name: str, t_out, n_blocks: int, *, seed: int = 0, substeps: int = 5) -> np.ndarray:
    """The open-loop controls ``[n_blocks, 9]`` of one control set.

    ``t_out`` is the outdoor temperature per plant step from the start
    (what a rule-based controller would observe).
    """
    if name == "random":
        return np.asarray(piecewise_constant(jax.random.key(seed), n_blocks))
    if name not in RULE_BASED:
        raise ValueError(f"control set {name!r}: expected one of {CONTROL_SETS}")
    return np.asarray(open_loop_controls(RULE_BASED[name], t_out, substeps))[:n_blocks]


def comparison_period(weather, start: str, n_blocks: int) -> tuple[float, np.ndarray]:
    """The start (UTC POSIX s) of the local day ``start`` (MM-DD) in ``weather``'s year and the outdoor
    temperature per plant step over the ``n_blocks`` blocks from it (what `comparison_controls` reads).

    ``weather``: a `jbc.sims.weather.Weather` or an EPW path.
    """
    w = as_weather(weather)
    off = float(w.location.utc_offset_h)
    t0 = calendar.parse_local_time(start, year=calendar.year_of(float(w.start_s), off), utc_offset_h=off,
                                   field="start")
    w = w.between(t0, t0 + n_blocks * jplant.CONTROL_STEP_S)
    return t0, np.asarray(jplant.make_drivers(jplant.energyplus_params(), w).t_out)


def compare_plants(reference: Plant, candidate: Plant, weather, *, start: str = "02-01", days: int = 14,
                   control_sets=CONTROL_SETS, seed: int = 0, out: str | Path | None = None,
                   progress: bool = False) -> tuple[dict, dict]:
    """Drive both plants open loop with each control set; the candidate's errors against the reference.

    Args:
      reference: the plant taken as truth (`jbc.sims.energyplus.EnergyPlusPlant`).
      candidate: the plant under test (`jbc.sims.plant.JaxPlant` with
        `jbc.sims.plant.energyplus_params`, say).
      weather: EPW path or `Weather` (both plants read it).
      start, days: the period (whole days from local midnight).
      control_sets: names from `CONTROL_SETS`.
      seed: seed of the random excitation.
      out: folder for ``<set>_{jax,energyplus}.h5``, ``<set>.png`` and
        ``p_th_error_vs_t_out.png`` (the daily thermal-power error against the
        daily mean outdoor temperature, every set; optional; the file names
        use the plants' ``metadata()["plant"]``).
      progress: progress bars.

    Returns:
      ``({set: jbc.sims.plant.fidelity.plant_errors dict}, {set: (candidate_traj, reference_traj)})``.
    """
    if isinstance(days, bool) or not isinstance(days, (int, float)) or days != int(days) or days < 1:
        raise ValueError(f"days: expected a whole number of days >= 1 (the EnergyPlus plant runs whole days), "
                         f"got {days!r}")
    bad = [s for s in control_sets if s not in CONTROL_SETS]
    if bad or not control_sets:
        raise ValueError(f"control_sets: expected a non-empty subset of {CONTROL_SETS}, got {tuple(control_sets)}")
    n = int(days) * 96
    t0, t_out = comparison_period(weather, start, n)
    out = Path(out) if out is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    ref_name, cand_name = reference.metadata()["plant"], candidate.metadata()["plant"]
    errors, runs = {}, {}
    for name in control_sets:
        u = comparison_controls(name, t_out, n, seed=seed, substeps=jplant.SUBSTEPS)
        ref_traj = reference.simulate(u, weather, t0, progress=progress)
        cand_traj = candidate.simulate(u, weather, t0, progress=progress)
        errors[name] = plant_errors(cand_traj, ref_traj)
        runs[name] = (cand_traj, ref_traj)
        if out is not None:
            attrs = {"controls": name, "weather": "Weather" if isinstance(weather, Weather) else Path(weather).name,
                     "start": start, "days": int(days), "seed": seed}
            cand_traj.to_hdf5(out / f"{name}_{cand_name}.h5", attrs={**attrs, "plant": cand_name})
            ref_traj.to_hdf5(out / f"{name}_{ref_name}.h5", attrs={**attrs, "plant": ref_name})
            plot_comparison(cand_traj, ref_traj, out / f"{name}.png",
                            title=f"{name}: {candidate.name} and {reference.name}, {calendar.days_text(days)} from "
                                  f"{start}",
                            names=(candidate.name, reference.name))
    if out is not None:
        plot_error_against_outdoor(runs, out / "p_th_error_vs_t_out.png", names=(candidate.name, reference.name),
                                   title=f"thermal power, {candidate.name} - {reference.name}: daily error against "
                                         f"outdoor temperature, {calendar.days_text(days)} from {start}")
    return errors, runs
