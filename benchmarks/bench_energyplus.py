"""EnergyPlus against the JAX plant: wall time per simulated day and per simulated year under RB 20.

    python benchmarks/bench_energyplus.py [--idf PATH] [--epw PATH] [--start 02-01] [--days 14]
                                          [--year | --no-year] [--repeats 5] [--ep-repeats 2]

Both plants get the same open-loop controls: RB 20 (`jbc.control.rule_based`)
on the outdoor temperature of the weather file (default: the Barcelona IWEC
file of the data folder, `jbc.data`: ``jbc data fetch`` or ``$JBC_DATA``), block ``k`` of
the EnergyPlus run getting the same 9 setpoints as block ``k`` of the JAX run.

1. ``--days`` days from ``--start``: EnergyPlus (`jbc.sims.energyplus.EnergyPlusPlant`)
   ``--ep-repeats`` times, `reset` (worker process start, model preparation and
   EnergyPlus' warm-up) timed apart from the 96 ``step`` calls a day; the JAX
   plant (`jbc.sims.plant.simulate`, jitted) compiled once (timed apart) and
   run ``--repeats`` times. Medians.
2. With ``--year`` (the default), one calendar year from 01-01: EnergyPlus
   once (about 10 minutes), JAX as above.

The JAX runs start from a state warmed up EnergyPlus-style (7 times the
first day under the first block's controls, not timed), and the two answers
are compared before anything is reported (zone temperature MAE, mean thermal
power): the plants are different models, so this is a sanity check that both
ran the same period under the same controls, not an equality. Prints a
Markdown table for BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np

from jbc import data

ENERGYM = data.data_dir()
WARMUP_DAYS = 7
BLOCKS_PER_DAY = 96


@dataclass(frozen=True)
class Case:
    """One period: its start and length, the JAX drivers, the RB 20 controls ``[K, 9]``."""

    start: str
    days: int
    drivers: object
    u: np.ndarray

    @property
    def n_blocks(self) -> int:
        return self.days * BLOCKS_PER_DAY


@dataclass(frozen=True)
class Timing:
    """Wall times of one plant over one case (seconds) and its block values ``[K, channels]``."""

    setup_s: float  # EnergyPlus: reset; JAX: compilation
    run_s: float  # EnergyPlus: the K steps; JAX: one simulate call
    values: np.ndarray
    runs: int
    day_s: np.ndarray | None = None  # EnergyPlus: wall seconds of each simulated day's 96 steps


def build_case(params, weather, start: str, days: int) -> Case:
    """Drivers and RB 20 controls for ``days`` days from local midnight ``start`` (``MM-DD``)."""
    from jbc import calendar
    from jbc.control.rule_based import RULE_BASED, open_loop_controls
    from jbc.sims import plant

    off = float(weather.location.utc_offset_h)
    year = calendar.year_of(float(weather.start_s), off)
    t0 = calendar.parse_local_time(start, year=year, utc_offset_h=off, field="--start")
    t1 = t0 + days * calendar.SECONDS_PER_DAY
    drivers = plant.make_drivers(params, weather.resample(plant.PLANT_STEP_S).between(t0, t1))
    if drivers.n_steps != days * BLOCKS_PER_DAY * plant.SUBSTEPS or drivers.start_s != t0 + plant.PLANT_STEP_S:
        raise ValueError(f"the weather does not cover {days} days from {start}")
    u = np.asarray(open_loop_controls(RULE_BASED["rb20"], drivers.t_out, plant.SUBSTEPS))
    return Case(start=start, days=days, drivers=drivers, u=u)


def warm_state(params, case: Case):
    """The JAX state after `WARMUP_DAYS` of the case's first day under its first controls."""
    from jbc.sims import plant

    warm = case.drivers.isel(0, BLOCKS_PER_DAY * plant.SUBSTEPS).tile(WARMUP_DAYS)
    u = np.repeat(case.u[:1], BLOCKS_PER_DAY * WARMUP_DAYS, axis=0)
    state, _ = plant.simulate_chunked(params, plant.initial_state(params), u, warm)
    return state


