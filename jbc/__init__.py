"""jbc: JAX building control.

A differentiable residential building, predictive models identified from
its data, and model-predictive control, after Schubnel et al. (2020),
"State space models for building control: how deep should you go?".
The library never changes JAX's configuration: turn float64 on in your
entry point (``jax.config.update("jax_enable_x64", True)``).
"""

from jbc.signals import CHANNELS, CONTROLS, DISTURBANCES, MODEL_INPUTS, OUTPUTS, Trajectory
from jbc.sims.pv import ENERGYPLUS_PV, PAPER_PV, PVSystem, pv_power
from jbc.sims.solar import poa_irradiance, solar_position
from jbc.sims.weather import BARCELONA, Location, Weather, read_epw, synthetic_weather, write_epw

__version__ = "0.1.0"

__all__ = [
    "BARCELONA",
    "CHANNELS",
    "CONTROLS",
    "DISTURBANCES",
    "ENERGYPLUS_PV",
    "Location",
    "MODEL_INPUTS",
    "OUTPUTS",
    "PAPER_PV",
    "PVSystem",
    "Trajectory",
    "Weather",
    "poa_irradiance",
    "pv_power",
    "read_epw",
    "solar_position",
    "synthetic_weather",
    "write_epw",
]
