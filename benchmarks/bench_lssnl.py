"""LSS-NL identification speed and accuracy: jbc against nfoursid and scikit-learn, in one run.

    python benchmarks/bench_lssnl.py [--points 4000] [--repeats 5]

Data: the paper's LSS-NL training sets on the JAX plant
(`jbc.experiments.datasets.lssnl_training_set`, seeds 1-5, ``--points`` each; not
timed). Timed after compile, medians of ``--repeats``:

- jbc: `jbc.models.lss_nl.fit_arrays` (standardise, N4SID order 8 with 20
  block rows, Kalman gain, RBF ridge by Cholesky) for one instance, and
  the five instances in one vmapped call;
- nfoursid (its subspace and system identification: N4SID only) against
  jbc's `n4sid` (with the Kalman gain), both on the same standardised first
  80 % of the data, order 8 and 20 block rows, and their simulated-output
  accuracy on the same held-out data (the last 20 %, not fitted on; both
  simulated from a least-squares state on the 96 steps before);
- scikit-learn's ``KernelRidge(kernel="rbf", gamma=0.1, alpha=1.0)`` fit on
  the same standardised features against jbc's ridge alone.
"""

from __future__ import annotations

import argparse
import datetime
import platform
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np


def timed(fn, repeats):
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        out.append(time.perf_counter() - t)
    return statistics.median(out), out


