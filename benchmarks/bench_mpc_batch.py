"""MPC closed-loop throughput: LSS-NL closed loops as one program under `vmap` against the host MPC one by one.

    python benchmarks/bench_mpc_batch.py [--models a.h5 b.h5 ...] [--batch 1 5] [--blocks 24]

For each batch size N, N closed loops (the models given, cycled) on the JAX plant from 11 February
(synthetic Barcelona weather seed 1) with the LSS-NL MPC defaults (`jbc.experiments.mpc_runs.mpc_controller`):
``jitted=True`` run together by `jbc.control.run_closed_loops` against the host `MpcController` (Clarabel QPs)
run one after another by `jbc.control.run_closed_loop`, in the same run. Both observe 96 blocks first
(their past); the time compared is that of the ``--blocks`` planning blocks after it: the batch's chunk
wall time (recorded per block) against the sum of the host steps' recorded times. The batch's first
chunks observe and compile (reported apart). The host loop runs once per distinct model file (its
per-step time stands for every instance of that file). Also printed: the largest difference of the
applied controls and the grid exchange between each instance and its host run over those blocks (the
QP solvers differ, so the closed loops part at their tolerance).
"""

from __future__ import annotations

import argparse
import datetime
import platform
import time

import jax
import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", help="LSS-NL model files (jbc identify; default: one identified here, "
                                                "lssnl_training_set(4000, 1), saved to bench_mpc_batch_model.h5)")
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 5], help="instances per batch")
    ap.add_argument("--blocks", type=int, default=24, help="planning blocks timed after the 96 observed")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)

    from jbc.control import run_closed_loop, run_closed_loops
    from jbc.experiments.mpc_runs import mpc_controller
    from jbc.sims.plant import JaxPlant
    from jbc.sims.weather import synthetic_weather

    if not args.models:
        from bench_mpc import bench_model  # this folder is on sys.path when run as a script
        from jbc.models import save_lss_nl

        args.models = ["bench_mpc_batch_model.h5"]
        save_lss_nl(bench_model(None)[0], args.models[0])
    weather = synthetic_weather("barcelona", seed=1, years=1)
    run = dict(start="02-11", n_blocks=args.blocks, warmup_blocks=96)
    print(f"{datetime.date.today()}, {platform.machine()}, Python {platform.python_version()}, jax {jax.__version__}, "
          f"{jax.device_count()} {jax.default_backend()} device(s), float64; models: {', '.join(args.models)}; "
          f"{args.blocks} planning blocks after 96 observed\n")
    print("| instances | batched: s per block | steps/s | observing 96 blocks and compiling (s) | "
          "host one by one: s per step (median) | steps/s | batched / host throughput | max control / P difference |")
    print("|---|---|---|---|---|---|---|---|")
    host_runs = {}
    for size in args.batch:
        paths = [args.models[i % len(args.models)] for i in range(size)]
        controllers = [mpc_controller(p, jitted=True, name=f"MPC {i}")[1] for i, p in enumerate(paths)]
        t = time.perf_counter()
        batch = run_closed_loops(controllers, JaxPlant(), weather, checkpoint_every=args.blocks, **run)
        wall = time.perf_counter() - t
        per_block = float(np.median(np.asarray(batch[0].trajectory["solve_time_s"])))
        diffs = []
        for p, res in zip(paths, batch):
            if p not in host_runs:
                host_runs[p] = run_closed_loop(mpc_controller(p)[1], JaxPlant(), weather, **run).trajectory
            h = host_runs[p]
            u = max(float(np.max(np.abs(np.asarray(res.trajectory[c]) - np.asarray(h[c]))))
                    for c in ("sp_zone_1", "sp_tank_1", "sp_hp"))
            grid = abs(float(np.mean(np.abs(np.asarray(res.trajectory["p_el"]) - np.asarray(res.trajectory["p_pv"])))
                             - np.mean(np.abs(np.asarray(h["p_el"]) - np.asarray(h["p_pv"])))))
            diffs.append((u, grid))
        host_step = float(np.mean([np.mean(np.asarray(host_runs[p]["solve_time_s"])) for p in paths]))
        host_median = float(np.median(np.concatenate([np.asarray(host_runs[p]["solve_time_s"]) for p in paths])))
        first = wall - per_block * args.blocks
        print(f"| {size} | {per_block:.2f} | {size / per_block:.2f} | {first:.0f} | {host_median:.2f} | "
              f"{1 / host_step:.2f} | {host_step * size / per_block:.2f} | "
              f"{max(d[0] for d in diffs):.2g} K / {max(d[1] for d in diffs):.2g} kW |")


if __name__ == "__main__":
    main()
