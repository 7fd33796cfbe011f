"""Model-predictive control (paper section 3) under the `Controller` protocol, for any recurrent predictor.

At each block the controller

1. appends the plant's last block (``u``, ``y``, ``p_th``: the model's
   channels, `jbc.models.protocol.MODEL_CHANNELS`) to the observed past it
   keeps in its state, and estimates the predictor's state from the last
   ``n_past`` blocks (`Predictor.init_state`); a predictor that reads the
   plant's own state instead (the oracle, `jbc.control.oracle.Oracle`, with
   an ``observe(plant_state, t_s)`` method) takes it from the observation;
2. builds the step's `jbc.solvers.MpcProblem` from the perfect forecasts
   (weather, PV, non-thermal loads) and solves it with the SQP
   (`jbc.solvers.sqp.solve`), warm-started from its previous plan shifted
   by one block (the last block repeated);
3. applies the plan's first block. When the SQP fails, it applies the
   previous plan shifted, else (no plan yet) the rule-based fallback's
   action, and records `Status.FALLBACK` with the solver's own status and
   message (`StepInfo.message`). Until ``n_past`` blocks are observed it
   applies the fallback too.

Optionally (``power_bias_blocks > 0``; off by default, as in the paper)
the controller learns the predictor's ``p_th`` bias online, as an
offset-free MPC learns an output disturbance: the error of each applied
block's predicted ``p_th`` against what the plant then drew, averaged over
the last ``power_bias_blocks`` blocks (a running mean until that many are
seen, then exponential), is added to every block of the plan's ``p_th``.
The grid exchange is ``|p_el - p_pv|``, so where the predictor
underestimates the heat pump's power (measured: 2.5 against 6.5 kW for a
ridge at its MPC's operating points) the optimiser believes it exports PV
it in fact draws from the grid, and shifts heat into the sunny hours to
use it; the corrected plan sees the import.

A missing sample (a non-finite model channel in the observation: a dropped
sensor reading) is kept as missing: the predictor's state estimate skips or
imputes it (`jbc.models.protocol`), the step solves as any other and records
how many channels were missing (`StepInfo.n_missing`). What the SQP may
raise as a numerical outcome (`SOLVER_FAILURES`) is a fallback; any other
exception (a wrong shape or type, float64 switched off after the controller
was built) is a bug to see and propagates from `act`.

Each step records the predicted objective and, of the applied block, the
predicted ``p_th`` (bias correction included), ``p_el``, grid exchange,
zone temperatures and the model's support (`jbc.control.protocol.StepInfo`),
beside what the plant then did (`jbc.eval.diagnostics` compares them). The
controller's state is a pytree of arrays, so the closed-loop runner
checkpoints and resumes it.
"""

from __future__ import annotations

import dataclasses
import re
import time

import jax
import jax.numpy as jnp
import numpy as np

from jbc import signals
from jbc._validation import check_int
from jbc.control.protocol import Forecast, Observation, Status, StepInfo
from jbc.control.rule_based import RuleBased, rule_based
from jbc.models.protocol import MODEL_CHANNELS, RecurrentPredictor, SupportedPredictor
from jbc.pytree import Struct
from jbc.solvers.mpc_problem import MpcConfig, MpcProblem
from jbc.solvers.sqp import SqpSettings, default_backend, default_controls, solve

__all__ = ["SOLVER_FAILURES", "MpcController", "MpcState", "PowerBias", "check_mpc_arguments", "initial_state",
           "observe_block", "step_problem"]

#: What `jbc.solvers.sqp.solve` may raise as a solver outcome: numerical failures of its host-side
#: arithmetic and linear algebra. The QP backends return their solvers' own failures (Clarabel's
#: exceptions included) as data (`jbc.solvers.qp.QPBackend`); anything else is a bug or a misuse.
SOLVER_FAILURES: tuple[type[BaseException], ...] = (ArithmeticError, np.linalg.LinAlgError)


