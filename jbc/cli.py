"""The ``jbc`` command line: ``jbc <command> --help`` for each command."""

from __future__ import annotations

import argparse
import contextlib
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


def _simulation_weather(args):
    """``(weather, label)`` of ``jbc simulate``: seeded synthetic Barcelona, or the EPW path (each plant reads it)."""
    from jbc.sims.weather import synthetic_weather

    if args.weather == "synthetic":
        return synthetic_weather("barcelona", seed=args.seed, years=1), f"synthetic Barcelona seed {args.seed}"
    return Path(args.weather), Path(args.weather).name


def _plant(args, stack: contextlib.ExitStack, *, energyplus_params: bool = False):
    """The plant that ``--plant`` names (an EnergyPlus plant is closed when ``stack`` closes)."""
    from jbc.sims import plant

    if args.plant == "jax":
        return plant.JaxPlant(plant.energyplus_params() if energyplus_params else plant.default_params())
    from jbc.sims.energyplus import EnergyPlusPlant

    if args.idf is None:
        raise ValueError("--plant energyplus needs --idf PATH (the EnergyPlus model, 9.5 or 25.2 input)")
    return stack.enter_context(EnergyPlusPlant(args.idf, mapping=getattr(args, "mapping", None)))


def _cmd_simulate(args) -> int:
    from jbc.control.rule_based import RULE_BASED
    from jbc.experiments.closed_loops import run_controllers

    names = list(RULE_BASED) if args.controller == "all" else [args.controller]
    weather, label = _simulation_weather(args)
    with contextlib.ExitStack() as stack:
        runs = run_controllers({n: RULE_BASED[n] for n in names}, _plant(args, stack), weather, start=args.start,
                               days=args.days, warmup_days=args.warmup_days, out=args.out, weather_label=label,
                               progress=not args.quiet)
    print(runs.table)
    print(f"\nresults: {args.out}/ (trajectories *.h5, figures *.png, kpis.md)")
    return 0


def _cmd_compare_plants(args) -> int:
    from jbc.eval.plant_comparison import format_comparison_table
    from jbc.experiments.plant_comparison import compare_plants
    from jbc.sims import plant
    from jbc.sims.energyplus import EnergyPlusPlant

    sets = tuple(s.strip() for s in args.controls.split(",") if s.strip())
    with EnergyPlusPlant(args.idf, mapping=args.mapping) as ep:
        errors, _ = compare_plants(ep, plant.JaxPlant(plant.energyplus_params()), args.weather, start=args.start,
                                   days=args.days, control_sets=sets, seed=args.seed, out=args.out,
                                   progress=not args.quiet)
    table = format_comparison_table(errors, title=f"JAX plant against EnergyPlus ({Path(args.idf).name}), "
                                                  f"{Path(args.weather).name}, {args.days:g} days from {args.start}, "
                                                  f"identical controls")
    print(table)
    (Path(args.out) / "comparison.md").write_text(table + "\n")
    print(f"\nresults: {args.out}/ (trajectories *_jax.h5 and *_energyplus.h5, figures *.png, comparison.md)")
    return 0


def _cmd_energyplus_upgrade(args) -> int:
    from jbc.sims.energyplus import upgrade_file

    if not args.src.is_file():
        raise ValueError(f"IN.idf: no such file {args.src}")
    interface = upgrade_file(args.src, args.dst)
    print(f"{args.dst}: EnergyPlus 25.2 input; {len(interface['inputs'])} former FMU inputs are Schedule:Constant "
          f"objects, {len(interface['outputs'])} former FMU outputs listed in "
          f"{Path(args.dst).with_suffix('.interface.json').name}")
    return 0


def _data_source(args, stack: contextlib.ExitStack):
    """``(plant, weather)`` of ``jbc identify`` and ``jbc evaluate`` (``weather=None``: the synthetic default)."""
    if args.plant == "energyplus" and args.weather == "synthetic":
        raise ValueError("--plant energyplus needs --idf PATH and --weather PATH.epw")
    return _plant(args, stack), (None if args.weather == "synthetic" else args.weather)


