"""A design of experiments for the JAX plant against EnergyPlus: generate, calibrate, score.

    python benchmarks/plant_doe.py generate --out DIR [--jobs 2]
    python benchmarks/plant_doe.py fit --out DIR [--iters 60] [--lr 0.03] [--params START.json] [--fix NAME ...]
    python benchmarks/plant_doe.py score --out DIR [--params FILE.json | --before] [--label NAME]
    python benchmarks/plant_doe.py kpis --out DIR [--params FILE.json]

``generate`` runs EnergyPlus 25.2 (`jbc.sims.energyplus.EnergyPlusPlant`,
the shipped mapping with its energy-book channels) open loop for every run
of `DESIGN` that ``DIR`` does not hold yet: 14 days from a start date, on
the IWEC file or a copy with the outdoor temperature shifted by a few
kelvin (written with `jbc.sims.weather.write_epw`, humidity kept), under a
rule-based controller or the seeded random excitation
(`jbc.experiments.plant_comparison.comparison_controls`). Each run is one
file ``DIR/<name>.h5``, written when the run ends, so a killed ``generate``
resumes where it stopped.

``fit`` calibrates the plant's multipliers on the ``fit`` runs together in
one vmapped fit (`jbc.experiments.calibration.calibrate`) and writes
``DIR/fit.json``; the ``held`` runs are never fitted. ``score`` replays every
run with exact switching (`jbc.experiments.calibration.score_runs`) and
prints the table BENCHMARKS.md holds: zone MAE range, P_th error, the
slope of the daily P_th error against the daily mean outdoor temperature,
grid error and supply MAE, per run. ``kpis`` puts the rule-based KPIs of
both plants side by side (IWEC, 1 February - 31 March; EnergyPlus runs
once, cached in ``DIR``).

Needs the data folder with its ``traces/`` (``$JBC_DATA``, `jbc.data`) and, for ``generate``, EnergyPlus (``pip install -e ".[energyplus]"``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from jbc import data

ENERGYM = data.data_dir()
IWEC = ENERGYM / "ESP_Barcelona.081810_IWEC.epw"
IDF = ENERGYM / "Apartments_heavy_th.idf"
DAYS = 14


@dataclasses.dataclass(frozen=True)
class Run:
    """One EnergyPlus run of the design: ``DAYS`` days from ``start`` (MM-DD), weather shifted by ``shift_k``."""

    start: str
    shift_k: float
    controls: str
    seed: int
    role: str  # "fit" or "held"

    @property
    def name(self) -> str:
        ctrl = self.controls if self.controls != "random" else f"random{self.seed}"
        return f"{self.start}_{self.shift_k:+g}K_{ctrl}"


def _design() -> tuple[Run, ...]:
    fit = [Run(start, shift, ctrl, 1, "fit")
           for start in ("01-10", "03-15", "07-01")
           for shift in (0.0, -6.0, -3.0, 3.0)
           for ctrl in ("rb20", "random")]
    held = [Run(start, shift, ctrl, seed, "held")
            for start in ("02-05", "04-20", "08-05", "11-20")
            for shift, ctrl, seed in ((0.0, "rb19_5", 0), (-4.5, "rb21", 0), (0.0, "random", 7), (-4.5, "random", 8))]
    return tuple(fit + held)


#: The fitted runs (winter, shoulder, summer; IWEC and shifted by -6, -3, +3 K; RB 20 and random) and the
#: held-out runs (other months, other controllers and seeds, a shift of -4.5 K).
DESIGN = _design()


def weather_file(out: Path, shift_k: float) -> Path:
    """The IWEC file, or its copy with ``t_out + shift_k`` in ``out`` (written once)."""
    if shift_k == 0.0:
        return IWEC
    from jbc.sims.weather import read_epw
    from jbc.sims.weather.epw import read_epw_header, write_epw

    path = out / f"iwec_{shift_k:+g}K.epw"
    if not path.is_file():
        w = read_epw(IWEC)
        tmp = path.with_suffix(".epw.tmp")
        write_epw(tmp, dataclasses.replace(w, t_out=w.t_out + shift_k), header=read_epw_header(IWEC))
        tmp.replace(path)
    return path


def run_controls(run: Run, weather) -> tuple[np.ndarray, float]:
    """The run's controls ``[DAYS * 96, 9]`` and its start (UTC POSIX s)."""
    from jbc.experiments.plant_comparison import comparison_controls, comparison_period

    n = DAYS * 96
    t0, t_out = comparison_period(weather, run.start, n)
    return comparison_controls(run.controls, t_out, n, seed=run.seed), t0


def _generate_one(run: Run, out: str) -> str:
    from jbc.sims.energyplus import EnergyPlusPlant
    from jbc.sims.weather import read_epw

    out = Path(out)
    epw = weather_file(out, run.shift_k)
    u, t0 = run_controls(run, read_epw(epw))
    with EnergyPlusPlant(IDF) as ep:
        traj = ep.simulate(u, epw, t0)
    traj.to_hdf5(out / f"{run.name}.h5", attrs={"start": run.start, "shift_k": run.shift_k,
                                                "controls": run.controls, "seed": run.seed, "role": run.role})
    return run.name


