"""The LSS-NL power model where the MPC operates: ridge variants scored at closed-loop operating points.

Fits the ridge of ``p_th`` from one held-setpoint data set (`jbc.experiments.datasets.ridge_training_set`)
with each variant (prior mean, kernel width, memory time constants) and scores it at the realised
``(u, y)`` of closed-loop trajectory files (``jbc simulate`` / ``jbc mpc`` outputs): the mean predicted
against the mean realised ``p_th`` and the mean absolute error. The test-set average says little about
the closed loop; these points are where the MPC's plans are rated.

    python benchmarks/bench_power_model.py "RB 19.5=out/rb19_5.h5" "MPC=out/mpc/mpc_m_bias96.h5"

Each file's first `memory_burn_in` blocks of the longest memory (288 for 96 blocks) are dropped for every
variant, so that all score the same samples.
"""

from __future__ import annotations

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jbc import signals  # noqa: E402
from jbc.models import kernel_ridge as kr  # noqa: E402
from jbc.models.lss_nl import memory_burn_in, ridge_training_data, training_features  # noqa: E402
from jbc.signals import Trajectory  # noqa: E402

#: (label, prior mean, gamma, memory time constants)
VARIANTS = (
    ("paper: zero mean", "zero", 0.1, ()),
    ("constant mean", "constant", 0.1, ()),
    ("linear mean", "linear", 0.1, ()),
    ("linear mean, gamma 0.03", "linear", 0.03, ()),
    ("linear mean, gamma 0.3", "linear", 0.3, ()),
    ("linear mean, memory 48", "linear", 0.1, (48.0,)),
    ("linear mean, memory 192", "linear", 0.1, (192.0,)),
    ("constant mean, memory 4/96", "constant", 0.1, (4.0, 96.0)),
    ("linear mean, memory 4/96 (jbc identify's default)", "linear", 0.1, (4.0, 96.0)),
)


def arrays(traj: Trajectory):
    return tuple(jnp.asarray(traj.array(g), jnp.float64) for g in (signals.MODEL_INPUTS, signals.OUTPUTS,
                                                                   signals.NONLINEAR))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", metavar="NAME=FILE", help="closed-loop trajectory files to score at")
    ap.add_argument("--points", type=int, default=5664, help="held-setpoint blocks (default 5664, 59 days)")
    ap.add_argument("--seed", type=int, default=3, help="the held set's seed and weather (default 3)")
    args = ap.parse_args(argv)
    from jbc.experiments.datasets import ridge_training_set

    t = time.perf_counter()
    u, y, z = arrays(ridge_training_set(args.points, args.seed, progress=False).trajectory)
    print(f"held-setpoint set: {args.points} blocks, seed {args.seed} ({time.perf_counter() - t:.0f} s)")
    runs = {}
    for item in args.runs:
        name, path = item.split("=", 1)
        runs[name] = arrays(Trajectory.from_hdf5(path))
    drop = max(memory_burn_in(m) for *_, m in VARIANTS)
    print("\n| variant | " + " | ".join(f"{n}: predicted / realised, MAE (kW)" for n in runs) + " | fit (s) |")
    print("|---|" + "---|" * (len(runs) + 1))
    for label, mean, gamma, memory in VARIANTS:
        t = time.perf_counter()
        burn = memory_burn_in(memory)
        model = kr.fit_kernel_ridge(*ridge_training_data(memory, u, y, z), gamma=gamma, mean=mean)
        fit_s = time.perf_counter() - t
        cells = []
        for uu, yy, zz in runs.values():
            pred = np.asarray(kr.predict(model, training_features(memory, uu, yy)))[drop - burn:]
            real = np.asarray(zz)[drop:]
            cells.append(f"{pred.mean():.2f} / {real.mean():.2f}, {np.abs(pred - real).mean():.2f}")
        print(f"| {label} | " + " | ".join(cells) + f" | {fit_s:.1f} |", flush=True)


if __name__ == "__main__":
    main()
