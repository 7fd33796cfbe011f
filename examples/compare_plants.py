"""The JAX plant against EnergyPlus: the same controls and weather, both plants, the errors.

The paper's building exists twice in jbc: as the EnergyPlus model it was
published as (Energym "Apartments", run through the EnergyPlus Python API
in a worker process, `jbc.sims.energyplus.EnergyPlusPlant`) and as the JAX
re-creation (`jbc.sims.plant.JaxPlant`, here with the EnergyPlus model's
own PV). `jbc.experiments.plant_comparison.compare_plants` drives both open
loop with one control sequence (a rule-based controller's setpoints depend
only on the outdoor temperature, so they are the same on both plants) from
the same midnight, each after its own warm-up, and reports the JAX plant's
zone-temperature MAE per zone, its mean thermal power and grid exchange
against EnergyPlus', and the supply-temperature MAE. It writes both
trajectories (HDF5) and a figure to ``--out`` (default
``out/examples/compare_plants/``).

Needs EnergyPlus 25.2 (``pip install ".[energyplus]"``) and the paper's
data files (the IDF and the Barcelona IWEC weather file): ``jbc data fetch``
downloads them, or ``$JBC_DATA`` names a copy (`jbc.data`). Without either
the example says why and exits with status 0.

Run from the repository root::

    python examples/compare_plants.py                          # RB 20, 1 day from 1 February
    python examples/compare_plants.py --controls random --days 2 --out out/compare

``python examples/compare_plants.py --days 1`` printed (float64; EnergyPlus 25.2)::

    | rb20     |       0.18 |       0.22 |       0.19 |       0.20 |       0.20 |       0.17 |       0.22 |       0.24 |        4.01 / 4.40 |         -8.9 |          n/a |        5.21 / 5.64 |         -7.6 |           1.30 |
    zone temperature MAE 0.17-0.24 K; thermal power -8.9 %, grid exchange -7.6 % against EnergyPlus; ...
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax

from jbc import calendar, data
from jbc.experiments.plant_comparison import CONTROL_SETS

ENERGYM = data.data_dir()


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--idf", type=Path, default=ENERGYM / "Apartments_heavy_th.idf",
                   help="the EnergyPlus model (9.5 input is upgraded on the fly; default %(default)s)")
    p.add_argument("--weather", type=Path, default=ENERGYM / "ESP_Barcelona.081810_IWEC.epw",
                   help="EPW weather file both plants read (default %(default)s)")
    p.add_argument("--controls", default="rb20", choices=CONTROL_SETS,
                   help="control set: a rule-based controller or a seeded random excitation (default rb20)")
    p.add_argument("--start", default="02-01", help="first day, MM-DD local time (default 02-01)")
    p.add_argument("--days", type=int, default=1, help="whole days (default 1)")
    p.add_argument("--out", type=Path, default=Path("out/examples/compare_plants"),
                   help="folder for the trajectories and the figure (default %(default)s)")
    return p.parse_args(argv)


def skip_reason(args: argparse.Namespace) -> str | None:
    """Why the comparison cannot run here (``None`` when it can)."""
    from jbc.sims.energyplus import energyplus_available

    if not energyplus_available():
        return 'EnergyPlus 25.2 is not installed (pip install ".[energyplus]")'
    missing = [str(p) for p in (args.idf, args.weather) if not p.is_file()]
    if missing:
        return (f"missing reference file(s) {', '.join(missing)} (run `jbc data fetch`, set JBC_DATA or pass "
                "--idf/--weather)")
    return None


def main(argv=None) -> dict:
    """Run the example; returns ``{"skipped": reason}``, or the errors of `jbc.sims.plant.fidelity.plant_errors`
    (``zone_mae_k``, ``p_th_rel``, ``grid_rel``, ...) with ``out`` and ``wall_s``."""
    jax.config.update("jax_enable_x64", True)
    args = parse_args(argv)
    reason = skip_reason(args)
    if reason is not None:
        print(f"compare_plants: skipped: {reason}")
        return {"skipped": reason}

    from jbc.eval.plant_comparison import format_comparison_table
    from jbc.experiments.plant_comparison import compare_plants
    from jbc.sims.energyplus import EnergyPlusPlant
    from jbc.sims.plant import JaxPlant, energyplus_params

    out = args.out
    tic = time.perf_counter()
    with EnergyPlusPlant(args.idf) as energyplus:  # the worker process stops at the end of the block
        errors, _ = compare_plants(energyplus, JaxPlant(energyplus_params()), args.weather, start=args.start,
                                   days=args.days, control_sets=(args.controls,), out=out)
    wall = time.perf_counter() - tic
    print(format_comparison_table(errors, title=f"JAX plant against EnergyPlus ({args.idf.name}), {args.weather.name}, "
                                                f"{calendar.days_text(args.days)} from {args.start}"))
    e = errors[args.controls]
    print(f"zone temperature MAE {e['zone_mae_k'].min():.2f}-{e['zone_mae_k'].max():.2f} K; thermal power "
          f"{100 * e['p_th_rel']:+.1f} %, grid exchange {100 * e['grid_rel']:+.1f} % against EnergyPlus; "
          f"{wall:.1f} s for both plants")
    print(f"trajectories and figure: {out.resolve()}/{args.controls}_{{jax,energyplus}}.h5, "
          f"{out.resolve()}/{args.controls}.png")
    return {**e, "out": out, "wall_s": wall}


if __name__ == "__main__":
    main()
