"""EnergyPlus as a second plant of jbc (optional extra: ``pip install ".[energyplus]"``
in a checkout, ``pip install "jbc[energyplus]"`` otherwise).

`idf` reads and writes IDF text, `upgrade` turns the published EnergyPlus
9.5 model into 25.2 input, `mapping` says which schedules and variables
stand for jbc's channels, `plant` steps EnergyPlus block by block in a
worker process (`engine`).
"""

from jbc.sims.energyplus.idf import Idf, IdfObject
from jbc.sims.energyplus.mapping import Mapping, load_mapping
from jbc.sims.energyplus.plant import (
    ENERGYPLUS_VERSION,
    EnergyPlusError,
    EnergyPlusPlant,
    EnergyPlusWarning,
    energyplus_available,
    prepare_model,
)
from jbc.sims.energyplus.upgrade import upgrade_file, upgrade_idf

__all__ = [
    "ENERGYPLUS_VERSION",
    "EnergyPlusError",
    "EnergyPlusPlant",
    "EnergyPlusWarning",
    "Idf",
    "IdfObject",
    "Mapping",
    "energyplus_available",
    "load_mapping",
    "prepare_model",
    "upgrade_file",
    "upgrade_idf",
]
