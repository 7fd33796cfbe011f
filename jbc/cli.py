"""The ``jbc`` command line: ``jbc <command> --help`` for each command.

Every expected failure (a bad option, bad input, a file that cannot be
written, EnergyPlus failing or missing, an output folder in use) ends the
command with one line ``jbc <command>: error: ...`` on stderr and exit
status 2; ``jbc --debug <command>`` shows the traceback instead. Library
warnings print as ``jbc <command>: warning: ...``. Ctrl-C and SIGTERM end a
command alike: ``jbc <command>: interrupted``, the output folder's lock
released, a checkpoint kept to resume from; exit status 130 (143 for
SIGTERM). This module imports no JAX until a command runs: every option,
and the options that depend on each other (a command's ``check``), are
checked first, so ``jbc --help`` and a refused option are instant, and a
refused command leaves no output folder behind.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
import warnings
from pathlib import Path

from jbc import __version__, _limits, _lock

#: ``jbc.control.rule_based.RULE_BASED``'s names (tests/test_bad_input_cli.py checks), so ``--help`` needs no JAX.
CONTROLLERS = ("rb19", "rb19_5", "rb20", "rb21")
#: The models' input and output counts, ``len(jbc.signals.MODEL_INPUTS)`` and ``len(jbc.signals.OUTPUTS)``
#: (tests/test_bad_input_cli.py checks), so that ``jbc identify`` checks its sizes before JAX loads.
MODEL_SIZES = (12, 8)

_LOCK_NAME = ".jbc.lock"


class _Failure(Exception):
    """An expected failure the CLI itself finds (missing EnergyPlus, an unusable --out): its message is the line."""


class _UsageError(Exception):
    """A bad command line (argparse's complaint): ``prog`` is the (sub)command that refused it."""

    def __init__(self, prog: str, message: str):
        super().__init__(message)
        self.prog = prog


class _Parser(argparse.ArgumentParser):
    """argparse, but a bad command line raises `_UsageError` for `main` instead of printing usage and exiting."""

    def error(self, message):
        raise _UsageError(self.prog, message.removeprefix("argument "))


# -- option types: checked at parse time, the message names the option (argparse prefixes it) -----------------------
def _number(text: str, what: str, *, minimum: float, strict: bool) -> float:
    """``text`` as a finite float above ``minimum``; ``what`` completes "expected ...", e.g. ``"a finite gamma"``."""
    try:
        x = float(text)
    except ValueError:
        x = None
    if x is None or not math.isfinite(x) or (x <= minimum if strict else x < minimum):
        raise argparse.ArgumentTypeError(f"expected {what} {'>' if strict else '>='} {minimum:g}, got {text}")
    return x


def _integer(text: str, what: str, *, minimum: int, maximum: int | None = None) -> int:
    """``text`` as an int in range; ``what`` completes "expected ...", e.g. ``"a whole number of days"``."""
    try:
        n = int(text)
    except ValueError:
        n = None
    if n is None or n < minimum or (maximum is not None and n > maximum):
        span = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"
        raise argparse.ArgumentTypeError(f"expected {what} {span}, got {text}")
    return n


def _days(text: str) -> float:
    days = _number(text, "a finite number of days", minimum=0, strict=True)
    if round(days * 96) < 1:
        raise argparse.ArgumentTypeError(f"expected at least one 15-minute block ({1 / 96:.4f} days), got {text}")
    return days


def _warmup_days(text: str) -> float:
    return _number(text, "a finite number of days", minimum=0, strict=False)


def _whole_days(text: str) -> int:
    return _integer(text, "a whole number of days", minimum=1)


def _seed(text: str) -> int:
    return _integer(text, "an integer seed", minimum=0, maximum=2**32 - 1)


def _count(what: str, minimum: int = 1):
    def parse(text: str) -> int:
        return _integer(text, f"a whole number of {what}", minimum=minimum)

    return parse


def _positive(what: str):
    def parse(text: str) -> float:
        return _number(text, f"a finite {what}", minimum=0, strict=True)

    return parse


def _number_at_least(minimum: float, what: str):
    def parse(text: str) -> float:
        return _number(text, f"a finite {what}", minimum=minimum, strict=False)

    return parse


def _memory_blocks(text: str) -> float | None:
    """A memory time constant (blocks, at least 1), or ``none`` (no memory)."""
    if text.strip().lower() == "none":
        return None
    return _number(text, "a finite time constant (blocks, at least 1) or 'none'", minimum=1, strict=False)


def _family_defaults(key: str, unit: str = "") -> str:
    """``jbc._limits.MPC_SETTINGS[*][key]`` as help text."""
    return ", ".join(f"{family} {values[key]:g}{unit}" if isinstance(values[key], float) else f"{family} {values[key]}"
                     for family, values in _limits.MPC_SETTINGS.items())


def _count_or_words(unit: str, minimum: int, none_word: str):
    """A parser of a whole number of ``unit`` >= ``minimum``, ``none_word`` (None) or ``"auto"``."""
    def parse(text: str):
        if text in ("auto", none_word):
            return None if text == none_word else text
        try:
            return _integer(text, unit, minimum=minimum)
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(f"expected a whole number of {unit} >= {minimum}, '{none_word}' or "
                                             f"'auto', got {text}") from None
    return parse


def _local_time(text: str) -> str:
    """``text`` as typed, once it reads as a local date/time (`jbc.calendar.parse_local_time`; numpy, no JAX).

    A date without a year is read in a leap year here (02-29 passes); the weather's year decides later.
    """
    from jbc import calendar

    try:
        calendar.parse_local_time(text, year=2000)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a date MM-DD or YYYY-MM-DD, optionally with ' HH:MM' (local "
                                         f"standard time), got {text!r}") from None
    return text


def _backoff(text: str) -> float:
    """A comfort back-off in K: ``MpcConfig.backoff_k``'s range, [0, half the comfort band)."""
    low, high = _limits.COMFORT_BAND_C
    k = _number(text, "a finite back-off in K", minimum=0.0, strict=False)
    if k >= 0.5 * (high - low):  # MpcConfig's bound (tests/test_bad_input_cli.py checks that they agree)
        raise argparse.ArgumentTypeError(f"expected a back-off in [0, {0.5 * (high - low):g}) K (less than half the "
                                         f"comfort band [{low:g}, {high:g}] degC), got {text}")
    return k


def _model_file(text: str) -> Path:
    """A model file that exists, or ``oracle`` (unless a file of that name exists)."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{path} is a folder, expected an .h5 model file or 'oracle'")
    if not path.is_file() and text != "oracle":
        raise argparse.ArgumentTypeError(f"no such file {path} (a model file, or 'oracle')")
    return path


def _out_folder(text: str) -> Path:
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{path} is a file, expected a folder (it is created if absent)")
    return path


def _out_file(text: str) -> Path:
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{path} is a folder, expected a file name")
    return path


def _require_energyplus(asked_by: str = "") -> None:
    """A one-line `_Failure` naming what is missing and how to install it, unless EnergyPlus' Python API imports."""
    from jbc.sims.energyplus.plant import INSTALL_HINT, energyplus_available

    if not energyplus_available():
        raise _Failure(f"{asked_by}{': ' if asked_by else ''}EnergyPlus 25.2 is not installed (no Python module "
                       f"pyenergyplus); install it with {INSTALL_HINT}")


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
    _require_energyplus("--plant energyplus")
    from jbc.sims.energyplus import EnergyPlusPlant

    if args.idf is None:
        raise ValueError("--plant energyplus needs --idf PATH (the EnergyPlus model, 9.5 or 25.2 input)")
    return stack.enter_context(EnergyPlusPlant(args.idf, mapping=getattr(args, "mapping", None)))


def _cmd_simulate(args) -> int:
    from jbc.control.rule_based import RULE_BASED
    from jbc.experiments.closed_loops import run_controllers

    names = list(CONTROLLERS) if args.controller == "all" else [args.controller]
    with contextlib.ExitStack() as stack:
        plant = _plant(args, stack)  # first: a missing EnergyPlus is found before the weather is made
        weather, label = _simulation_weather(args)
        runs = run_controllers({n: RULE_BASED[n] for n in names}, plant, weather, start=args.start,
                               days=args.days, warmup_days=args.warmup_days, out=args.out, weather_label=label,
                               force=args.force, log=print, progress=not args.quiet)
    print(runs.table)
    print(f"\nresults: {args.out}/ (trajectories *.h5, figures *.png, kpis.md"
          f"{', controllers.png' if runs.comparison else ''})")
    return 0


def _is_oracle(args) -> bool:
    return any(str(m) == "oracle" and not m.is_file() for m in args.model)


def _check_mpc(args) -> None:
    if _is_oracle(args) and len(args.model) > 1:
        raise _UsageError("jbc mpc", "--model oracle: run the oracle alone (one --model)")
    if args.batch and (_is_oracle(args) or args.plant != "jax" or args.forecast_error != "perfect"):
        raise _UsageError("jbc mpc", "--batch: LSS-NL model files on --plant jax with perfect forecasts only")
    stems = [m.stem for m in args.model]
    if len(set(stems)) < len(stems):
        twice = ", ".join(sorted({s for s in stems if stems.count(s) > 1}))
        raise _UsageError("jbc mpc", f"--model: two files share the name {twice}; results are written by file name")
    if _is_oracle(args) and args.plant != "jax":
        raise _UsageError("jbc mpc", "--model oracle: the oracle is the JAX plant itself; it controls --plant jax only")
    if _is_oracle(args) and (args.support_min or args.jacobian_lags != "auto" or args.reduced_order != "auto"):
        raise _UsageError("jbc mpc", "--model oracle: --support-min, --jacobian-lags and --reduced-order do not "
                                     "apply to it")


def _cmd_mpc(args) -> int:
    from jbc.experiments.mpc_runs import mpc_controller, oracle_controller
    from jbc.experiments.closed_loops import run_controllers
    from jbc.sims.forecast_error import LEVELS

    oracle = _is_oracle(args)
    with contextlib.ExitStack() as stack:
        plant = _plant(args, stack)
        weather, label = _simulation_weather(args)
        if oracle:
            name, controller = oracle_controller(plant, weather, start=args.start, days=args.days,
                                                 warmup_days=args.warmup_days, backoff_k=args.backoff,
                                                 horizon=args.horizon, max_iter=args.max_iter,
                                                 curvature=args.curvature, qp_form=args.qp_form,
                                                 power_bias_blocks=args.power_bias, forecast_error=args.forecast_error,
                                                 forecast_seed=args.forecast_seed)
            controllers = {name: controller}
        else:
            controllers = dict(mpc_controller(path, backoff_k=args.backoff, support_min=args.support_min,
                                              horizon=args.horizon, max_iter=args.max_iter,
                                              curvature=args.curvature, qp_form=args.qp_form,
                                              jacobian_lags=args.jacobian_lags, reduced_order=args.reduced_order,
                                              power_bias_blocks=args.power_bias, forecast_error=args.forecast_error,
                                              forecast_seed=args.forecast_seed, jitted=args.batch)
                               for path in args.model)
        runs = run_controllers(controllers, plant, weather, start=args.start, days=args.days,
                               warmup_days=args.warmup_days, out=args.out, weather_label=label,
                               force=args.force, log=print, progress=not args.quiet,
                               forecast_error=LEVELS[args.forecast_error], forecast_seed=args.forecast_seed,
                               batch=args.batch)
    print(runs.table)
    names = ", ".join(f"{name}.h5" for name in controllers)
    print(f"\nresults: {args.out}/ ({names} with the per-step solver records, their .png figures, kpis.md)")
    return 0


def _cmd_compare_plants(args) -> int:
    from jbc import calendar
    from jbc.eval.plant_comparison import format_comparison_table, format_energy_book
    from jbc.experiments.plant_comparison import compare_plants
    from jbc.sims import plant
    _require_energyplus()
    from jbc.sims.energyplus import EnergyPlusPlant

    sets = tuple(s.strip() for s in args.controls.split(",") if s.strip())
    with EnergyPlusPlant(args.idf, mapping=args.mapping) as ep:
        errors, runs = compare_plants(ep, plant.JaxPlant(plant.energyplus_params()), args.weather, start=args.start,
                                      days=args.days, control_sets=sets, seed=args.seed, out=args.out,
                                      progress=not args.quiet)
    period = f"{Path(args.weather).name}, {calendar.days_text(args.days)} from {args.start}"
    table = format_comparison_table(errors, title=f"JAX plant against EnergyPlus ({Path(args.idf).name}), "
                                                  f"{period}, identical controls")
    book = format_energy_book(runs, title=f"Energy books, mean over the run (kW), {period}")
    print(table + "\n\n" + book)
    (Path(args.out) / "comparison.md").write_text(table + "\n\n" + book + "\n")
    print(f"\nresults: {args.out}/ (trajectories *_jax.h5 and *_energyplus.h5, figures *.png with "
          f"p_th_error_vs_t_out.png, comparison.md)")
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


def _cmd_data_fetch(args) -> int:
    import os

    from jbc import data
    from jbc.sims.energyplus import energyplus_available

    dest = Path(os.path.abspath(args.dir)) if args.dir is not None else data.cache_dir()
    paths = data.fetch(dest, base_url=args.url or data.ENERGYM_URL, progress=sys.stderr.isatty())
    print(f"{dest}: {len(paths)} files, Energym ({data.ENERGYM_REPOSITORY} at {data.ENERGYM_COMMIT[:12]}, "
          f"BSD-3: LICENSE.txt), each checked by its SHA-256")
    print("\n".join(f"  {p.relative_to(dest)}" for p in paths))
    if Path(dest).resolve() != data.data_dir().resolve():
        where = f"{data.ENV} is set" if os.environ.get(data.ENV) else "the user cache"
        print(f"jbc reads {data.data_dir()} ({where}): set {data.ENV}={dest} to use these files")
    if not energyplus_available():
        print("note: EnergyPlus is not installed; the v25/ models are ready for it (pip install \"jbc[energyplus]\")")
    return 0


def _data_source(args, stack: contextlib.ExitStack):
    """``(plant, weather)`` of ``jbc identify`` and ``jbc evaluate`` (``weather=None``: the synthetic default)."""
    if args.plant == "energyplus" and args.weather == "synthetic":
        raise ValueError("--plant energyplus needs --idf PATH and --weather PATH.epw")
    return _plant(args, stack), (None if args.weather == "synthetic" else args.weather)


def _check_identify(args) -> None:
    n_inputs, n_outputs = MODEL_SIZES
    most = _limits.n4sid_max_order(args.block_rows, n_outputs)
    if args.order > most:
        raise _UsageError("jbc identify", f"--order: expected at most {most} states for --block-rows "
                                          f"{args.block_rows} ({n_outputs} outputs x (block rows - 1)), got "
                                          f"{args.order}")
    least = _limits.n4sid_min_points(args.order, args.block_rows, n_inputs)
    if args.points < least:
        raise _UsageError("jbc identify", f"--points: expected at least {least} points for --order {args.order} and "
                                          f"--block-rows {args.block_rows} (N4SID needs ({n_inputs} inputs + 2) x "
                                          f"block rows + order - 1), got {args.points}")


def _cmd_identify(args) -> int:
    from jbc.experiments.identification import identify_lss_nl

    with contextlib.ExitStack() as stack:
        plant, weather = _data_source(args, stack)
        done = identify_lss_nl(args.points, args.seed, out=args.out, plant=plant, weather=weather, order=args.order,
                               block_rows=args.block_rows, gamma=args.gamma, alpha=args.alpha,
                               ridge_mean=args.ridge_mean, memory=tuple(t for t in args.memory if t is not None),
                               ridge_data=args.ridge_data,
                               ridge_points=args.ridge_points, add_data=args.add_data, progress=not args.quiet)
    info, meta = done.info, done.metadata
    print(f"LSS-NL (order {args.order}) on {args.points} points, seed {args.seed}, {meta['plant']} plant: "
          f"spectral radius {float(info.spectral_radius_before):.4f}"
          + (f", stabilized to {float(info.spectral_radius):.4f}" if meta["stabilized"] else "")
          + (f"; ridge on {meta['ridge_dataset']['points']} held-setpoint samples" if args.ridge_data == "held"
             else "")
          + f"; ridge mean {args.ridge_mean}"
          + (f", memory {'/'.join(f'{t:g}' for t in meta['memory_blocks'])} blocks" if meta["memory_blocks"] else "")
          + "".join(f"; ridge also on {r['samples']} samples of {r['file']}" for r in meta["added_data"])
          + f"; fit {done.fit_s:.1f} s with compile\nmodel: {args.out}")
    return 0


def _cmd_train(args) -> int:
    from jbc.experiments.identification import train_enc_dec_files
    from jbc.models.enc_dec_training import TrainSettings

    settings = TrainSettings(iterations=args.iterations, batch=args.batch, learning_rate=args.learning_rate,
                             eval_every=args.eval_every, patience=args.patience)
    with contextlib.ExitStack() as stack:
        plant, weather = _data_source(args, stack)
        done = train_enc_dec_files(args.out, config=args.config, instances=args.instances, years=args.years,
                                   seed=args.seed, n_past=args.n_past, settings=settings, plant=plant,
                                   weather=weather, progress=not args.quiet)
    t = done.trained
    speed = f"{t.windows_per_s:.0f} windows/s, " if math.isfinite(t.windows_per_s) else ""  # nan: none timed
    print(f"ENC-DEC ({args.config}) x{args.instances}: {t.iterations} iterations ({t.stopped}), {speed}"
          f"{t.wall_s:.0f} s in this run")
    validated = len(t.history["iteration"]) > 0
    for i, (path, best) in enumerate(zip(done.paths, t.best_iteration)):
        val = float(t.history["val_loss"][:, i].min()) if validated else float("nan")
        print(f"  {path}: best validation loss {val:.4f} at iteration {best}")
    print(f"figure: {done.figure}\ndata set: {done.dataset}")
    return 0


def _require_files(paths, metavar: str) -> None:
    """Refuse, before any work, the ``paths`` that are no files (all named)."""
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise ValueError(f"{metavar}: no such file {', '.join(missing)}")


def _cmd_evaluate(args) -> int:
    from jbc.eval.forecast import WINDOWS, format_forecast_table, plot_error_distributions
    from jbc.experiments import datasets
    from jbc.experiments.identification import PAPER_ENCDEC, PAPER_LSSNL, evaluate_files, model_labels

    # before the test set is made: a missing model file, one given twice, or one that does not load
    _require_files(args.models, "MODEL.h5")
    model_labels(args.models)
    from jbc.models.files import load_model

    for path in args.models:
        load_model(path)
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
                                    reference={**PAPER_LSSNL[window], **PAPER_ENCDEC[window]} if args.paper
                                    else None))
    if args.plot:
        plot_error_distributions(results, args.plot, title=f"one day ahead, {label}")
        print(f"\nfigure: {args.plot}")
    return 0


