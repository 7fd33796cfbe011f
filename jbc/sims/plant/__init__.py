"""The JAX re-creation of the paper's EnergyPlus building (Energym "Apartments").

Eight zones on four floors, fan coils on a heat-pump loop, four stratified
hot-water tanks, schedules and PV. Modules: `params` (every default and its
source), `loads` (IDF schedules), `drivers` (exogenous inputs per step),
`envelope`, `fancoils`, `heatpump`, `tanks`, `switching` (the physics),
`core` (state, step, advance, simulate), `outputs` (channels),
`jax_plant` (`JaxPlant`: the plant role of `jbc.sims.interface.Plant`),
`fidelity` (running like an EnergyPlus trace).

What the entry points check (``ValueError`` naming the field):

- `step`, `advance`, `simulate`, `simulate_chunked`, `JaxPlant.advance`:
  shapes of the controls and the drivers always, under ``jit`` too (at
  trace time); setpoint ranges where the controls are concrete. Under
  ``jit`` a non-finite setpoint makes the block's values and state NaN.
- `Drivers` (and so `make_drivers`): shapes, finite values and ranges at
  construction; `make_drivers` also checks its `PlantParams` and weather.
- `JaxPlant.reset` / `simulate`: the weather's coverage and grid.
- The closed-loop runner (`jbc.control.runner`) checks every action before
  the plant sees it (a bad one is recorded as `Status.ERROR`).
"""

from jbc.sims.plant.core import (
    PlantState,
    advance,
    initial_state,
    prepare,
    simulate,
    simulate_chunked,
    step,
    stored_heat_j,
)
from jbc.sims.plant.drivers import (
    BLOCK_CHANNELS,
    CONTROL_STEP_S,
    PLANT_STEP_S,
    SUBSTEPS,
    Drivers,
    drivers_to_blocks,
    make_drivers,
)
from jbc.sims.plant.jax_plant import JaxPlant
from jbc.sims.plant.outputs import DIAGNOSTICS, PLANT_CHANNELS, PLANT_UNITS, StepOut
from jbc.sims.plant.params import (
    EnvelopeParams,
    FanCoilParams,
    GainParams,
    GroundParams,
    HeatPumpParams,
    LoopParams,
    PlantParams,
    TankParams,
    default_params,
    energyplus_params,
)

__all__ = [
    "BLOCK_CHANNELS",
    "CONTROL_STEP_S",
    "DIAGNOSTICS",
    "Drivers",
    "EnvelopeParams",
    "FanCoilParams",
    "GainParams",
    "GroundParams",
    "HeatPumpParams",
    "JaxPlant",
    "LoopParams",
    "PLANT_CHANNELS",
    "PLANT_STEP_S",
    "PLANT_UNITS",
    "PlantParams",
    "PlantState",
    "StepOut",
    "SUBSTEPS",
    "TankParams",
    "advance",
    "default_params",
    "drivers_to_blocks",
    "energyplus_params",
    "initial_state",
    "make_drivers",
    "prepare",
    "simulate",
    "simulate_chunked",
    "step",
    "stored_heat_j",
]
