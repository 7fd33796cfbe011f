"""Fit the plant's uncertain parameters to EnergyPlus runs by gradient descent.

    python benchmarks/fit_plant.py [--iters 50] [--lr 0.03] [--width 0.2]
        [--fit trace|RUN_energyplus.h5 ...] [--check trace|RUN_energyplus.h5 ...]

A thin caller of `jbc.experiments.calibration`: it loads the EnergyPlus
runs to fit (default: the shared trace ``traces/rb20_febmar_iwec.npz``, RB
20, IWEC, Feb-Mar 2017; or trajectories that ``jbc compare-plants`` wrote,
``*_energyplus.h5``), fits the log-multipliers of the IDF values
(`jbc.experiments.calibration.MULTIPLIERS`: envelope, fan coils, borehole
node, the loop's EnergyPlus imbalance) with `calibrate` (Adam, thermostats relaxed
to ``--width`` K, the loss of `jbc.experiments.calibration.LossScales`,
runs averaged under ``vmap``), then re-runs every fitted and ``--check`` run
with exact switching (`score_runs`), before (``FITTED`` now in the package)
and after, and prints the fidelity tables and the multipliers to put in
``jbc/sims/plant/params.py`` (``FITTED``). The shipped values come from the
design of experiments of ``benchmarks/plant_doe.py`` (BENCHMARKS.md); this
script refits on the trace or on runs of your own.

The fitted runs are replayed together, so they need equal lengths: runs of
different lengths are fitted on their first common whole days (a note says
so); the scores always cover whole runs.

Needs the data folder with its ``traces/`` (``$JBC_DATA``, `jbc.data`) and optax.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import numpy as np

from jbc import data, signals
from jbc.experiments import calibration as cal
from jbc.sims import plant
from jbc.sims.plant import fidelity
from jbc.sims.plant import params as P
from jbc.sims.weather import read_epw

ENERGYM = data.data_dir()
NAMES = cal.MULTIPLIERS
BLOCKS_PER_DAY = 96


def reference_from_trace(path) -> signals.Trajectory:
    """An EnergyPlus trace as a 15-minute reference: controls, the scored channels and the loss's channels."""
    tr = fidelity.load_trace(path)
    c = tr.channels
    scored = fidelity.trace_trajectory(tr)
    extra = {**{f"t_zone_mean_{j}": (c[f"Z0{j}_T_mean"], "degC") for j in range(1, 9)},
             cal.FAN_COIL_TOTAL: (c["Pw_fancoil_heat"] * 1e-3, "kW"),
             "q_hp": (c["Pw_HP_heat"] * 1e-3, "kW"), "p_hp": (c["HVAC_Pw_HP"] * 1e-3, "kW"),
             "t_return": (c["Bd_T_HP_return"], "degC"),
             "hp_enabled_frac": ((c["Bd_Fl_HP"] > 0.5).astype(np.float64), "1")}
    values = np.concatenate([tr.u_c, np.asarray(scored.values), np.stack([v for v, _ in extra.values()], 1)], 1)
    return signals.Trajectory(values, signals.CONTROLS + scored.channels + tuple(extra),
                              ("degC",) * 9 + scored.units + tuple(u for _, u in extra.values()),
                              scored.start_s, scored.step_s, scored.utc_offset_h)


def load_reference(spec: str) -> tuple[str, signals.Trajectory]:
    """``(name, reference)``: ``trace`` (the shared trace) or a ``*_energyplus.h5`` of ``jbc compare-plants``."""
    if spec == "trace":
        path = ENERGYM / "traces" / "rb20_febmar_iwec.npz"
        return path.stem, reference_from_trace(path)
    path = Path(spec)
    return f"{path.parent.name}/{path.stem.removesuffix('_energyplus')}", signals.Trajectory.from_hdf5(path)


def common_days(refs: dict) -> dict:
    """The references cropped to their shortest whole-day length (a note when any is cropped)."""
    k = min(r.n_steps for r in refs.values()) // BLOCKS_PER_DAY * BLOCKS_PER_DAY
    if any(r.n_steps != k for r in refs.values()):
        print(f"note: fitting the first {k // BLOCKS_PER_DAY} days of each run (runs of "
              f"{sorted({r.n_steps // BLOCKS_PER_DAY for r in refs.values()})} days; vmapped runs need "
              f"equal lengths); scores cover the whole runs", flush=True)
    return {n: r.isel(0, k) for n, r in refs.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iters", type=int, default=50)
    ap.add_argument("--lr", type=float, default=0.03)
    ap.add_argument("--width", type=float, default=0.2, help="thermostat relaxation width, K")
    ap.add_argument("--fit", nargs="+", default=["trace"], help="runs to fit: 'trace' or *_energyplus.h5 files")
    ap.add_argument("--check", nargs="*", default=[], help="held-out runs, scored but not fitted")
    ap.add_argument("--from-idf", dest="warm_start", action="store_false",
                    help="start from the IDF values (default: refine the package's FITTED values)")
    ap.add_argument("--epw", type=Path, default=ENERGYM / "ESP_Barcelona.081810_IWEC.epw",
                    help="the weather of every run (default: IWEC)")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    from jbc.eval.plant_comparison import format_comparison_table

    weather = read_epw(args.epw)
    base = P._base().replace(pv=plant.energyplus_params().pv)  # the IDF values, EnergyPlus' PV
    fit_refs = dict(load_reference(s) for s in args.fit)
    check_refs = dict(load_reference(s) for s in args.check)
    if len(fit_refs) + len(check_refs) < len(args.fit) + len(args.check) or set(fit_refs) & set(check_refs):
        raise ValueError("two runs share a name (folder/stem): rename one")

    result = cal.calibrate(base, list(common_days(fit_refs).values()), weather, names=NAMES,
                           initial=P.FITTED if args.warm_start else None, steps=args.iters,
                           learning_rate=args.lr, width_k=args.width, progress=True)
    for it in [*range(0, args.iters, 5), args.iters]:
        terms = "  ".join(f"{k} {v[it]:.3f}" for k, v in result.term_history.items())
        print(f"iter {it:3d}  loss {result.loss_history[it]:8.3f}  {terms}")
    print(f"({result.wall_time_s:.0f} s, compilation included)")

    mult = result.multipliers
    print("\nmultipliers:", {n: round(v, 4) for n, v in mult.items()})
    runs = {**{f"{n} (fitted)": r for n, r in fit_refs.items()},
            **{f"{n} (held out)": r for n, r in check_refs.items()}}
    before = cal.score_runs(P.scale(base, P.FITTED), runs, weather)
    after = cal.score_runs(result.params, runs, weather)
    print(format_comparison_table(before, title="\nBefore (FITTED in the package), exact switching"))
    print(format_comparison_table(after, title="\nAfter this fit, exact switching"))
    return mult, before, after


if __name__ == "__main__":
    main()