def held_out_r2(a, b, c, d, u, y, n_fit, n_win=96) -> float:
    """R^2 of the simulated output after ``n_fit``, from a least-squares state on the ``n_win`` steps before."""
    n = a.shape[0]
    free, forced, x_free, x_forced = [], [], np.eye(n), np.zeros(n)
    for k in range(n_fit - n_win, n_fit):
        free.append(c @ x_free)
        forced.append(c @ x_forced + d @ u[k])
        x_free, x_forced = a @ x_free, a @ x_forced + b @ u[k]
    x0, *_ = np.linalg.lstsq(np.concatenate(free), (y[n_fit - n_win:n_fit] - np.array(forced)).reshape(-1),
                             rcond=None)
    x, pred = x_free @ x0 + x_forced, []
    for k in range(n_fit, u.shape[0]):
        pred.append(c @ x + d @ u[k])
        x = a @ x + b @ u[k]
    err = y[n_fit:] - np.array(pred)
    return float(1.0 - np.sum(err ** 2) / np.sum((y[n_fit:] - y[n_fit:].mean(0)) ** 2))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=4000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)

    import pandas as pd
    from nfoursid.nfoursid import NFourSID
    from sklearn.kernel_ridge import KernelRidge

    from jbc.models import kernel_ridge as kr
    from jbc.models.lss_nl import fit_arrays, training_arrays
    from jbc.models.n4sid import n4sid
    from jbc.models.scaling import fit_standardizer
    from jbc.experiments import datasets

    sets = [training_arrays(datasets.lssnl_training_set(args.points, s, progress=False).trajectory)
            for s in range(1, 6)]
    u, y, z = sets[0]
    fit = jax.jit(lambda a, b, c: fit_arrays(a, b, c))
    t = time.perf_counter()
    jax.block_until_ready(fit(u, y, z))
    compile_one = time.perf_counter() - t
    one, one_all = timed(lambda: fit(u, y, z), args.repeats)

    U, Y, Z = (jnp.stack([s[i] for s in sets]) for i in range(3))
    vfit = jax.jit(jax.vmap(lambda a, b, c: fit_arrays(a, b, c)))
    t = time.perf_counter()
    jax.block_until_ready(vfit(U, Y, Z))
    compile_five = time.perf_counter() - t
    five, _ = timed(lambda: vfit(U, Y, Z), args.repeats)

    # N4SID accuracy on held-out data: fit on the first 80 %, simulate the rest from a state fitted
    # (least squares, the same for both) on the 96 steps before; standardised units
    n_fit = int(0.8 * args.points)
    model, _ = fit_arrays(u[:n_fit], y[:n_fit], z[:n_fit])
    u_sc, y_sc = model.u_scaler, model.y_scaler
    un, yn = np.asarray(u_sc.transform(u)), np.asarray(y_sc.transform(y))
    cols_u = [f"u{i}" for i in range(u.shape[1])]
    cols_y = [f"y{i}" for i in range(y.shape[1])]
    frame = pd.DataFrame(np.concatenate([un[:n_fit], yn[:n_fit]], 1), columns=cols_u + cols_y)

    def nfoursid_fit():
        n4 = NFourSID(frame, output_columns=cols_y, input_columns=cols_u, num_block_rows=20)
        n4.subspace_identification()
        return n4.system_identification(rank=8)[0]

    nf, _ = timed(nfoursid_fit, args.repeats)
    un_fit, yn_fit = jnp.asarray(un[:n_fit]), jnp.asarray(yn[:n_fit])
    n4 = jax.jit(lambda a, b: n4sid(a, b, order=8, block_rows=20))
    jax.block_until_ready(n4(un_fit, yn_fit))
    n4_jbc, _ = timed(lambda: n4(un_fit, yn_fit), args.repeats)
    ss = nfoursid_fit()
    lin = model.linear
    r2 = {name: held_out_r2(*(np.asarray(m) for m in abcd), un, yn, n_fit)
          for name, abcd in (("jbc", (lin.A, lin.B, lin.C, lin.D)), ("nfoursid", (ss.a, ss.b, ss.c, ss.d)))}

    w = jnp.concatenate([u, y], 1)
    w_sc = fit_standardizer(w).transform(w)
    kfit = jax.jit(lambda a, b: kr.fit_kernel_ridge(a, b, standardize=False))
    jax.block_until_ready(kfit(w_sc, z))
    ridge_jbc, _ = timed(lambda: kfit(w_sc, z), args.repeats)
    w_np, z_np = np.asarray(w_sc), np.asarray(z)
    ridge_sk, _ = timed(lambda: KernelRidge(kernel="rbf", gamma=0.1, alpha=1.0).fit(w_np, z_np).dual_coef_,
                        args.repeats)
    sk = KernelRidge(kernel="rbf", gamma=0.1, alpha=1.0).fit(w_np, z_np)
    ours = kfit(w_sc, z)
    agree = float(np.max(np.abs(np.asarray(ours.dual_coef) - sk.dual_coef_)) / np.max(np.abs(sk.dual_coef_)))

    print(f"{datetime.date.today()}, {platform.machine()}, {jax.devices()[0].platform}, jax {jax.__version__}, "
          f"{args.points} points, 12 inputs, 8 outputs, order 8, 20 block rows; medians of {args.repeats}")
    print("| what | compile (s) | run (s, median) | ratio |")
    print("|---|---|---|---|")
    print(f"| jbc LSS-NL fit, one instance (N4SID + Kalman + ridge) | {compile_one:.1f} | {one:.3f} | - |")
    print(f"| jbc LSS-NL fit, five instances in one vmap | {compile_five:.1f} | {five:.3f} | "
          f"{5 * one / five:.2f}x the throughput of five single fits |")
    print(f"| jbc N4SID + Kalman gain alone, one instance ({n_fit} points) | - | {n4_jbc:.3f} | - |")
    print(f"| nfoursid N4SID alone, one instance ({n_fit} points) | - | {nf:.3f} | "
          f"jbc's N4SID + Kalman {nf / n4_jbc:.1f}x faster |")
    print(f"| jbc ridge alone (Cholesky) | - | {ridge_jbc:.3f} | - |")
    print(f"| scikit-learn KernelRidge fit | - | {ridge_sk:.3f} | jbc {ridge_sk / ridge_jbc:.2f}x faster |")
    print(f"\nheld-out simulated-output R^2 (last 20 %, from a state fitted on the 96 steps before): "
          f"jbc {r2['jbc']:.4f}, nfoursid {r2['nfoursid']:.4f}")
    print(f"ridge dual coefficients, jbc vs scikit-learn: max relative difference {agree:.1e}")
    print(f"single-fit times: {[round(x, 3) for x in one_all]}")


if __name__ == "__main__":
    main()
