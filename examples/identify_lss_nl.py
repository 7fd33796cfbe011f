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

Run from the repository root::

    python examples/identify_lss_nl.py                         # 750 points, 7 test days
    python examples/identify_lss_nl.py --points 4000 --test-days 30 --out out/lss_nl
"""

from __future__ import annotations

import argparse
import tempfile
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
    p.add_argument("--out", type=Path, default=None, help="folder for the model file (default: a temporary folder)")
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
    out = args.out if args.out is not None else Path(tempfile.mkdtemp(prefix="jbc-lss-nl-"))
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
    print(f"model file: {path} ({path.stat().st_size / 1e3:.0f} kB); loaded back with metadata {loaded_meta}: "
          f"largest parameter difference {diff:g}, one-day MAE T {day_again.mae_t:.4f} K "
          f"(before saving {errors['one day'].mae_t:.4f} K)")
    return dict(errors={w: dict(mae_t=e.mae_t, mae_p=e.mae_p, smrae_t=e.smrae_t, smrae_p=e.smrae_p)
                        for w, e in errors.items()},
                model_file=path, roundtrip_max_abs_diff=diff, roundtrip_mae_t=day_again.mae_t,
                spectral_radius=float(info.spectral_radius), n_train=train.n_steps, n_test=test.n_steps)


if __name__ == "__main__":
    main()
