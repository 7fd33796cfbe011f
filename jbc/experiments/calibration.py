"""Calibration of the JAX plant: fit multipliers of its uncertain parameters to reference runs.

A reference run is a 15-minute `jbc.signals.Trajectory` of the building
(an EnergyPlus trace, a ``jbc compare-plants`` run, or the JAX plant
itself) that holds the 9 controls it was run under and what was measured.
The plant replays each run as `jbc.sims.plant.fidelity.run_open_loop` does
(the first day repeated ``warmup_days`` times under the first controls,
then the run) with its thermostats relaxed (`PlantParams.switch_width_k`),
so the loss is smooth in the parameters, and `calibrate` fits
log-multipliers ``theta`` of the uncertain parameters (`MULTIPLIERS`) with
`optax.adam`, all runs at once under `jax.vmap`::

    params(theta) = scale(params, exp(theta))
    L(theta) = mean over runs of  sum over terms  mean(e_term(theta) ** 2) / s_term ** 2

Terms (`LossScales`, each error ``e`` divided by its tolerance ``s``):
hourly means of the block-mean zone temperatures (``zones``, 0.2 K),
daily mean fan-coil heat (``fan_coil_day``, 0.5 kW), its mean profile by
hour of day (``fan_coil_profile``, 0.5 kW), daily mean thermal
electricity (``p_th_day``, 0.2 kW), and the daily mean borehole
temperature against the source temperature implied by the reference's
COP (``source``, 0.3 K; days without heat-pump operation left out).
`score_runs` scores parameters on reference runs with exact switching
(`jbc.sims.plant.fidelity.plant_errors`), for fitted and held-out runs.

Everything numeric is pure, jittable and differentiable: `apply_multipliers`,
`replay` (the plant's run), `trajectory_loss` (its comparison with a
reference), `run_loss` (both, one run) and `batch_loss` (vmapped over
runs; `loss_and_grad` is its jitted value and gradient). The host-side
front doors validate their inputs: `run_inputs` and `stack_runs` (a run's
drivers and controls, stacked for `batch_loss`), `calibrate` and
`score_runs`.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm.auto import tqdm

from jbc._progress import Progress

from jbc import signals
from jbc._validation import check_int
from jbc.pytree import Struct, static_field
from jbc.sims.plant import fidelity
from jbc.sims.plant import params as _params
from jbc.sims.plant.core import initial_state, simulate
from jbc.sims.plant.drivers import CONTROL_STEP_S, PLANT_STEP_S, SUBSTEPS, Drivers, make_drivers
from jbc.sims.plant.outputs import PLANT_CHANNELS, PLANT_UNITS
from jbc.sims.plant.params import PlantParams

__all__ = [
    "FAN_COIL_TOTAL",
    "MULTIPLIERS",
    "CalibrationResult",
    "LossScales",
    "RunInputs",
    "apply_multipliers",
    "batch_loss",
    "calibrate",
    "log_multipliers",
    "loss_and_grad",
    "replay",
    "run_inputs",
    "run_loss",
    "score_runs",
    "source_temperature_from_cop",
    "stack_runs",
    "trajectory_loss",
]

#: The multipliers `apply_multipliers` knows, each scaling IDF-derived fields of `PlantParams`:
#: ``infiltration`` (``envelope.h_inf_w_per_k``), ``window_u`` (``envelope.h_win_w_per_k``),
#: ``f_shade`` (``envelope.f_shade``, through the drivers' window solar heat), ``fan_coil_ua``
#: (``fan_coils.ua_w_per_k``), ``mass_capacity`` (``envelope.c_mass_j_per_k``),
#: ``air_mass_coupling`` (``envelope.h_air_mass_w_per_k``), ``ground_c`` and ``ground_h``
#: (``ground.c_j_per_k``, ``ground.h_w_per_k``), ``roof_u`` (``envelope.h_roof_w_per_k``; its
#: sol-air aperture, in the drivers, stays), ``exposed_floor_u`` (``envelope.h_exposed_floor_w_per_k``),
#: ``interfloor_u`` (``envelope.h_floor_w_per_k``), ``ground_t`` (``ground.t_undisturbed_c``, degC
#: scaled), ``loop_loss`` and ``loop_gain``
#: (``loop.hp_heat_lost``, ``loop.imbalance_gain_w``). The order of `jbc.sims.plant.params.FITTED`.
MULTIPLIERS: tuple[str, ...] = tuple(_params.FITTED)

BLOCKS_PER_DAY = 96
_BLOCKS_PER_HOUR = 4
_T_ZONE_MEAN = tuple(f"t_zone_mean_{j}" for j in range(1, 9))
_Q_FC = tuple(f"q_fc_{j}" for j in range(1, 9))
#: Reference channel of the total fan-coil heat (kW), where only the total is known (EnergyPlus traces).
FAN_COIL_TOTAL = "q_fc_total"
_SOURCE = ("q_hp", "p_hp", "t_return", "hp_enabled_frac")
_HP_ON_KW = 0.1  # compressor power above which a block's COP is read (kW)
_SOURCE_RANGE_C = (-5.0, 30.0)  # source temperatures taken as plausible (degC)


# -- multipliers ------------------------------------------------------------------------------------


def _check_names(names, *, what: str) -> tuple[str, ...]:
    if isinstance(names, str) or not isinstance(names, Sequence) or not names:
        raise ValueError(f"{what}: expected a non-empty sequence of names from {MULTIPLIERS}, got {names!r}")
    unknown = [n for n in names if n not in MULTIPLIERS]
    if unknown:
        raise ValueError(f"{what}: unknown multiplier(s) {unknown}; known: {', '.join(MULTIPLIERS)}")
    if len(set(names)) != len(names):
        raise ValueError(f"{what}: duplicate names in {list(names)}")
    return tuple(names)


def log_multipliers(factors: Mapping[str, float] | None = None, *, names: Sequence[str] = MULTIPLIERS,
                    dtype=None) -> dict[str, jax.Array]:
    """Log-multipliers ``{name: theta}`` (scalars) for ``names``: ``log(factors[name])``, else 0 (no change).

    Args:
      factors: multipliers (> 0) by name, a subset of ``names``; ``None``: all 1.
      names: the multipliers to hold (`MULTIPLIERS` by default).
      dtype: float dtype of the scalars (JAX's default float by default).

    Raises:
      ValueError: an unknown or duplicate name, a factor outside ``names``
        or not finite and positive.
    """
    names = _check_names(names, what="log_multipliers: names")
    factors = dict(factors or {})
    extra = [k for k in factors if k not in names]
    if extra:
        raise ValueError(f"log_multipliers: factors: {extra} not among the names {list(names)}")
    dtype = dtype or jnp.result_type(float)
    out = {}
    for n in names:
        f = float(factors.get(n, 1.0))
        if not (np.isfinite(f) and f > 0.0):
            raise ValueError(f"log_multipliers: factors[{n!r}]: expected a finite multiplier > 0, got {f}")
        out[n] = jnp.asarray(np.log(f), dtype)
    return out


def apply_multipliers(params: PlantParams, theta: Mapping[str, jax.Array]) -> PlantParams:
    """``params`` with the fields of each multiplier scaled by ``exp(theta[name])`` (pure, jittable).

    ``theta`` holds scalar log-multipliers by name (`log_multipliers`), any
    subset of `MULTIPLIERS`; the others are left alone. ``f_shade`` scales
    ``envelope.f_shade``, which the plant step does not read: the window
    solar heat is in the drivers, so `run_loss` scales it there.
    """
    unknown = [n for n in theta if n not in MULTIPLIERS]  # static structure: checked under jit too
    if unknown:
        raise ValueError(f"apply_multipliers: unknown multiplier(s) {unknown}; known: {', '.join(MULTIPLIERS)}")
    return _params.scale(params, {n: jnp.exp(v) for n, v in theta.items()})


# -- the loss ---------------------------------------------------------------------------------------


class LossScales(Struct):
    """The loss terms and their tolerances (all static; ``None`` leaves a term out).

    Each term is a mean squared error divided by its tolerance squared.

    Attributes:
      zone_k: hourly means of the block-mean zone temperatures
        (reference channels ``t_zone_mean_1..8``), K.
      fan_coil_day_kw: daily mean fan-coil heat of the building (reference
        channel ``q_fc_total`` where present, else the sum of ``q_fc_1..8``), kW.
      fan_coil_profile_kw: the same heat's mean profile by hour of day (the
        96 blocks of a day averaged over the days), kW.
      p_th_day_kw: daily mean thermal electricity (``p_th``), kW.
      source_k: daily mean borehole temperature against the source
        temperature implied by the reference's COP (`source_temperature_from_cop`
        on ``q_hp``, ``p_hp``, ``t_return``, ``hp_enabled_frac``), K.
    """

    zone_k: float | None = static_field(default=0.2)
    fan_coil_day_kw: float | None = static_field(default=0.5)
    fan_coil_profile_kw: float | None = static_field(default=0.5)
    p_th_day_kw: float | None = static_field(default=0.2)
    source_k: float | None = static_field(default=0.3)

    def __check_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v)
                                  or v <= 0):
                raise ValueError(f"LossScales.{f.name}: expected a tolerance > 0 or None, got {v!r}")
        if not self.terms():
            raise ValueError("LossScales: every term is None; keep at least one")

    def terms(self) -> tuple[str, ...]:
        """Names of the terms kept, as `run_loss` reports them."""
        pairs = (("zones", self.zone_k), ("fan_coil_day", self.fan_coil_day_kw),
                 ("fan_coil_profile", self.fan_coil_profile_kw), ("p_th_day", self.p_th_day_kw),
                 ("source", self.source_k))
        return tuple(n for n, v in pairs if v is not None)

    def missing_channels(self, reference: signals.Trajectory) -> list[str]:
        """The channels the kept terms need that ``reference`` lacks."""
        have = set(reference.channels)
        need = []
        if self.zone_k is not None:
            need += _T_ZONE_MEAN
        if self.p_th_day_kw is not None:
            need += ["p_th"]
        if self.source_k is not None:
            need += _SOURCE
        missing = [c for c in need if c not in have]
        if (self.fan_coil_day_kw is not None or self.fan_coil_profile_kw is not None) and FAN_COIL_TOTAL not in have \
                and not set(_Q_FC) <= have:
            missing.append(f"{FAN_COIL_TOTAL} (or q_fc_1..8)")
        return missing


class RunInputs(Struct):
    """What the plant needs to replay one reference run (stack them for `batch_loss`).

    Attributes:
      u_c: controls ``[K, 9]`` (`jbc.signals.CONTROLS` order), degC.
      drivers: `Drivers` of the run's ``5 K`` plant steps at the base
        parameters, time relative to the run's start (``start_s`` 180 s,
        ``utc_offset_h`` 0), so runs stack and share one compiled program
        (the step reads neither).
      q_window_w: the window part of ``drivers.q_solar_w`` ``[5 K, 8]``, W
        (linear in ``f_shade``).
      warmup_days: times the first day is replayed under ``u_c[0]`` before
        the run (static).
    """

    u_c: jax.Array
    drivers: Drivers
    q_window_w: jax.Array
    warmup_days: int = static_field(default=7)


def _check_reference(reference, *, what: str) -> signals.Trajectory:
    if not isinstance(reference, signals.Trajectory):
        raise ValueError(f"{what}: expected a jbc.signals.Trajectory, got {type(reference).__name__}")
    if np.ndim(reference.values) != 2:
        raise ValueError(f"{what}: expected values [K, n], got shape {np.shape(reference.values)}")
    if reference.step_s != CONTROL_STEP_S:
        raise ValueError(f"{what}: expected 15-minute blocks (step_s {CONTROL_STEP_S:g}), got {reference.step_s}")
    k = reference.n_steps
    if k < BLOCKS_PER_DAY or k % BLOCKS_PER_DAY:
        raise ValueError(f"{what}: expected whole days (a positive multiple of {BLOCKS_PER_DAY} blocks), got {k} "
                         f"blocks; crop it with Trajectory.isel")
    missing = [c for c in signals.CONTROLS if c not in reference.channels]
    if missing:
        raise ValueError(f"{what}: the controls applied are needed, channels {missing} are missing")
    return reference


def run_inputs(params: PlantParams, reference: signals.Trajectory, weather, *, warmup_days: int = 7) -> RunInputs:
    """The plant's inputs for replaying ``reference`` (host-side).

    Args:
      params: the base `PlantParams` (the multipliers apply to them).
      reference: 15-minute `jbc.signals.Trajectory` of ``K`` blocks (whole
        days) holding the controls applied (`jbc.signals.CONTROLS`); its
        first sample ends the first block, so the run starts at
        ``reference.start_s - 900``.
      weather: `jbc.sims.weather.Weather` covering the run.
      warmup_days: times the first day is replayed under the first controls.

    Returns:
      `RunInputs`.

    Raises:
      ValueError: a malformed reference, weather that does not cover it,
        or a bad ``warmup_days``.
    """
    if not isinstance(params, PlantParams):
        raise ValueError(f"run_inputs: params: expected a PlantParams, got {type(params).__name__}")
    reference = _check_reference(reference, what="run_inputs: reference")
    warmup_days = check_int("warmup_days", warmup_days, 0, where="run_inputs")
    k = reference.n_steps
    start_s = float(reference.start_s) - CONTROL_STEP_S
    u_c = np.asarray(reference.array(signals.CONTROLS), np.float64)
    w = weather.between(start_s, start_s + k * CONTROL_STEP_S)
    if w.n_steps * w.step_s < k * CONTROL_STEP_S:
        first, last = reference.datetimes()[[0, -1]]
        raise ValueError(f"run_inputs: weather: covers {w.n_steps * w.step_s / 3600:g} h of the "
                         f"{k * CONTROL_STEP_S / 3600:g} h the reference needs (blocks ending {first} to {last})")
    drivers = make_drivers(params, w).isel(0, SUBSTEPS * k)
    dark = params.replace(envelope=dataclasses.replace(params.envelope,
                                                       f_shade=jnp.zeros_like(params.envelope.f_shade)))
    q_window = drivers.q_solar_w - make_drivers(dark, w).isel(0, SUBSTEPS * k).q_solar_w
    dtype = jnp.result_type(drivers.t_out)
    drivers = dataclasses.replace(drivers, start_s=PLANT_STEP_S, utc_offset_h=0.0)
    return RunInputs(u_c=jnp.asarray(u_c, dtype), drivers=drivers, q_window_w=q_window, warmup_days=warmup_days)


def source_temperature_from_cop(hp: _params.HeatPumpParams, q_hp_kw, p_hp_kw, t_return_c, running):
    """Source inlet temperature implied by each block's COP and return temperature (pure, jittable).

    The heat pump's full-load curves are linear in ``w = T_return / t_ref``
    and ``x = T_source / t_ref`` (kelvin), so ``Q / P = r`` gives
    ``x = (r p_ref (d0 + d1 w) - q_ref (c0 + c1 w)) / (q_ref c2 - r p_ref d2)``.

    Args:
      hp: `HeatPumpParams` (the curves).
      q_hp_kw, p_hp_kw: heat and compressor power ``[K]``, kW.
      t_return_c: return temperature ``[K]``, degC.
      running: ``[K]`` true (or > 0.5) where the heat pump runs with flow.

    Returns:
      ``(t_source_c [K], valid [K])``: the temperature (degC) and where it is
      meaningful: running, compressor above 0.1 kW, result in [-5, 30] degC.
    """
    q = jnp.asarray(q_hp_kw) * 1e3
    p = jnp.asarray(p_hp_kw) * 1e3
    on = (jnp.asarray(running) > 0.5) & (p > _HP_ON_KW * 1e3)
    r = q / jnp.where(on, p, 1.0)
    w = (jnp.asarray(t_return_c) + 273.15) / hp.t_ref_k
    c, d = hp.cap_coef, hp.pow_coef
    den = hp.q_ref_w * c[2] - r * hp.p_ref_w * d[2]
    x = (r * hp.p_ref_w * (d[0] + d[1] * w) - hp.q_ref_w * (c[0] + c[1] * w)) / jnp.where(den == 0, 1.0, den)
    t = x * hp.t_ref_k - 273.15
    valid = on & (den != 0) & (t >= _SOURCE_RANGE_C[0]) & (t <= _SOURCE_RANGE_C[1])
    return jnp.where(valid, t, 0.0), valid


def _fan_coil_total(traj: signals.Trajectory) -> jax.Array:
    if FAN_COIL_TOTAL in traj.channels:
        return traj[FAN_COIL_TOTAL]
    return jnp.sum(traj.array(_Q_FC), axis=-1)


def _days(x):
    """``[K, ...]`` -> ``[K / 96, 96, ...]``."""
    return x.reshape((-1, BLOCKS_PER_DAY) + x.shape[1:])


def _hourly(x):
    return x.reshape((-1, _BLOCKS_PER_HOUR) + x.shape[1:]).mean(axis=1)


def replay(theta: Mapping[str, jax.Array], params: PlantParams, inputs: RunInputs) -> signals.Trajectory:
    """The plant's 15-minute trajectory of one run at log-multipliers ``theta`` (pure, jittable).

    The run of `jbc.sims.plant.fidelity.run_open_loop` (the first day
    replayed ``inputs.warmup_days`` times under the first controls, then
    the run) on ``apply_multipliers(params, theta)``, with the window solar
    heat of the drivers scaled by ``exp(theta["f_shade"])``: two
    `jbc.sims.plant.simulate` scans, warm-up and run. Unbatched: ``vmap``
    over stacked runs.

    Args:
      theta: scalar log-multipliers by name (`log_multipliers`).
      params: base `PlantParams`; relaxed thermostats (``switch_width_k >
        0``) make the result smooth in ``theta``.
      inputs: `RunInputs` of ``K`` blocks.

    Returns:
      `jbc.signals.Trajectory` ``[K, len(PLANT_CHANNELS)]``, time stamps
      relative to the run's start (the first block ends at 900 s).
    """
    p = apply_multipliers(params, theta)
    f_shade = jnp.exp(theta["f_shade"]) if "f_shade" in theta else 1.0
    d = inputs.drivers
    d = dataclasses.replace(d, q_solar_w=d.q_solar_w + (f_shade - 1.0) * inputs.q_window_w)
    u = inputs.u_c
    state = initial_state(p)
    if inputs.warmup_days:
        warm = d.isel(0, SUBSTEPS * BLOCKS_PER_DAY).tile(inputs.warmup_days)
        state, _ = simulate(p, state, jnp.repeat(u[:1], BLOCKS_PER_DAY * inputs.warmup_days, axis=0), warm)
    _, traj = simulate(p, state, u, d)
    return signals.Trajectory(values=traj.values, channels=PLANT_CHANNELS, units=PLANT_UNITS,
                              start_s=CONTROL_STEP_S, step_s=CONTROL_STEP_S, utc_offset_h=0.0)


def trajectory_loss(traj: signals.Trajectory, reference: signals.Trajectory, heat_pump: _params.HeatPumpParams,
                    scales: LossScales = LossScales()) -> tuple[jax.Array, dict[str, jax.Array]]:
    """The loss terms of a plant trajectory against a reference of the same blocks (pure, jittable).

    Args:
      traj: the plant's 15-minute `jbc.signals.Trajectory` ``[K, n]`` (`replay`).
      reference: 15-minute `Trajectory` ``[K, m]`` of the same blocks holding
        the channels of the kept terms (`LossScales.missing_channels`).
      heat_pump: `HeatPumpParams` whose curves read the reference's COP (``source`` term).
      scales: `LossScales`.

    Returns:
      ``(loss, terms)``: the sum of the terms (dimensionless) and
      ``{term: value}`` for `LossScales.terms`.
    """
    def msq(e, scale):
        return jnp.mean(e ** 2) / scale ** 2

    terms = {}
    if scales.zone_k is not None:
        terms["zones"] = msq(_hourly(traj.array(_T_ZONE_MEAN)) - _hourly(reference.array(_T_ZONE_MEAN)),
                             scales.zone_k)
    if scales.fan_coil_day_kw is not None or scales.fan_coil_profile_kw is not None:
        q, q_ref = _days(_fan_coil_total(traj)), _days(_fan_coil_total(reference))
        if scales.fan_coil_day_kw is not None:
            terms["fan_coil_day"] = msq(q.mean(1) - q_ref.mean(1), scales.fan_coil_day_kw)
        if scales.fan_coil_profile_kw is not None:
            terms["fan_coil_profile"] = msq(q.mean(0) - q_ref.mean(0), scales.fan_coil_profile_kw)
    if scales.p_th_day_kw is not None:
        terms["p_th_day"] = msq(_days(traj["p_th"]).mean(1) - _days(reference["p_th"]).mean(1), scales.p_th_day_kw)
    if scales.source_k is not None:
        t_src, ok = source_temperature_from_cop(heat_pump, *(reference[c] for c in _SOURCE))
        ok = _days(ok.astype(t_src.dtype))
        n_ok = ok.sum(1)
        src_day = (_days(t_src) * ok).sum(1) / jnp.maximum(n_ok, 1.0)
        day_ok = (n_ok > 0).astype(t_src.dtype)
        e = _days(traj["t_source"]).mean(1) - src_day
        terms["source"] = jnp.sum(day_ok * e ** 2) / jnp.maximum(jnp.sum(day_ok), 1.0) / scales.source_k ** 2
    return sum(terms.values()), terms


def run_loss(theta: Mapping[str, jax.Array], params: PlantParams, inputs: RunInputs, reference: signals.Trajectory,
             scales: LossScales = LossScales()) -> tuple[jax.Array, dict[str, jax.Array]]:
    """The loss of one reference run at log-multipliers ``theta`` (pure, jittable, differentiable).

    ``trajectory_loss(replay(theta, params, inputs), reference, scales)``, the
    reference's COP read with ``params.heat_pump``. Unbatched: `batch_loss`
    vmaps it over stacked runs.

    Args:
      theta: scalar log-multipliers by name (`log_multipliers`).
      params: base `PlantParams`; use relaxed thermostats
        (``switch_width_k > 0``) for a loss smooth in ``theta``.
      inputs: `RunInputs` of the run (`run_inputs`), ``K`` blocks.
      reference: 15-minute `jbc.signals.Trajectory` ``[K, n]`` holding the
        channels of the kept terms (`LossScales.missing_channels`).
      scales: `LossScales`.

    Returns:
      ``(loss, terms)`` as `trajectory_loss`.
    """
    return trajectory_loss(replay(theta, params, inputs), reference, params.heat_pump, scales)


def batch_loss(theta: Mapping[str, jax.Array], params: PlantParams, inputs: RunInputs,
               references: signals.Trajectory, scales: LossScales = LossScales()
               ) -> tuple[jax.Array, dict[str, jax.Array]]:
    """`run_loss` vmapped over ``B`` stacked runs of equal length, averaged (pure, jittable).

    Args:
      theta, params, scales: as `run_loss` (shared by the runs).
      inputs: `RunInputs` with leaves stacked on a leading axis ``[B, ...]``.
      references: `Trajectory` with values ``[B, K, n]`` (equal channels
        and time stamps; `calibrate` restamps them relative to each run's
        start, as `replay`, to stack them).

    Returns:
      ``(loss, terms)``: the means over the runs of `run_loss`'s outputs.
    """
    total, terms = jax.vmap(run_loss, in_axes=(None, None, 0, 0, None))(theta, params, inputs, references, scales)
    return jnp.mean(total), {k: jnp.mean(v) for k, v in terms.items()}


#: ``jax.jit(jax.value_and_grad(batch_loss, has_aux=True))``: ``((loss, terms), grad)`` for the
#: arguments of `batch_loss`. `calibrate` steps with it; one compiled program serves every call with
#: the same shapes, names, ``params.switch_width_k``, scales and warm-up (e.g. a custom optimiser's loop
#: over `stack_runs`'s output).
loss_and_grad = jax.jit(jax.value_and_grad(batch_loss, has_aux=True))


# -- the fit ----------------------------------------------------------------------------------------


class CalibrationResult(Struct):
    """What `calibrate` returns.

    Attributes:
      theta: fitted log-multipliers ``{name: scalar}`` (on the ``params``
        given to `calibrate`).
      params: ``apply_multipliers(params, theta)`` with the switching of the
        ``params`` given (exact by default), ready to simulate or score
        (`jbc.sims.plant.make_drivers` on them applies the fitted ``f_shade``).
      loss_history: ``[steps + 1]`` the loss at the start and after each update.
      term_history: ``{term: [steps + 1]}`` the same for each term.
      names: the fitted multipliers (static).
      wall_time_s: the fit's wall time, inputs and compilation included, s (static).
    """

    theta: dict
    params: PlantParams
    loss_history: np.ndarray
    term_history: dict
    names: tuple[str, ...] = static_field(default=())
    wall_time_s: float = static_field(default=0.0)

    @property
    def multipliers(self) -> dict[str, float]:
        """Fitted multipliers ``{name: exp(theta)}`` as floats."""
        return {n: float(np.exp(self.theta[n])) for n in self.names}


def _as_list(x, what: str) -> list:
    if isinstance(x, signals.Trajectory):
        return [x]
    if isinstance(x, Mapping):
        x = list(x.values())
    if not isinstance(x, Sequence) or isinstance(x, str) or not x:
        raise ValueError(f"{what}: expected a Trajectory or a non-empty sequence of them, got {type(x).__name__}")
    return list(x)


def _weathers(weather, n: int, what: str) -> list:
    if isinstance(weather, Sequence) and not isinstance(weather, str):
        if len(weather) != n:
            raise ValueError(f"{what}: weather: expected one Weather for all runs or {n}, got {len(weather)}")
        items = list(weather)
    else:
        items = [weather] * n
    for w in items:
        if not (hasattr(w, "between") and hasattr(w, "t_out")):
            raise ValueError(f"{what}: weather: expected a jbc.sims.weather.Weather, got {type(w).__name__}")
    return items


def _stack(trees):
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *trees)


def _check_positive(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) or not np.isfinite(value) \
            or value <= 0:
        raise ValueError(f"{name}: expected a finite number > 0, got {value!r}")
    return float(value)


def _loss_channels(scales: LossScales, refs) -> tuple[str, ...]:
    """The reference channels the kept terms read, in a fixed order (so runs stack)."""
    out = []
    if scales.zone_k is not None:
        out += _T_ZONE_MEAN
    if scales.fan_coil_day_kw is not None or scales.fan_coil_profile_kw is not None:
        # one choice for all runs: the total where every run has it, else the per-zone channels
        out += [FAN_COIL_TOTAL] if all(FAN_COIL_TOTAL in r.channels for r in refs) else list(_Q_FC)
    if scales.p_th_day_kw is not None:
        out += ["p_th"]
    if scales.source_k is not None:
        out += _SOURCE
    return tuple(out)


def stack_runs(params: PlantParams, references, weather, *, scales: LossScales = LossScales(),
               warmup_days: int = 7) -> tuple[RunInputs, signals.Trajectory]:
    """The stacked inputs and references of `batch_loss` for runs of equal length (host-side).

    Args:
      params: the base `PlantParams`.
      references: a 15-minute `jbc.signals.Trajectory` or a sequence (or
        mapping) of them, ``K`` blocks each (equal, whole days), holding the
        controls applied and the channels the kept terms need.
      weather: one `jbc.sims.weather.Weather` covering every run, or one per run.
      scales: `LossScales` (which reference channels are kept).
      warmup_days: as `run_inputs`.

    Returns:
      ``(inputs, references)``: `RunInputs` with leaves ``[B, ...]`` and a
      `Trajectory` ``[B, K, m]`` of the channels the loss reads, stamped
      relative to each run's start (as `replay`).

    Raises:
      ValueError: runs of unequal lengths, missing channels, weather that
        does not cover a run.
    """
    if not isinstance(params, PlantParams):
        raise ValueError(f"stack_runs: params: expected a PlantParams, got {type(params).__name__}")
    if not isinstance(scales, LossScales):
        raise ValueError(f"stack_runs: scales: expected a LossScales, got {type(scales).__name__}")
    refs = _as_list(references, "stack_runs: references")
    for i, r in enumerate(refs):
        _check_reference(r, what=f"stack_runs: references[{i}]")
        missing = scales.missing_channels(r)
        if missing:
            raise ValueError(f"stack_runs: references[{i}]: the loss terms {scales.terms()} need channels {missing}")
    lengths = [r.n_steps for r in refs]
    if len(set(lengths)) > 1:
        raise ValueError(f"stack_runs: references: expected runs of equal length (they are vmapped), got {lengths} "
                         f"blocks; crop them to a common length with Trajectory.isel")
    weathers = _weathers(weather, len(refs), "stack_runs")
    inputs = _stack([run_inputs(params, r, w, warmup_days=warmup_days) for r, w in zip(refs, weathers)])
    channels = _loss_channels(scales, refs)
    stacked = _stack([dataclasses.replace(r.select(channels), start_s=CONTROL_STEP_S, utc_offset_h=0.0)
                      for r in refs])
    return inputs, stacked


def calibrate(params: PlantParams, references, weather, *, names: Sequence[str] = MULTIPLIERS,
              initial: Mapping[str, float] | None = None, steps: int = 50, learning_rate: float = 0.03,
              width_k: float = 0.2, scales: LossScales = LossScales(), warmup_days: int = 7,
              progress: bool = False) -> CalibrationResult:
    """Fit multipliers of ``params`` to one or several reference runs by gradient descent (Adam).

    The runs are replayed together under `jax.vmap` (`batch_loss`, through
    `loss_and_grad`), so they need equal lengths; the thermostats are
    relaxed to ``width_k`` during the fit. One compiled program serves
    every call with the same shapes, names, ``width_k``, ``scales`` and
    ``warmup_days``.

    Args:
      params: base `PlantParams` (e.g. `jbc.sims.plant.energyplus_params`).
      references: a 15-minute `jbc.signals.Trajectory`, or a sequence (or
        mapping) of them, each of ``K`` blocks (equal, whole days) holding
        the controls applied and the channels of the kept terms
        (`LossScales`), as EnergyPlus or `jbc.sims.plant.simulate` name them.
      weather: one `jbc.sims.weather.Weather` covering every run, or one per run.
      names: the multipliers to fit (`MULTIPLIERS`).
      initial: starting multipliers by name (a subset of ``names``; others start at 1).
      steps: Adam updates, >= 1.
      learning_rate: Adam's step size on the log-multipliers.
      width_k: thermostat relaxation width during the fit, K (> 0; `PlantParams.switch_width_k`).
      scales: the loss terms and tolerances.
      warmup_days: times each run's first day is replayed under its first controls.
      progress: show a progress bar (tqdm) over the steps.

    Returns:
      `CalibrationResult`.

    Raises:
      ValueError: unknown names, non-positive sizes or rates, references of
        unequal lengths, missing channels or weather that does not cover a run.
    """
    if not isinstance(params, PlantParams):
        raise ValueError(f"calibrate: params: expected a PlantParams, got {type(params).__name__}")
    params.validate()
    names = _check_names(names, what="calibrate: names")
    steps = check_int("steps", steps, 1, where="calibrate")
    learning_rate = _check_positive("calibrate: learning_rate", learning_rate)
    width_k = _check_positive("calibrate: width_k", width_k)
    warmup_days = check_int("warmup_days", warmup_days, 0, where="calibrate")
    if initial is not None and not isinstance(initial, Mapping):
        raise ValueError(f"calibrate: initial: expected a mapping of multipliers by name, got {initial!r}")
    try:
        theta = log_multipliers(initial, names=names, dtype=jnp.result_type(params.loop.c_j_per_k))
    except ValueError as err:
        raise ValueError(f"calibrate: initial: {err}") from None

    t0 = time.perf_counter()
    try:
        inputs, stacked = stack_runs(params, references, weather, scales=scales, warmup_days=warmup_days)
    except ValueError as err:
        raise ValueError(f"calibrate: {str(err).removeprefix('stack_runs: ')}") from None
    relaxed = params.replace(switch_width_k=width_k)
    opt = optax.adam(learning_rate)
    opt_state = opt.init(theta)
    history, term_history = [], {t: [] for t in scales.terms()}
    bar = Progress(steps, "calibrate", unit="step", disable=not progress)
    for i in range(steps + 1):
        (loss, terms), grad = loss_and_grad(theta, relaxed, inputs, stacked, scales)
        history.append(float(loss))
        for t, v in terms.items():
            term_history[t].append(float(v))
        if i == steps:
            break
        updates, opt_state = opt.update(grad, opt_state, theta)
        theta = optax.apply_updates(theta, updates)
        bar.update(1)
        bar.note(f"loss={history[-1]:.4g}")
    bar.close()
    return CalibrationResult(theta=theta, params=apply_multipliers(params, theta), loss_history=np.asarray(history),
                             term_history={t: np.asarray(v) for t, v in term_history.items()}, names=names,
                             wall_time_s=time.perf_counter() - t0)


# -- scoring ----------------------------------------------------------------------------------------

_SCORE_CHANNELS = signals.OUTPUTS + ("p_th", "p_el", "p_pv", "t_supply")


def score_runs(params: PlantParams, references, weather, *, warmup_days: int = 7,
               progress: bool = False) -> dict[str, dict]:
    """Errors of ``params`` on reference runs with exact switching (fitted or held-out runs alike).

    Each run is replayed with `jbc.sims.plant.fidelity.run_open_loop`
    (thermostats exact: ``switch_width_k = 0``) and scored with
    `jbc.sims.plant.fidelity.plant_errors`. Runs may differ in length.

    Args:
      params: `PlantParams` (e.g. `CalibrationResult.params`; the PV system
        should be the reference's, `jbc.sims.plant.energyplus_params` for EnergyPlus).
      references: a `jbc.signals.Trajectory`, a sequence of them (named
        ``run 0``, ``run 1``, ...) or a mapping ``{name: Trajectory}``, each
        holding the controls and ``t_zone_1..8``, ``p_th``, ``p_el``,
        ``p_pv``, ``t_supply``.
      weather: one `jbc.sims.weather.Weather` covering every run, or one per run.
      warmup_days: as `jbc.sims.plant.fidelity.run_open_loop`.
      progress: a progress bar over the runs.

    Returns:
      ``{name: plant_errors(...)}`` in the order given.
    """
    if not isinstance(params, PlantParams):
        raise ValueError(f"score_runs: params: expected a PlantParams, got {type(params).__name__}")
    warmup_days = check_int("warmup_days", warmup_days, 0, where="score_runs")
    if isinstance(references, Mapping):
        named = dict(references)
    else:
        named = {f"run {i}": r for i, r in enumerate(_as_list(references, "score_runs: references"))}
    weathers = _weathers(weather, len(named), "score_runs")
    exact = params.replace(switch_width_k=0.0)
    out = {}
    for (name, ref), w in tqdm(list(zip(named.items(), weathers)), disable=not progress, unit="run", desc="score"):
        if not isinstance(ref, signals.Trajectory):
            raise ValueError(f"score_runs: references[{name!r}]: expected a Trajectory, got {type(ref).__name__}")
        missing = [c for c in signals.CONTROLS + _SCORE_CHANNELS if c not in ref.channels]
        if missing:
            raise ValueError(f"score_runs: references[{name!r}]: channels {missing} are missing")
        u_c = np.asarray(ref.array(signals.CONTROLS), np.float64)
        traj = fidelity.run_open_loop(exact, u_c, w, float(ref.start_s) - CONTROL_STEP_S, warmup_days=warmup_days)
        out[name] = fidelity.plant_errors(traj, ref)
    return out
