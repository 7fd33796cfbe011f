"""The oracle: the JAX plant itself as a recurrent predictor, the bound for every learned model in the MPC.

`Oracle` runs the plant's own block (`jbc.sims.plant.advance`) on the
run's exact drivers, from the plant's exact state, with its switching
relaxed so that Jacobians exist: the fan-coil thermostats
(`PlantParams.switch_width_k`) and the tank calls, coil valves and top
elements (`PlantParams.tank_switch_width_k`) become logistics of a stated
width around the middle of their bands (`jbc.sims.plant.switching`).
Relaxed, every switch is memoryless, so the oracle's state is the plant's
temperatures (zone air and mass, loop, tanks, borehole: 34 values) and
the block index into its drivers.

It is no model a user identifies: `init_state` cannot recover the plant's
state from observed channels, so an MPC with the oracle reads the plant's
state from the observation (`Oracle.observe`; `jbc.control.protocol.Observation.state`),
which the JAX plant provides. Build one for a run with `oracle_for_run`
(the same drivers the runner gives the plant).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jbc import signals
from jbc.pytree import Struct, static_field
from jbc.sims.plant.core import PlantState, advance
from jbc.sims.plant.drivers import CONTROL_STEP_S, SUBSTEPS, Drivers
from jbc.sims.plant.jax_plant import JaxPlant, block_drivers
from jbc.sims.plant.outputs import PLANT_CHANNELS
from jbc.sims.plant.params import PlantParams

__all__ = ["DEFAULT_TANK_WIDTH_K", "DEFAULT_ZONE_WIDTH_K", "Oracle", "OracleState", "oracle_for_run"]

#: Thermostat relaxation (K): a zone under it sits at its setpoint where the exact one hovers just below
#: (`../reference/mpc-notes.md`: RB 19.5, C 0.057 K exact against 0 relaxed over 1-3 February).
DEFAULT_ZONE_WIDTH_K = 0.2
#: Tank switch relaxation (K); narrower widths make the tangent dynamics of a day's horizon blow up
#: (a 3-minute step moves a tank node by up to 5 K).
DEFAULT_TANK_WIDTH_K = 1.0

_ZONES = np.array([PLANT_CHANNELS.index(c) for c in signals.OUTPUTS])
_P_TH = PLANT_CHANNELS.index("p_th")


class OracleState(Struct):
    """The oracle's state: the plant's temperatures and where in the drivers it is.

    Attributes:
      t_air, t_mass: zone air and mass ``[8]`` degC. t_loop: the heating loop, degC.
      t_tank: tank nodes ``[4, 4]`` degC. t_ground: the borehole node, degC.
      block: the block index into `Oracle.drivers` (a float, so that the state flattens to one
        float vector for the SQP; rounded where it is read).
    """

    t_air: jax.Array
    t_mass: jax.Array
    t_loop: jax.Array
    t_tank: jax.Array
    t_ground: jax.Array
    block: jax.Array

    def plant_state(self) -> PlantState:
        """The `PlantState` (switch flags 0: relaxed switches never read them)."""
        z8, z4 = jnp.zeros_like(self.t_air), jnp.zeros(4, self.t_air.dtype)
        return PlantState(t_air=self.t_air, t_mass=self.t_mass, fc_on=z8, t_loop=self.t_loop, t_tank=self.t_tank,
                          tank_call=z4, coil_on=z4, heater_on=z4, t_ground=self.t_ground)


class Oracle(Struct):
    """The relaxed JAX plant behind the predictor protocol (module docstring).

    Attributes:
      params: `PlantParams` with both switch widths > 0.
      drivers: the run's drivers from block 0 (`jbc.sims.interface.Episode.inputs`), padded so that a
        horizon from the last block stays inside them.
      t0_s: UTC POSIX time of the start of block 0 (the runner's first observation).
      n_blocks: blocks the drivers hold (static).
    """

    params: PlantParams
    drivers: Drivers
    t0_s: jax.Array
    n_blocks: int = static_field(default=0)

    def __check_init__(self) -> None:
        if not isinstance(self.params, PlantParams):
            raise ValueError(f"Oracle.params: expected a jbc.sims.plant.PlantParams, got {type(self.params).__name__}")
        for name in ("switch_width_k", "tank_switch_width_k"):
            if not getattr(self.params, name) > 0:
                raise ValueError(f"Oracle.params.{name}: expected a width > 0 K (relaxed switching, so that the "
                                 f"SQP's Jacobians exist), got {getattr(self.params, name)!r}")
        if not isinstance(self.drivers, Drivers):
            raise ValueError(f"Oracle.drivers: expected jbc.sims.plant.Drivers, got {type(self.drivers).__name__}")
        if self.drivers.n_steps != SUBSTEPS * self.n_blocks or self.n_blocks < 1:
            raise ValueError(f"Oracle.n_blocks: expected the drivers' {self.drivers.n_steps} steps / {SUBSTEPS} "
                             f"blocks (>= 1), got {self.n_blocks}")

    # -- the predictor role -----------------------------------------------------------------------------
    def init_state(self, past):
        raise ValueError("Oracle.init_state: the oracle does not estimate its state from observed channels; it "
                         "reads the plant's own state (Oracle.observe, with the JAX plant's Observation.state)")

    def observe(self, plant_state: PlantState, t_s) -> OracleState:
        """The oracle's state at UTC time ``t_s`` (a block start) from the plant's `PlantState` there."""
        if plant_state is None:
            raise ValueError("Oracle.observe: plant_state: expected the JAX plant's PlantState, got None (the "
                             "oracle needs a plant that exposes its state: the JAX plant)")
        dtype = jnp.result_type(plant_state.t_air)
        # in float32 a POSIX time is good to 128 s, well inside the half block (450 s) that rounding allows
        block = jnp.round((jnp.asarray(t_s) - self.t0_s) / CONTROL_STEP_S).astype(dtype)
        return OracleState(plant_state.t_air, plant_state.t_mass, plant_state.t_loop, plant_state.t_tank,
                           plant_state.t_ground, block)

    def step(self, state: OracleState, u):
        """``(next state, y [8] degC, z [1] kW)`` of one block under ``u [12]`` (its disturbances are the drivers')."""
        b = jnp.clip(jnp.round(state.block).astype(jnp.int32), 0, self.n_blocks - 1)
        new, values = advance(self.params, state.plant_state(), u[:len(signals.CONTROLS)],
                              block_drivers(self.drivers, b))
        nxt = OracleState(new.t_air, new.t_mass, new.t_loop, new.t_tank, new.t_ground, state.block + 1)
        return nxt, values[_ZONES], values[_P_TH][None]

    def predict(self, state: OracleState, u_future):
        """``(y [H, 8] degC, z [H, 1] kW)`` over ``u_future [H, 12]``."""
        def body(s, u):
            s, y, z = self.step(s, u)
            return s, (y, z)

        _, (y, z) = jax.lax.scan(body, state, u_future)
        return y, z


def oracle_for_run(plant: JaxPlant, weather, start_s: float, n_blocks: int, *, horizon: int = 96,
                   zone_width_k: float = DEFAULT_ZONE_WIDTH_K, tank_width_k: float = DEFAULT_TANK_WIDTH_K,
                   u_warmup=None) -> Oracle:
    """The oracle of a closed loop of ``n_blocks`` blocks from ``start_s`` (UTC POSIX s) on ``plant``.

    Its drivers are the ones `JaxPlant.reset` gives the runner for the same arguments (so
    ``start_s`` is the runner's first block, warm-up blocks included), padded with the last block so
    that every horizon stays inside them; its parameters are the plant's with the given widths.
    """
    if not isinstance(plant, JaxPlant):
        raise ValueError(f"oracle_for_run: plant: expected the JAX plant (jbc.sims.plant.JaxPlant), got "
                         f"{type(plant).__name__}: the oracle is that plant itself")
    for name, v in (("zone_width_k", zone_width_k), ("tank_width_k", tank_width_k)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
            raise ValueError(f"oracle_for_run: {name}: expected a width > 0 K, got {v!r}")
    episode = plant.reset(weather, start_s, n_blocks, horizon=horizon, u_warmup=u_warmup)
    d = episode.inputs
    have = d.n_steps // SUBSTEPS
    need = n_blocks + horizon
    d = d.isel(0, SUBSTEPS * min(have, need))
    if have < need:
        tail = d.isel(d.n_steps - SUBSTEPS, d.n_steps)
        d = jax.tree_util.tree_map(lambda a, t: jnp.concatenate([a] + [t] * (need - have)), d, tail)
    params = plant.params.replace(switch_width_k=float(zone_width_k), tank_switch_width_k=float(tank_width_k))
    return Oracle(params, d, jnp.asarray(float(start_s)), need)
