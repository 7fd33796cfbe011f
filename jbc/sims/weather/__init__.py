"""Weather input: the `Weather` pytree, EPW files, resampling, synthetic Barcelona."""

from jbc.sims.weather.core import BARCELONA, Location, Weather
from jbc.sims.weather.resample import resample

__all__ = ["BARCELONA", "Location", "Weather", "resample"]
