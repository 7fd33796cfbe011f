"""Closed-loop runs of several controllers on one plant: trajectories, figures and the KPI table.

`run_controllers` is what ``jbc simulate`` does: each controller over the
same period of the same weather on the same plant, each trajectory written
as HDF5 with its KPIs and precision (attribute ``precision``, float64 or
float32, also in the KPI table's title), a figure per controller, the KPI
table (paper Table 2 columns plus energy totals, each row with the
admissible set its actions were projected onto) with its legend as
Markdown, and, when more
than one controller ran, the controllers compared in one figure (grid
exchange against comfort violation, as the paper's control results).
Runs checkpoint to ``<out>/<name>.checkpoint.h5`` and resume from it when
started again (on EnergyPlus by replaying the recorded blocks,
`jbc.control.runner`); the checkpoint is removed once the run is written.
Each trajectory file records the run's inputs (attribute ``run``: the
controller, plant, weather, first block, blocks, warm-up, precision, jbc's
version and a SHA-256 of the controller's, plant's and weather's arrays);
started again, a finished run whose record matches is kept as it is
(``force=True`` runs it again).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import h5py
import jax.numpy as jnp

from jbc import __version__, calendar
from jbc.constraints import AdmissibleSet
from jbc.control.batch import run_closed_loops
from jbc.control.mpc import MpcController
from jbc.control.mpc_jit import JitMpcController
from jbc.control.protocol import Controller
from jbc.control.runner import ClosedLoopResult, run_closed_loop, start_seconds
from jbc.eval.diagnostics import format_diagnostics, plot_prediction_diagnostics, prediction_diagnostics
from jbc.eval.figures import plot_closed_loop, plot_controller_comparison
from jbc.eval.kpi import ControlKPIs, control_kpis, format_kpi_table, kpis_as_dict
from jbc.eval.tables import ADMISSIBLE_COLUMN, admissible_label, with_kpi_legend
from jbc.pytree import digest
from jbc.signals import Trajectory
from jbc.sims.forecast_error import ForecastError
from jbc.sims.interface import CONTROL_STEP_S, Plant
from jbc.sims.plant.jax_plant import as_weather

__all__ = ["ControllerRuns", "days_to_blocks", "run_controllers"]


@dataclass(frozen=True)
class ControllerRuns:
    """What `run_controllers` returns.

    Attributes:
      kpis: `jbc.eval.kpi.ControlKPIs` by controller name (``"RB 20"``).
      results: `jbc.control.runner.ClosedLoopResult` by controller name.
      table: the Markdown KPI table and its legend (also in ``<out>/kpis.md``).
      comparison: ``<out>/controllers.png``, the controllers compared
        (`jbc.eval.figures.plot_controller_comparison`), when more than one ran; else ``None``.
    """

    kpis: dict[str, ControlKPIs]
    results: dict[str, ClosedLoopResult]
    table: str
    comparison: Path | None = None


def days_to_blocks(name: str, days: float) -> int:
    """``days`` as a number of 15-minute blocks (``ValueError`` naming ``name`` unless finite and >= 0)."""
    if isinstance(days, bool) or not isinstance(days, (int, float)) or not math.isfinite(days) or days < 0:
        raise ValueError(f"{name}: expected a finite number of days >= 0, got {days!r}")
    return int(round(days * 86400.0 / CONTROL_STEP_S))


def run_controllers(controllers: dict[str, Controller], plant: Plant, weather, *, start: str = "02-01",
                    days: float = 59.0, warmup_days: float = 7.0, out: str | Path, weather_label: str = "",
                    force: bool = False, log: Callable[[str], None] | None = None,
                    progress: bool = False, forecast_error: ForecastError | None = None,
                    forecast_seed: int = 0, batch: bool = False) -> ControllerRuns:
    """Run each controller on ``plant`` from ``start`` and write its results to ``out``.

    Args:
      controllers: ``{file name: controller}`` (e.g. `jbc.control.rule_based.RULE_BASED`).
      plant: a `jbc.sims.interface.Plant`.
      weather: a `jbc.sims.weather.Weather` or an EPW path.
      start: first recorded day (local standard time).
      days, warmup_days: recorded days, and closed-loop days before ``start``
        (whole days on EnergyPlus).
      out: output folder: ``<name>.h5``, ``<name>.png``, ``kpis.md`` and,
        with more than one controller, ``controllers.png``.
      weather_label: how the weather is named in titles and files' attributes.
      force: run every controller from the start, though ``out`` holds its
        finished run with the same inputs or its checkpoint.
      log: called with a line per controller that is not run from the
        start: ``"RB 19: done, kept (...)"``, ``"resuming RB 20 at block
        2304 of 6336"``, or why a finished run is run again.
      progress: progress bars.
      forecast_error, forecast_seed: errors of the forecasts the controllers
        see (`jbc.control.runner.run_closed_loop`'s; default: perfect).
      batch: run the controllers that are not kept as one program
        (`jbc.control.batch.run_closed_loops`: jittable controllers of one
        structure, e.g. `jbc.control.JitMpcController` over several models,
        on the JAX plant, perfect forecasts), checkpointed in
        ``batch_<digest of their names>.checkpoint.h5``; the files written
        are the same as one by one.
    """
    names = [c.name for c in controllers.values()]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:  # results and table rows are keyed by controller name: one would replace the other
        raise ValueError(f"controllers: two controllers are named {', '.join(twice)}; give each its own name")
    n_blocks = days_to_blocks("days", days)
    if n_blocks < 1:
        raise ValueError(f"days: expected a positive number of days (at least one 15-minute block), got {days!r}")
    warm = days_to_blocks("warmup_days", warmup_days)
    w = as_weather(weather)
    label = weather_label or (Path(weather).name if not hasattr(weather, "location") else "weather")
    t_start = start_seconds(start, w)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    log = log or (lambda line: None)
    if batch and forecast_error is not None and not forecast_error.validate().is_perfect:
        raise ValueError("run_controllers: batch: a batch runs with perfect forecasts; run controllers with "
                         "forecast errors one by one")
    kpis, results, extra, sets, diagnostics = {}, {}, {}, {}, {}
    records, kept = {}, {}
    for name, controller in controllers.items():
        ckpt, path = out / f"{name}.checkpoint.h5", out / f"{name}.h5"
        records[name] = _run_record(controller, plant, w, t_start, n_blocks, warm, label, forecast_error,
                                    forecast_seed)
        if force:
            ckpt.unlink(missing_ok=True)
        elif ckpt.exists() and not batch:
            done = _checkpoint_blocks(ckpt)
            if done is not None:
                log(f"resuming {controller.name} at block {done} of {warm + n_blocks}")
        elif path.exists():
            res = _kept(path, record=records[name], controller=controller, log=log)
            if res is not None:
                kept[name] = res
    todo = [name for name in controllers if name not in kept]
    ran, batch_ckpt = {}, out / f"batch_{digest(extra='|'.join(todo))[:12]}.checkpoint.h5"
    if batch and todo:
        if force:
            batch_ckpt.unlink(missing_ok=True)
        elif batch_ckpt.exists():
            done = _checkpoint_blocks(batch_ckpt)
            if done is not None:
                log(f"resuming the batch of {len(todo)} at block {done} of {warm + n_blocks}")
        ran = dict(zip(todo, run_closed_loops([controllers[n] for n in todo], plant, weather, start=start,
                                              n_blocks=n_blocks, warmup_blocks=warm, checkpoint=batch_ckpt,
                                              progress=progress)))
    for name, controller in controllers.items():
        ckpt, path, record = out / f"{name}.checkpoint.h5", out / f"{name}.h5", records[name]
        kept_run = name in kept
        if kept_run:
            res = kept[name]
        elif name in ran:
            res = ran[name]
        else:
            res = run_closed_loop(controller, plant, weather, start=start, n_blocks=n_blocks, warmup_blocks=warm,
                                  checkpoint=ckpt, progress=progress, forecast_error=forecast_error,
                                  forecast_seed=forecast_seed)
        k = control_kpis(res.trajectory)
        kpis[controller.name], results[controller.name] = k, res
        sets[controller.name] = res.admissible  # the controller's own (rule-based: ranges only) or the default
        extra[controller.name] = {"projected": res.n_projected, "fallback": res.n_fallback,
                                  ADMISSIBLE_COLUMN: admissible_label(sets[controller.name])}
        if not kept_run:
            res.trajectory.to_hdf5(path, attrs={"controller": controller.name, "weather": label,
                                                "precision": res.precision, "kpis": json.dumps(kpis_as_dict(k)),
                                                **plant.metadata(), "run": json.dumps(record)})
        if not kept_run or not (out / f"{name}.png").exists():
            plot_closed_loop(res.trajectory, out / f"{name}.png",
                             title=f"{controller.name} - {plant.name} - {label}")
        if isinstance(controller, (MpcController, JitMpcController)):  # its predictions beside the plant
            d = prediction_diagnostics(res.trajectory, horizon=int(controller.horizon),
                                       rho=float(controller.config.rho))
            if not kept_run or not (out / f"{name}_predictions.png").exists():
                plot_prediction_diagnostics(d, out / f"{name}_predictions.png",
                                            title=f"{controller.name} - {plant.name} - {label}")
            diagnostics[controller.name] = format_diagnostics(d)
        ckpt.unlink(missing_ok=True)
    if ran:
        batch_ckpt.unlink(missing_ok=True)
    first = calendar.to_datetime64(float(next(iter(results.values())).trajectory.start_s) - CONTROL_STEP_S,
                                   w.location.utc_offset_h)
    period = f"{label}, {calendar.days_text(days)} from {first} (local standard time)"
    precision = "/".join(sorted({r.precision for r in results.values()}))  # float32 KPIs differ a little
    table = with_kpi_legend(format_kpi_table(kpis, extra=extra,
                                             title=f"Closed loop on the {plant.name} in {precision}: {period}"),
                            admissible=sets)
    for name, text in diagnostics.items():
        table += f"\n\nPredictions of {name} against the plant (`<run>_predictions.png`):\n{text}"
    (out / "kpis.md").write_text(table + "\n")
    comparison = None
    if len(kpis) > 1:
        comparison = out / "controllers.png"
        plot_controller_comparison(kpis, comparison, title=f"Controllers on the {plant.name}: {period}")
    return ControllerRuns(kpis, results, table, comparison)


def _run_record(controller: Controller, plant: Plant, w, t_start: float, n_blocks: int, warmup_blocks: int,
               weather_label: str, forecast_error: ForecastError | None = None, forecast_seed: int = 0) -> dict:
    """What a finished run in `run_controllers` is compared by (written as its trajectory's attribute ``run``).

    Readable fields (controller, plant, weather, first block, blocks, warm-up, precision, jbc's version)
    and ``inputs_sha256``: a digest of the arrays and settings that identify the controller (its
    ``fingerprint()`` where it has one, as the runner's checkpoints), the plant (when it is a pytree)
    and the weather ``w``; with forecast errors (not perfect), also ``forecast_error``: their level, seed
    and a digest of their parameters (absent for perfect forecasts, as before forecast errors existed).
    """
    tree, text = controller.fingerprint() if hasattr(controller, "fingerprint") else (controller, "")
    trees = (tree, w) + ((plant,) if plant.resumable else ())
    admissible = getattr(controller, "admissible", None) or AdmissibleSet()
    record = {"controller": controller.name, "plant": plant.metadata(), "weather": weather_label,
              "start": str(calendar.to_datetime64(t_start, w.location.utc_offset_h)), "blocks": int(n_blocks),
              "warmup_blocks": int(warmup_blocks), "precision": str(jnp.result_type(float)), "jbc": __version__,
              "inputs_sha256": digest(*trees, extra=f"{type(controller).__name__}|{text}|{admissible}")}
    if forecast_error is not None and not forecast_error.is_perfect:
        record["forecast_error"] = {"level": forecast_error.level, "seed": int(forecast_seed),
                                    "sha256": digest(forecast_error)}
    return record


def _checkpoint_blocks(path: Path) -> int | None:
    """The blocks a checkpoint holds (``None`` where unreadable: the runner says why when it opens it)."""
    try:
        with h5py.File(path, "r") as f:
            return int(f.attrs["next_block"])
    except (OSError, KeyError, TypeError, ValueError):
        return None


def _kept(path: Path, record: dict, controller: Controller, log) -> ClosedLoopResult | None:
    """The finished run in ``path`` as a result, when its recorded inputs are ``record``; else ``None`` (said why)."""
    try:
        with h5py.File(path, "r") as f:
            old = json.loads(f["trajectory"].attrs["run"])
    except (OSError, KeyError, TypeError, ValueError):
        log(f"{controller.name}: {path} records no inputs to compare (written by an older jbc, or damaged); "
            "running it again")
        return None
    differ = [k for k in record if old.get(k) != record[k]]
    if differ:
        log(f"{controller.name}: {path} is a run of other inputs ({', '.join(differ)}); running it again")
        return None
    try:
        traj = Trajectory.from_hdf5(path)
    except ValueError as err:
        log(f"{controller.name}: {path} is unreadable ({err}); running it again")
        return None
    log(f"{controller.name}: done, kept ({path}, the same inputs)")
    # no end state is kept in the file
    return ClosedLoopResult.of_trajectory(traj, admissible=getattr(controller, "admissible", None) or AdmissibleSet())
