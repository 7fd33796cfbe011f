"""The SQP's QPs: the pure-JAX Riccati interior-point method against Clarabel, one at a time and batched.

    python benchmarks/bench_ocp_qp.py [--model PATH] [--repeats 5] [--batch 1 4 12]

The QPs: the 12 banded QPs (`jbc.solvers.banded_qp`) that the SQP (BFGS, 12 QPs, cold) solves on
`benchmarks/bench_mpc.py`'s instance (`problem_after_rule_based` at ``"02-10"``, synthetic Barcelona
weather seed 1, H = 96), recorded once through Clarabel. Each is then solved
- by `ClarabelBackend()` (the SQP's default settings: a fresh setup per QP, as the SQP's first QP of a
  step; ``solve_time_s`` is Clarabel's own solve time, setup excluded) and
- by `solve_ocp_qp` on its `OcpQP` (`riccati_backend.to_ocp`, not timed), jitted, after one compiling
  call: the wall time of the compiled solve.
Per QP: the median over ``--repeats`` of each solver's time, its iterations, and the objective
difference. Then the same 12 problems stacked, ``vmap``-ed over batches of ``--batch`` problems: the
wall time per batch and per problem. The model: ``--model`` (an LSS-NL file), else identified here
(`lssnl_training_set(4000, 1)`, `fit_lss_nl`; not timed).
"""

from __future__ import annotations

import argparse
import datetime
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np
from bench_mpc import bench_model  # this folder is on sys.path when run as a script


class _Recorder:
    """A QP backend that records each QP and solves it with the default backend."""

    name = "recorder"

    def __init__(self):
        from jbc.solvers.sqp import default_backend

        self.inner, self.qps = default_backend(), []

    def solve(self, qp):
        self.qps.append(qp)
        return self.inner.solve(qp)


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", help="an LSS-NL model file (default: identify one, lssnl_training_set(4000, 1))")
    ap.add_argument("--repeats", type=int, default=5, help="timed solves of each QP (median)")
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 4, 12], help="vmap batch sizes (at most 12)")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)

    from jbc.experiments.mpc_runs import problem_after_rule_based
    from jbc.sims.weather import synthetic_weather
    from jbc.solvers import ClarabelBackend, SqpSettings, solve, solve_ocp_qp
    from jbc.solvers.riccati_backend import to_ocp

    model, model_text = bench_model(args.model)
    problem = problem_after_rule_based(model, synthetic_weather("barcelona", seed=1, years=1), start="02-10")
    recorder = _Recorder()
    solve(problem, settings=SqpSettings(max_iter=12, backend=recorder))
    qps = recorder.qps
    ocps = [jax.tree_util.tree_map(jnp.asarray, to_ocp(qp)) for qp in qps]
    H, n, m, p = ocps[0].dims
    ipm = jax.jit(solve_ocp_qp)
    jax.block_until_ready(ipm(ocps[0]))  # compile

    print(f"{datetime.date.today()}, {platform.machine()}, Python {platform.python_version()}, jax {jax.__version__}, "
          f"float64; model: {model_text}; {len(qps)} QPs of the cold 12-QP SQP on bench_mpc's instance: H = {H}, "
          f"n = {n} states, m = {m} stage variables, p = {p} inequality rows per stage ({qps[0].n} variables, "
          f"{qps[0].m} rows); medians of {args.repeats} solves\n")
    print("| QP | Clarabel (s) | Clarabel iterations | Riccati IPM (s) | IPM iterations | objective difference |")
    print("|---|---|---|---|---|---|")
    t_cl, t_ipm = [], []
    for i, (qp, ocp) in enumerate(zip(qps, ocps, strict=True)):
        clarabel, ipm_times = [], []
        for _ in range(args.repeats):
            ref = ClarabelBackend().solve(qp)
            clarabel.append(ref.solve_time_s)
            t = time.perf_counter()
            sol = jax.block_until_ready(ipm(ocp))
            ipm_times.append(time.perf_counter() - t)
        tc, ti = float(np.median(clarabel)), float(np.median(ipm_times))
        t_cl.append(tc)
        t_ipm.append(ti)
        x = np.concatenate([np.asarray(sol.w), np.asarray(sol.x)[1:]], axis=1).ravel()
        print(f"| {i + 1} | {tc:.4f} | {ref.iterations} | {ti:.4f} | {int(sol.iterations)} | "
              f"{qp.objective(x) - ref.objective:.2e} |")
    print(f"\nmedian per QP: Clarabel {np.median(t_cl):.4f} s, Riccati IPM {np.median(t_ipm):.4f} s "
          f"(IPM / Clarabel {np.median(t_ipm) / np.median(t_cl):.2f})\n")

    batched = jax.jit(jax.vmap(solve_ocp_qp))
    print("| batch | wall per batch (s) | per problem (s) | per problem / unbatched |")
    print("|---|---|---|---|")
    for size in args.batch:
        stack = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *ocps[:size])
        jax.block_until_ready(batched(stack))  # compile
        t = _median_time(lambda: jax.block_until_ready(batched(stack)), args.repeats)  # noqa: B023
        print(f"| {size} | {t:.4f} | {t / size:.4f} | {t / size / np.median(t_ipm[:size]):.2f} |")


if __name__ == "__main__":
    main()
