"""A day of MPC in closed loop on the JAX plant, beside the rule-based controller it replaces.

`jbc.control.MpcController` with an LSS-NL model: at each 15-minute block
it estimates the model's state from the blocks it observed, solves the
day-ahead problem with the SQP warm-started from its previous plan, and
applies the first block (falling back to the previous plan, shifted, when
a solve fails). `jbc.control.run_closed_loop` drives it from Python (the
solver is Clarabel, outside JAX) with the plant's block jitted, and records
per step the solver's status, iterations and time, and what the plan
predicted beside what the plant did. RB 20 runs over the same period for
comparison.

Run from the repository root::

    python examples/mpc_closed_loop.py                          # identify a small model, 1 day after 1 day
    python examples/mpc_closed_loop.py --model model.h5 --days 7 --backoff 0.5
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

from jbc.control import MpcController, rule_based, run_closed_loop
from jbc.eval.kpi import control_kpis, format_kpi_table
from jbc.experiments import lssnl_training_set
from jbc.models import fit_lss_nl, load_lss_nl
from jbc.sims.plant import JaxPlant
from jbc.sims.weather import synthetic_weather
from jbc.solvers import MpcConfig


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", type=Path, default=None, help="an LSS-NL model file (default: identify 750 points)")
    p.add_argument("--days", type=float, default=1.0, help="recorded days (default 1)")
    p.add_argument("--warmup-days", type=float, default=1.0,
                   help="closed-loop days before, unrecorded (default 1: the controller's observed past fills)")
    p.add_argument("--start", default="02-10", help="first recorded day (default 02-10)")
    p.add_argument("--horizon", type=int, default=96, help="prediction horizon in blocks (default 96)")
    p.add_argument("--backoff", type=float, default=0.0, help="comfort back-off, K (default 0)")
    return p.parse_args(argv)


def main(argv=None) -> dict:
    """Run the example; returns the KPIs of both runs (``{name: ControlKPIs}``) and ``median_step_s``."""
    jax.config.update("jax_enable_x64", True)  # the SQP needs float64
    args = parse_args(argv)
    if args.model is not None:
        model, _ = load_lss_nl(args.model)
    else:
        model, _ = fit_lss_nl(lssnl_training_set(750, 5, progress=False)[0])
    weather = synthetic_weather("barcelona", seed=0, years=1)
    n, warm = int(round(args.days * 96)), int(round(args.warmup_days * 96))
    mpc = MpcController(model, horizon=args.horizon, config=MpcConfig(backoff_k=args.backoff))
    tic = time.perf_counter()
    res = run_closed_loop(mpc, JaxPlant(), weather, start=args.start, n_blocks=n, warmup_blocks=warm, progress=True)
    wall = time.perf_counter() - tic
    rb = run_closed_loop(rule_based(20.0), JaxPlant(), weather, start=args.start, n_blocks=n, warmup_blocks=warm)
    kpis = {mpc.name: control_kpis(res.trajectory), "RB 20": control_kpis(rb.trajectory)}
    print(format_kpi_table(kpis, title=f"{args.days:g} days from {args.start}, synthetic Barcelona"))
    tr = res.trajectory
    step = np.asarray(tr["solve_time_s"])
    realised = np.asarray(tr["p_el"]) - np.asarray(tr["p_pv"])
    print(f"\nMPC: {wall:.0f} s; step time median {np.median(step):.2f} s, 95th percentile "
          f"{np.percentile(step, 95):.2f} s; SQP iterations median {np.median(np.asarray(tr['iterations'])):.0f}; "
          f"{res.n_fallback} fallback blocks")
    print(f"grid exchange of the applied block, predicted against realised: mean {np.mean(tr['predicted_p_grid']):.2f}"
          f" against {np.mean(realised):.2f} kW")
    return {"kpis": kpis, "median_step_s": float(np.median(step))}


if __name__ == "__main__":
    main()
