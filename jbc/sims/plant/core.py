"""The plant: state, one 3-minute step, a 15-minute control block, long simulations.

One step, in order (operator splitting; every exchanged heat flow is booked
once, with the same value on both sides, so the energy books close to
rounding, see `stored_heat_j` and ``heat_in``):

1. Low-level controllers from the state at the start of the step: fan-coil
   thermostats, tank calls, tank coil valves and top elements
   (`jbc.sims.plant.switching`); the EMS enables the loop pump and heat
   pump if any fan coil or tank calls.
2. Heating loop and heat pump (`jbc.sims.plant.heatpump.dispatch`), with
   every coil's draw linear in the supply temperature.
3. Zones: backward Euler of the two-node envelope (`jbc.sims.plant.envelope`)
   with fan-coil, fan, internal and solar heat.
4. Tanks (`jbc.sims.plant.tanks.step`); borehole node.

Everything is unbatched and pure: ``vmap`` over parameters, states or
scenarios at the call site. `simulate` runs one `lax.scan` over control
blocks; for long runs with a progress bar, call it on chunks of blocks from
a host loop, passing the returned state on (the result is identical).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jbc import constraints, signals
from jbc._validation import is_concrete
from jbc.sims.plant import envelope, fancoils, heatpump, switching, tanks
from jbc.sims.plant.drivers import CONTROL_STEP_S, PLANT_STEP_S, SUBSTEPS, Drivers, to_blocks
from jbc.sims.plant.outputs import PLANT_CHANNELS, PLANT_UNITS, StepOut, block_values
from jbc.sims.plant.params import CP_WATER, PlantParams
from jbc.pytree import Struct

DT = PLANT_STEP_S


class PlantState(Struct):
    """Plant state (degC; flags in [0, 1], exactly 0 or 1 unless relaxed).

    Attributes:
      t_air, t_mass: zone air and mass nodes ``[8]``.
      fc_on: fan-coil states ``[8]``.
      t_loop: heating-loop water.
      t_tank: tank nodes ``[4, 4]``, node 0 on top.
      tank_call, coil_on, heater_on: per tank ``[4]``: EMS call to the heat
        pump, coil valve, top element.
      t_ground: borehole node (the heat pump's source inlet).
    """

    t_air: jax.Array
    t_mass: jax.Array
    fc_on: jax.Array
    t_loop: jax.Array
    t_tank: jax.Array
    tank_call: jax.Array
    coil_on: jax.Array
    heater_on: jax.Array
    t_ground: jax.Array


def initial_state(params: PlantParams, *, t_zone_c=20.0, t_loop_c=45.0,
                  t_tank_c=(59.0, 52.0, 45.0, 40.0)) -> PlantState:
    """A physically reasonable start: zones at ``t_zone_c``, loop warm, tanks stratified.

    Flags start off, the borehole at its undisturbed temperature. Warm up
    (a few simulated days) before using results.
    """
    params.validate()
    dtype = jnp.result_type(params.loop.c_j_per_k)
    z = jnp.broadcast_to(jnp.asarray(t_zone_c, dtype), (8,))
    tank = jnp.broadcast_to(jnp.asarray(t_tank_c, dtype), (tanks.N_TANKS, tanks.N_NODES))
    zeros = lambda n: jnp.zeros((n,), dtype)  # noqa: E731
    return PlantState(t_air=z, t_mass=z, fc_on=zeros(8), t_loop=jnp.asarray(t_loop_c, dtype), t_tank=tank,
                      tank_call=zeros(4), coil_on=zeros(4), heater_on=zeros(4),
                      t_ground=jnp.asarray(params.ground.t_undisturbed_c, dtype))


def prepare(params: PlantParams) -> envelope.EnvelopeOperator:
    """Factorise what depends on the parameters only (the envelope's implicit step)."""
    return envelope.operator(params.envelope, DT)


def _step(params: PlantParams, op: envelope.EnvelopeOperator, state: PlantState, u_c, d: Drivers):
    w = params.switch_width_k
    fcp, lp, hp, tp = params.fan_coils, params.loop, params.heat_pump, params.tanks
    sp_zone = fancoils.zone_setpoints(u_c[0:4])
    sp_tank, sp_hp = u_c[4:8], u_c[8]

    # 1. Low-level controllers (state at the start of the step). Tank switches have their own width
    # (default exact, also when the thermostats are relaxed): a 3-minute step moves a node by up to
    # 5 K, so a logistic narrow enough to follow the exact switch makes the tangent dynamics unstable.
    fc = fancoils.thermostat(fcp, state.fc_on, state.t_air, sp_zone, w)
    call, coil_req, heater = tanks.flags(tp, state.t_tank, sp_tank, state.tank_call, state.coil_on,
                                         state.heater_on, params.tank_switch_width_k)
    # 2. Heat pump on the loop. One reduction gives the coil loads (fan coils; tank coils as if
    # the pump ran) and the number of calls; the EMS enables pump and heat pump on any call.
    q_cap, p_full = heatpump.full_load(hp, state.t_loop, state.t_ground)
    g_fc, k_fc = fancoils.heat_coefficients(fcp, fc, state.t_air, state.t_loop)
    g_c, k_c = tanks.coil_coefficients(tp, state.t_tank, coil_req, DT)
    z8, z4 = jnp.zeros_like(g_fc), jnp.zeros_like(g_c)
    sums = jnp.sum(jnp.stack([jnp.concatenate([g_fc, z4]), jnp.concatenate([z8, g_c]), jnp.concatenate([k_fc, z4]),
                              jnp.concatenate([z8, k_c]), jnp.concatenate([fc, call])]), axis=1)
    enabled = (sums[4] > 0.5).astype(sums.dtype) if w == 0.0 else switching.any_on(jnp.concatenate([fc, call]), w)
    coil = coil_req * enabled
    G = sums[0] + enabled * sums[1]
    K = sums[2] + enabled * sums[3]
    f, t_loop, t_s, p_pump, q_pump, q_imb = heatpump.dispatch(lp, state.t_loop, enabled, q_cap, G, K, sp_hp, DT)
    q_fc = g_fc * t_s - k_fc
    q_hp, p_hp = f * q_cap, f * p_full
    t_ret = t_s - (G * t_s - K) / (lp.flow_kg_s * CP_WATER)

    # 3. Zones.
    e = params.envelope
    p_fan = fancoils.fan_power_w(fcp, fc)
    q_inf = d.inf_extra * e.h_inf_w_per_k * (d.t_out - state.t_air)
    q_air = (d.q_int_w - d.q_int_rad_w) + q_fc + p_fan + q_inf + (1.0 - e.solar_to_mass) * d.q_solar_w
    q_mass = d.q_int_rad_w + e.solar_to_mass * d.q_solar_w
    x, q_env = envelope.step(op, jnp.concatenate([state.t_air, state.t_mass]), d.t_out,
                             jnp.concatenate([q_air, q_mass]))

    # 4. Tanks and ground.
    t_tank, tk = tanks.step(tp, state.t_tank, t_s, coil, heater, d.dhw_m3_s, d.t_mains_c, DT)
    heater_next = heater * switching.below(t_tank[:, tanks.TOP], tp.heater_sp_c - 1e-6)
    t_ground, q_far = heatpump.ground_step(params.ground, state.t_ground, q_hp - p_hp, DT)

    new = PlantState(t_air=x[:8], t_mass=x[8:], fc_on=fc, t_loop=t_loop, t_tank=t_tank, tank_call=call,
                     coil_on=coil_req, heater_on=heater_next, t_ground=t_ground)
    out = StepOut(t_air=x[:8], t_mass=x[8:], fc_on=fc, q_fc_w=q_fc, p_fan_w=p_fan, q_inf_w=q_inf, hp_frac=f,
                  hp_enabled=enabled, q_hp_w=q_hp, p_hp_w=p_hp, cop=q_cap / p_full, t_supply=t_s,
                  t_return=jnp.where(enabled > 0, t_ret, t_loop), t_loop=t_loop, t_tank=t_tank,
                  q_coil_w=tk["q_coil"], q_heater_w=tk["q_heater"], p_heater_w=tk["p_heater"],
                  q_dhw_w=tk["q_dhw"], q_loss_w=tk["q_loss"], p_dhw_pump_w=tk["p_pump"], p_loop_pump_w=p_pump,
                  q_pump_heat_w=q_pump, q_imbalance_w=q_imb, p_borehole_w=f * hp.borehole_pump_w, q_ground_w=q_far,
                  t_source=t_ground,
                  q_envelope_w=q_env, p_other_kw=d.p_other_kw,
                  p_pv_kw=d.p_pv_kw, q_solar_w=d.q_solar_w, q_int_w=d.q_int_w)
    return new, out


def step(params: PlantParams, state: PlantState, u_c, d: Drivers) -> tuple[PlantState, StepOut]:
    """One 3-minute step.

    Args:
      params: `PlantParams`.
      state: `PlantState`.
      u_c: controls ``[9]`` in `jbc.signals.CONTROLS` order (degC).
      d: `Drivers` of this step (leaves without the time axis, ``drivers.at(n)``).

    Returns:
      ``(state, StepOut)``. Pure and jittable; it factorises the envelope
      each call (`advance` and `simulate` do it once). Checks: as `advance`.
    """
    _check_inputs(u_c, d, blocks=False, time_axis=False, what="step")
    return _step(params, prepare(params), state, u_c, d)


def _block(params, op, state, u_c, d_block: Drivers):
    def body(s, d):
        return _step(params, op, s, u_c, d)

    state, outs = jax.lax.scan(body, state, d_block)  # unrolling: 2x the compile time for 20 % less run time
    values = block_values(u_c, d_block, outs)
    # Under jit nothing can raise on a value: a non-finite setpoint makes the block (and so the
    # rest of the run) NaN instead of silently meaning "no heating".
    ok = jnp.all(jnp.isfinite(u_c))

    def poison(x):
        return jnp.where(ok, x, jnp.nan) if jnp.issubdtype(jnp.result_type(x), jnp.inexact) else x

    return jax.tree_util.tree_map(poison, state), poison(values)


def _check_inputs(u_c, d: Drivers, *, blocks: bool, what: str, steps: int | None = None,
                  time_axis: bool = True) -> None:
    """The checks of the plant's entry points.

    Shapes are static, so they are checked always, under ``jit`` too:
    ``u_c`` is ``[9]`` (``[K, 9]`` for ``blocks``) and the drivers'
    leaves are consistent (`Drivers.check_shapes`: ``steps`` rows when
    given, one step without the time axis unless ``time_axis``). Values (setpoints within their ranges, finite drivers) are
    checked where they are concrete (`Drivers` check theirs at
    construction).
    """
    n = len(signals.CONTROLS)
    shape = tuple(jnp.shape(u_c))
    if shape != ((shape[0], n) if blocks and len(shape) == 2 else (n,)):
        lead = "[K, 9]" if blocks else "[9]"
        raise ValueError(f"{what}: u_c: expected shape {lead} in the order {signals.CONTROLS}, got {list(shape)}")
    if not isinstance(d, Drivers):
        raise ValueError(f"{what}: drivers: expected jbc.sims.plant.Drivers, got {type(d).__name__}")
    d.check_shapes(what=f"{what}: drivers", steps=steps, time_axis=time_axis)
    if is_concrete(u_c):  # plants take any setpoints within the ranges (no tank rule)
        constraints.check_controls(np.asarray(u_c), name=f"{what}: u_c", tank_rule=False)


def advance(params: PlantParams, state: PlantState, u_c, d_block: Drivers) -> tuple[PlantState, jax.Array]:
    """One 15-minute control block: 5 steps under constant ``u_c [9]``.

    Args:
      d_block: `Drivers` of the block's 5 steps (``drivers.isel(5k, 5k + 5)``).

    Returns:
      ``(state, values)`` with ``values [n]`` in `PLANT_CHANNELS` order:
      controls, ``ghi`` (block mean), ``t_out``/``rh`` (block end),
      ``t_zone_*`` (end), ``p_*`` (block means, kW), diagnostics.

    Checks (`ValueError`): shapes of ``u_c`` and ``d_block`` always (under
    ``jit`` at trace time); setpoint ranges when ``u_c`` is concrete.
    Under ``jit`` a non-finite setpoint gives NaN values and state.
    """
    _check_inputs(u_c, d_block, blocks=False, steps=SUBSTEPS, what="advance")
    return _block(params, prepare(params), state, jnp.asarray(u_c), d_block)


def simulate(params: PlantParams, state0: PlantState, u_c, drivers: Drivers
             ) -> tuple[PlantState, signals.Trajectory]:
    """``K`` control blocks of 15 minutes in one `lax.scan`.

    Args:
      params: `PlantParams`.
      state0: `PlantState` at ``drivers.start_s - 180 s``.
      u_c: controls ``[K, 9]`` (`jbc.signals.CONTROLS` order), held over each block.
      drivers: `Drivers` covering at least ``5 K`` steps from the first.

    Returns:
      ``(state, trajectory)``: the state after the last block and a
      15-minute `jbc.signals.Trajectory` ``[K, len(PLANT_CHANNELS)]``
      starting at ``drivers.start_s + 4 * 180`` (the end of the first block).
      Jittable and vmappable over parameters, states and scenarios. Long
      runs: call it on consecutive chunks (``drivers.isel(5 k0, 5 k1)``)
      from a host loop, e.g. for a progress bar. Checks: as `advance`.
    """
    _check_inputs(u_c, drivers, blocks=True, what="simulate")
    u_c = jnp.asarray(u_c)
    k = u_c.shape[0]
    if drivers.t_out.shape[0] < SUBSTEPS * k:
        raise ValueError(f"simulate: drivers cover {drivers.t_out.shape[0]} steps, {SUBSTEPS * k} needed for "
                         f"{k} blocks")
    op = prepare(params)
    blocks = jax.tree_util.tree_map(lambda x: to_blocks(x, k), drivers)

    def body(s, xs):
        u, d = xs
        return _block(params, op, s, u, d)

    state, values = jax.lax.scan(body, state0, (u_c, blocks))
    traj = signals.Trajectory(values=values, channels=PLANT_CHANNELS, units=PLANT_UNITS,
                              start_s=drivers.start_s + (SUBSTEPS - 1) * drivers.step_s,
                              step_s=CONTROL_STEP_S, utc_offset_h=drivers.utc_offset_h)
    return state, traj


_simulate_jit = jax.jit(simulate)


def simulate_chunked(params: PlantParams, state0: PlantState, u_c, drivers: Drivers, *,
                     chunk_blocks: int = 96, callback=None) -> tuple[PlantState, signals.Trajectory]:
    """`simulate` in chunks of ``chunk_blocks`` blocks from a host loop (same result).

    One compiled program serves every chunk of the same size, in this run
    and in any other (chunks get one common static start time and
    ``params.pv``, which the step never reads, is dropped), and
    ``callback(done_blocks, total_blocks)`` after each chunk can drive a
    progress bar. Host-side: not jittable itself.
    """
    u = np.asarray(u_c)
    _check_inputs(u, drivers, blocks=True, what="simulate_chunked")
    if isinstance(chunk_blocks, bool) or not isinstance(chunk_blocks, (int, np.integer)) or chunk_blocks < 1:
        raise ValueError(f"simulate_chunked: chunk_blocks: expected a positive int, got {chunk_blocks!r}")
    k = u.shape[0]
    if drivers.n_steps < SUBSTEPS * k:
        raise ValueError(f"simulate_chunked: drivers cover {drivers.n_steps} steps, {SUBSTEPS * k} needed "
                         f"for {k} blocks")
    state, parts = state0, []
    params = params.replace(pv=None)  # drivers hold the PV power: one program for every PV system
    for k0 in range(0, k, chunk_blocks):
        k1 = min(k, k0 + chunk_blocks)
        chunk = drivers.isel(SUBSTEPS * k0, SUBSTEPS * k1)
        # start_s is static metadata (the step never reads it): give every chunk of every run
        # the same value, so one compiled program serves them all, then restamp the result.
        state, traj = _simulate_jit(params, state, u[k0:k1], dataclasses.replace(chunk, start_s=0.0))
        parts.append(dataclasses.replace(traj, start_s=traj.start_s + chunk.start_s))
        if callback is not None:
            callback(k1, k)
    return state, signals.concatenate(parts)


def stored_heat_j(params: PlantParams, state: PlantState) -> jax.Array:
    """Heat stored in zones, loop, tanks and borehole node relative to 0 degC, J."""
    e, t = params.envelope, params.tanks
    return (jnp.sum(e.c_air_j_per_k * state.t_air) + jnp.sum(e.c_mass_j_per_k * state.t_mass)
            + params.loop.c_j_per_k * state.t_loop + t.node_mass_kg * CP_WATER * jnp.sum(state.t_tank)
            + params.ground.c_j_per_k * state.t_ground)
