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

Which multipliers the run identifies. The reference is known here, so
the example says for each multiplier whether the fit found it (within
`IDENTIFIED_REL` of the truth) and whether the run pins it down: the
loss's curvature at the fit (central differences of its gradient) gives
the range of the multiplier, the others held, over which the loss rises
by at most 1 (each term is a squared error over its squared tolerance, so
1 is one tolerance). A multiplier is identified when both hold. The run
quoted below identifies the infiltration and the fan-coil UA (within 4 %
and 1 %); it does not identify the mass capacity (53 % off): the loss's
curvature along it is 2.8 against 1.5e3 and 4.8e3, so the loss stays
within 1 of the fit's from x0.43 to x2.34 of the fit, and the fitted
value follows the optimiser's path (Adam moves each log-multiplier by
about the learning rate per step, whatever the size of its gradient) more
than the data. Four and twelve days (``--days``), and a reference run with
the fit's own relaxed thermostats, leave it about as flat: these runs of
random setpoints hardly excite the mass, so fit it from other runs or
leave it at its default.

The loss is not 0 at the truth: the fit replays the plant with relaxed
thermostats, the reference ran with exact ones, and the ``source`` term
(the borehole temperature against the one the reference's 15-minute COP
implies) stays above 0 even against a reference with the fit's own
relaxed thermostats. The example prints the terms at the truth.

Run from the repository root::

    python examples/calibrate_plant.py                  # 4 days, 30 steps
    python examples/calibrate_plant.py --days 1 --steps 5 --warmup-days 1 --epw WEATHER.epw

Most of a short run is compilation (the synthetic weather's generator,
the plant's forward run, the fit's gradient), paid once per process.

``python examples/calibrate_plant.py --days 1 --steps 30 --warmup-days 1`` printed (float64)::

    | infiltration  | 1.250 | 1.000 |  1.298 |             3.8 |     x0.96-1.04 |    1514.8 |        yes |
    | fan_coil_ua   | 0.850 | 1.000 |  0.856 |             0.7 |     x0.98-1.02 |    4817.2 |        yes |
    | mass_capacity | 1.300 | 1.000 |  1.993 |            53.3 |     x0.43-2.34 |       2.8 |         no |
    the fit's loss at the truth 12.45 (fan_coil_day 0.177, fan_coil_profile 6.28, p_th_day 0.212, source 5.39, zones 0.39), at the fit 12.1
    mass_capacity: not identified: the run hardly constrains it: ...
    | fitted (fitted)     |             0.106 |            0.152 |          1.7 |           0.49 |
    | held out (fitted)   |             0.170 |            0.243 |          1.8 |           1.06 |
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
#: A multiplier is identified when the fit is within this of the truth and the loss pins it as closely.
IDENTIFIED_REL = 0.1
#: Step of the central differences of the loss's gradient, in log-multiplier (0.1 %).
CURVATURE_STEP = 1e-3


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


def fit_loss(params, reference, weather, *, names, warmup_days: int, width_k: float = 0.2):
    """``loss_grad(theta) -> (loss, grad [n], {term: value})``: the loss `calibrate` minimises, as a function of the
    log-multipliers ``names``, with its gradient (`jbc.experiments.calibration.loss_and_grad`, the program
    `calibrate` compiled: thermostat width ``width_k``, the default loss terms)."""
    inputs, stacked = cal.stack_runs(params, reference, weather, warmup_days=warmup_days)
    relaxed = params.replace(switch_width_k=width_k)

    def loss_grad(theta):
        (loss, terms), g = cal.loss_and_grad(theta, relaxed, inputs, stacked, cal.LossScales())
        return float(loss), np.array([float(g[n]) for n in names]), {t: float(v) for t, v in terms.items()}

    return loss_grad


def curvature(loss_grad, theta, names, step: float = CURVATURE_STEP) -> np.ndarray:
    """The Hessian ``[n, n]`` of ``loss_grad``'s loss in the log-multipliers ``names`` at ``theta``: central
    differences of its gradient, symmetrised."""
    H = np.zeros((len(names), len(names)))
    for j, name in enumerate(names):
        up, down = ({**theta, name: theta[name] + d} for d in (step, -step))
        H[:, j] = (loss_grad(up)[1] - loss_grad(down)[1]) / (2 * step)
    return 0.5 * (H + H.T)