class MpcState(Struct):
    """What the MPC carries from block to block (all arrays, finite, so checkpoints hold it).

    Attributes:
      past: the last ``n_past`` observed blocks ``[n_past, 21]`` (`MODEL_CHANNELS`), oldest first;
        0 where a sample was missing.
      observed: ``[n_past, 21]`` bool, where ``past`` holds a sample.
      n_seen: blocks observed so far (int).
      plan: the last plan ``[H, 9]`` (degC).
      has_plan: whether ``plan`` is one (bool).
      p_th_bias: the online ``p_th`` bias (`PowerBias`), or ``None`` where it is off.
    """

    past: jax.Array
    observed: jax.Array
    n_seen: jax.Array
    plan: jax.Array
    has_plan: jax.Array
    p_th_bias: object = None

    #: equal in every instance of a batch (`jbc.control.batch.carry_axes`): the blocks observed so far
    shared_in_batch = ("n_seen",)


class PowerBias(Struct):
    """The MPC's online estimate of its predictor's ``p_th`` error (module docstring).

    Attributes:
      value: mean of measured less predicted ``p_th`` of the applied blocks, kW.
      count: errors averaged so far (int).
      predicted: the predictor's own ``p_th`` of the block just applied, kW (NaN: none, a fallback).
    """

    value: jax.Array
    count: jax.Array
    predicted: jax.Array

    def update(self, measured, blocks: int) -> "PowerBias":
        """The estimate after the plant drew ``measured`` kW in the block ``predicted`` was made for."""
        e = measured - self.predicted
        seen = jnp.isfinite(e)
        count = jnp.where(seen, jnp.minimum(self.count + 1, blocks), self.count)
        value = jnp.where(seen, self.value + (jnp.where(seen, e, 0.0) - self.value) / jnp.maximum(count, 1),
                          self.value)
        return PowerBias(value, count.astype(jnp.int32), jnp.full_like(self.predicted, jnp.nan))


@jax.jit
def _init_state(predictor, past):
    return predictor.init_state(past)


@jax.jit
def _block_support(predictor, u, y):
    return predictor.support(u, y)


def check_mpc_arguments(who: str, predictor, config, settings) -> None:
    """Raise ``ValueError`` (from ``who``) unless float64 is on and the predictor, the `MpcConfig` and the
    `SqpSettings` are what an MPC controller needs (`MpcController`, `jbc.control.mpc_jit.JitMpcController`)."""
    if not jax.config.jax_enable_x64:
        raise ValueError(f"{who}: the SQP needs float64; enable it with "
                         "jax.config.update('jax_enable_x64', True) in your entry point")
    if not isinstance(predictor, RecurrentPredictor):
        raise ValueError(f"{who}: predictor: expected a recurrent predictor (init_state, predict and "
                         f"step; jbc.models.protocol.RecurrentPredictor), got {type(predictor).__name__}")
    if not isinstance(config, MpcConfig):
        raise ValueError(f"{who}: config: expected an MpcConfig, got {type(config).__name__}")
    if not isinstance(settings, SqpSettings):
        raise ValueError(f"{who}: settings: expected an SqpSettings, got {type(settings).__name__}")


def observe_block(state: MpcState, observation: Observation, power_bias_blocks: int):
    """The MPC's bookkeeping of one observation (pure JAX): ``(past, observed, n_seen, n_missing, shifted
    plan, p_th bias)``, as `MpcState`'s fields after the block and the previous plan shifted by one block."""
    row = jnp.asarray(observation.values)[np.array([observation.channels.index(c) for c in MODEL_CHANNELS])]
    seen = jnp.isfinite(row)
    past = jnp.concatenate([state.past[1:], jnp.where(seen, row, 0)[None].astype(state.past.dtype)])
    observed = jnp.concatenate([state.observed[1:], seen[None]])
    n_missing = jnp.sum(~seen).astype(jnp.int32)
    shifted = jnp.concatenate([state.plan[1:], state.plan[-1:]])
    bias = state.p_th_bias
    if bias is not None:
        bias = bias.update(row[MODEL_CHANNELS.index("p_th")], power_bias_blocks)
    return past, observed, state.n_seen + 1, n_missing, shifted, bias


