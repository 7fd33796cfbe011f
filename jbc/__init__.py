"""jbc: JAX building control.

A differentiable residential building, predictive models identified from
its data, and model-predictive control, after Schubnel et al. (2020),
"State space models for building control: how deep should you go?".
The library never changes JAX's configuration: turn float64 on in your
entry point (``jax.config.update("jax_enable_x64", True)``).

One door per role: a `Plant` (`JaxPlant`, `jbc.sims.energyplus.EnergyPlusPlant`),
a `Predictor` (`LssNl`), a `Controller` (`RuleBased`), one closed loop
(`run_closed_loop`, and `rollout` as a pure scan). Subpackages: `sims`,
`models`, `control`, `eval`, `experiments`. This file only re-exports, and
lazily (PEP 562): ``import jbc`` is cheap and imports JAX only when a name
below is first used, so ``jbc --help`` starts at once.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__version__ = "0.1.0"

# where each public name lives
_SOURCES = {
    "jbc.signals": ("CHANNELS", "CONTROLS", "DISTURBANCES", "MODEL_INPUTS", "OUTPUTS", "Trajectory"),
    "jbc.pytree": ("Struct", "static_field"),
    "jbc.constraints": ("SAFE_ACTION", "AdmissibleSet", "check_controls"),
    "jbc.sims.interface": ("Episode", "Plant"),
    "jbc.sims.plant": ("JaxPlant", "PlantParams", "default_params", "energyplus_params"),
    "jbc.sims.pv": ("ENERGYPLUS_PV", "PAPER_PV", "PVSystem", "pv_power"),
    "jbc.sims.solar": ("poa_irradiance", "solar_position"),
    "jbc.sims.weather": ("BARCELONA", "Location", "Weather", "read_epw", "synthetic_weather", "write_epw"),
    "jbc.models": ("LssNl", "Predictor", "fit_lss_nl", "load_lss_nl", "save_lss_nl"),
    "jbc.solvers": ("MpcConfig", "MpcProblem", "SqpSettings"),
    "jbc.control": ("RULE_BASED", "ClosedLoopResult", "Controller", "HeatingCurve", "MpcController", "RuleBased",
                    "Status", "StepInfo", "rollout", "rule_based", "run_closed_loop"),
    "jbc.eval": ("ControlKPIs", "ForecastErrors", "control_kpis", "evaluate_models", "forecast_errors"),
}
_MODULE_OF = {name: module for module, names in _SOURCES.items() for name in names}
_SUBMODULES = ("calendar", "cli", "constraints", "control", "eval", "experiments", "models", "pytree", "signals",
               "sims", "solvers", "status")

__all__ = [
    "AdmissibleSet",
    "BARCELONA",
    "CHANNELS",
    "CONTROLS",
    "ClosedLoopResult",
    "ControlKPIs",
    "Controller",
    "DISTURBANCES",
    "ENERGYPLUS_PV",
    "Episode",
    "ForecastErrors",
    "HeatingCurve",
    "JaxPlant",
    "Location",
    "LssNl",
    "MODEL_INPUTS",
    "MpcConfig",
    "MpcController",
    "MpcProblem",
    "OUTPUTS",
    "PAPER_PV",
    "PVSystem",
    "Plant",
    "PlantParams",
    "Predictor",
    "RULE_BASED",
    "RuleBased",
    "SAFE_ACTION",
    "SqpSettings",
    "Status",
    "StepInfo",
    "Struct",
    "Trajectory",
    "Weather",
    "check_controls",
    "control_kpis",
    "default_params",
    "energyplus_params",
    "evaluate_models",
    "fit_lss_nl",
    "forecast_errors",
    "load_lss_nl",
    "poa_irradiance",
    "pv_power",
    "read_epw",
    "rollout",
    "rule_based",
    "run_closed_loop",
    "save_lss_nl",
    "solar_position",
    "static_field",
    "synthetic_weather",
    "write_epw",
]


def __getattr__(name: str):
    module = _MODULE_OF.get(name)
    if module is not None:
        value = getattr(importlib.import_module(module), name)
        globals()[name] = value  # once imported, a plain attribute
        return value
    if name in _SUBMODULES:
        return importlib.import_module(f"jbc.{name}")
    raise AttributeError(f"module 'jbc' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:  # what static tools see: the same names, imported eagerly
    from jbc.constraints import SAFE_ACTION, AdmissibleSet, check_controls
    from jbc.control import (RULE_BASED, ClosedLoopResult, Controller, HeatingCurve, MpcController, RuleBased,
                             Status, StepInfo, rollout, rule_based, run_closed_loop)
    from jbc.eval import ControlKPIs, ForecastErrors, control_kpis, evaluate_models, forecast_errors
    from jbc.models import LssNl, Predictor, fit_lss_nl, load_lss_nl, save_lss_nl
    from jbc.pytree import Struct, static_field
    from jbc.solvers import MpcConfig, MpcProblem, SqpSettings
    from jbc.signals import CHANNELS, CONTROLS, DISTURBANCES, MODEL_INPUTS, OUTPUTS, Trajectory
    from jbc.sims.interface import Episode, Plant
    from jbc.sims.plant import JaxPlant, PlantParams, default_params, energyplus_params
    from jbc.sims.pv import ENERGYPLUS_PV, PAPER_PV, PVSystem, pv_power
    from jbc.sims.solar import poa_irradiance, solar_position
    from jbc.sims.weather import BARCELONA, Location, Weather, read_epw, synthetic_weather, write_epw
