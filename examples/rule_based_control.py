"""A rule-based controller on the JAX plant: the closed loop, its KPIs and its figure.

One of the paper's rule-based controllers (RB 19, 19.5, 20 or 21: fixed
zone setpoints, tanks at 40 degC, heat-pump supply from a heating curve of
the outdoor temperature) drives the JAX plant over a period of the
embedded synthetic Barcelona weather (nothing to download). The closed
loop runs in `jbc.control.runner.run_closed_loop`, which puts the plant and
the controller in one ``lax.scan`` because both are pure JAX. It prints the
paper's control KPIs (grid exchange P, thermal power P_th, comfort
violation C, deviation per violation Delta) with energy totals, and writes
the trajectory (HDF5) and the closed-loop figure to ``--out`` (default
``out/examples/rule_based_control/``).

Run from the repository root::

    python examples/rule_based_control.py                      # RB 20, 7 days from 1 February
    python examples/rule_based_control.py --controller rb19 --days 59 --out out/rb19

``python examples/rule_based_control.py --days 1 --warmup-days 1`` printed (float64)::

    | RB 20      |   5.97 |      5.80 | 0.00e+00 |  0.00e+00 |    0.00 |             0.0 |        176 |              88.3 |         0 |
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

from jbc import calendar
from jbc.control.rule_based import RULE_BASED
from jbc.control.runner import run_closed_loop
from jbc.eval.figures import plot_closed_loop
from jbc.eval.kpi import control_kpis, format_kpi_table, kpis_as_dict
from jbc.eval.tables import with_kpi_legend
from jbc.sims.plant import JaxPlant
from jbc.sims.weather import synthetic_weather


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--controller", default="rb20", choices=sorted(RULE_BASED),
                   help="rule-based controller (zone setpoint 19, 19.5, 20 or 21 degC; default rb20)")
    p.add_argument("--start", default="02-01", help="first recorded day, MM-DD local time (default 02-01)")
    p.add_argument("--days", type=float, default=7.0, help="recorded days (default 7; the paper: 59)")
    p.add_argument("--warmup-days", type=float, default=2.0,
                   help="closed-loop days before --start, not recorded, so the building settles (default 2)")
    p.add_argument("--seed", type=int, default=0, help="seed of the synthetic weather (default 0)")
    p.add_argument("--out", type=Path, default=Path("out/examples/rule_based_control"),
                   help="folder for the trajectory and the figure (default %(default)s)")
    return p.parse_args(argv)


def main(argv=None) -> dict:
    """Run the example; returns what it printed: ``kpis`` (floats by name), ``n_projected``, ``figure``,
    ``trajectory`` (the HDF5 file), ``wall_s``."""
    jax.config.update("jax_enable_x64", True)
    args = parse_args(argv)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)

    controller = RULE_BASED[args.controller]
    plant = JaxPlant()  # default parameters: the paper's building, fitted to EnergyPlus
    weather = synthetic_weather("barcelona", seed=args.seed)  # one hourly year from 1 January 2017
    n_blocks = round(args.days * 96)  # 15-minute blocks
    warmup_blocks = round(args.warmup_days * 96)

    tic = time.perf_counter()
    result = run_closed_loop(controller, plant, weather, start=args.start, n_blocks=n_blocks,
                             warmup_blocks=warmup_blocks)
    wall = time.perf_counter() - tic
    traj = result.trajectory  # [n_blocks, channels]: plant channels, then the runner's (status, solve time, ...)
    kpis = control_kpis(traj)

    first, last = traj.datetimes()[[0, -1]]
    print(f"{controller.name} on the {plant.name}: {calendar.days_text(args.days)} ({n_blocks} blocks of 15 min) "
          f"from {args.start}, after {calendar.days_text(args.warmup_days)} of warm-up; synthetic Barcelona weather, "
          f"seed {args.seed}")
    print(f"recorded blocks end {first} .. {last} (local standard time); "
          f"run time {wall:.1f} s (compilation included)")
    table = format_kpi_table({controller.name: kpis}, extra={controller.name: {"projected": result.n_projected}})
    # the paper's rule-based actions are applied unchanged (ranges only): projected counts only out-of-range setpoints
    print(with_kpi_legend(table, admissible=result.admissible))

    trajectory, figure = out / f"{args.controller}.h5", out / f"{args.controller}.png"
    traj.to_hdf5(trajectory, attrs={"controller": controller.name, "kpis": json.dumps(kpis_as_dict(kpis))})
    plot_closed_loop(traj, figure, title=f"{controller.name} on the {plant.name}, synthetic Barcelona, "
                                         f"{calendar.days_text(args.days)} from {args.start}")
    print(f"trajectory: {trajectory.resolve()}\nfigure: {figure.resolve()}")
    return dict(kpis=kpis_as_dict(kpis), n_projected=result.n_projected, figure=figure, trajectory=trajectory,
                wall_s=wall, n_blocks=traj.n_steps)


if __name__ == "__main__":
    main()