def run_energyplus(idf: Path, epw: Path, case: Case, *, progress: bool = False) -> Timing:
    """One EnergyPlus run of the case: reset and stepping timed apart."""
    from jbc.sims.energyplus import EnergyPlusPlant

    with EnergyPlusPlant(idf) as ep:
        t0 = time.perf_counter()
        ep.open_run(case.start, case.days, epw, u_warmup=case.u[0])
        t_reset = time.perf_counter() - t0
        if ep.start_s != case.drivers.start_s - case.drivers.step_s:
            raise AssertionError("EnergyPlus and the JAX drivers start at different times")
        rows, day_ends = [], []
        t0 = time.perf_counter()
        for k in range(case.n_blocks):
            rows.append(ep.step(case.u[k]))
            if (k + 1) % BLOCKS_PER_DAY == 0:
                day_ends.append(time.perf_counter() - t0)
                if progress and len(day_ends) % 30 == 0:
                    print(f"  EnergyPlus: day {len(day_ends)} of {case.days}, {day_ends[-1]:.0f} s",
                          file=sys.stderr, flush=True)
        t_steps = time.perf_counter() - t0
    return Timing(setup_s=t_reset, run_s=t_steps, values=np.asarray(rows), runs=1,
                  day_s=np.diff(day_ends, prepend=0.0))


def time_energyplus(idf: Path, epw: Path, case: Case, repeats: int) -> Timing:
    """Median reset and stepping times of ``repeats`` EnergyPlus runs (values of the last)."""
    runs = [run_energyplus(idf, epw, case, progress=case.days > 60) for _ in range(repeats)]
    for r in runs[:-1]:
        np.testing.assert_allclose(r.values, runs[-1].values, rtol=1e-9, atol=1e-9, equal_nan=True)
    return Timing(setup_s=statistics.median(r.setup_s for r in runs),
                  run_s=statistics.median(r.run_s for r in runs), values=runs[-1].values, runs=repeats,
                  day_s=np.median([r.day_s for r in runs], axis=0))


def time_jax(params, state0, case: Case, repeats: int) -> Timing:
    """Compilation of `simulate` for the case's length, then the median of ``repeats`` runs."""
    from jbc.sims import plant

    t0 = time.perf_counter()
    sim = jax.jit(plant.simulate).lower(params, state0, case.u, case.drivers).compile()
    t_compile = time.perf_counter() - t0

    def once():
        return jax.block_until_ready(sim(params, state0, case.u, case.drivers)[1].values)

    values = np.asarray(once())
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        once()
        times.append(time.perf_counter() - t0)
    return Timing(setup_s=t_compile, run_s=statistics.median(times), values=values, runs=repeats)


def compare(ep: Timing, jx: Timing) -> dict:
    """Zone temperature MAE (K, mean of 8 zones) and mean thermal power of both plants (kW)."""
    from jbc.sims.plant import PLANT_CHANNELS

    if ep.values.shape != jx.values.shape:
        raise AssertionError(f"EnergyPlus gave {ep.values.shape}, JAX {jx.values.shape}")
    if not np.allclose(ep.values[:, :9], jx.values[:, :9]):
        raise AssertionError("the two plants did not get the same controls")
    zones = [PLANT_CHANNELS.index(f"t_zone_{j}") for j in range(1, 9)]
    p_th = PLANT_CHANNELS.index("p_th")
    for name, v in (("EnergyPlus", ep.values), ("JAX", jx.values)):
        if not np.all(np.isfinite(v[:, zones + [p_th]])):
            raise AssertionError(f"{name}: non-finite zone temperatures or p_th")
    return dict(zone_mae_k=float(np.mean(np.abs(ep.values[:, zones] - jx.values[:, zones]))),
                p_th_ep_kw=float(np.mean(ep.values[:, p_th])), p_th_jax_kw=float(np.mean(jx.values[:, p_th])))


def monthly_day_s(case: Case, ep: Timing) -> str:
    """EnergyPlus wall seconds per simulated day, month by month (``Jan 1.20 s, ...``)."""
    from jbc import calendar

    t0 = case.drivers.start_s - case.drivers.step_s
    days = calendar.to_datetime64(t0 + calendar.SECONDS_PER_DAY * np.arange(case.days), case.drivers.utc_offset_h)
    months = days.astype("datetime64[M]")
    parts = []
    for m in np.unique(months):
        name = datetime.date.fromisoformat(f"{m}-01").strftime("%b")
        parts.append(f"{name} {np.mean(ep.day_s[months == m]):.2f}")
    return ", ".join(parts) + " s"


