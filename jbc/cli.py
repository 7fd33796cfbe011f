"""The ``jbc`` command line: ``jbc <command> --help`` for each command."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _enable_x64() -> None:
    # Entry points own the global configuration (DESIGN.md): float64 for
    # solar geometry, identification and the SQP.
    import jax

    jax.config.update("jax_enable_x64", True)


def _weather_from_args(args):
    from jbc.sims.weather import read_epw, synthetic_weather

    if args.epw:
        return read_epw(args.epw), f"{Path(args.epw).name}"
    return (synthetic_weather("barcelona", seed=args.seed, years=args.years),
            f"synthetic Barcelona, seed {args.seed}, {args.years} year(s)")


def _cmd_weather(args) -> int:
    from jbc.eval.weather_report import format_monthly_summary, monthly_summary, plot_weather
    from jbc.sims import pv

    weather, label = _weather_from_args(args)
    system = {"paper": pv.PAPER_PV, "energyplus": pv.ENERGYPLUS_PV}[args.pv]
    rows = monthly_summary(weather, pv.pv_power(system, weather))
    loc = weather.location
    title = (f"Weather: {label} - {loc.name or 'site'} ({float(loc.latitude_deg):.2f} N, "
             f"{float(loc.longitude_deg):.2f} E), {weather.n_steps} samples of {weather.step_s / 60:g} min, "
             f"PV: {args.pv} system")
    print(format_monthly_summary(rows, title=title))
    if args.plot:
        plot_weather(weather, rows, args.plot, title=label)
        print(f"\nfigure: {args.plot}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jbc", description="JAX building control: plant, models, MPC.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("weather", help="monthly summary of a weather file or of synthetic Barcelona weather",
                       description="Print mean/min/max temperature, mean daily GHI and the PV yield of the "
                                   "default system per month; optionally draw it.")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--epw", type=Path, help="an EnergyPlus weather file")
    src.add_argument("--seed", type=int, default=0, help="seed of the synthetic weather (default 0)")
    p.add_argument("--years", type=int, default=1, help="years of synthetic weather (default 1)")
    p.add_argument("--pv", choices=("paper", "energyplus"), default="paper",
                   help="PV system: the paper's 10.8 kWp at 40 deg, or the EnergyPlus model's own")
    p.add_argument("--plot", type=Path, metavar="FILE.png", help="write a figure")
    p.set_defaults(run=_cmd_weather)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    _enable_x64()
    try:
        return args.run(args)
    except ValueError as err:  # bad input: a clear message, no traceback
        print(f"jbc {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