def _cmd_identify(args) -> int:
    from jbc.experiments.identification import identify_lss_nl

    with contextlib.ExitStack() as stack:
        plant, weather = _data_source(args, stack)
        done = identify_lss_nl(args.points, args.seed, out=args.out, plant=plant, weather=weather, order=args.order,
                               block_rows=args.block_rows, gamma=args.gamma, alpha=args.alpha,
                               progress=not args.quiet)
    info, meta = done.info, done.metadata
    print(f"LSS-NL (order {args.order}) on {args.points} points, seed {args.seed}, {meta['plant']} plant: "
          f"spectral radius {float(info.spectral_radius_before):.4f}"
          + (f", stabilized to {float(info.spectral_radius):.4f}" if meta["stabilized"] else "")
          + f"; fit {done.fit_s:.1f} s with compile\nmodel: {args.out}")
    return 0


def _cmd_evaluate(args) -> int:
    from jbc.eval.forecast import WINDOWS, format_forecast_table, plot_error_distributions
    from jbc.experiments import datasets
    from jbc.experiments.identification import PAPER_LSSNL, evaluate_files

    if args.test_data is not None:
        test, _ = datasets.load_dataset(args.test_data)
        source = f"test set {Path(args.test_data).name}"
    else:
        with contextlib.ExitStack() as stack:
            plant, weather = _data_source(args, stack)
            test, _ = datasets.test_set(args.test_seed, weather=weather, stop=args.stop, plant=plant,
                                        progress=not args.quiet)
        weather_name = "synthetic weather" if args.weather in (None, "synthetic") else Path(args.weather).name
        source = f"test set seed {args.test_seed} on the {plant.name}, {weather_name}"
    results = evaluate_files(args.models, test)
    label = f"{source}, {test.n_steps} blocks from {test.datetimes()[0]}"
    for window in WINDOWS:
        print(format_forecast_table(results, window, title=f"\nForecast errors, {window} ahead ({label})",
                                    reference=PAPER_LSSNL[window] if args.paper else None))
    if args.plot:
        plot_error_distributions(results, args.plot, title=f"one day ahead, {label}")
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

    from jbc.control.rule_based import RULE_BASED

    p = sub.add_parser("simulate", help="run controllers on the JAX plant and print the KPI table",
                       description="Closed-loop runs with perfect forecasts; writes each trajectory (HDF5), a "
                                   "figure per controller and the KPI table to --out.")
    p.add_argument("--controller", choices=("all", *RULE_BASED), default="all",
                   help="rule-based controller (default: all four)")
    p.add_argument("--start", default="02-01", help="first day, MM-DD or YYYY-MM-DD (default 02-01)")
    p.add_argument("--days", type=float, default=59.0, help="days to record (default 59: February and March)")
    p.add_argument("--warmup-days", type=float, default=7.0, help="closed-loop days before the start (default 7)")
    p.add_argument("--weather", default="synthetic", help="'synthetic' (default) or an EPW file")
    p.add_argument("--seed", type=int, default=0, help="seed of the synthetic weather (default 0)")
    p.add_argument("--out", type=Path, default=Path("out"), help="output folder (default ./out)")
    p.add_argument("--plant", choices=("jax", "energyplus"), default="jax",
                   help="the JAX plant (default) or the EnergyPlus model (needs jbc[energyplus] and --idf)")
    p.add_argument("--idf", type=Path, help="EnergyPlus model for --plant energyplus")
    p.add_argument("--mapping", type=Path, help="control/channel mapping JSON for --idf (default: Energym apartments)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(run=_cmd_simulate)

    p = sub.add_parser("compare-plants", help="the JAX plant against EnergyPlus under identical controls",
                       description="Drive both plants open loop with the same controls (rule-based and random "
                                   "piecewise-constant) and print the JAX plant's errors; writes both trajectories "
                                   "(HDF5) and a figure per control set to --out. Needs jbc[energyplus].")
    p.add_argument("--idf", type=Path, required=True, help="the EnergyPlus model (9.5 or 25.2 input)")
    p.add_argument("--weather", type=Path, required=True, help="EPW file (both plants read it)")
    p.add_argument("--mapping", type=Path, help="control/channel mapping JSON (default: Energym apartments)")
    p.add_argument("--start", default="02-01", help="first day, MM-DD (default 02-01)")
    p.add_argument("--days", type=float, default=14.0, help="whole days (default 14)")
    p.add_argument("--controls", default="rb19,rb19_5,rb20,rb21,random",
                   help="comma-separated control sets (default: all five)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random excitation (default 0)")
    p.add_argument("--out", type=Path, default=Path("out/compare"), help="output folder (default ./out/compare)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(run=_cmd_compare_plants)

    def plant_args(p):
        p.add_argument("--plant", choices=("jax", "energyplus"), default="jax",
                       help="where the data come from: the JAX plant (default) or EnergyPlus (--idf, --weather)")
        p.add_argument("--idf", type=Path, help="EnergyPlus model for --plant energyplus")
        p.add_argument("--weather", default="synthetic",
                       help="'synthetic' (default: seeded synthetic Barcelona) or an EPW file")
        p.add_argument("--quiet", action="store_true", help="no progress bars")

    p = sub.add_parser("identify", help="identify an LSS-NL model (N4SID + Kalman + RBF ridge)",
                       description="Generate the paper's multisine training set and fit LSS-NL; writes HDF5.")
    p.add_argument("--points", type=int, default=4000, help="15-minute training samples (default 4000)")
    p.add_argument("--seed", type=int, default=1, help="seed of the excitation and synthetic weather (default 1)")
    p.add_argument("--order", type=int, default=8, help="state dimension (default 8)")
    p.add_argument("--block-rows", type=int, default=20, help="N4SID block rows (default 20)")
    p.add_argument("--gamma", type=float, default=0.1, help="RBF kernel gamma (default 0.1)")
    p.add_argument("--alpha", type=float, default=1.0, help="ridge alpha (default 1.0)")
    p.add_argument("--out", type=Path, default=Path("model.h5"), help="model file (default model.h5)")
    plant_args(p)
    p.set_defaults(run=_cmd_identify)

    p = sub.add_parser("evaluate", help="forecast errors of models on the January-April test set",
                       description="Sliding windows of one hour and one day; MAE and sMRAE of temperatures and "
                                   "thermal power, in the paper's appendix format.")
    p.add_argument("models", nargs="+", type=Path, metavar="MODEL.h5")
    p.add_argument("--test-seed", type=int, default=0, help="seed of the test set (default 0)")
    p.add_argument("--stop", default="05-01", help="end of the test set (default 05-01: January to April)")
    p.add_argument("--test-data", type=Path, help="a saved test dataset instead of generating one")
    p.add_argument("--paper", action="store_true", help="append the paper's LSS-NL rows")
    p.add_argument("--plot", type=Path, metavar="FILE.png", help="temperature and power error distributions")
    plant_args(p)
    p.set_defaults(run=_cmd_evaluate)

    p = sub.add_parser("energyplus", help="EnergyPlus model tools", description="EnergyPlus model tools.")
    esub = p.add_subparsers(dest="energyplus_command", required=True)
    q = esub.add_parser("upgrade", help="upgrade the Energym model from EnergyPlus 9.5 to 25.2 input",
                        description="Apply the edits the Energym apartments model needs for EnergyPlus 25.2 and "
                                    "replace its FMU ExternalInterface objects by Schedule:Constant objects; "
                                    "writes OUT.idf and OUT.interface.json. Refuses classes it has no rule for.")
    q.add_argument("src", type=Path, metavar="IN.idf")
    q.add_argument("dst", type=Path, metavar="OUT.idf")
    q.set_defaults(run=_cmd_energyplus_upgrade)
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