def main(argv=None) -> dict:
    """Run the example; returns ``result`` (the `CalibrationResult`), ``identified`` (bool by name),
    ``hessian`` ``[3, 3]``, ``loss_fit`` and ``loss_truth`` (the fit's loss at the fit and at the truth)."""
    args = parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    t0 = time.perf_counter()
    weather = read_epw(args.epw, year=2017) if args.epw else synthetic_weather(seed=args.seed)
    start_s = calendar.parse_local_time(args.start, year=2017, utc_offset_h=weather.utc_offset_h)
    n = 96 * args.days
    names = tuple(TRUTH)
    params = plant.default_params()
    truth = cal.apply_multipliers(params, cal.log_multipliers(TRUTH, names=names))

    # The reference runs: the "true" plant, exact thermostats, fitted days and the next days held out.
    u_fit = np.asarray(piecewise_constant(jax.random.key(args.seed), n))
    u_held = np.tile([20.0] * 4 + [40.0] * 4 + [50.0], (n, 1))  # RB 20-like constant setpoints
    held_start_s = start_s + n * plant.CONTROL_STEP_S
    reference = {"fitted": fidelity.run_open_loop(truth, u_fit, weather, start_s, warmup_days=args.warmup_days),
                 "held out": fidelity.run_open_loop(truth, u_held, weather, held_start_s,
                                                    warmup_days=args.warmup_days)}

    result = cal.calibrate(params, reference["fitted"], weather, names=names, steps=args.steps,
                           learning_rate=args.lr, warmup_days=args.warmup_days, progress=True)
    before = cal.score_runs(params, reference, weather, warmup_days=args.warmup_days)
    after = cal.score_runs(result.params, reference, weather, warmup_days=args.warmup_days)

    print(f"\nloss {result.loss_history[0]:.4g} -> {result.loss_history[-1]:.4g} in {args.steps} steps "
          f"({result.wall_time_s:.0f} s with compilation)")

    # What the run pins down: the loss's curvature at the fit, and its value at the truth (known here).
    loss_grad = fit_loss(params, reference["fitted"], weather, names=names, warmup_days=args.warmup_days)
    H = curvature(loss_grad, result.theta, names)
    loss_fit = loss_grad(result.theta)[0]
    loss_truth, _, terms_truth = loss_grad(cal.log_multipliers(TRUTH, names=names))
    tol = np.log1p(IDENTIFIED_REL)
    half = np.where(np.diag(H) > 0, np.sqrt(2.0 / np.maximum(np.diag(H), 1e-300)), np.inf)  # loss + 1, others held
    fitted = result.multipliers
    within = {name: f"x{np.exp(-h):.2f}-{np.exp(h):.2f}" if np.isfinite(h) else "flat" for name, h in zip(names, half)}
    found = {name: abs(np.log(fitted[name] / TRUTH[name])) <= tol for name in names}
    identified = {name: bool(found[name] and h <= tol) for name, h in zip(names, half)}
    rows = [[name, TRUTH[name], 1.0, fitted[name], 100 * (fitted[name] / TRUTH[name] - 1), within[name], H[j, j],
             "yes" if identified[name] else "no"] for j, name in enumerate(names)]
    print(format_table(["multiplier", "truth", "start", "fitted", "fit - truth (%)", "loss +1 within",
                        "curvature", "identified"], rows, digits=[0, 3, 3, 3, 1, 0, 1, 0],
                       title=f"\nMultipliers: identified = within {100 * IDENTIFIED_REL:g} % of the truth and pinned "
                             f"as closely by the loss (the range, about the fit, over which the loss rises by 1 with "
                             f"the others held; curvature: d2 loss / d log-multiplier2 at the fit)"))
    print(f"the fit's loss at the truth {loss_truth:.4g} ("
          + ", ".join(f"{t} {v:.3g}" for t, v in terms_truth.items()) + f"), at the fit {loss_fit:.4g}")
    largest = float(np.max(np.diag(H)))
    for j, name in enumerate(names):
        if identified[name]:
            continue
        if half[j] > tol:
            why = (f"the run hardly constrains it: the loss stays within 1 of the fit's over {within[name]} "
                   f"(curvature {H[j, j]:.3g}, {H[j, j] / largest:.1e} of the largest); its fitted value follows "
                   f"the optimiser's path more than the data")
        else:
            why = (f"the loss pins it ({within[name]}) but the fit is {100 * (fitted[name] / TRUTH[name] - 1):+.1f} % "
                   f"off the truth: not converged (more steps), or the fit's plant differs from the reference's")
        print(f"{name}: not identified: {why}")
    rows = [[f"{run} ({label})", float(np.mean(m["zone_mae_k"])), float(np.max(m["zone_mae_k"])),
             100 * float(m["p_th_rel"]), float(m["supply_mae_k"])]
            for label, scores in (("defaults", before), ("fitted", after)) for run, m in scores.items()]
    print(format_table(["run (parameters)", "zone MAE mean (K)", "zone MAE max (K)", "P_th err (%)",
                        "supply MAE (K)"], rows, digits=[0, 3, 3, 1, 2],
                       title="\nErrors against the reference, exact switching"))
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")
    return dict(result=result, identified=identified, hessian=H, loss_fit=loss_fit, loss_truth=loss_truth)


if __name__ == "__main__":
    main()