def _readable(path: Path) -> bool:
    """Whether ``path`` holds a run that reads back whole (a truncated or corrupt file is run again)."""
    from jbc.signals import Trajectory

    if not path.is_file():
        return False
    try:
        Trajectory.from_hdf5(path)
    except (ValueError, OSError) as err:
        print(f"{path.name}: unreadable ({err}); running it again")
        return False
    return True


def generate(out: Path, jobs: int) -> None:
    from tqdm.auto import tqdm

    out.mkdir(parents=True, exist_ok=True)
    for shift in sorted({r.shift_k for r in DESIGN}):  # written once, before the workers read them
        weather_file(out, shift)
    todo = [r for r in DESIGN if not _readable(out / f"{r.name}.h5")]
    print(f"{len(DESIGN) - len(todo)} of {len(DESIGN)} runs present; running {len(todo)} with {jobs} workers")
    # spawned workers: the parent has imported JAX, which does not survive a fork
    spawn = multiprocessing.get_context("spawn")
    bar = tqdm(total=len(todo), unit="run", desc="EnergyPlus")
    with ProcessPoolExecutor(jobs, mp_context=spawn) as pool, bar:
        for name in pool.map(_generate_one, todo, [str(out)] * len(todo)):
            bar.update(1)
            bar.set_postfix_str(name)


def load_runs(out: Path, role: str | None = None) -> dict:
    """``{name: (Run, Trajectory, Weather)}`` of the runs present in ``out`` (``role`` "fit"/"held" or all)."""
    from jbc.signals import Trajectory
    from jbc.sims.weather import read_epw

    weathers, runs = {}, {}
    for r in DESIGN:
        path = out / f"{r.name}.h5"
        if (role is None or r.role == role) and path.is_file():
            if r.shift_k not in weathers:
                weathers[r.shift_k] = read_epw(weather_file(out, r.shift_k))
            runs[r.name] = (r, Trajectory.from_hdf5(path), weathers[r.shift_k])
    return runs


#: The plant before the loop's imbalance was modelled (jbc 2026-12-16): the trace-fitted multipliers
#: and a loop that conserves energy; ``score --before`` scores it. Exact up to commit c9141c2; since
#: then the slabs between floors couple the mass nodes (they coupled the air nodes), so it is close.
BEFORE = {"infiltration": 0.9307, "window_u": 0.9286, "f_shade": 1.2053, "fan_coil_ua": 0.8463,
          "mass_capacity": 1.9957, "air_mass_coupling": 0.5057, "ground_c": 0.8452, "ground_h": 1.4948,
          "loop_loss": 0.0, "loop_gain": 0.0}


def base_params():
    """The IDF values before any fit, with EnergyPlus' own PV system (what the multipliers scale)."""
    from jbc.sims import pv
    from jbc.sims.plant import params as P

    return P._base().replace(pv=pv.ENERGYPLUS_PV)


def fit(out: Path, iters: int, lr: float, initial: dict | None = None, fixed: tuple[str, ...] = ()) -> dict:
    """Calibrate the multipliers on the ``fit`` runs together; write ``fit.json``.

    Starts from ``initial`` (multipliers by name; default the shipped
    ``FITTED``); ``fixed`` names keep their starting value.
    """
    from jbc.experiments import calibration as cal
    from jbc.sims.plant import params as P

    runs = load_runs(out, "fit")
    if not runs:
        raise SystemExit(f"no fit runs in {out}; run `generate` first")
    refs = [r for _, r, _ in runs.values()]
    weathers = [w for _, _, w in runs.values()]
    start = dict(initial or P.FITTED)
    names = tuple(n for n in cal.MULTIPLIERS if n not in fixed)
    base = P.scale(base_params(), {n: start[n] for n in fixed})
    print(f"fitting {len(names)} multipliers on {len(refs)} runs of {DAYS} days ({iters} Adam steps)"
          + (f"; fixed: {', '.join(f'{n} {start[n]:g}' for n in fixed)}" if fixed else ""))
    # The borehole temperature implied by EnergyPlus' COP is a noisy proxy (stale node temperatures
    # around the compressor's starts): 1 K, not the trace fit's 0.3 K, so it does not outweigh the rest.
    res = cal.calibrate(base, refs, weathers, names=names, initial={n: start[n] for n in names}, steps=iters,
                        learning_rate=lr, scales=cal.LossScales(source_k=1.0), progress=True)
    factors = {**{n: start[n] for n in fixed}, **{n: round(float(np.exp(v)), 4) for n, v in res.theta.items()}}
    record = {"multipliers": factors, "runs": list(runs), "iters": iters, "lr": lr,
              "loss": [float(x) for x in res.loss_history], "wall_time_s": res.wall_time_s,
              "terms": {t: [float(x) for x in v] for t, v in res.term_history.items()}}
    tmp = out / "fit.json.tmp"
    tmp.write_text(json.dumps(record, indent=1))
    tmp.replace(out / "fit.json")
    print(f"loss {res.loss_history[0]:.4g} -> {res.loss_history[-1]:.4g} in {res.wall_time_s:.0f} s; terms: "
          + ", ".join(f"{t} {v[0]:.3g} -> {v[-1]:.3g}" for t, v in res.term_history.items()))
    print("multipliers:", json.dumps(factors, indent=1))
    return factors