def _cmd_kpis(args) -> int:
    from jbc.eval.kpi import kpi_table_of_files

    _require_files(args.runs, "RUN.h5")
    print(kpi_table_of_files(args.runs, skip_days=args.skip_days, days=args.days))
    return 0


def _cmd_reproduce(args) -> int:
    from jbc.experiments.study import reproduce

    if args.scheduler:
        executor = args.scheduler
    else:
        from jbc.experiments.executor import LocalExecutor

        executor = None if args.jobs == 1 else LocalExecutor(args.jobs)
    profile = args.profile
    if args.plant == "energyplus":
        import dataclasses

        from jbc.experiments.study import PROFILES

        _require_energyplus("--plant energyplus")
        profile = dataclasses.replace(PROFILES[profile], name=f"{profile}-energyplus", plant="energyplus",
                                      oracle=False)
    done = reproduce(profile, args.out, dry_run=args.dry_run, force=args.force, progress=not args.quiet,
                     log=print, executor=executor)
    if args.dry_run:
        rows = done["plan"]
        width = max(len(r["name"]) for r in rows)
        for r in rows:
            state = "cached" if r["cached"] else f"to run, about {_minutes(r['estimate_s'])}"
            print(f"{r['name']:<{width}}  {state:<24}  {r['description']}")
        left = sum(r["estimate_s"] for r in rows)
        print(f"\n{sum(not r['cached'] for r in rows)} of {len(rows)} stages to run, about {_minutes(left)} "
              f"one after another (estimates on two CPU cores; a stage that ran before is estimated by its last run)")
        return 0
    print(f"\nreport: {done['report']} ({_minutes(done['wall_s'])} in this run)")
    return 0


