"""Identify an LSS-NL model from plant data, measure its forecast errors, and save and load it.

The paper's linear model with a non-linear output map, in four steps:

1. training data: the JAX plant run open loop under the seeded random-phase
   multisine of `jbc.experiments.datasets.lssnl_training_set` (``points``
   15-minute samples from 1 February; 750, 2000 or 4000 in the paper);
2. the fit (`jbc.models.fit_lss_nl`): N4SID of order 8 for the zone
   temperatures with a Kalman gain, and an RBF kernel ridge regression of
   the thermal power ``p_th`` on inputs and temperatures;
3. forecast errors on the first days of the test set (sine, square and
   triangle setpoint profiles from 1 January, other weather): MAE and sMRAE
   of temperatures and power on one-hour (4 steps) and one-day (96 steps)
   windows, each window starting from a state estimated on the 96 steps
   before it (`jbc.eval.forecast.forecast_errors`);
4. the model file: `jbc.models.save_lss_nl` writes HDF5 (parameters,
   channel names, format version, metadata) and `jbc.models.load_lss_nl`
   reads it back; the example checks that the loaded model is the same.
   The file goes to ``--out`` (default ``out/examples/identify_lss_nl/``).

Run from the repository root::

    python examples/identify_lss_nl.py                         # 750 points, 7 test days
    python examples/identify_lss_nl.py --points 4000 --test-days 30 --out out/lss_nl

``python examples/identify_lss_nl.py --points 300 --test-days 3`` printed (float64; numbers within 5 %,
as the forecast errors of models from this data vary across platforms; a line ending in ``...`` is the
start of the printed line)::

    training set: 300 blocks of 15 min from 2017-02-01T00:00:00 (multisine, seed 5), ...
    LSS-NL fit: order 8, spectral radius of A ...
    | LSS-NL |      0.48 |       3.64 |   0.023 |    0.53 |
    | LSS-NL |      0.50 |       3.66 |   0.024 |    0.53 |
    loaded back with metadata {'points': 300, 'seed': 5, 'order': 8}: largest parameter difference 0, one-day MAE T 0.4974 K (before saving 0.4974 K)

The first table row is the one-hour windows', the second the one-day
windows'. Three hundred points make a coarse model (0.5 K, 3.6 kW; the
paper's sizes are 750 to 4000) and an ill-determined one: with the
default 20 block rows, N4SID's past-data matrix has 400 rows for 261
columns, and the fit is not a continuous function of its data. The same
run with the training data changed by 1e-12 (relative, five draws) gave
spectral radii of A from 0.50 to 0.57 (0.5114 here; 0.5869 with XLA's
CPU code for SSE4.2 instead of AVX2, whose weather differs from this by
1e-6 relative), while the forecast errors above moved by 3 % at most: so
the spectral radius is not quoted, and the errors are quoted within 5 %.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

from jbc.eval.forecast import WINDOWS, forecast_errors, format_forecast_table
from jbc.experiments.datasets import lssnl_training_set, test_set
from jbc.models import fit_lss_nl, load_lss_nl, save_lss_nl


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--points", type=int, default=750,
                   help="training samples of 15 minutes (default 750 = 7.8 days; the paper: 750, 2000, 4000)")
    p.add_argument("--seed", type=int, default=5, help="seed of the training set's excitation and weather (default 5)")
    p.add_argument("--test-days", type=int, default=7,
                   help="days of the test set from 1 January (default 7; at least 2: 96 past + 96 predicted steps)")
    p.add_argument("--order", type=int, default=8, help="state dimension of the linear model (default 8)")
    p.add_argument("--out", type=Path, default=Path("out/examples/identify_lss_nl"),
                   help="folder for the model file (default %(default)s)")
    return p.parse_args(argv)


def _stop_date(days: int) -> str:
    """``MM-DD`` of the day ``days`` after 1 January (the test set's end)."""
    return str(np.datetime64("2017-01-01") + np.timedelta64(days, "D"))[5:]


def main(argv=None) -> dict:
    """Run the example; returns ``errors`` (``{window: {mae_t, mae_p, smrae_t, smrae_p}}``), ``model_file``,
    ``roundtrip_max_abs_diff`` and ``spectral_radius``."""
    jax.config.update("jax_enable_x64", True)  # N4SID, the Kalman gain and the ridge solve need float64
    args = parse_args(argv)
    if args.test_days < 2:
        raise SystemExit("--test-days: expected at least 2 (a one-day window needs one day of past before it)")
    out = args.out
    out.mkdir(parents=True, exist_ok=True)

    tic = time.perf_counter()
    train, meta = lssnl_training_set(args.points, args.seed, progress=False)
    print(f"training set: {train.n_steps} blocks of 15 min from {meta['start_local']} (multisine, seed {args.seed}), "
          f"{time.perf_counter() - tic:.1f} s")

    tic = time.perf_counter()
    model, info = fit_lss_nl(train, order=args.order)
    print(f"LSS-NL fit: order {args.order}, spectral radius of A {float(info.spectral_radius):.4f}"
          f"{' (stabilised)' if bool(info.stabilized) else ''}; first singular values "
          f"{np.array2string(np.asarray(info.singular_values)[:args.order + 2], precision=2)}; "
          f"{time.perf_counter() - tic:.1f} s")

    tic = time.perf_counter()
    test, _ = test_set(seed=0, stop=_stop_date(args.test_days), progress=False)
    errors = {name: forecast_errors(model, test, m) for name, m in WINDOWS.items()}
    print(f"test set: {test.n_steps} blocks from 1 January, {time.perf_counter() - tic:.1f} s")
    for window in WINDOWS:
        print(format_forecast_table({"LSS-NL": errors}, window,
                                    title=f"Forecast errors, {window} windows ({WINDOWS[window]} steps)"))

    path = out / "lss_nl.h5"
    save_lss_nl(model, path, metadata={"points": args.points, "seed": args.seed, "order": args.order})
    loaded, loaded_meta = load_lss_nl(path)
    diff = max(float(np.max(np.abs(np.asarray(a) - np.asarray(b)), initial=0.0))
               for a, b in zip(jax.tree_util.tree_leaves(model), jax.tree_util.tree_leaves(loaded)))
    day_again = forecast_errors(loaded, test, WINDOWS["one day"])
    print(f"model file: {path.resolve()} ({path.stat().st_size / 1e3:.0f} kB)")
    print(f"loaded back with metadata {loaded_meta}: largest parameter difference {diff:g}, one-day MAE T "
          f"{day_again.mae_t:.4f} K (before saving {errors['one day'].mae_t:.4f} K)")
    return dict(errors={w: dict(mae_t=e.mae_t, mae_p=e.mae_p, smrae_t=e.smrae_t, smrae_p=e.smrae_p)
                        for w, e in errors.items()},
                model_file=path, roundtrip_max_abs_diff=diff, roundtrip_mae_t=day_again.mae_t,
                spectral_radius=float(info.spectral_radius), n_train=train.n_steps, n_test=test.n_steps)


if __name__ == "__main__":
    main()
