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


def _simulation_weather(args, *, read_file: bool):
    """``(weather, label)`` of ``jbc simulate``: seeded synthetic Barcelona, or the EPW (read, or as a path)."""
    from jbc.sims.weather import read_epw, synthetic_weather

    if args.weather == "synthetic":
        return synthetic_weather("barcelona", seed=args.seed, years=1), f"synthetic Barcelona seed {args.seed}"
    return (read_epw(args.weather) if read_file else Path(args.weather)), Path(args.weather).name


def _whole_days(name: str, value: float, minimum: int) -> int:
    """``value`` as whole days ``>= minimum``: the EnergyPlus plant runs whole days."""
    if value != int(value) or value < minimum:
        raise ValueError(f"{name}: the EnergyPlus plant runs whole days, got {value:g}")
    return int(value)


def _report_kpis(rows, extra, out: Path, title: str) -> int:
    """Print the KPI table, write it to ``out/kpis.md`` and say where the results are."""
    from jbc.eval.kpi import format_kpi_table

    table = format_kpi_table(rows, extra=extra, title=title)
    print(table)
    (out / "kpis.md").write_text(table + "\n")
    print(f"\nresults: {out}/ (trajectories *.h5, figures *.png, kpis.md)")
    return 0


def _cmd_simulate(args) -> int:
    import json

    from jbc import calendar
    from jbc.control.rule_based import RULE_BASED
    from jbc.control.runner import run_closed_loop
    from jbc.eval.figures import plot_closed_loop
    from jbc.eval.kpi import control_kpis, kpis_as_dict
    from jbc.sims import plant

    names = list(RULE_BASED) if args.controller == "all" else [args.controller]
    if args.plant == "energyplus":
        return _simulate_energyplus(args, names)
    weather, label = _simulation_weather(args, read_file=True)
    if args.days <= 0:
        raise ValueError(f"--days: expected a positive number of days, got {args.days}")
    year = calendar.year_of(weather.start_s, weather.location.utc_offset_h)
    start = calendar.parse_local_time(args.start, year=year, utc_offset_h=weather.location.utc_offset_h,
                                      field="--start")
    n_blocks = int(round(args.days * 86400 / plant.CONTROL_STEP_S))
    warm = int(round(args.warmup_days * 86400 / plant.CONTROL_STEP_S))
    t0 = start - (warm + 1) * plant.CONTROL_STEP_S
    t1 = start + n_blocks * plant.CONTROL_STEP_S
    fine = weather.resample(plant.PLANT_STEP_S)
    if t0 < fine.start_s - fine.step_s or t1 > fine.times_s()[-1]:
        raise ValueError(f"--start/--days/--warmup-days: the run needs weather from "
                         f"{calendar.to_datetime64(t0, weather.location.utc_offset_h)} to "
                         f"{calendar.to_datetime64(t1, weather.location.utc_offset_h)}; {label} covers "
                         f"{fine.datetimes()[0]} to {fine.datetimes()[-1]}")
    params = plant.default_params()
    drivers = plant.make_drivers(params, fine.between(t0, t1))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows, extra = {}, {}
    for name in names:
        controller = RULE_BASED[name]
        res = run_closed_loop(controller, params, drivers, n_blocks=n_blocks, warmup_blocks=warm,
                              checkpoint=out / f"{name}.checkpoint.h5", progress=not args.quiet)
        kpis = control_kpis(res.trajectory)
        rows[controller.name] = kpis
        extra[controller.name] = {"projected": res.n_projected}
        res.trajectory.to_hdf5(out / f"{name}.h5", attrs={"controller": controller.name, "weather": label,
                                                          "kpis": json.dumps(kpis_as_dict(kpis))})
        plot_closed_loop(res.trajectory, out / f"{name}.png", title=f"{controller.name} - {label}")
        (out / f"{name}.checkpoint.h5").unlink(missing_ok=True)
    first = calendar.to_datetime64(start, weather.location.utc_offset_h)
    return _report_kpis(rows, extra, out, f"Closed loop on the JAX plant: {label}, {args.days:g} days from {first} "
                                          "(local standard time)")


def _simulate_energyplus(args, names) -> int:
    import json

    from jbc.control.rule_based import RULE_BASED
    from jbc.control.runner import run_closed_loop_energyplus
    from jbc.eval.figures import plot_closed_loop
    from jbc.eval.kpi import control_kpis, kpis_as_dict
    from jbc.sims.energyplus import EnergyPlusPlant

    if args.idf is None:
        raise ValueError("--plant energyplus needs --idf PATH (the EnergyPlus model, 9.5 or 25.2 input)")
    days, warmup_days = _whole_days("--days", args.days, 1), _whole_days("--warmup-days", args.warmup_days, 0)
    weather, label = _simulation_weather(args, read_file=False)  # EnergyPlus reads the file itself
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows, extra = {}, {}
    with EnergyPlusPlant(args.idf, mapping=args.mapping) as ep:
        for name in names:
            controller = RULE_BASED[name]
            res = run_closed_loop_energyplus(controller, ep, weather, start=args.start, days=days,
                                             warmup_days=warmup_days, progress=not args.quiet)
            kpis = control_kpis(res.trajectory)
            rows[controller.name] = kpis
            extra[controller.name] = {"projected": res.n_projected}
            res.trajectory.to_hdf5(out / f"{name}.h5", attrs={"controller": controller.name, "weather": label,
                                                              "plant": "energyplus", "model": Path(args.idf).name,
                                                              "kpis": json.dumps(kpis_as_dict(kpis))})
            plot_closed_loop(res.trajectory, out / f"{name}.png", title=f"{controller.name} - EnergyPlus - {label}")
    return _report_kpis(rows, extra, out, f"Closed loop on EnergyPlus ({Path(args.idf).name}): {label}, "
                                          f"{args.days:g} days from {args.start}")


