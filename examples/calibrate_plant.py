"""Calibrate the JAX plant to a reference run: gradient descent on parameter multipliers.

The reference is the plant itself with some parameters off their defaults
(`TRUTH`: infiltration x 1.25, fan-coil UA x 0.85, mass capacity
x 1.3), run with exact thermostats under random piecewise-constant
setpoints on the embedded synthetic Barcelona weather, so it runs
anywhere; an EnergyPlus run (``jbc compare-plants`` writes them) takes its
place the same way. `jbc.experiments.calibration.calibrate` fits the
log-multipliers of the defaults with Adam through the plant with relaxed
thermostats, and `score_runs` replays the fitted run and a held-out run
(other days, other setpoints) with exact switching before and after the
fit. It prints the multipliers and the errors against the reference.

Run from the repository root::

    python examples/calibrate_plant.py                  # 4 days, 30 steps
    python examples/calibrate_plant.py --days 1 --steps 5 --warmup-days 1 --epw WEATHER.epw

Most of a short run is compilation (the synthetic weather's generator,
the plant's forward run, the fit's gradient), paid once per process.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from jbc import calendar
from jbc.eval.tables import format_table
from jbc.experiments import calibration as cal
from jbc.sims import plant
from jbc.sims.excitation import piecewise_constant
from jbc.sims.plant import fidelity
from jbc.sims.weather import read_epw, synthetic_weather

#: The reference plant's multipliers on the defaults (what the fit should find).
TRUTH = {"infiltration": 1.25, "fan_coil_ua": 0.85, "mass_capacity": 1.3}


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--days", type=int, default=4, help="days of the fitted run (default 4)")
    p.add_argument("--steps", type=int, default=30, help="Adam steps (default 30)")
    p.add_argument("--lr", type=float, default=0.05, help="Adam learning rate on the log-multipliers (default 0.05)")
    p.add_argument("--warmup-days", type=int, default=2,
                   help="times the first day is replayed before each run (default 2)")
    p.add_argument("--start", default="02-01", help="first day of the fitted run, MM-DD (default 02-01)")
    p.add_argument("--seed", type=int, default=0, help="seed of the weather and the setpoints (default 0)")
    p.add_argument("--epw", default=None, help="an EPW weather file instead of the synthetic weather")
    return p.parse_args(argv)


def main(argv=None) -> cal.CalibrationResult:
    args = parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    t0 = time.perf_counter()
    weather = read_epw(args.epw, year=2017) if args.epw else synthetic_weather(seed=args.seed)
    start_s = calendar.parse_local_time(args.start, year=2017, utc_offset_h=weather.utc_offset_h)
    n = 96 * args.days
    params = plant.default_params()
    truth = cal.apply_multipliers(params, cal.log_multipliers(TRUTH, names=tuple(TRUTH)))

    # The reference runs: the "true" plant, exact thermostats, fitted days and the next days held out.
    u_fit = np.asarray(piecewise_constant(jax.random.key(args.seed), n))
    u_held = np.tile([20.0] * 4 + [40.0] * 4 + [50.0], (n, 1))  # RB 20-like constant setpoints
    held_start_s = start_s + n * plant.CONTROL_STEP_S
    reference = {"fitted": fidelity.run_open_loop(truth, u_fit, weather, start_s, warmup_days=args.warmup_days),
                 "held out": fidelity.run_open_loop(truth, u_held, weather, held_start_s,
                                                    warmup_days=args.warmup_days)}

    result = cal.calibrate(params, reference["fitted"], weather, names=tuple(TRUTH), steps=args.steps,
                           learning_rate=args.lr, warmup_days=args.warmup_days, progress=True)
    before = cal.score_runs(params, reference, weather, warmup_days=args.warmup_days)
    after = cal.score_runs(result.params, reference, weather, warmup_days=args.warmup_days)

    print(format_table(["multiplier", "truth", "start", "fitted"],
                       [[n, TRUTH[n], 1.0, m] for n, m in result.multipliers.items()], digits=3,
                       title=f"\nloss {result.loss_history[0]:.3g} -> {result.loss_history[-1]:.3g} in "
                             f"{args.steps} steps ({result.wall_time_s:.0f} s with compilation)"))
    rows = [[f"{run} ({label})", float(np.mean(m["zone_mae_k"])), float(np.max(m["zone_mae_k"])),
             100 * float(m["p_th_rel"]), float(m["supply_mae_k"])]
            for label, scores in (("defaults", before), ("fitted", after)) for run, m in scores.items()]
    print(format_table(["run (parameters)", "zone MAE mean (K)", "zone MAE max (K)", "P_th err (%)",
                        "supply MAE (K)"], rows, digits=[0, 3, 3, 1, 2],
                       title="\nErrors against the reference, exact switching"))
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")
    return result


if __name__ == "__main__":
    main()
