"""MPC steps per second: the jitted SQP under `vmap` against a Python loop of the host SQP through Clarabel.

    python benchmarks/bench_sqp_jit.py [--model PATH] [--batch 1 4 16] [--repeats 3]

The problems: `problem_after_rule_based` at consecutive days from ``"02-10"`` (synthetic Barcelona
weather seed 1, H = 96), one per instance of a batch (16 days, repeated in larger batches): other states
and other forecasts, one model.
Each step is a cold SQP solve (BFGS, the paper's 12 QPs) from `default_controls`. For each batch
size: `jax.jit(jax.vmap(solve_jit))` on the stacked problems (median of ``--repeats`` after a
compiling call, whose time is reported apart) against `jbc.solvers.sqp.solve` with Clarabel called
once per problem in a loop, in the same run; the objectives' largest relative difference between the
two; and the compiled batch's memory (XLA's arguments, outputs and temporaries, from
``compiled.memory_analysis()``) per instance. The model: ``--model`` (an LSS-NL file), else identified
here (`lssnl_training_set(4000, 1)`, `fit_lss_nl`; not timed).
"""

from __future__ import annotations

import argparse
import datetime
import functools
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np
from bench_mpc import bench_model  # this folder is on sys.path when run as a script


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", help="an LSS-NL model file (default: identify one, lssnl_training_set(4000, 1))")
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 4, 16], help="instances per batch")
    ap.add_argument("--repeats", type=int, default=3, help="timed calls per batch (median)")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)

    from jbc.experiments.mpc_runs import problem_after_rule_based
    from jbc.sims.weather import synthetic_weather
    from jbc.solvers import SqpSettings, default_controls, solve
    from jbc.solvers.sqp_jit import solve_jit

    model, model_text = bench_model(args.model)
    weather = synthetic_weather("barcelona", seed=1, years=1)
    top = max(args.batch)
    days = [problem_after_rule_based(model, weather, start=f"02-{10 + i:02d}") for i in range(min(top, 16))]
    problems = [days[i % len(days)] for i in range(top)]  # past 16 instances the days repeat
    settings = SqpSettings()
    u0 = default_controls(96)
    batched = jax.jit(jax.vmap(functools.partial(solve_jit, settings=settings)))

    print(f"{datetime.date.today()}, {platform.machine()}, Python {platform.python_version()}, jax {jax.__version__}, "
          f"{jax.device_count()} {jax.default_backend()} device(s), float64; model: {model_text}; cold SQP, BFGS, "
          f"12 QPs, H = 96; medians of {args.repeats}\n")
    print("| instances | jitted, vmapped: wall (s) | steps/s | compile (s) | host SQP loop, Clarabel: wall (s) | "
          "steps/s | jitted / host | QPs (jitted / host) | objectives: max rel. difference | memory per instance (MiB) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    solve(problems[0], u0, settings=settings)  # the host path's own jitted pieces compile here, untimed
    for size in args.batch:
        stack = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *problems[:size])
        starts = jnp.asarray(np.broadcast_to(u0, (size, 96, 9)))
        t = time.perf_counter()
        compiled = batched.lower(stack, starts).compile()
        out = jax.block_until_ready(compiled(stack, starts))
        compile_s = time.perf_counter() - t
        jit_times, host_times = [], []
        for _ in range(args.repeats):
            t = time.perf_counter()
            out = jax.block_until_ready(compiled(stack, starts))
            jit_times.append(time.perf_counter() - t)
            t = time.perf_counter()
            host = [solve(p, u0, settings=settings) for p in problems[:size]]
            host_times.append(time.perf_counter() - t)
        tj, th = float(np.median(jit_times)), float(np.median(host_times))
        qj = int(np.sum(np.asarray(out.iterations)))
        qh = sum(h.iterations for h in host)
        obj = np.asarray(out.objective)
        rel = max(abs(obj[i] - h.objective) / max(abs(h.objective), 1e-12) for i, h in enumerate(host))
        mem = compiled.memory_analysis()
        per = (mem.argument_size_in_bytes + mem.output_size_in_bytes + mem.temp_size_in_bytes) / size / 2**20
        print(f"| {size} | {tj:.2f} | {size / tj:.2f} | {compile_s:.1f} | {th:.2f} | {size / th:.2f} | {tj / th:.2f} | "
              f"{qj} / {qh} | {rel:.1e} | {per:.1f} |")


if __name__ == "__main__":
    main()