def _cmd_compare_plants(args) -> int:
    from jbc.eval.plant_comparison import CONTROL_SETS, compare_plants, format_comparison_table

    sets = tuple(s.strip() for s in args.controls.split(",") if s.strip())
    bad = [s for s in sets if s not in CONTROL_SETS]
    if bad or not sets:
        raise ValueError(f"--controls: expected a comma-separated subset of {','.join(CONTROL_SETS)}, got {args.controls!r}")
    errors, _ = compare_plants(args.idf, args.weather, start=args.start, days=_whole_days("--days", args.days, 1),
                               control_sets=sets,
                               seed=args.seed, out=args.out, mapping=args.mapping, progress=not args.quiet)
    table = format_comparison_table(errors, title=f"JAX plant against EnergyPlus ({Path(args.idf).name}), "
                                                  f"{Path(args.weather).name}, {args.days:g} days from {args.start}, "
                                                  f"identical controls")
    print(table)
    Path(args.out).mkdir(parents=True, exist_ok=True)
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


def _plant_from_args(args):
    """``"jax"`` or an `EnergyPlusPlant` (for --plant energyplus), and the weather it runs on."""
    if args.plant == "jax":
        return "jax", (None if args.weather == "synthetic" else args.weather)
    from jbc.sims.energyplus import EnergyPlusPlant

    if args.idf is None or args.weather == "synthetic":
        raise ValueError("--plant energyplus needs --idf PATH and --weather PATH.epw")
    return EnergyPlusPlant(args.idf), args.weather


def _cmd_identify(args) -> int:
    import time

    from jbc.models.lss_nl import fit_lss_nl, save_lss_nl
    from jbc.sims import datasets

    plant, weather = _plant_from_args(args)
    traj, meta = datasets.lssnl_training_set(args.points, args.seed, weather=weather, plant=plant,
                                             progress=not args.quiet)
    tic = time.perf_counter()
    model, info = fit_lss_nl(traj, order=args.order, block_rows=args.block_rows, gamma=args.gamma, alpha=args.alpha)
    fit_s = time.perf_counter() - tic
    stabilized = bool(info.stabilized)
    metadata = {"model": "LSS-NL", "points": args.points, "seed": args.seed, "order": args.order,
                "block_rows": args.block_rows, "gamma": args.gamma, "alpha": args.alpha,
                "plant": "energyplus" if args.plant == "energyplus" else "jax",
                "spectral_radius_before": float(info.spectral_radius_before), "stabilized": stabilized,
                "fit_wall_s_with_compile": fit_s, "dataset": meta}
    save_lss_nl(model, args.out, metadata=metadata)
    print(f"LSS-NL (order {args.order}) on {args.points} points, seed {args.seed}, {metadata['plant']} plant: "
          f"spectral radius {float(info.spectral_radius_before):.4f}"
          + (f", stabilized to {float(info.spectral_radius):.4f}" if stabilized else "")
          + f"; fit {fit_s:.1f} s with compile\nmodel: {args.out}")
    return 0


#: The paper's appendix tables (LSS-NL rows): MAE T (K), MAE P (kW), sMRAE T, sMRAE P.
PAPER_LSSNL = {
    "one hour": {"paper LSS-NL1": (0.64, 3.43, 0.030, 0.54), "paper LSS-NL2": (0.67, 3.24, 0.031, 0.51),
                 "paper LSS-NL3": (0.66, 3.55, 0.031, 0.55), "paper LSS-NL4": (0.77, 3.41, 0.037, 0.54),
                 "paper LSS-NL5": (0.62, 4.32, 0.029, 0.63)},
    "one day": {"paper LSS-NL1": (0.97, 3.57, 0.047, 0.55), "paper LSS-NL2": (0.73, 3.24, 0.035, 0.51),
                "paper LSS-NL3": (0.77, 3.52, 0.037, 0.54), "paper LSS-NL4": (0.81, 3.43, 0.039, 0.54),
                "paper LSS-NL5": (0.71, 4.33, 0.034, 0.63)},
}


def _cmd_evaluate(args) -> int:
    from jbc.eval.forecast import WINDOWS, evaluate_models, format_forecast_table, plot_error_distributions
    from jbc.models.lss_nl import load_lss_nl
    from jbc.sims import datasets

    models = {}
    for path in args.models:
        model, meta = load_lss_nl(path)
        models[Path(path).stem] = model
    if args.test_data is not None:
        test, _ = datasets.load_dataset(args.test_data)
    else:
        plant, weather = _plant_from_args(args)
        test, _ = datasets.test_set(args.test_seed, weather=weather, stop=args.stop, plant=plant,
                                    progress=not args.quiet)
    results = evaluate_models(models, test)
    if args.test_data is not None:
        source = f"test set {Path(args.test_data).name}"
    else:
        plant_name = "EnergyPlus" if args.plant == "energyplus" else "JAX plant"
        weather_name = "synthetic weather" if args.weather in (None, "synthetic") else Path(args.weather).name
        source = f"test set seed {args.test_seed} on the {plant_name}, {weather_name}"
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