def step_problem(predictor, state, forecast: Forecast, config: MpcConfig, p_th_bias=0.0) -> MpcProblem:
    """The step's `MpcProblem` from a predictor state and the forecasts (``H`` rows); ``p_th_bias`` (kW) is
    added to every block's ``p_th`` (it enters with the other loads)."""
    u_nc = jnp.stack([forecast[c] for c in signals.DISTURBANCES], axis=-1)
    return MpcProblem(predictor, state, u_nc, forecast["p_other"] + p_th_bias, forecast["p_pv"], config)


def initial_state(horizon: int, n_past: int, power_bias_blocks: int) -> MpcState:
    """The MPC's state before its first observation."""
    dtype = jnp.result_type(float)
    shape = (n_past, len(MODEL_CHANNELS))
    bias = (PowerBias(jnp.asarray(0.0, dtype), jnp.asarray(0, jnp.int32), jnp.asarray(jnp.nan, dtype))
            if power_bias_blocks else None)
    return MpcState(jnp.zeros(shape, dtype), jnp.zeros(shape, bool), jnp.asarray(0, jnp.int32),
                    jnp.asarray(default_controls(horizon), dtype), jnp.asarray(False), bias)


class MpcController:
    """MPC with a recurrent predictor (module docstring).

    Args:
      predictor: a `jbc.models.protocol.RecurrentPredictor` (e.g. `jbc.models.LssNl`), float64.
      horizon: blocks ``H`` (96, a day, as the paper).
      config: the problem's `MpcConfig` (penalty, comfort band, back-off, admissible set).
      settings: the SQP's `SqpSettings` (its QP backend is kept, so set-ups are reused between steps).
      n_past: observed blocks for the state estimate (96).
      fallback: the rule-based controller applied before a plan exists (RB 20).
      power_bias_blocks: blocks over which the predictor's ``p_th`` bias is learned online and added
        to its plans (module docstring); 0 (default, the paper's MPC): no correction.
      name: the label in tables (default ``"MPC"``, with the back-off where it is not 0).
    """

    jittable = False

    def __init__(self, predictor, *, horizon: int = 96, config: MpcConfig = MpcConfig(),
                 settings: SqpSettings = SqpSettings(), n_past: int = 96, fallback: RuleBased | None = None,
                 power_bias_blocks: int = 0, name: str | None = None):
        check_mpc_arguments("MpcController", predictor, config, settings)
        self.horizon = check_int("horizon", horizon, 1, where="MpcController")
        self.n_past = check_int("n_past", n_past, 1, where="MpcController")
        self.power_bias_blocks = check_int("power_bias_blocks", power_bias_blocks, 0, where="MpcController")
        self.predictor = predictor
        #: the predictor reads the plant's state from each observation (the oracle) instead of estimating it
        self.observes_plant = callable(getattr(predictor, "observe", None))
        self.config = config
        if settings.backend is None:
            settings = dataclasses.replace(settings, backend=default_backend(settings.qp_form))
        self.settings = settings
        self.fallback = fallback if fallback is not None else rule_based(20.0)
        self.admissible = config.admissible
        self.name = name or ("MPC" + (f" (back-off {config.backoff_k:g} K)" if config.backoff_k else ""))

    def fingerprint(self) -> tuple:
        """What identifies this controller in a checkpoint: ``(arrays, text)`` (`jbc.control.runner`)."""
        settings = dataclasses.replace(self.settings, backend=None)
        config = repr(self.config)
        if not self.config.guarded:  # written as before the support guard existed, so that those runs resume
            config = re.sub(r", support_min=[^,)]*, support_rho=[^,)]*", "", config)
        # the default QP form: written as before it existed, so that those runs resume
        settings = repr(settings).replace(", qp_form='banded', jacobian_lags=None, reduced_order=None", "")
        text = f"{self.horizon}|{self.n_past}|{config}|{settings}|{self.settings.backend!r}"
        if self.power_bias_blocks:  # only where on, so that the runs from before it existed resume
            text += f"|power_bias_blocks={self.power_bias_blocks}"
        return (self.predictor, self.fallback), text

    def init(self) -> MpcState:
        return initial_state(self.horizon, self.n_past, self.power_bias_blocks)

    def problem(self, state, forecast: Forecast, p_th_bias=0.0) -> MpcProblem:
        """The step's `MpcProblem` from a predictor state and the forecasts (``H`` rows).

        ``p_th_bias`` (kW) is added to every block's ``p_th``; it enters with the other loads.
        """
        return step_problem(self.predictor, state, forecast, self.config, p_th_bias)

    def _support(self, problem: MpcProblem, sol) -> jax.Array:
        """The predictor's support of the applied block (-1 for a predictor without one)."""
        if not isinstance(self.predictor, SupportedPredictor):
            return jnp.asarray(-1.0)
        u = jnp.concatenate([jnp.asarray(sol.u_c[0]), jnp.asarray(problem.disturbances[0])])
        return _block_support(self.predictor, u, jnp.asarray(sol.y[0]))

    def act(self, state: MpcState, observation: Observation, forecast: Forecast):
        tic = time.perf_counter()
        past, observed, n_seen, n_missing, shifted, bias = observe_block(state, observation, self.power_bias_blocks)
        b = 0.0 if bias is None else bias.value
        waiting = int(n_seen) < self.n_past
        if waiting or forecast.horizon != self.horizon:
            u = self.fallback.act((), observation, forecast)[0]
            message = (f"observing the past: {int(n_seen)} of {self.n_past} blocks" if waiting else
                       f"the forecast has {forecast.horizon} blocks, expected the horizon {self.horizon}")
            info = StepInfo(status=jnp.asarray(Status.FALLBACK, jnp.int32),
                            solver_status=jnp.asarray(Status.SOLVER_ERROR, jnp.int32),
                            solve_time_s=jnp.asarray(time.perf_counter() - tic), n_missing=n_missing,
                            message=message)
            return u, MpcState(past, observed, n_seen, state.plan, state.has_plan, bias), info
        sol, problem, solver_status, message = None, None, Status.SOLVER_ERROR, ""
        if self.observes_plant:
            x0 = self.predictor.observe(observation.state, observation.t_s)
        else:  # NaN marks the missing samples for the predictor (jbc.models.protocol)
            x0 = _init_state(self.predictor, jnp.where(observed, past, jnp.nan))
        if not all(bool(jnp.all(jnp.isfinite(leaf))) for leaf in jax.tree_util.tree_leaves(x0)):
            message = "the predictor's state estimate is not finite"
        else:
            problem = self.problem(x0, forecast, b)
            try:
                sol = solve(problem, np.asarray(shifted) if bool(state.has_plan) else None, settings=self.settings)
                solver_status, message = sol.status, sol.message
            except SOLVER_FAILURES as err:  # a numerical failure is a solver outcome: fall back
                message = f"the SQP raised {type(err).__name__}: {err}"
        if sol is not None and sol.status.ok:
            plan = jnp.asarray(sol.u_c, state.plan.dtype)
            info = StepInfo(status=jnp.asarray(Status.OK, jnp.int32), iterations=jnp.asarray(sol.iterations, jnp.int32),
                            objective=jnp.asarray(sol.objective), solver_status=jnp.asarray(sol.status, jnp.int32),
                            predicted_p_th=jnp.asarray(sol.z[0, 0] + b), predicted_p_grid=jnp.asarray(sol.p_grid[0]),
                            predicted_p_el=jnp.asarray(sol.z[0, 0] + b + forecast["p_other"][0]),
                            predicted_t_zone=jnp.asarray(sol.y[0]), support=self._support(problem, sol),
                            n_missing=n_missing, message=message)
            if bias is not None:
                bias = bias.replace(predicted=jnp.asarray(sol.z[0, 0], bias.predicted.dtype))
            new = MpcState(past, observed, n_seen, plan, jnp.asarray(True), bias)
            u = plan[0]
        else:
            have = bool(state.has_plan)
            u = shifted[0] if have else self.fallback.act((), observation, forecast)[0]
            info = StepInfo(status=jnp.asarray(Status.FALLBACK, jnp.int32),
                            iterations=jnp.asarray(sol.iterations if sol is not None else 0, jnp.int32),
                            solver_status=jnp.asarray(solver_status, jnp.int32), n_missing=n_missing,
                            message=message)
            new = MpcState(past, observed, n_seen, shifted if have else state.plan, state.has_plan, bias)
        info = info.replace(solve_time_s=jnp.asarray(time.perf_counter() - tic))
        return u, new, info
