"""Solve one MPC problem with the SQP and print the plan: the library function outside any closed loop.

The paper's problem of one control step (grid exchange over a day ahead,
comfort band [19, 24] degC as an L1 penalty, setpoint ranges and the tank
rule as hard constraints), for an LSS-NL model:

1. a model: read from ``--model`` (``jbc identify``), or identified here on
   the paper's smallest training set (750 points, a few seconds);
2. the problem: `jbc.experiments.problem_after_rule_based` runs RB 20 on
   the JAX plant for a day, estimates the model's state from what it
   observed (Kalman filter) and takes the perfect forecasts of the next
   ``H`` blocks (weather, PV, other loads);
3. `jbc.solvers.solve`: the trust-region SQP (per-block Jacobians from
   `jax.jacfwd`, banded QPs solved by Clarabel), from a cold start; the
   plan, the predicted grid exchange and temperatures, the time split.

Run from the repository root::

    python examples/mpc_one_problem.py                           # identify a small model, H = 96
    python examples/mpc_one_problem.py --model model.h5 --curvature exact --max-iter 40
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

from jbc.experiments import lssnl_training_set, problem_after_rule_based
from jbc.models import fit_lss_nl, load_lss_nl
from jbc.signals import CONTROLS
from jbc.sims.weather import synthetic_weather
from jbc.solvers import SqpSettings, default_controls, evaluate, solve


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", type=Path, default=None, help="an LSS-NL model file (default: identify 750 points)")
    p.add_argument("--horizon", type=int, default=96, help="blocks of 15 minutes ahead (default 96, a day)")
    p.add_argument("--start", default="02-10", help="the step's local time (default 02-10, midnight)")
    p.add_argument("--curvature", default="bfgs", choices=("bfgs", "exact", "none"), help="SQP curvature")
    p.add_argument("--max-iter", type=int, default=12, help="QPs at most (default 12, as the paper)")
    return p.parse_args(argv)


def main(argv=None) -> dict:
    """Run the example; returns ``objective``, ``start_objective``, ``status``, ``iterations`` and ``plan``."""
    jax.config.update("jax_enable_x64", True)  # the SQP needs float64
    args = parse_args(argv)
    if args.model is not None:
        model, _ = load_lss_nl(args.model)
    else:
        tic = time.perf_counter()
        model, _ = fit_lss_nl(lssnl_training_set(750, 5, progress=False)[0])
        print(f"identified LSS-NL on 750 points in {time.perf_counter() - tic:.1f} s")
    weather = synthetic_weather("barcelona", seed=0, years=1)
    problem = problem_after_rule_based(model, weather, start=args.start, horizon=args.horizon)
    start = float(evaluate(problem, default_controls(args.horizon)).objective)
    settings = SqpSettings(curvature=args.curvature, max_iter=args.max_iter)
    solve(problem, settings=settings)  # the first call compiles the model's derivatives
    sol = solve(problem, settings=settings)
    print(f"SQP ({args.curvature}): {sol.status.name} after {sol.iterations} QPs - {sol.message}")
    print(f"objective {start:.2f} at the cold start -> {sol.objective:.2f} (grid {sol.grid:.2f} kW summed over "
          f"{args.horizon} blocks, comfort violation {sol.comfort_violation:.3f} K); hard constraints violated by "
          f"{sol.constraint_violation:.1e} K")
    print("time (s): " + ", ".join(f"{k} {v:.3f}" for k, v in sol.time_s.items()))
    print("\nplan, every 8th block (degC), with the predicted p_th (kW) and coldest zone (degC):")
    print("block " + " ".join(f"{c:>9}" for c in CONTROLS) + "      p_th    t_min")
    for k in range(0, args.horizon, 8):
        print(f"{k:5d} " + " ".join(f"{v:9.2f}" for v in sol.u_c[k])
              + f" {sol.z[k, 0]:9.2f} {sol.y[k].min():8.2f}")
    return {"objective": sol.objective, "start_objective": start, "status": sol.status,
            "iterations": sol.iterations, "plan": np.asarray(sol.u_c)}


if __name__ == "__main__":
    main()