def score(out: Path, factors: dict | None, label: str) -> dict:
    """Scores of every run present with ``factors`` (default: the shipped ``FITTED``); the table as text."""
    from jbc.eval.tables import format_table
    from jbc.experiments import calibration as cal
    from jbc.sims.plant import params as P

    params = P.scale(base_params(), P.FITTED if factors is None else factors)
    runs = load_runs(out)
    scores = cal.score_runs(params, {n: r for n, (_, r, _) in runs.items()}, [w for _, _, w in runs.values()],
                            progress=True)
    header = ["run", "role", "t_out (degC)", "zone MAE (K)", "P_th JAX / E+ (kW)", "P_th err (%)",
              "slope (kW/K)", "grid err (%)", "supply MAE (K)"]
    body = []
    for name, m in scores.items():
        r, ref, _ = runs[name]
        mae = m["zone_mae_k"]
        body.append([name, r.role, float(np.mean(np.asarray(ref["t_out"]))), f"{mae.min():.2f}-{mae.max():.2f}",
                     f"{m['p_th_kw']:.2f} / {m['p_th_ep_kw']:.2f}", 100 * float(m["p_th_rel"]),
                     float(m["p_th_slope_kw_per_k"]), 100 * float(m["grid_rel"]), float(m["supply_mae_k"])])
    print(format_table(header, body, digits=[0, 0, 1, 0, 0, 1, 3, 1, 2], title=f"{label}, exact switching"))
    return scores


KPI_DAYS = 59  # the paper's 1 February - 31 March


def kpis(out: Path, factors: dict | None) -> None:
    """The rule-based KPIs on IWEC over 1 Feb - 31 Mar: EnergyPlus (run once, cached) beside the JAX plant.

    Both plants get each controller's open-loop setpoints (they depend only on the outdoor
    temperature), warm up on the first day, and are scored with `jbc.eval.kpi.control_kpis`.
    """
    from jbc.eval.kpi import control_kpis
    from jbc.eval.tables import format_table
    from jbc.experiments.plant_comparison import comparison_controls, comparison_period
    from jbc.sims.energyplus import EnergyPlusPlant
    from jbc.sims.plant import fidelity
    from jbc.sims.plant import params as P
    from jbc.sims.weather import read_epw
    from jbc.signals import Trajectory

    params = P.scale(base_params(), P.FITTED if factors is None else factors)
    w = read_epw(IWEC)
    n = KPI_DAYS * 96
    t0, t_out = comparison_period(w, "02-01", n)
    body = []
    for name in ("rb19", "rb19_5", "rb20", "rb21"):
        u = comparison_controls(name, t_out, n)
        path = out / f"kpi_{name}_energyplus.h5"
        if not path.is_file():
            with EnergyPlusPlant(IDF) as ep:
                ep.simulate(u, IWEC, t0, progress=True).to_hdf5(path)
        ref = Trajectory.from_hdf5(path)
        traj = fidelity.run_open_loop(params, u, w, t0)
        a, b = control_kpis(traj), control_kpis(ref)
        body.append([name, f"{float(a.grid_exchange_kw):.2f} / {float(b.grid_exchange_kw):.2f}",
                     f"{float(a.thermal_kw):.2f} / {float(b.thermal_kw):.2f}",
                     f"{float(a.comfort_violation_k):.3f} / {float(b.comfort_violation_k):.3f}"])
    print(format_table(["controller", "P JAX / E+ (kW)", "P_th JAX / E+ (kW)", "C JAX / E+ (K)"], body,
                       title=f"Rule-based KPIs, IWEC, {KPI_DAYS} days from 02-01, open loop on both plants"))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("command", choices=("generate", "fit", "score", "kpis"))
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--iters", type=int, default=60)
    ap.add_argument("--lr", type=float, default=0.03)
    ap.add_argument("--params", type=Path, help="a fit.json: the multipliers to score, or to start the fit from")
    ap.add_argument("--fix", nargs="*", default=(), choices=None, metavar="NAME",
                    help="fit: multipliers to hold at their starting value")
    ap.add_argument("--before", action="store_true", help="score the plant before the loop imbalance (BEFORE)")
    ap.add_argument("--label", default=None)
    args = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    if args.command == "generate":
        generate(args.out, args.jobs)
    elif args.command == "kpis":
        kpis(args.out, json.loads(args.params.read_text())["multipliers"] if args.params else None)
    elif args.command == "fit":
        fit(args.out, args.iters, args.lr, json.loads(args.params.read_text())["multipliers"] if args.params else None,
            tuple(args.fix))
    else:
        if args.before:
            factors, label = BEFORE, "before: trace-fitted multipliers, a conserving loop"
        elif args.params:
            factors, label = json.loads(args.params.read_text())["multipliers"], f"multipliers of {args.params.name}"
        else:
            factors, label = None, "shipped FITTED"
        score(args.out, factors, args.label or label)


if __name__ == "__main__":
    main()
