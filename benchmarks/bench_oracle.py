"""The oracle MPC (the relaxed JAX plant as the predictor): its accuracy, one SQP solve and the closed-loop step.

    python benchmarks/bench_oracle.py [--repeats 3] [--steps 16]

The instance is that of ``benchmarks/bench_mpc.py``: ``"02-10"``, synthetic Barcelona weather (seed 1),
after 96 blocks of RB 20 on the JAX plant, the paper's problem (H = 96). The oracle
(`jbc.control.oracle.oracle_for_run`, default widths) starts from the plant's exact state there.

Checked before anything is timed:

- the oracle against the exact plant over the horizon under RB 20's controls (zone temperatures,
  mean ``p_th``);
- its Jacobian ``d sum(p_th) / d u_c`` against central differences (step 1e-4 K) at three entries.

Timed: `jbc.solvers.sqp.solve` from `default_controls`, 12 QPs, BFGS and exact curvature, median of
``--repeats`` after one call that compiles (objective and time split); then ``--steps`` blocks of the
oracle MPC in closed loop from ``"02-10"`` (BFGS, warm started): the median and 95th percentile of the
per-step time after the first step.
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jbc import signals  # noqa: E402
from jbc.control import run_closed_loop  # noqa: E402
from jbc.control.oracle import oracle_for_run  # noqa: E402
from jbc.control.rule_based import rule_based  # noqa: E402
from jbc.control.runner import start_seconds  # noqa: E402
from jbc.experiments import oracle_controller  # noqa: E402
from jbc.sims.interface import CONTROL_STEP_S, FORECAST_CHANNELS  # noqa: E402
from jbc.sims.plant import JaxPlant, simulate  # noqa: E402
from jbc.sims.weather import synthetic_weather  # noqa: E402
from jbc.solvers import MpcConfig, MpcProblem, SqpSettings, solve  # noqa: E402
from jbc.solvers.mpc_problem import evaluate  # noqa: E402
from jbc.solvers.sqp import default_controls  # noqa: E402

H = 96


def instance(w, plant):
    """``(oracle, its problem, the RB 20 controls over the horizon, the exact plant's state, drivers)``."""
    t0 = start_seconds("02-10", w)
    rb = run_closed_loop(rule_based(20.0), plant, w, start=t0 - H * CONTROL_STEP_S, n_blocks=H)
    oracle = oracle_for_run(plant, w, t0, 1, horizon=H)
    episode = plant.reset(w, t0, H, horizon=H)
    fc = np.asarray(episode.forecast)[:H]
    col = {c: fc[:, FORECAST_CHANNELS.index(c)] for c in FORECAST_CHANNELS}
    u_nc = jnp.asarray(np.stack([col[c] for c in signals.DISTURBANCES], axis=-1))
    x0 = oracle.observe(rb.plant_state, t0)
    problem = MpcProblem(oracle, x0, u_nc, jnp.asarray(col["p_other"]), jnp.asarray(col["p_pv"]), MpcConfig())
    rb_traj = run_closed_loop(rule_based(20.0), plant, w, start=t0, n_blocks=H).trajectory
    return oracle, problem, jnp.asarray(rb_traj.array(signals.CONTROLS)), rb.plant_state, episode


def check(oracle, problem, u_rb, state, episode):
    _, exact = simulate(JaxPlant().params, state, u_rb, episode.inputs.isel(0, 5 * H))
    u = jnp.concatenate([u_rb, problem.disturbances], axis=1)
    y, z = jax.jit(oracle.predict)(problem.state, u)
    dy = np.abs(np.asarray(y) - np.asarray(exact.array(signals.OUTPUTS)))
    z_true = float(np.mean(exact["p_th"]))
    print(f"- oracle against the exact plant, RB 20 over the horizon: zones mean |error| {dy.mean():.3f} K, "
          f"max {dy.max():.3f} K; mean p_th {float(z.mean()):.3f} against {z_true:.3f} kW "
          f"({100 * (float(z.mean()) / z_true - 1):+.1f} %)")

    def total(uc):
        return jnp.sum(oracle.predict(problem.state, jnp.concatenate([uc, problem.disturbances], axis=1))[1])

    g = jax.jit(jax.jacfwd(total))(u_rb)
    worst = 0.0
    for k, j in ((0, 8), (10, 0), (40, 4)):
        e = jnp.zeros_like(u_rb).at[k, j].set(1e-4)
        fd = (total(u_rb + e) - total(u_rb - e)) / 2e-4
        worst = max(worst, abs(float(g[k, j]) - float(fd)) / float(jnp.abs(g).max()))
    print(f"- Jacobian against central differences: largest difference {worst:.1e} of the largest entry")
    assert dy.mean() < 0.5 and worst < 1e-5, "the oracle does not check out: nothing is timed"


def time_solves(problem, repeats):
    print("\n| curvature | 12-QP objective | status | median time (s) | derivatives (s) | QP solves (s) |")
    print("|---|---|---|---|---|---|")
    for curvature in ("bfgs", "exact"):
        settings = SqpSettings(max_iter=12, curvature=curvature)
        solve(problem, settings=settings)  # compiles
        runs = [solve(problem, settings=settings) for _ in range(repeats)]
        t = [r.time_s["total"] for r in runs]
        mid = runs[int(np.argsort(t)[len(t) // 2])]
        print(f"| {curvature} | {mid.objective:.2f} | {mid.status.name} | {statistics.median(t):.2f} | "
              f"{mid.time_s['derivatives']:.2f} | {mid.time_s['qp_solve']:.2f} |")
    start = float(evaluate(problem, jnp.asarray(default_controls(H))).objective)
    print(f"\nThe cold start (`default_controls`) has objective {start:.2f}.")


def time_closed_loop(w, plant, steps):
    _, ctl = oracle_controller(plant, w, start="02-10", days=steps / 96, warmup_days=0)
    tic = time.perf_counter()
    res = run_closed_loop(ctl, plant, w, start="02-10", n_blocks=steps)
    t = np.asarray(res.trajectory["solve_time_s"])[1:]
    print(f"\n- closed loop, {steps} blocks from 02-10 (BFGS, 12 QPs, warm started): step median {np.median(t):.2f} s, "
          f"p95 {np.percentile(t, 95):.2f} s (first step with compilation {float(res.trajectory['solve_time_s'][0]):.1f}"
          f" s; wall {time.perf_counter() - tic:.0f} s); fallbacks {res.n_fallback}, median QPs "
          f"{np.median(np.asarray(res.trajectory['iterations'])):.0f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="timed calls of each 12-QP solve (median)")
    ap.add_argument("--steps", type=int, default=16, help="closed-loop blocks")
    args = ap.parse_args()
    w = synthetic_weather("barcelona", seed=1, years=1)
    plant = JaxPlant()
    oracle, problem, u_rb, state, episode = instance(w, plant)
    check(oracle, problem, u_rb, state, episode)
    time_solves(problem, args.repeats)
    time_closed_loop(w, plant, args.steps)


if __name__ == "__main__":
    main()
