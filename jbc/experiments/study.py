"""The paper's study as cached stages (``jbc reproduce``): data, models, forecasts, closed loops, the report.

`study_stages(profile)` lists the stages (`jbc.experiments.pipeline`) of
one profile; `reproduce` runs them into a folder and writes ``REPORT.md``
beside the paper's values (`jbc.eval.report`). Stages, in order:

- ``weather``: the study's synthetic Barcelona weather, month by month;
- ``lssnl``: LSS-NL instances (`identify_lss_nl`, instance ``i`` from seed ``i``);
- ``encdec``: ENC-DEC instances trained under one `vmap` (`train_enc_dec_files`);
- ``forecast``: the January-April test set (shortened in ``quick``) and
  every model's one-hour and one-day errors (appendix B);
- ``rb19``, ``rb19_5``, ``rb20``, ``rb21``: the rule-based controllers in
  closed loop, one stage each (independent jobs for an executor);
- ``mpc_lssnl<i>``, ``mpc_enc_dec<i>``, ``mpc_oracle``: the MPC with each
  model (the first instances of each family, as the profile says) and the
  oracle, one stage each, so each is cached and resumed on its own;
- ``table``: Table 2 with the paper's rows, and the study's figures;
- ``mpc_<model>_fc<level>`` and ``uncertainty``: the first MPC of each
  family the profile names again under each forecast-error level
  (`jbc.sims.forecast_error.LEVELS`; the paper assumes perfect forecasts),
  and P and C against the level.

``Profile.plant`` ``"energyplus"`` runs every data set and closed loop on
the paper's building itself (`jbc.sims.energyplus.EnergyPlusPlant` on
``Apartments_heavy_th.idf``, IWEC Barcelona weather; `jbc.data.path`: run
``jbc data fetch`` first); the oracle is the JAX plant and runs on it only.

Profiles (`PROFILES`): ``quick`` shows every comparison of the study on
two CPU cores in about half an hour (fewer and smaller models, short
closed loops: `Profile` says which); ``full`` is the paper's set-up (five
instances per family, 59-day closed loops, the paper's ENC-DEC size, for
a GPU).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jbc._limits import POWER_MODEL
from jbc.experiments.pipeline import Stage, StageContext, code_version, plan, run_stages

__all__ = ["PAPER_TABLE2", "PROFILES", "Profile", "reproduce", "study_stages"]

#: The paper's Table 2: P (kW), P_th (kW), C (K), Delta (K), 1 February - 31 March, Barcelona.
PAPER_TABLE2 = {
    "RB 19": (4.81, 4.46, 1.35e-1, 2.97e-1), "RB 19.5": (5.13, 4.91, 3.48e-3, 5.19e-2),
    "RB 20": (5.41, 5.32, 0.0, 0.0), "RB 21": (6.01, 6.22, 0.0, 0.0),
    "LSS-NL1": (3.61, 3.41, 3.21e-2, 1.86e-1), "LSS-NL2": (3.94, 3.95, 1.93e-2, 2.40e-1),
    "LSS-NL3": (3.74, 3.63, 4.7e-3, 2.42e-1), "LSS-NL4": (3.62, 3.56, 1.05e-1, 2.46e-1),
    "LSS-NL5": (3.92, 3.62, 5.11e-2, 2.23e-1),
    "ENC-DEC1": (4.03, 3.92, 1.16e-2, 1.50e-1), "ENC-DEC2": (4.04, 3.91, 1.11e-2, 1.57e-1),
    "ENC-DEC3": (4.32, 4.08, 3.84e-3, 9.37e-2), "ENC-DEC4": (4.42, 4.30, 2.44e-2, 1.76e-1),
    "ENC-DEC5": (4.25, 4.07, 1.95e-2, 1.61e-1),
}


@dataclass(frozen=True)
class Profile:
    """The sizes and settings of one run of the study (every field is part of the stages' keys).

    Attributes:
      name: ``"quick"`` or ``"full"`` (or a user's own).
      plant: ``"jax"`` (the JAX plant on synthetic weather) or ``"energyplus"`` (module docstring).
      weather_seed: the synthetic Barcelona weather of the closed loops (the paper's 2017 stand-in).
      lssnl_points: multisine samples of each LSS-NL instance, one per instance (paper: 4000, 4000,
        2000, 2000, 750); instance ``i`` from seed ``i``.
      ridge_data, ridge_points, ridge_mean, memory: the LSS-NL power model's data (held-setpoint samples:
        by default each instance's ``lssnl_points``), prior mean and memory (`identify_lss_nl`).
      encdec_instances, encdec_config, encdec_years, encdec_iterations, encdec_learning_rate, encdec_n_past:
        ENC-DEC instances, size (``"small"``/``"paper"``), training years, iterations, Adam's rate and
        encoder length (paper: 5, ``"paper"``, 7 years, 3e4-8e4 iterations, 1e-4, 96 blocks).
      test_stop: the test set runs from 1 January to this day (paper: ``"05-01"``).
      start, days, warmup_days: the closed loops' first recorded day, recorded days and closed-loop
        warm-up days before it (paper: ``"02-01"``, 59).
      mpc_lssnl, mpc_encdec: how many instances of each family run in closed loop (the first ones).
      oracle: whether the oracle MPC runs.
      lssnl_mpc, encdec_mpc, oracle_mpc: `mpc_controller` / `oracle_controller` keyword arguments per
        family (back-off, curvature, QP budget, the online power bias) over the family's
        `jbc.experiments.mpc_runs.SETTINGS`.
      uncertainty_families, uncertainty_levels, uncertainty_seed: the families (``"LSS-NL"``,
        ``"ENC-DEC"``) whose first MPC runs again under each forecast-error level, the levels, and the
        errors' seed.
    """

    name: str
    plant: str = "jax"
    weather_seed: int = 0
    lssnl_points: tuple[int, ...] = (4000, 4000, 2000, 2000, 750)
    ridge_data: str = POWER_MODEL["ridge_data"]
    ridge_points: int | None = None
    ridge_mean: str = POWER_MODEL["ridge_mean"]
    memory: tuple[float, ...] = POWER_MODEL["memory"]
    encdec_instances: int = 5
    encdec_config: str = "paper"
    encdec_years: int = 7
    encdec_iterations: int = 80_000
    encdec_learning_rate: float = 1e-4
    encdec_n_past: int = 96
    test_stop: str = "05-01"
    start: str = "02-01"
    days: float = 59.0
    warmup_days: float = 7.0
    mpc_lssnl: int = 5
    mpc_encdec: int = 5
    oracle: bool = True
    lssnl_mpc: dict = dataclasses.field(default_factory=dict)
    encdec_mpc: dict = dataclasses.field(default_factory=dict)
    oracle_mpc: dict = dataclasses.field(default_factory=dict)
    uncertainty_families: tuple[str, ...] = ("LSS-NL", "ENC-DEC")
    uncertainty_levels: tuple[str, ...] = ("low", "medium", "high")
    uncertainty_seed: int = 0

    @property
    def lssnl_instances(self) -> int:
        return len(self.lssnl_points)

    def __post_init__(self) -> None:
        if self.plant not in ("jax", "energyplus"):
            raise ValueError(f"Profile {self.name}: plant: expected 'jax' or 'energyplus', got {self.plant!r}")
        if self.plant == "energyplus" and self.oracle:
            raise ValueError(f"Profile {self.name}: oracle: the oracle is the JAX plant; on plant 'energyplus' "
                             "expected oracle=False")
        object.__setattr__(self, "lssnl_points", tuple(int(n) for n in self.lssnl_points))
        if self.lssnl_instances + self.encdec_instances < 1:
            raise ValueError(f"Profile {self.name}: lssnl_points / encdec_instances: expected at least one "
                             "model, got none")
        for name in ("uncertainty_families", "uncertainty_levels"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        bad = [f for f in self.uncertainty_families if f not in ("LSS-NL", "ENC-DEC")
               or not (self.mpc_lssnl if f == "LSS-NL" else self.mpc_encdec)]
        if bad:
            raise ValueError(f"Profile {self.name}: uncertainty_families: expected families with an MPC in the "
                             f"profile ('LSS-NL', 'ENC-DEC'), got {bad}")
        from jbc.sims.forecast_error import LEVELS

        bad = [lv for lv in self.uncertainty_levels if lv not in LEVELS or lv == "perfect"]
        if bad:
            raise ValueError(f"Profile {self.name}: uncertainty_levels: expected levels among "
                             f"{[lv for lv in LEVELS if lv != 'perfect']} (perfect is the main run), got {bad}")
        if self.mpc_lssnl > self.lssnl_instances or self.mpc_encdec > self.encdec_instances:
            raise ValueError(f"Profile {self.name}: mpc_lssnl / mpc_encdec: expected at most the instances "
                             f"identified ({self.lssnl_instances} / {self.encdec_instances}), got "
                             f"{self.mpc_lssnl} / {self.mpc_encdec}")

    def options(self) -> dict:
        return dataclasses.asdict(self)


PROFILES = {
    "full": Profile("full"),
    # about half an hour on two CPU cores: two models per family (one of each in closed loop), the small
    # ENC-DEC on a year of data, a January test set, two recorded days of closed loop after one
    "quick": Profile("quick", lssnl_points=(2000, 750), encdec_instances=2, encdec_config="small",
                     encdec_years=1, encdec_iterations=1500, encdec_learning_rate=1e-3, encdec_n_past=48,
                     test_stop="02-01", days=2.0, warmup_days=1.0, mpc_lssnl=1, mpc_encdec=1,
                     encdec_mpc={"max_iter": 6}, oracle_mpc={"max_iter": 4},
                     uncertainty_families=("LSS-NL",)),
}


IDF, EPW = "Apartments_heavy_th.idf", "ESP_Barcelona.081810_IWEC.epw"  # the paper's building and weather


def _weather(profile: Profile):
    """The closed loops' weather: seeded synthetic Barcelona, or the IWEC file EnergyPlus reads."""
    if profile.plant == "energyplus":
        from jbc import data

        return data.path(EPW)
    from jbc.sims.weather import synthetic_weather

    return synthetic_weather("barcelona", seed=profile.weather_seed, years=1)


def _data_weather(profile: Profile):
    """The data sets' weather: ``None`` (each set's own seeded synthetic default) or the IWEC file."""
    return _weather(profile) if profile.plant == "energyplus" else None


def _weather_label(profile: Profile) -> str:
    return "IWEC Barcelona" if profile.plant == "energyplus" else f"synthetic Barcelona seed {profile.weather_seed}"


@contextlib.contextmanager
def _plant(profile: Profile):
    """The profile's plant, closed when the block ends (EnergyPlus runs in a worker process)."""
    if profile.plant == "energyplus":
        from jbc import data
        from jbc.sims.energyplus import EnergyPlusPlant

        with EnergyPlusPlant(data.path(IDF)) as ep:
            yield ep
    else:
        from jbc.sims.plant import JaxPlant

        yield JaxPlant()


# -- stages ---------------------------------------------------------------------------------------------


def _run_weather(profile: Profile, ctx: StageContext) -> dict:
    from jbc.eval.weather_report import format_monthly_summary, monthly_summary, plot_weather
    from jbc.sims import pv
    from jbc.sims.plant.jax_plant import as_weather

    w = as_weather(_weather(profile))
    rows = monthly_summary(w, pv.pv_power(pv.PAPER_PV, w))
    (ctx.folder / "weather.md").write_text(format_monthly_summary(rows, title=_weather_label(profile)) + "\n")
    plot_weather(w, rows, ctx.folder / "weather.png", title=_weather_label(profile))
    feb_mar = [r for r in rows if r.month in (2, 3)]
    return {"t_mean_feb_mar": float(np.mean([r.t_mean for r in feb_mar])),
            "figure": "weather/weather.png", "table": "weather/weather.md"}


def _stage_weather(profile: Profile):
    return Stage("weather", functools.partial(_run_weather, profile), _plant_options(profile),
                 estimate_s=10, description="the study's weather, month by month")


def _run_lssnl(profile: Profile, ctx: StageContext) -> dict:
    from jbc.experiments.identification import identify_lss_nl

    files = {}
    for i, points in enumerate(profile.lssnl_points, 1):
        path = ctx.folder / f"lssnl{i}.h5"
        if not path.exists():  # a resumed stage keeps the instances already written (atomically)
            with _plant(profile) as plant:
                identify_lss_nl(points, i, out=path, plant=plant, weather=_data_weather(profile),
                                ridge_data=profile.ridge_data, ridge_points=profile.ridge_points,
                                ridge_mean=profile.ridge_mean, memory=profile.memory,
                                progress=ctx.progress)
        files[f"LSS-NL{i}"] = path.name
    return {"files": files}


def _stage_lssnl(profile: Profile):
    opts = {k: getattr(profile, k) for k in ("lssnl_points", "ridge_data", "ridge_points", "ridge_mean", "memory")}
    opts |= _plant_options(profile)
    estimate = sum(25.0 * max(1.0, n / 2000) for n in profile.lssnl_points)
    return Stage("lssnl", functools.partial(_run_lssnl, profile), opts, estimate_s=estimate,
                 description=f"{profile.lssnl_instances} LSS-NL instances")


def _run_encdec(profile: Profile, ctx: StageContext) -> dict:
    from jbc.experiments.identification import train_enc_dec_files
    from jbc.models.enc_dec_training import TrainSettings

    settings = TrainSettings(iterations=profile.encdec_iterations, learning_rate=profile.encdec_learning_rate)
    with _plant(profile) as plant:
        done = train_enc_dec_files(ctx.folder, config=profile.encdec_config, instances=profile.encdec_instances,
                                   years=profile.encdec_years, n_past=profile.encdec_n_past, settings=settings,
                                   plant=plant, weather=_data_weather(profile), progress=ctx.progress)
    return {"files": {f"ENC-DEC{i}": Path(p).name for i, p in enumerate(done.paths, 1)},
            "iterations": int(done.trained.iterations), "stopped": str(done.trained.stopped),
            "windows_per_s": float(done.trained.windows_per_s), "figure": "encdec/training.png"}


def _stage_encdec(profile: Profile):
    opts = {k: getattr(profile, k) for k in ("encdec_instances", "encdec_config", "encdec_years",
                                             "encdec_iterations", "encdec_learning_rate", "encdec_n_past")}
    opts |= _plant_options(profile)
    per_it = 0.2 if profile.encdec_config == "small" else 4.0  # s per iteration of all instances, 2 cores
    estimate = 60.0 * profile.encdec_years + per_it * profile.encdec_iterations * profile.encdec_instances / 2
    return Stage("encdec", functools.partial(_run_encdec, profile), opts, estimate_s=estimate,
                 description=f"{profile.encdec_instances} ENC-DEC instances")


def _model_paths(ctx: StageContext) -> dict[str, Path]:
    return {label: r.folder / name for r in ctx.upstream.values() for label, name in r.summary["files"].items()}


def _run_forecast(profile: Profile, ctx: StageContext) -> dict:
    from jbc.eval.forecast import WINDOWS, format_forecast_table, plot_error_distributions
    from jbc.eval.report import plot_smrae
    from jbc.experiments import datasets
    from jbc.experiments.identification import PAPER_ENCDEC, PAPER_LSSNL, evaluate_files

    test_path = ctx.folder / "test_set.h5"
    if test_path.exists():
        test, _ = datasets.load_dataset(test_path)
    else:
        with _plant(profile) as plant:
            test, meta = datasets.test_set(0, stop=profile.test_stop, plant=plant, weather=_data_weather(profile),
                                           progress=ctx.progress)
        datasets.save_dataset(test, test_path, **meta)
    paths = _model_paths(ctx)
    results = evaluate_files(list(paths.values()), test)
    labels = dict(zip(results, paths))  # the file stems, in order, to the study's names
    results = {labels[k]: v for k, v in results.items()}
    tables = []
    for window in WINDOWS:
        ref = {**PAPER_LSSNL[window], **PAPER_ENCDEC[window]}
        tables.append(format_forecast_table(results, window, title=f"{window} ahead", reference=ref))
        plot_error_distributions(results, ctx.folder / f"errors_{window.replace(' ', '_')}.png", window=window,
                                 title=f"forecast errors {window} ahead, test set to {profile.test_stop}")
    (ctx.folder / "forecast.md").write_text("\n\n".join(tables) + "\n")
    plot_smrae(results, ctx.folder / "smrae.png")
    return {"errors": {name: {w: [float(e.mae_t), float(e.mae_p), float(e.smrae_t), float(e.smrae_p)]
                              for w, e in r.items()} for name, r in results.items()},
            "test_blocks": int(test.n_steps)}


def _stage_forecast(profile: Profile):
    return Stage("forecast", functools.partial(_run_forecast, profile),
                 {"test_stop": profile.test_stop} | _plant_options(profile),
                 needs=_model_stages(profile),
                 estimate_s=30.0 + 15.0 * (profile.lssnl_instances + profile.encdec_instances),
                 description="forecast errors on the test set")


def _model_stages(profile: Profile) -> tuple[str, ...]:
    return ("lssnl",) * bool(profile.lssnl_instances) + ("encdec",) * bool(profile.encdec_instances)


def _plant_options(profile: Profile) -> dict:
    """What the plant and the weather add to a stage's options (nothing for the JAX plant's defaults)."""
    return {"seed": profile.weather_seed} if profile.plant == "jax" else {"plant": profile.plant}


def _loop_options(profile: Profile) -> dict:
    return {"weather_seed": profile.weather_seed, "start": profile.start, "days": profile.days,
            "warmup_days": profile.warmup_days} | ({} if profile.plant == "jax" else {"plant": profile.plant})


def _run_summary(runs) -> dict:
    from jbc.eval.kpi import kpis_as_dict

    out = {}
    for name, res in runs.results.items():
        tr = res.trajectory
        row = {"kpis": kpis_as_dict(runs.kpis[name]), "fallback": int(res.n_fallback),
               "projected": int(res.n_projected)}
        if "iterations" in tr.channels and np.any(np.asarray(tr["iterations"]) > 0):  # a solver's records
            row["median_step_s"] = float(np.median(np.asarray(tr["solve_time_s"])))
            status = np.asarray(tr["solver_status"]).astype(int)
            row["solver_status"] = {str(s): int(n) for s, n in zip(*np.unique(status, return_counts=True))}
            if "predicted_p_el" in tr.channels:  # an MPC's per-step predictions: its model's biases in the loop
                from jbc.eval.diagnostics import prediction_diagnostics

                d = prediction_diagnostics(tr)
                row["p_el_bias_kw"], row["t_zone_bias_k"] = d.p_el_bias, d.t_zone_bias
        out[name] = row
    return out


#: The paper's four rule-based controllers, one stage each (`jbc.control.rule_based.RULE_BASED`'s keys).
RB_STAGES = ("rb19", "rb19_5", "rb20", "rb21")


def _run_rule_based(profile: Profile, key: str, ctx: StageContext) -> dict:
    from jbc.control.rule_based import RULE_BASED
    from jbc.experiments.closed_loops import run_controllers

    controller = RULE_BASED[key]
    with _plant(profile) as plant:
        runs = run_controllers({key: controller}, plant, _weather(profile), start=profile.start,
                               days=profile.days, warmup_days=profile.warmup_days, out=ctx.folder,
                               weather_label=_weather_label(profile), log=ctx.log, progress=ctx.progress)
    return {"runs": _run_summary(runs), "files": {controller.name: f"{key}.h5"}}


def _stage_rule_based(profile: Profile, key: str):
    from jbc.control.rule_based import RULE_BASED

    name = RULE_BASED[key].name
    step_s = 0.02 if profile.plant == "jax" else 0.5
    return Stage(key, functools.partial(_run_rule_based, profile, key), _loop_options(profile),
                 estimate_s=10.0 + step_s * 96 * (profile.days + profile.warmup_days),
                 description=f"{name} in closed loop")


def _family_settings(profile: Profile, family: str) -> tuple[str, dict]:
    """The model stage and the MPC settings of ``family`` (``"LSS-NL"`` or ``"ENC-DEC"``)."""
    return ("lssnl", profile.lssnl_mpc) if family == "LSS-NL" else ("encdec", profile.encdec_mpc)


def _run_mpc(profile: Profile, family: str, i: int, level: str, ctx: StageContext) -> dict:
    from jbc.experiments.closed_loops import run_controllers
    from jbc.experiments.mpc_runs import mpc_controller
    from jbc.sims.forecast_error import LEVELS

    upstream, settings = _family_settings(profile, family)
    model = ctx.upstream[upstream].folder / ctx.upstream[upstream].summary["files"][f"{family}{i}"]
    seed = profile.uncertainty_seed
    label, controller = mpc_controller(model, **settings, forecast_error=level, forecast_seed=seed,
                                       name=f"{family}{i}" + ("" if level == "perfect" else f" ({level} forecast errors)"))
    with _plant(profile) as plant:
        runs = run_controllers({label: controller}, plant, _weather(profile), start=profile.start,
                               days=profile.days, warmup_days=profile.warmup_days, out=ctx.folder,
                               weather_label=_weather_label(profile), log=ctx.log, progress=ctx.progress,
                               forecast_error=LEVELS[level], forecast_seed=seed)
    return {"runs": _run_summary(runs), "files": {controller.name: f"{label}.h5"}, "level": level,
            "family": family}


def _mpc_name(family: str, i: int, level: str = "perfect") -> str:
    return (f"mpc_{'lssnl' if family == 'LSS-NL' else 'enc_dec'}{i}"
            + ("" if level == "perfect" else f"_fc{level}"))


def _stage_mpc(profile: Profile, family: str, i: int, level: str = "perfect"):
    upstream, settings = _family_settings(profile, family)
    step_s = (0.5 if family == "LSS-NL" else 2.0) + (0.0 if profile.plant == "jax" else 0.5)
    opts = {**_loop_options(profile), "mpc": settings}
    if level != "perfect":
        opts |= {"forecast_error": level, "forecast_seed": profile.uncertainty_seed}
    return Stage(_mpc_name(family, i, level), functools.partial(_run_mpc, profile, family, i, level), opts,
                 needs=(upstream,), estimate_s=step_s * 96 * (profile.days + profile.warmup_days),
                 description=f"MPC with {family}{i}" + ("" if level == "perfect" else f", {level} forecast errors"))


def _uncertainty_stages(profile: Profile) -> list[str]:
    return [_mpc_name(f, 1, lv) for f in profile.uncertainty_families for lv in profile.uncertainty_levels]


def _run_uncertainty(profile: Profile, ctx: StageContext) -> dict:
    from jbc.eval.report import plot_uncertainty

    rows = {}
    for f in profile.uncertainty_families:
        perfect = ctx.upstream[_mpc_name(f, 1)].summary["runs"]
        rows[f] = {"perfect": next(iter(perfect.values()))["kpis"]}
        for lv in profile.uncertainty_levels:
            rows[f][lv] = next(iter(ctx.upstream[_mpc_name(f, 1, lv)].summary["runs"].values()))["kpis"]
    plot_uncertainty(rows, ctx.folder / "uncertainty.png", title=f"MPC under forecast errors, {profile.days:g} "
                                                                 f"days from {profile.start}")
    return {"rows": rows, "figure": "uncertainty/uncertainty.png"}


def _stage_uncertainty(profile: Profile):
    needs = tuple(_mpc_name(f, 1) for f in profile.uncertainty_families) + tuple(_uncertainty_stages(profile))
    return Stage("uncertainty", functools.partial(_run_uncertainty, profile), {}, needs=needs, estimate_s=5,
                 description="P and C against the forecast-error level")


def _run_oracle(profile: Profile, ctx: StageContext) -> dict:
    from jbc.experiments.closed_loops import run_controllers
    from jbc.experiments.mpc_runs import oracle_controller
    from jbc.sims.plant import JaxPlant

    plant, w = JaxPlant(), _weather(profile)
    label, controller = oracle_controller(plant, w, start=profile.start, days=profile.days,
                                          warmup_days=profile.warmup_days, **profile.oracle_mpc, name="oracle")
    runs = run_controllers({label: controller}, plant, w, start=profile.start, days=profile.days,
                           warmup_days=profile.warmup_days, out=ctx.folder,
                           weather_label=_weather_label(profile), log=ctx.log, progress=ctx.progress)
    return {"runs": _run_summary(runs), "files": {"oracle": f"{label}.h5"}}


def _stage_oracle(profile: Profile):
    return Stage("mpc_oracle", functools.partial(_run_oracle, profile),
                 {**_loop_options(profile), "mpc": profile.oracle_mpc},
                 estimate_s=2.5 * 96 * (profile.days + profile.warmup_days), description="the oracle MPC")


def _loop_stages(profile: Profile) -> list[str]:
    return (list(RB_STAGES) + (["mpc_oracle"] if profile.oracle else [])
            + [f"mpc_lssnl{i}" for i in range(1, profile.mpc_lssnl + 1)]
            + [f"mpc_enc_dec{i}" for i in range(1, profile.mpc_encdec + 1)])


def _run_table(profile: Profile, ctx: StageContext) -> dict:
    from jbc.eval.report import closed_loop_figures, format_table2

    loops = _loop_stages(profile)
    rows = {name: row for s in loops for name, row in ctx.upstream[s].summary["runs"].items()}
    files = {name: ctx.upstream[s].folder / f for s in loops
             for name, f in ctx.upstream[s].summary["files"].items()}
    (ctx.folder / "table2.md").write_text(format_table2(rows, PAPER_TABLE2) + "\n")
    figures = closed_loop_figures(rows, files, ctx.folder, period=f"{profile.days:g} days from {profile.start}")
    return {"rows": rows, "figures": [f"table/{p.name}" for p in figures]}


def _stage_table(profile: Profile):
    return Stage("table", functools.partial(_run_table, profile), {}, needs=tuple(_loop_stages(profile)),
                 estimate_s=20, description="Table 2 and its figures")


def study_stages(profile: Profile) -> list[Stage]:
    """The stages of ``profile``, in the order they run (module docstring)."""
    stages = ([_stage_weather(profile)] + [_stage_lssnl(profile)] * bool(profile.lssnl_instances)
              + [_stage_encdec(profile)] * bool(profile.encdec_instances)
              + [_stage_forecast(profile)] + [_stage_rule_based(profile, k) for k in RB_STAGES])
    if profile.oracle:
        stages.append(_stage_oracle(profile))
    stages += [_stage_mpc(profile, "LSS-NL", i) for i in range(1, profile.mpc_lssnl + 1)]
    stages += [_stage_mpc(profile, "ENC-DEC", i) for i in range(1, profile.mpc_encdec + 1)]
    stages.append(_stage_table(profile))
    if profile.uncertainty_families:
        stages += [_stage_mpc(profile, f, 1, lv) for f in profile.uncertainty_families
                   for lv in profile.uncertainty_levels]
        stages.append(_stage_uncertainty(profile))
    return stages


def reproduce(profile: str | Profile = "quick", out: str | Path = "out", *, dry_run: bool = False,
              force=(), progress: bool = False, log=print, executor=None) -> dict:
    """Run the study of ``profile`` into ``out`` and write ``out/REPORT.md``.

    ``executor``: ``None`` (default) runs one stage after another in this process (with progress bars);
    ``"local"`` (a process pool), a Dask scheduler address or a ``dask.distributed.Client`` runs the
    independent stages at once (`jbc.experiments.pipeline.run_stages`), with the same results.

    Returns ``{"plan": ...}`` (`jbc.experiments.pipeline.plan`) with ``dry_run``, else
    ``{"results": {stage: StageResult}, "report": Path, "wall_s": float}``.
    """
    from jbc.eval.report import write_report

    if isinstance(profile, str):
        if profile not in PROFILES:
            raise ValueError(f"profile: expected one of {sorted(PROFILES)}, got {profile!r}")
        profile = PROFILES[profile]
    stages = study_stages(profile)
    out = Path(out)
    code = code_version()
    if dry_run:
        return {"plan": plan(stages, out, code=code)}
    out.mkdir(parents=True, exist_ok=True)
    (out / "profile.json").write_text(json.dumps(profile.options(), indent=1, sort_keys=True) + "\n")
    tic = time.perf_counter()
    results = run_stages(stages, out, force=force, progress=progress, log=log, code=code, executor=executor)
    wall = time.perf_counter() - tic
    import jax

    machine = (f"{platform.machine()}, {platform.system()}, {os.cpu_count()} CPU cores, JAX on "
               f"{jax.default_backend()} ({len(jax.devices())} device(s)), Python {platform.python_version()}")
    report = write_report(out, profile, results, code=code, machine=machine, wall_s=wall,
                          descriptions={s.name: s.description for s in stages})
    return {"results": results, "report": report, "wall_s": wall}
