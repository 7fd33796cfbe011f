"""The MPC of `jbc.control.mpc` as a pure JAX controller: closed loops in one `lax.scan`, many under `vmap`.

`JitMpcController` is `MpcController` with its SQP step through `jbc.solvers.sqp_jit.solve_jit` (the
same trust-region SQP, its QPs solved by the Riccati interior-point method in JAX) and every branch of
its step (observing the past, a non-finite state estimate, a failed solve) written as `jax.lax`
constructs. It is a pytree (the predictor and the fallback are its leaves; horizon, settings and
config are static), ``jittable``, so `jbc.control.runner.run_closed_loop` runs it with the JAX plant
inside ``lax.scan``, and `jbc.control.batch.run_closed_loops` runs several (stacked predictors, one
per instance) as one program. Its steps follow `MpcController`'s with ``RiccatiBackend`` QPs to
round-off, and the Clarabel path's to the QP tolerance (``tests/test_mpc_jit.py``).

What differs from `MpcController`: the QPs are banded (`SqpSettings.qp_form` ``"banded"``, as LSS-NL's
and the oracle's default; the condensed form of ENC-DEC has no jittable solver yet); inside the scan a
step has no message and no timing of its own (the runner records the chunk's wall time per block);
a state estimate that is not finite is a fallback as in `MpcController`, found by value, not by
skipping the solve (under ``vmap`` both branches of a condition are computed).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jbc.control.mpc import MpcState, check_mpc_arguments, initial_state, observe_block, step_problem
from jbc.control.protocol import Forecast, Observation, Status, StepInfo
from jbc.control.rule_based import RuleBased, rule_based
from jbc.models.protocol import SupportedPredictor
from jbc.pytree import Struct, static_field
from jbc.solvers.mpc_problem import MpcConfig
from jbc.solvers.ocp_qp import IpmSettings
from jbc.solvers.sqp import SqpSettings, default_controls
from jbc.solvers.sqp_jit import solve_jit
from jbc.status import USABLE

__all__ = ["JitMpcController"]


class JitMpcController(Struct):
    """MPC with a recurrent predictor, pure JAX (module docstring).

    Attributes:
      predictor: a `jbc.models.protocol.RecurrentPredictor` pytree (e.g. `jbc.models.LssNl`, or one
        stacked by `jbc.models.lss_nl.stack` under `vmap`), float64; or a predictor that reads the plant's
        state (``observe``, `jbc.control.oracle.Oracle`).
      fallback: the rule-based controller applied before a plan exists (RB 20).
      horizon: blocks ``H`` (96). n_past: observed blocks for the state estimate (96).
      power_bias_blocks: the online ``p_th`` bias of `MpcController` (0: off).
      config: the problem's `MpcConfig`. settings: the SQP's `SqpSettings` (banded QPs; its backend is
        not used). ipm: the QPs' `IpmSettings`.
      label: the name in tables (default ``"MPC"``, with the back-off where it is not 0).
    """

    predictor: object
    fallback: RuleBased = dataclasses.field(default_factory=lambda: rule_based(20.0))
    horizon: int = static_field(default=96)
    n_past: int = static_field(default=96)
    power_bias_blocks: int = static_field(default=0)
    config: MpcConfig = static_field(default=MpcConfig())
    settings: SqpSettings = static_field(default=SqpSettings())
    ipm: IpmSettings = static_field(default=IpmSettings())
    label: str = static_field(default="")

    jittable = True

    def __check_init__(self) -> None:
        check_mpc_arguments("JitMpcController", self.predictor, self.config, self.settings)
        for name in ("horizon", "n_past", "power_bias_blocks"):
            value, low = getattr(self, name), 0 if name == "power_bias_blocks" else 1
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"JitMpcController: {name}: expected an int >= {low}, got {value!r}")
        if not isinstance(self.ipm, IpmSettings):
            raise ValueError(f"JitMpcController: ipm: expected an IpmSettings, got {type(self.ipm).__name__}")
        if self.settings.qp_form != "banded":
            raise ValueError(f"JitMpcController: settings.qp_form: expected 'banded' (the jitted SQP's QPs), got "
                             f"{self.settings.qp_form!r}")
        if not isinstance(self.fallback, RuleBased):
            raise ValueError(f"JitMpcController: fallback: expected a RuleBased controller, got "
                             f"{type(self.fallback).__name__}")

    @property
    def name(self) -> str:
        return self.label or ("MPC" + (f" (back-off {self.config.backoff_k:g} K)" if self.config.backoff_k else ""))

    @property
    def admissible(self):
        return self.config.admissible

    def init(self) -> MpcState:
        return initial_state(self.horizon, self.n_past, self.power_bias_blocks)

    def act(self, state: MpcState, observation: Observation, forecast: Forecast):
        if forecast.horizon != self.horizon:  # static: known when the step is traced
            raise ValueError(f"JitMpcController.act: forecast: {forecast.horizon} blocks, expected the horizon "
                             f"{self.horizon}")
        past, observed, n_seen, n_missing, shifted, bias = observe_block(state, observation, self.power_bias_blocks)
        u_rule = self.fallback.act((), observation, forecast)[0].astype(state.plan.dtype)

        def wait():
            info = StepInfo(status=jnp.asarray(Status.FALLBACK, jnp.int32),
                            solver_status=jnp.asarray(Status.SOLVER_ERROR, jnp.int32), n_missing=n_missing)
            return u_rule, MpcState(past, observed, n_seen, state.plan, state.has_plan, bias), info

        def plan():
            return self._plan(state, observation, forecast, past, observed, n_seen, n_missing, shifted, bias, u_rule)

        return jax.lax.cond(n_seen < self.n_past, wait, plan)

    def _plan(self, state, observation, forecast, past, observed, n_seen, n_missing, shifted, bias, u_rule):
        if callable(getattr(self.predictor, "observe", None)):
            x0 = self.predictor.observe(observation.state, observation.t_s)
        else:  # NaN marks the missing samples for the predictor (jbc.models.protocol)
            x0 = self.predictor.init_state(jnp.where(observed, past, jnp.nan))
        finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(a)) for a in jax.tree_util.tree_leaves(x0)]))
        x0 = jax.tree_util.tree_map(lambda a: jnp.where(finite, a, jnp.zeros_like(a)), x0)
        b = 0.0 if bias is None else bias.value
        problem = step_problem(self.predictor, x0, forecast, self.config, b)
        u0 = jnp.where(state.has_plan, shifted, jnp.asarray(default_controls(self.horizon), shifted.dtype))
        sol = solve_jit(problem, u0, self.settings, self.ipm)
        ok = finite & jnp.isin(sol.status, jnp.asarray(USABLE))
        plan = jnp.asarray(sol.u_c, state.plan.dtype)
        z0 = sol.z[0, 0]
        if isinstance(self.predictor, SupportedPredictor):
            support = self.predictor.support(jnp.concatenate([plan[0], problem.disturbances[0]]), sol.y[0])
        else:
            support = jnp.asarray(-1.0)
        zero = jnp.zeros((), plan.dtype)
        info = StepInfo(status=jnp.where(ok, Status.OK, Status.FALLBACK).astype(jnp.int32),
                        iterations=jnp.where(finite, sol.iterations, 0).astype(jnp.int32),
                        objective=jnp.where(ok, sol.objective, zero),
                        solver_status=jnp.where(finite, sol.status, Status.SOLVER_ERROR).astype(jnp.int32),
                        predicted_p_th=jnp.where(ok, z0 + b, zero),
                        predicted_p_grid=jnp.where(ok, sol.p_grid[0], zero),
                        predicted_p_el=jnp.where(ok, z0 + b + forecast["p_other"][0], zero),
                        predicted_t_zone=jnp.where(ok, sol.y[0], jnp.zeros_like(sol.y[0])),
                        support=jnp.where(ok, support, -1.0), n_missing=n_missing)
        if bias is not None:
            bias = bias.replace(predicted=jnp.where(ok, z0, bias.predicted).astype(bias.predicted.dtype))
        have = state.has_plan
        u = jnp.where(ok, plan[0], jnp.where(have, shifted[0], u_rule))
        kept = jnp.where(have, shifted, state.plan)
        new = MpcState(past, observed, n_seen, jnp.where(ok, plan, kept), ok | have, bias)
        return u, new, info
