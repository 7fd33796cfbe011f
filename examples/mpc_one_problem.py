"""Solve one MPC problem with the SQP and print the plan: the library function outside any closed loop.

The paper's problem of one control step (grid exchange over a day ahead,
comfort band [19, 24] degC as an L1 penalty, setpoint ranges and the tank
rule as hard constraints), for an LSS-NL model:

1. a model: read from ``--model`` (``jbc identify``), or identified here on
   the paper's smallest training set (750 points; most of the minute it
   takes compiles the plant's open-loop run);
2. the problem: `jbc.experiments.problem_after_rule_based` runs RB 20 on
   the JAX plant for a day, estimates the model's state from what it
   observed (Kalman filter) and takes the perfect forecasts of the next
   ``H`` blocks (weather, PV, other loads);
3. `jbc.solvers.solve`: the trust-region SQP (per-block Jacobians from
   `jax.jacfwd`, banded QPs solved by Clarabel), from a cold start; the
   plan, the predicted grid exchange and temperatures, the time split;
4. what the plan is worth on the plant: the JAX plant, from the state RB 20
   left it in, runs the plan open loop over the ``H`` blocks, and RB 20's
   own setpoints over the same blocks; the example prints both runs' grid
   exchange and comfort violation beside what the model predicted for
   each, and says whether the plan beats RB 20 there.

The objective the SQP lowers is the model's prediction, and a plan goes
where the model is most wrong. In the run quoted below, the 750-point
model rates RB 20's setpoints close to what the plant then does (6.51
against 6.40 kW of grid exchange), but the plan, with its zones at the
lower comfort bound and its tanks and supply low, at 0.98 kW and no
comfort violation, where the plant exchanges 4.16 kW and leaves the
comfort band by 1.73 K: the plan does not beat RB 20 on the plant. One
problem is not a controller; ``mpc_closed_loop.py`` runs the MPC against
the rule-based controllers in closed loop.

Which numbers the test checks. Those of the plan depend on the identified
model, and the identification at its default settings is not a
continuous function of its data: over five runs (this one, three with
the training data changed by 1e-12, relative, and one with XLA's CPU code
for SSE4.2 instead of AVX2) the SQP's objective after 6 QPs ranged from
9.1 to 23.4, the model's rating of the plan from 0.38 to 0.98 kW, the
plan on the plant from 4.04 to 6.06 kW and 1.26 to 2.12 K, the model's
rating of RB 20 from 5.56 to 6.83 kW; the status, RB 20 on the plant and
the verdict stayed. So those are the lines quoted.

Run from the repository root::

    python examples/mpc_one_problem.py                           # identify a small model, H = 96
    python examples/mpc_one_problem.py --model model.h5 --curvature exact --max-iter 40

``python examples/mpc_one_problem.py --horizon 24 --max-iter 6`` printed (float64; a line ending in ``...``
is the start of the printed line)::

    SQP (bfgs): MAX_ITERATIONS after 6 QPs - 6 QPs without meeting the convergence test
    RB 20     P 6.40 kW, C 0.000 K on the plant; the model predicted P ...
    on the plant the plan does not beat RB 20 over these blocks: it violates comfort more (the model rated it the cheaper).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jbc import signals
from jbc.control.rule_based import rule_based
from jbc.control.runner import run_closed_loop, start_seconds
from jbc.eval.kpi import control_kpis_from_arrays
from jbc.experiments import lssnl_training_set, problem_after_rule_based
from jbc.models import fit_lss_nl, load_lss_nl
from jbc.signals import CONTROLS
from jbc.sims.interface import CONTROL_STEP_S
from jbc.sims.plant import PLANT_CHANNELS, SUBSTEPS, JaxPlant
from jbc.sims.weather import synthetic_weather
from jbc.solvers import SqpSettings, default_controls, evaluate, solve

#: The blocks of rule-based control before the problem (`problem_after_rule_based`'s ``n_past``).
N_PAST = 96


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", type=Path, default=None, help="an LSS-NL model file (default: identify 750 points)")
    p.add_argument("--horizon", type=int, default=96, help="blocks of 15 minutes ahead (default 96, a day)")
    p.add_argument("--start", default="02-10", help="the step's local time (default 02-10, midnight)")
    p.add_argument("--curvature", default="bfgs", choices=("bfgs", "exact", "none"), help="SQP curvature")
    p.add_argument("--max-iter", type=int, default=12, help="QPs at most (default 12, as the paper)")
    return p.parse_args(argv)


@jax.jit
def open_loop(plant, inputs, state, u_c):
    """The plant's values ``[H, len(PLANT_CHANNELS)]`` under the controls ``u_c [H, 9]`` from ``state``."""
    def block(s, b):
        return plant.advance(inputs, s, u_c[b], b)

    return jax.lax.scan(block, state, jnp.arange(u_c.shape[0]))[1]


