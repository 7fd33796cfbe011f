"""A day of MPC in closed loop on the JAX plant, beside the rule-based controllers it should beat.

`jbc.control.MpcController` with an LSS-NL model: at each 15-minute block
it estimates the model's state from the blocks it observed, solves the
day-ahead problem with the SQP warm-started from its previous plan, and
applies the first block (falling back to the previous plan, shifted, when
a solve fails). `jbc.control.run_closed_loop` drives it from Python (the
solver is Clarabel, outside JAX) with the plant's block jitted, and records
per step the solver's status, iterations and time, and what the plan
predicted beside what the plant did. The four rule-based controllers
(RB 19, 19.5, 20, 21) run over the same period.

It prints the KPI table, the MPC's step times, its predictions against
the plant (`jbc.eval.diagnostics`), and whether it beats rule-based
control: when it keeps comfort (C at most `COMFORT_KEPT_K`) with less grid
exchange (P) than every rule-based controller that keeps comfort over the
same blocks. It writes to ``--out`` (default ``out/examples/mpc_closed_loop/``)
the MPC's trajectory (HDF5), its closed-loop figure, its predictions
against the plant (``mpc_predictions.png``) and the controllers compared
(``controllers.png``).

What the numbers show. The model and the controller are `jbc identify`'s
and `jbc mpc`'s defaults (a power model with memory, the online power
bias). In the run quoted below (a 750-point model with the earlier default
memory, two means over 4 and 96 blocks; a 24-block horizon, six hours
after a day) the MPC exchanges 5.12 kW with the grid, less than RB
19.5, 20 and 21 (5.74 to 7.67 kW), but only because it leaves the comfort
band: C 0.85 K, where those three keep it (0.055 K or less). Its power
model is close (it expected 5.67 kW of grid exchange per applied block
where the plant drew 5.12 kW); its temperature model is not: it predicted
the zones 0.72 K warmer than they were, so plans at the band's lower edge
leave it. The defaults of the 1-day run are no better (C 0.83 K, the same
+0.70 K). With the paper's largest instance (4000 points) and a week of
warm-up the same settings beat RB 19.5 over 1-14 February at 0.83x its
grid exchange and C 0.049 K (0.062 K with today's one 48-block mean) (BENCHMARKS.md, "MPC settings"):
``--model`` takes such a file.

Which numbers the test checks. The MPC's numbers depend on the identified
model, and the identification at its default settings is not a
continuous function of its data (over five runs of the paper's model the
MPC's P ranged from 5.09 to 5.83 kW and its C from 1.69 to 2.25 K, the
verdict unchanged). So the lines quoted are those that do not depend on
the model (the rule-based runs) and the verdict.

Run from the repository root::

    python examples/mpc_closed_loop.py                          # identify a small model, 1 day after 1 day
    python examples/mpc_closed_loop.py --model model.h5 --days 7 --warmup-days 7

``python examples/mpc_closed_loop.py --days 0.25 --warmup-days 1.05 --horizon 24`` printed (float64; a line
ending in ``...`` is the start of the printed line)::

    | RB 19      |   5.13 |      5.13 | 2.32e+00 |  2.98e-01 |   97.40 |            13.9 |         31 |               0.0 |
    | RB 19.5    |   5.74 |      5.74 | 5.54e-02 |  4.74e-02 |   14.58 |             0.3 |         34 |               0.0 |
    | RB 20      |   6.36 |      6.36 | 0.00e+00 |  0.00e+00 |    0.00 |             0.0 |         38 |               0.0 |
    | RB 21      |   7.67 |      7.67 | 0.00e+00 |  0.00e+00 |    0.00 |             0.0 |         46 |               0.0 |
    - applied block, predicted against realised (24 solved steps): ...
    the rule-based controllers that keep comfort (C <= 0.1 K): RB 19.5 5.74 kW, RB 20 6.36 kW, RB 21 7.67 kW; MPC: ...
    MPC does not yet beat rule-based control: it leaves the comfort band (C above 0.1 K).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

from jbc import calendar
from jbc.control import MpcController, run_closed_loop
from jbc.control.rule_based import RULE_BASED
from jbc.eval.diagnostics import format_diagnostics, plot_prediction_diagnostics, prediction_diagnostics
from jbc.eval.figures import plot_closed_loop, plot_controller_comparison
from jbc.eval.kpi import ControlKPIs, control_kpis, format_kpi_table
from jbc.experiments import identify_lss_nl, mpc_controller
from jbc.sims.plant import JaxPlant
from jbc.sims.weather import synthetic_weather

#: A run keeps comfort when its mean comfort violation C (K, summed over the 8 zones) is at most this: the
#: paper's MPC runs reached 0.005-0.105 K over February and March, its RB 19.5 0.0035 K and RB 19 0.135 K.
COMFORT_KEPT_K = 0.1


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", type=Path, default=None,
                   help="an LSS-NL model file (default: identify one on 750 points, jbc identify's settings)")
    p.add_argument("--days", type=float, default=1.0, help="recorded days (default 1)")
    p.add_argument("--warmup-days", type=float, default=1.0,
                   help="closed-loop days before, unrecorded (default 1: the controller's observed past fills)")
    p.add_argument("--start", default="02-10", help="first recorded day (default 02-10)")
    p.add_argument("--horizon", type=int, default=96, help="prediction horizon in blocks (default 96)")
    p.add_argument("--backoff", type=float, default=None,
                   help="comfort back-off, K (default: the LSS-NL family's, jbc._limits.MPC_SETTINGS)")
    p.add_argument("--out", type=Path, default=Path("out/examples/mpc_closed_loop"),
                   help="folder for the MPC's trajectory and the figures (default %(default)s)")
    return p.parse_args(argv)


def verdict(name: str, kpis: dict[str, ControlKPIs]) -> tuple[str, str, bool]:
    """``(numbers, words, beats)``: whether the run ``name`` beats the rule-based runs in ``kpis``.

    It beats rule-based control when it keeps comfort (C at most `COMFORT_KEPT_K`) with less grid exchange
    than every rule-based controller that keeps comfort.
    """
    p, c = float(kpis[name].grid_exchange_kw), float(kpis[name].comfort_violation_k)
    kept = {n: float(k.grid_exchange_kw) for n, k in kpis.items()
            if n != name and float(k.comfort_violation_k) <= COMFORT_KEPT_K}
    numbers = (f"the rule-based controllers that keep comfort (C <= {COMFORT_KEPT_K:g} K): "
               + (", ".join(f"{n} {v:.2f} kW" for n, v in kept.items()) or "none") + f"; {name}: P {p:.2f} kW at "
               f"C {c:.3f} K")
    best = min(kept, key=kept.get) if kept else None
    if c > COMFORT_KEPT_K:
        return numbers, (f"{name} does not yet beat rule-based control: it leaves the comfort band (C above "
                         f"{COMFORT_KEPT_K:g} K)."), False
    if best is None:
        return numbers, f"{name} keeps comfort, and no rule-based controller does over these blocks.", True
    if p >= kept[best]:
        return numbers, (f"{name} does not yet beat rule-based control: {best} keeps comfort with less grid "
                         f"exchange."), False
    return numbers, f"{name} beats rule-based control: it keeps comfort with less grid exchange than {best}.", True


def main(argv=None) -> dict:
    """Run the example; returns the KPIs of every run (``{name: ControlKPIs}``), ``median_step_s``,
    ``beaten`` (the rule-based runs the MPC beats), the written ``files`` and the ``diagnostics``."""
    jax.config.update("jax_enable_x64", True)  # the SQP needs float64
    args = parse_args(argv)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    model_path = args.model
    if model_path is None:  # jbc identify's power model: held-setpoint data, a linear prior mean, memory
        model_path = out / "lssnl.h5"
        identify_lss_nl(750, 5, out=model_path)
    weather = synthetic_weather("barcelona", seed=0, years=1)
    n, warm = int(round(args.days * 96)), int(round(args.warmup_days * 96))
    # jbc mpc's controller: the family's back-off, BFGS, 12 QPs and the online power bias
    _, mpc = mpc_controller(model_path, horizon=args.horizon, backoff_k=args.backoff, name="MPC")
    tic = time.perf_counter()
    res = run_closed_loop(mpc, JaxPlant(), weather, start=args.start, n_blocks=n, warmup_blocks=warm, progress=True)
    wall = time.perf_counter() - tic
    kpis = {mpc.name: control_kpis(res.trajectory)}
    for rb in RULE_BASED.values():  # one compiled closed loop serves the four
        kpis[rb.name] = control_kpis(run_closed_loop(rb, JaxPlant(), weather, start=args.start, n_blocks=n,
                                                     warmup_blocks=warm).trajectory)
    period = f"{calendar.days_text(args.days)} from {args.start}, synthetic Barcelona"
    print(format_kpi_table(kpis, title=f"{period}, after {calendar.days_text(args.warmup_days)} of warm-up"))
    tr = res.trajectory
    step = np.asarray(tr["solve_time_s"])
    realised = np.asarray(tr["p_el"]) - np.asarray(tr["p_pv"])
    print(f"\nMPC: {wall:.0f} s; step time median {np.median(step):.2f} s, 95th percentile "
          f"{np.percentile(step, 95):.2f} s; SQP iterations median {np.median(np.asarray(tr['iterations'])):.0f}; "
          f"{res.n_fallback} fallback blocks")
    print(f"grid exchange of the applied block, predicted against realised: mean {np.mean(tr['predicted_p_grid']):.2f}"
          f" against {np.mean(realised):.2f} kW")
    diagnostics = prediction_diagnostics(tr, horizon=mpc.horizon, rho=float(mpc.config.rho))
    print(format_diagnostics(diagnostics))
    numbers, words, beats = verdict(mpc.name, kpis)
    print(f"\n{numbers}\n{words}")

    files = {"trajectory": out / "mpc.h5", "figure": out / "mpc.png", "predictions": out / "mpc_predictions.png",
             "comparison": out / "controllers.png"}
    tr.to_hdf5(files["trajectory"], attrs={"controller": mpc.name, "horizon": mpc.horizon,
                                           "backoff_k": float(mpc.config.backoff_k)})
    plot_closed_loop(tr, files["figure"], title=f"{mpc.name} on the JAX plant, {period}")
    plot_prediction_diagnostics(diagnostics, files["predictions"], title=f"{mpc.name}: predicted against the plant")
    plot_controller_comparison(kpis, files["comparison"], title=f"Controllers on the JAX plant, {period}")
    print("\nwritten: " + ", ".join(str(f.resolve()) for f in files.values()))
    return {"kpis": kpis, "median_step_s": float(np.median(step)), "files": files, "diagnostics": diagnostics,
            "beats_rule_based": beats}


if __name__ == "__main__":
    main()