def _minutes(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 90 else f"{seconds / 60:.0f} min"


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="jbc", description="JAX building control: plant, models, MPC.")
    parser.add_argument("--version", action="version", version=f"jbc {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the full traceback of a failure")
    # --debug also after the command; SUPPRESS keeps the global value when it is not given there
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    sub = parser.add_subparsers(dest="command", required=True)

    def add(name, **kwargs):
        return sub.add_parser(name, parents=[common], **kwargs)

    p = add("weather", help="monthly summary of a weather file or of synthetic Barcelona weather",
            description="Print mean/min/max temperature, mean daily GHI and the PV yield of the "
                        "default system per month; optionally draw it.")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--epw", type=Path, help="an EnergyPlus weather file")
    src.add_argument("--seed", type=_seed, default=0, help="seed of the synthetic weather (default 0)")
    p.add_argument("--years", type=_count("years"), default=1, help="years of synthetic weather (default 1)")
    p.add_argument("--pv", choices=("paper", "energyplus"), default="paper",
                   help="PV system: the paper's 10.8 kWp at 40 deg, or the EnergyPlus model's own")
    p.add_argument("--plot", type=_out_file, metavar="FILE.png", help="write a figure")
    p.set_defaults(run=_cmd_weather)

    def closed_loop_args(p, out: str):
        """The period, weather, plant and output options of ``simulate`` and ``mpc``."""
        p.add_argument("--start", type=_local_time, default="02-01",
                       help="first day, MM-DD or YYYY-MM-DD (default 02-01)")
        p.add_argument("--days", type=_days, default=59.0, help="days to record (default 59: February and March)")
        p.add_argument("--warmup-days", type=_warmup_days, default=7.0,
                       help="closed-loop days before the start (default 7)")
        p.add_argument("--weather", default="synthetic", help="'synthetic' (default) or an EPW file")
        p.add_argument("--seed", type=_seed, default=0, help="seed of the synthetic weather (default 0)")
        p.add_argument("--out", type=_out_folder, default=out, help=f"output folder (default ./{out})")
        p.add_argument("--plant", choices=("jax", "energyplus"), default="jax",
                       help="the JAX plant (default) or the EnergyPlus model (needs jbc[energyplus] and --idf)")
        p.add_argument("--idf", type=Path, help="EnergyPlus model for --plant energyplus")
        p.add_argument("--mapping", type=Path,
                       help="control/channel mapping JSON for --idf (default: Energym apartments)")
        p.add_argument("--quiet", action="store_true", help="no progress bars")
        p.add_argument("--force", action="store_true",
                       help="run every controller again from the start (default: a finished run in --out with the "
                            "same inputs is kept, an interrupted one resumes)")

    p = add("simulate", help="run controllers on the JAX plant and print the KPI table",
            description="Closed-loop runs with perfect forecasts; writes each trajectory (HDF5), a "
                        "figure per controller and the KPI table to --out.")
    p.add_argument("--controller", choices=("all", *CONTROLLERS), default="all",
                   help="rule-based controller (default: all four)")
    closed_loop_args(p, "out")
    p.set_defaults(run=_cmd_simulate, lock="folder")

    p = add("reproduce", help="the paper's study in one command: data, models, closed loops, REPORT.md",
            description="Run the study's stages (weather, LSS-NL and ENC-DEC instances, forecast errors, "
                        "rule-based and MPC closed loops, Table 2 and figures) into --out and write "
                        "--out/REPORT.md beside the paper's values. Each stage is cached under a hash of its "
                        "options, its upstream stages and the code: a second run skips what is done, an "
                        "interrupted one resumes.")
    p.add_argument("--profile", choices=("quick", "full"), default="quick",
                   help="quick (default): every comparison on two CPU cores in about half an hour; full: the "
                        "paper's set-up (five instances per family, 59-day closed loops, for a GPU)")
    p.add_argument("--out", type=_out_folder, default="out", help="output folder (default ./out)")
    p.add_argument("--plant", choices=("jax", "energyplus"), default="jax",
                   help="the JAX plant on synthetic weather (default), or every data set and closed loop on the "
                        "paper's EnergyPlus building and IWEC weather (jbc[energyplus] and `jbc data fetch`; no "
                        "oracle)")
    p.add_argument("--dry-run", action="store_true",
                   help="list the stages, which are cached and the estimated time of the rest; run nothing")
    p.add_argument("--force", nargs="+", default=[], metavar="STAGE",
                   help="run these stages (and what needs them) again though cached")
    p.add_argument("--jobs", type=_count("processes"), default=2,
                   help="stages at once in a local process pool (default 2); 1: one after another in this "
                        "process, with progress bars")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="run the stages on the Dask cluster of this scheduler instead (pip install 'jbc[cluster]')")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(run=_cmd_reproduce, lock="folder")

    p = add("mpc", help="run the MPC with a model file on a plant and print the KPI table",
            description="Closed loop of the paper's MPC (grid exchange under soft comfort constraints, SQP with "
                        "Clarabel QPs) with perfect forecasts (or --forecast-error); writes the trajectory with each "
                        "step's solver records (HDF5), a figure and the KPI table to --out. Resumes from its "
                        "checkpoint.")
    p.add_argument("--model", type=_model_file, required=True, nargs="+", metavar="MODEL",
                   help="a model file: LSS-NL (jbc identify) or ENC-DEC (jbc train); or 'oracle': the JAX plant "
                        "itself with relaxed switching, its state known (the bound for every learned model). "
                        "Several files: one run each, one after another (or with --batch as one program)")
    p.add_argument("--batch", action="store_true",
                   help="run the models' closed loops as one program (the MPC in JAX, its QPs by a Riccati "
                        "interior-point method, the loops under vmap; LSS-NL, the JAX plant, perfect forecasts): "
                        "the same files per model as one by one")
    p.add_argument("--backoff", type=_backoff, default=None,
                   help="comfort back-off, K: the optimiser sees [19 + K, 24 - K] (default: the model family's, "
                        f"{_family_defaults('backoff_k', ' K')}; the paper's is 0)")
    p.add_argument("--support-min", type=_number_at_least(0.0, "kernel density"), default=0.0,
                   help="keep each planned block where the model's ridge has training data: a soft lower bound "
                        "on its kernel density (a training point counts 1 at itself; default 0: off, as the paper)")
    p.add_argument("--power-bias", type=_count("blocks", 0), default=None, metavar="BLOCKS",
                   help="learn the model's p_th bias online (measured less predicted p_th of the applied blocks, "
                        "averaged over the last BLOCKS blocks) and add it to the plans; 0: off, as the paper "
                        f"(default: the model family's, {_family_defaults('power_bias_blocks')})")
    p.add_argument("--forecast-error", choices=("perfect", "low", "medium", "high"), default="perfect",
                   help="errors of the weather, PV and load forecasts the MPC sees (seeded, growing with lead time "
                        "to day-ahead levels; the plant runs on the true weather); default perfect, as the paper")
    p.add_argument("--forecast-seed", type=_seed, default=0, help="seed of the forecast errors (default 0)")
    p.add_argument("--horizon", type=_count("blocks"), default=96, help="prediction horizon, blocks (default 96)")
    p.add_argument("--max-iter", type=_count("QPs"), default=None,
                   help=f"SQP iterations per step (default: the model family's, {_family_defaults('max_iter')})")
    p.add_argument("--curvature", choices=("bfgs", "exact", "none"), default=None,
                   help="SQP curvature: per-block BFGS, exact PSD-projected Hessian, or none (SLP) (default: the "
                        f"model family's, {_family_defaults('curvature')})")
    p.add_argument("--qp-form", choices=("auto", "banded", "condensed"), default="auto",
                   help="the SQP's QPs: the model's states as variables (banded) or whole-horizon Jacobians "
                        "(condensed); auto (default): banded for LSS-NL, condensed for ENC-DEC")
    p.add_argument("--jacobian-lags", type=_count_or_words("blocks", 0, "all"), default="auto",
                   help="condensed QPs: keep each block's Jacobian in the controls of the last N blocks only "
                        "(banded rows, an approximation); 'all' (auto, the default) for the whole Jacobian")
    p.add_argument("--reduced-order", type=_count_or_words("states", 1, "none"), default="auto",
                   help="condensed QPs: write the outputs through a balanced reduction of the model's linearised "
                        "recursion with N states (banded rows, an approximation); 'none' for the whole Jacobian; "
                        "auto (default): 16 for ENC-DEC unless --jacobian-lags is given")
    closed_loop_args(p, "out/mpc")
    p.set_defaults(run=_cmd_mpc, check=_check_mpc, lock="folder")

    p = add("compare-plants", help="the JAX plant against EnergyPlus under identical controls",
            description="Drive both plants open loop with the same controls (rule-based and random "
                        "piecewise-constant) and print the JAX plant's errors; writes both trajectories "
                        "(HDF5) and a figure per control set to --out. Needs jbc[energyplus].")
    p.add_argument("--idf", type=Path, required=True, help="the EnergyPlus model (9.5 or 25.2 input)")
    p.add_argument("--weather", type=Path, required=True, help="EPW file (both plants read it)")
    p.add_argument("--mapping", type=Path, help="control/channel mapping JSON (default: Energym apartments)")
    p.add_argument("--start", type=_local_time, default="02-01", help="first day, MM-DD (default 02-01)")
    p.add_argument("--days", type=_whole_days, default=14, help="whole days (default 14)")
    p.add_argument("--controls", default="rb19,rb19_5,rb20,rb21,random",
                   help="comma-separated control sets (default: all five)")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the random excitation (default 0)")
    p.add_argument("--out", type=_out_folder, default="out/compare", help="output folder (default ./out/compare)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(run=_cmd_compare_plants, lock="folder")

    def plant_args(p):
        p.add_argument("--plant", choices=("jax", "energyplus"), default="jax",
                       help="where the data come from: the JAX plant (default) or EnergyPlus (--idf, --weather)")
        p.add_argument("--idf", type=Path, help="EnergyPlus model for --plant energyplus")
        p.add_argument("--weather", default="synthetic",
                       help="'synthetic' (default: seeded synthetic Barcelona) or an EPW file")
        p.add_argument("--quiet", action="store_true", help="no progress bars")

    p = add("identify", help="identify an LSS-NL model (N4SID + Kalman + RBF ridge)",
            description="Generate the paper's multisine training set and fit LSS-NL; writes HDF5.")
    p.add_argument("--points", type=_count("points"), default=4000,
                   help="15-minute training samples (default 4000; at least 14 x block rows + order - 1)")
    p.add_argument("--seed", type=_seed, default=1, help="seed of the excitation and synthetic weather (default 1)")
    p.add_argument("--order", type=_count("states"), default=8, help="state dimension (default 8)")
    p.add_argument("--block-rows", type=_count("block rows", 2), default=20, help="N4SID block rows (default 20)")
    p.add_argument("--gamma", type=_positive("gamma"), default=0.1, help="RBF kernel gamma (default 0.1)")
    p.add_argument("--alpha", type=_positive("alpha"), default=1.0, help="ridge alpha (default 1.0)")
    power = _limits.POWER_MODEL
    p.add_argument("--ridge-mean", choices=_limits.RIDGE_MEANS, default=power["ridge_mean"],
                   help="the ridge's prior mean, what it predicts far from its data: 'zero' (the paper's), "
                        "'constant' (the mean of p_th) or 'linear' (a linear fit of p_th; the kernel fits the rest; "
                        f"default {power['ridge_mean']})")
    p.add_argument("--memory", type=_memory_blocks, nargs="+", default=list(power["memory"]), metavar="TAU",
                   help="time constants (15-minute blocks) of zone-temperature means the ridge also reads, so that "
                        "p_th can depend on the building's recent temperature; 'none' for the paper's model "
                        f"(default {' '.join(f'{t:g}' for t in power['memory'])})")
    p.add_argument("--ridge-data", choices=_limits.RIDGE_DATA, default=power["ridge_data"],
                   help="the power model's training data: 'multisine' (the paper's: the linear model's set) or "
                        "'held' (random setpoints held 1-24 h, --ridge-points blocks from 1 January, where p_th "
                        f"settles as it does under an MPC; default {power['ridge_data']})")
    p.add_argument("--ridge-points", type=_count("points"),
                   help="15-minute samples of --ridge-data held (default: --points)")
    p.add_argument("--add-data", action="append", default=[], metavar="RUN.h5",
                   help="closed-loop re-identification: add a trajectory file's samples (jbc mpc / jbc simulate "
                        "output) to the ridge's training set; the linear model stays the multisine's (repeatable)")
    p.add_argument("--out", type=_out_file, default="model.h5", help="model file (default model.h5)")
    plant_args(p)
    p.set_defaults(run=_cmd_identify, check=_check_identify, lock="file")

    p = add("train", help="train ENC-DEC models (LSTM encoder-decoder) under one vmap",
            description="Generate the paper's seven-year piecewise-constant training set and train ENC-DEC "
                        "instances on it (Adam 1e-4, batches of 200 windows, random decoding lengths, clipping at "
                        "norm 1, early stopping on validation); writes enc_dec1.h5 ... into --out. An interrupted "
                        "training resumes from its checkpoint when started again.")
    p.add_argument("--config", choices=("small", "paper"), default="small",
                   help="network sizes: small (LSTM 64, MLP 64, 64; CPU) or paper (LSTM 512, MLP 512, 256, 128)")
    p.add_argument("--instances", type=_count("instances"), default=5, help="models, seeds 1..N (default 5)")
    p.add_argument("--years", type=_count("years"), default=7, help="training data, years (default 7)")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the data set's excitation and weather (default 0)")
    p.add_argument("--n-past", type=_count("encoder blocks"), default=96, help="encoder length, blocks (default 96)")
    p.add_argument("--iterations", type=_count("iterations"), default=20_000,
                   help="most training iterations (default 20000)")
    p.add_argument("--batch", type=_count("windows"), default=200, help="windows per batch (default 200)")
    p.add_argument("--learning-rate", type=_positive("learning rate"), default=1e-4,
                   help="Adam's learning rate (default 1e-4, the paper's)")
    p.add_argument("--eval-every", type=_count("iterations"), default=250,
                   help="iterations between validations and checkpoints (default 250)")
    p.add_argument("--patience", type=_count("validations"), default=10,
                   help="validations without improvement before stopping (default 10)")
    p.add_argument("--out", type=_out_folder, default="enc_dec", help="output folder (default enc_dec)")
    plant_args(p)
    p.set_defaults(run=_cmd_train, lock="folder")

    p = add("evaluate", help="forecast errors of models on the January-April test set",
            description="Sliding windows of one hour and one day; MAE and sMRAE of temperatures and "
                        "thermal power, in the paper's appendix format.")
    p.add_argument("models", nargs="+", type=Path, metavar="MODEL.h5",
                   help="model files to evaluate: LSS-NL (jbc identify) or ENC-DEC (jbc train), one row each")
    p.add_argument("--test-seed", type=_seed, default=0, help="seed of the test set (default 0)")
    p.add_argument("--stop", type=_local_time, default="05-01",
                   help="end of the test set (default 05-01: January to April)")
    p.add_argument("--test-data", type=Path, help="a saved test dataset instead of generating one")
    p.add_argument("--paper", action="store_true", help="append the paper's LSS-NL and ENC-DEC rows")
    p.add_argument("--plot", type=_out_file, metavar="FILE.png", help="temperature and power error distributions")
    plant_args(p)
    p.set_defaults(run=_cmd_evaluate)

    p = add("kpis", help="the KPI table of closed-loop trajectory files, over all or part of their days",
            description="Table 2's columns for trajectory files written by jbc simulate, jbc mpc or jbc "
                        "reproduce, one row each, over every recorded block or a window of them (e.g. the first "
                        "14 days of a 59-day run); MPC rows add their median step time and solver statuses.")
    p.add_argument("runs", nargs="+", type=Path, metavar="RUN.h5", help="trajectory files")
    p.add_argument("--skip-days", type=_warmup_days, default=0.0,
                   help="recorded days to leave out first (default 0)")
    p.add_argument("--days", type=_days, help="recorded days to score (default: the rest)")
    p.set_defaults(run=_cmd_kpis)

    p = add("energyplus", help="EnergyPlus model tools", description="EnergyPlus model tools.")
    esub = p.add_subparsers(dest="energyplus_command", required=True)
    q = esub.add_parser("upgrade", parents=[common], help="upgrade the Energym model from EnergyPlus 9.5 to 25.2 input",
                        description="Apply the edits the Energym apartments model needs for EnergyPlus 25.2 and "
                                    "replace its FMU ExternalInterface objects by Schedule:Constant objects; "
                                    "writes OUT.idf and OUT.interface.json. Refuses classes it has no rule for.")
    q.add_argument("src", type=Path, metavar="IN.idf")
    q.add_argument("dst", type=_out_file, metavar="OUT.idf")
    q.set_defaults(run=_cmd_energyplus_upgrade)

    p = add("data", help="the paper's building and weather files", description="The paper's building and weather "
            "files: the Energym Apartments model and its Barcelona weather (BSD-3).")
    dsub = p.add_subparsers(dest="data_command", required=True, metavar="{fetch}")
    q = dsub.add_parser("fetch", parents=[common], help="download them into the user cache",
                        description="Download the Energym files at a pinned commit, check each SHA-256, and write "
                                    "the models upgraded to EnergyPlus 25.2 input in v25/ (once). jbc reads them "
                                    "from the user cache, or from $JBC_DATA when it is set.")
    q.add_argument("--dir", type=Path, help="download into DIR instead (then set JBC_DATA=DIR)")
    q.add_argument("--url", help="a mirror of the Energym repository's files at the pinned commit, with its "
                                 "layout (default: GitHub's raw files, jbc.data.ENERGYM_URL)")
    q.set_defaults(run=_cmd_data_fetch)
    return parser


def _one_line(text: str) -> str:
    """``text`` on one line: its lines, stripped, joined by `` | ``."""
    return " | ".join(line.strip() for line in str(text).splitlines() if line.strip())


def _os_error(err: OSError, args) -> str:
    """An `OSError` as "path: what", naming the output where the error itself names no file."""
    what = err.strerror or str(err) or type(err).__name__
    if err.filename is not None:
        where = f"{err.filename}" + (f" -> {err.filename2}" if err.filename2 is not None else "")
        return f"{where}: {what}"
    out = getattr(args, "out", None)
    return f"{what} (writing to {out})" if out is not None and err.strerror else what


@contextlib.contextmanager
def _output_lock(args, command: str):
    """Hold ``--out``'s lock for the run: ``DIR/.jbc.lock``, or ``.NAME.jbc.lock`` beside an output file."""
    kind = getattr(args, "lock", None)
    if kind is None:
        yield
        return
    out = Path(args.out)
    folder = out if kind == "folder" else out.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise _Failure(f"--out {out}: cannot create the folder {folder} ({err.strerror or err})") from None
    lock_file = folder / (_LOCK_NAME if kind == "folder" else f".{out.name}{_LOCK_NAME}")
    try:
        with _lock.hold(lock_file, command):
            yield
    except _lock.LockHeld as err:
        who = ", ".join(x for x in (f"pid {err.pid}" if err.pid is not None else "", err.command or "") if x)
        raise _Failure(f"--out {out}: in use by another jbc run{f' ({who})' if who else ''}; wait for it or "
                       f"choose another --out") from None


def _expected(err: BaseException) -> bool:
    """Whether ``err`` is a failure of the input or the environment (one line), not a bug (a traceback)."""
    if isinstance(err, (_Failure, ValueError, OSError)):
        return True
    ep = sys.modules.get("jbc.sims.energyplus.plant")  # not imported: EnergyPlus cannot have failed
    return ep is not None and isinstance(err, ep.EnergyPlusError)


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the run is: it ends as after Ctrl-C (lock released, checkpoint kept, one line)."""


def _raise_terminated(signum, frame):
    raise _Terminated()


@contextlib.contextmanager
def _sigterm_interrupts():
    """SIGTERM raises `_Terminated` in the ``with`` block (in the main thread; elsewhere it stays as it is)."""
    try:
        previous = signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:  # not the main thread: only it can take signals
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv: list[str] | None = None) -> int:
    """Run ``jbc ARGV``; the exit status (0, 2 on an expected failure, 130 on Ctrl-C, 143 on SIGTERM)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if getattr(args, "check", None) is not None:  # options that depend on each other, before anything runs
            args.check(args)
    except _UsageError as err:
        print(f"{err.prog}: error: {_one_line(err)}", file=sys.stderr)
        return 2
    command = " ".join(["jbc", args.command] + ([args.energyplus_command]
                                                if getattr(args, "energyplus_command", None) else []))

    def show_warning(message, category, filename, lineno, file=None, line=None):
        where = f" ({category.__name__}, {filename}:{lineno})" if args.debug else ""
        print(f"{command}: warning: {_one_line(message)}{where}", file=sys.stderr)

    try:
        with warnings.catch_warnings(), _sigterm_interrupts():
            warnings.showwarning = show_warning
            with _output_lock(args, command):
                _enable_x64()
                return args.run(args)
    except KeyboardInterrupt as err:  # Ctrl-C, or SIGTERM (`_Terminated`)
        if args.debug:
            raise
        terminated = isinstance(err, _Terminated)
        print(f"{command}: interrupted{' (SIGTERM)' if terminated else ''}", file=sys.stderr)
        return 143 if terminated else 130
    except Exception as err:  # sorted by _expected: bugs still raise
        if args.debug or not _expected(err):
            raise
        message = _os_error(err, args) if isinstance(err, OSError) else _one_line(err)
        print(f"{command}: error: {message or type(err).__name__}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