def table_rows(case: Case, ep: Timing, jx: Timing) -> list[str]:
    """Markdown rows for one case: EnergyPlus, JAX, and the ratios."""
    d = case.days
    ep_day, jx_day = ep.run_s / d, jx.run_s / d
    ep_total, jx_total = ep.setup_s + ep.run_s, jx.setup_s + jx.run_s
    period = f"{d} days from {case.start}"
    return [
        f"| {period} | EnergyPlus 25.2 (median of {ep.runs}) | reset {ep.setup_s:.1f} s | {ep.run_s:.1f} s | "
        f"{ep_day:.2f} s | {ep_day * 365:.0f} s |",
        f"| | JAX `simulate`, float64 (median of {jx.runs}) | compile {jx.setup_s:.2f} s | {jx.run_s:.3f} s | "
        f"{jx_day * 1e3:.2f} ms | {jx_day * 365:.2f} s |",
        f"| | **EnergyPlus / JAX** | | **{ep_day / jx_day:.0f}x** (run only) | | "
        f"{ep_total / jx_total:.0f}x (reset + run / compile + run) |",
    ]


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--idf", type=Path, default=ENERGYM / "Apartments_heavy_th.idf")
    ap.add_argument("--epw", type=Path, default=ENERGYM / "ESP_Barcelona.081810_IWEC.epw")
    ap.add_argument("--start", default="02-01", help="first day of the short run, MM-DD")
    ap.add_argument("--days", type=int, default=14)
    ap.add_argument("--year", action=argparse.BooleanOptionalAction, default=True,
                    help="also run one calendar year from 01-01 (EnergyPlus: about 10 minutes)")
    ap.add_argument("--repeats", type=int, default=5, help="JAX runs per case (median)")
    ap.add_argument("--ep-repeats", type=int, default=2, help="EnergyPlus runs of the short case (median)")
    args = ap.parse_args(argv)
    for name in ("idf", "epw"):
        if not getattr(args, name).is_file():
            ap.error(f"--{name}: no such file {getattr(args, name)} (run `jbc data fetch`, set JBC_DATA or pass --{name})")
    return args


def main(argv=None) -> None:
    args = parse_args(argv)
    jax.config.update("jax_enable_x64", True)

    from jbc.sims import plant
    from jbc.sims.energyplus import energyplus_available
    from jbc.sims.weather import read_epw

    if not energyplus_available():
        sys.exit('needs EnergyPlus 25.2: pip install "jbc[energyplus]"')
    params = plant.energyplus_params()
    weather = read_epw(args.epw)
    cases = [(build_case(params, weather, args.start, args.days), args.ep_repeats)]
    if args.year:
        cases.append((build_case(params, weather, "01-01", 365), 1))

    rows, checks, months, loads = [], [], [], [os.getloadavg()[0]]
    for case, ep_repeats in cases:
        print(f"{case.days} days from {case.start}: {case.n_blocks} blocks", file=sys.stderr, flush=True)
        state0 = warm_state(params, case)
        jx = time_jax(params, state0, case, args.repeats)
        ep = time_energyplus(args.idf, args.epw, case, ep_repeats)
        loads.append(os.getloadavg()[0])
        c = compare(ep, jx)
        checks.append(f"{case.days} days from {case.start}: zone temperature MAE {c['zone_mae_k']:.2f} K, "
                      f"mean P_th EnergyPlus {c['p_th_ep_kw']:.2f} kW, JAX {c['p_th_jax_kw']:.2f} kW")
        months.append(f"{case.days} days from {case.start}: {monthly_day_s(case, ep)}")
        rows += table_rows(case, ep, jx)
        print("\n".join(rows[-3:]), file=sys.stderr, flush=True)

    print("\n### Markdown for BENCHMARKS.md\n")
    print(f"Command: `python {' '.join(['benchmarks/bench_energyplus.py'] + (argv or sys.argv[1:]))}`; machine: "
          f"{os.cpu_count()}-core CPU ({platform.machine()}, shared with other jobs: 1-minute load average "
          f"{min(loads):.1f}-{max(loads):.1f}), Python {platform.python_version()}, jax {jax.__version__}; "
          f"date {datetime.date.today()}; weather {args.epw.name}, model {args.idf.name}.\n")
    print("| period | plant | start-up | run | per simulated day | per simulated year (365 x per day) |\n"
          "|---|---|---|---|---|---|")
    print("\n".join(rows))
    print("\nEnergyPlus stepping, seconds per simulated day by month: " + "; ".join(months) + ".")
    print("\nSanity check (different models, same controls): " + "; ".join(checks) + ".")


if __name__ == "__main__":
    main()