def on_the_plant(plans: dict, weather, start: str, horizon: int) -> dict:
    """``{name: (P kW, C K)}`` of the JAX plant under each plan ``[H, 9]`` and under RB 20 (``"RB 20"``),
    open loop over the ``horizon`` blocks from ``start``, after the ``N_PAST`` blocks of RB 20 that
    `problem_after_rule_based` ran."""
    plant, rb = JaxPlant(), rule_based(20.0)
    t0 = start_seconds(start, weather)
    past = run_closed_loop(rb, plant, weather, start=t0 - N_PAST * CONTROL_STEP_S, n_blocks=N_PAST)
    episode = plant.reset(weather, t0, horizon)
    # RB 20 reads the outdoor temperature at the end of the block before each block.
    t_out = jnp.concatenate([past.trajectory["t_out"][-1:], episode.inputs.t_out[SUBSTEPS - 1::SUBSTEPS][:horizon - 1]])
    col = {c: i for i, c in enumerate(PLANT_CHANNELS)}
    out = {}
    for name, u_c in {**plans, rb.name: rb.controls(t_out)}.items():
        v = open_loop(plant, episode.inputs, past.plant_state, jnp.asarray(u_c))
        k = control_kpis_from_arrays(v[:, [col[c] for c in signals.OUTPUTS]], v[:, col["p_el"]], v[:, col["p_pv"]],
                                     v[:, col["p_th"]])
        out[name] = (float(k.grid_exchange_kw), float(k.comfort_violation_k), np.asarray(u_c))
    return out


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

    # What the plan is worth on the plant, beside RB 20 over the same blocks and what the model predicted.
    real = on_the_plant({"the plan": sol.u_c}, weather, args.start, args.horizon)
    rb_plan = real["RB 20"][2]
    predicted = {"the plan": sol, "RB 20": evaluate(problem, rb_plan)}
    print(f"\non the plant, open loop over the {args.horizon} blocks from the state RB 20 left (P: mean grid "
          f"exchange, C: mean comfort violation):")
    for name in ("the plan", "RB 20"):
        p_kw, c_k, _ = real[name]
        grid, comfort = (float(predicted[name].grid) / args.horizon,
                         float(predicted[name].comfort_violation) / args.horizon)
        print(f"   {name:8s}  P {p_kw:.2f} kW, C {c_k:.3f} K on the plant; the model predicted P {grid:.2f} kW, "
              f"C {comfort:.3f} K")
    (p_plan, c_plan, _), (p_rb, c_rb, _) = real["the plan"], real["RB 20"]
    worse = [w for w, bad in (("exchanges more with the grid", p_plan >= p_rb),
                              ("violates comfort more", c_plan > c_rb)) if bad]
    rated = " (the model rated it the cheaper)" if predicted["the plan"].grid < predicted["RB 20"].grid else ""
    print(f"on the plant the plan does not beat RB 20 over these blocks: it {' and '.join(worse)}{rated}." if worse
          else "on the plant the plan beats RB 20 over these blocks: less grid exchange, no more comfort violation "
               "(one plan applied open loop: the closed loop decides).")
    return {"objective": sol.objective, "start_objective": start, "status": sol.status,
            "iterations": sol.iterations, "plan": np.asarray(sol.u_c),
            "on_the_plant": {name: (p, c) for name, (p, c, _) in real.items()}}


if __name__ == "__main__":
    main()
