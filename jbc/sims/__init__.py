"""The plants and their inputs: the plant role, the JAX plant, weather, solar geometry, PV, excitations.

A leaf of the package: nothing here imports `jbc.control`, `jbc.eval`,
`jbc.experiments` or the CLI. The EnergyPlus plant is `jbc.sims.energyplus`
(optional extra). This file only re-exports.
"""

from jbc.sims.interface import CONTROL_STEP_S, FORECAST_CHANNELS, Episode, Plant
from jbc.sims.plant import JaxPlant, PlantParams, PlantState, default_params, energyplus_params

__all__ = [
    "CONTROL_STEP_S",
    "Episode",
    "FORECAST_CHANNELS",
    "JaxPlant",
    "Plant",
    "PlantParams",
    "PlantState",
    "default_params",
    "energyplus_params",
]
