"""Weather input: the `Weather` pytree, EPW files, resampling, synthetic Barcelona."""

from jbc.sims.weather.core import BARCELONA, Location, Weather
from jbc.sims.weather.epw import read_epw, write_epw
from jbc.sims.weather.resampling import resample
from jbc.sims.weather.synthetic import synthetic_weather

__all__ = ["BARCELONA", "Location", "Weather", "read_epw", "resample", "synthetic_weather", "write_epw"]
