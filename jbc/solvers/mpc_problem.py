"""The MPC problem of one control step (paper eq. 3-5), as a value.

Over ``H`` blocks, minimise the grid exchange plus an exact L1 penalty on
comfort violations::

    sum_k |p_other_k + z_k - p_pv_k|
      + rho * sum_{k,i} (max(0, lb - y_ki) + max(0, y_ki - ub))

over the controls ``u_c [H, 9]``, with ``y, z`` the predictor's forecasts
from its state under ``u = (u_c, u_nc)``, subject to the setpoint ranges
and the tank rule (`jbc.constraints.AdmissibleSet`). The comfort band is
``[19 + backoff, 24 - backoff]`` degC as the optimiser sees it; the
violations reported beside (`comfort_violation`) are against the band
itself. Powers in kW, temperatures in degC; sums over blocks of kW (a mean
power times ``H``).

Optionally (``MpcConfig.support_min > 0``, off by default as in the paper)
a second L1 penalty keeps the plan where the model has seen data:
``support_rho * sum_k max(0, support_min - r_k)`` with ``r_k`` the
predictor's support of block ``k`` (`jbc.models.protocol.SupportedPredictor`;
LSS-NL: the kernel density of its ridge, which far from the training points
predicts its offset whatever the true power, a region an optimiser would
otherwise seek out).

Everything here is pure JAX over the `MpcProblem` pytree: `evaluate` is the
objective the SQP's merit is, jittable and differentiable in ``u_c``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jbc import signals
from jbc._validation import check_array
from jbc.constraints import COMFORT_BAND_C, AdmissibleSet, band_violation
from jbc.pytree import Struct, static_field

__all__ = ["MpcConfig", "MpcEvaluation", "MpcProblem", "evaluate", "model_inputs"]

N_C, N_NC = len(signals.CONTROLS), len(signals.DISTURBANCES)


class MpcConfig(Struct):
    """What the objective and constraints are, apart from the forecasts (all static).

    Attributes:
      rho: weight of the L1 comfort penalty (per K per block, against kW of grid exchange), > 0.
      comfort_c: the comfort band ``(low, high)`` degC.
      backoff_k: how far inside the band the optimiser aims (K, >= 0, less than half the band).
      admissible: the hard constraints on the controls (ranges and, by default, the tank rule).
      support_min: the least support of every block's ``(u, y)`` the plan aims for, soft (>= 0;
        0: no guard, the paper's problem). For LSS-NL a kernel density: a training point counts
        1 at itself; module docstring.
      support_rho: weight of the support penalty (per unit of support per block, against kW), > 0.
    """

    rho: float = static_field(default=100.0)
    comfort_c: tuple[float, float] = static_field(default=COMFORT_BAND_C)
    backoff_k: float = static_field(default=0.0)
    admissible: AdmissibleSet = static_field(default=AdmissibleSet())
    support_min: float = static_field(default=0.0)
    support_rho: float = static_field(default=1.0)

    def __check_init__(self) -> None:
        for name, lowest in (("rho", None), ("support_rho", None), ("support_min", 0.0)):
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) \
                and (v > 0 if lowest is None else v >= lowest)
            if not ok:
                raise ValueError(f"MpcConfig.{name}: expected a finite float {'> 0' if lowest is None else '>= 0'}, "
                                 f"got {v!r}")
        c = self.comfort_c
        if not (isinstance(c, tuple) and len(c) == 2
                and all(isinstance(v, (int, float)) and np.isfinite(v) for v in c) and c[0] < c[1]):
            raise ValueError(f"MpcConfig.comfort_c: expected a tuple (low, high) of degC with low < high, got {c!r}")
        lo, hi = c
        b = self.backoff_k
        if not (isinstance(b, (int, float)) and np.isfinite(b) and 0.0 <= b < 0.5 * (hi - lo)):
            raise ValueError(f"MpcConfig.backoff_k: expected a float in [0, {0.5 * (hi - lo):g}) K (less than half "
                             f"the comfort band {self.comfort_c}), got {b!r}")
        if not isinstance(self.admissible, AdmissibleSet):
            raise ValueError(f"MpcConfig.admissible: expected a jbc.constraints.AdmissibleSet, got "
                             f"{type(self.admissible).__name__}")

    @property
    def guarded(self) -> bool:
        """Whether the support penalty is on (``support_min > 0``)."""
        return self.support_min > 0

    @property
    def band(self) -> tuple[float, float]:
        """The band the optimiser sees: ``(low + backoff, high - backoff)`` degC."""
        return self.comfort_c[0] + self.backoff_k, self.comfort_c[1] - self.backoff_k


class MpcProblem(Struct):
    """One control step's problem: a predictor, its state, the forecasts and a configuration.

    Attributes:
      predictor: a `jbc.models.protocol.Predictor` (a pytree).
      state: the predictor's state at the start of the horizon (`Predictor.init_state`).
      disturbances: forecast ``u_nc [H, 3]`` (``ghi`` W/m2, ``t_out`` degC, ``rh`` %), the model's inputs.
      p_other: forecast appliance and lighting power ``[H]`` kW.
      p_pv: forecast PV power ``[H]`` kW.
      config: `MpcConfig`.
    """

    predictor: object
    state: object
    disturbances: jax.Array
    p_other: jax.Array
    p_pv: jax.Array
    config: MpcConfig = static_field(default=MpcConfig())

    @property
    def horizon(self) -> int:
        """``H``, blocks."""
        return int(np.shape(self.disturbances)[-2])

    def __check_init__(self) -> None:
        d = np.shape(self.disturbances)
        if len(d) != 2 or d[1] != N_NC or d[0] < 1:
            raise ValueError(f"MpcProblem.disturbances: expected shape [H, {N_NC}] ({', '.join(signals.DISTURBANCES)})"
                             f" with H >= 1, got {list(d)}")
        for name in ("p_other", "p_pv"):
            if tuple(np.shape(getattr(self, name))) != (d[0],):
                raise ValueError(f"MpcProblem.{name}: expected shape [{d[0]}] (one value per block of the "
                                 f"disturbances), got {list(np.shape(getattr(self, name)))}")
        for name in ("disturbances", "p_other", "p_pv"):
            check_array("MpcProblem", name, getattr(self, name))
        if not isinstance(self.config, MpcConfig):
            raise ValueError(f"MpcProblem.config: expected an MpcConfig, got {type(self.config).__name__}")
        if self.config.guarded and not callable(getattr(self.predictor, "support", None)):
            raise ValueError(f"MpcProblem.config: support_min {self.config.support_min} needs a predictor with a "
                             f"support(u, y) method (jbc.models.protocol.SupportedPredictor); "
                             f"{type(self.predictor).__name__} has none")


class MpcEvaluation(Struct):
    """The objective of a control sequence and its parts.

    Attributes:
      objective: ``grid + rho * violation + support_rho * support_deficit`` (the SQP's merit).
      grid: ``sum_k |p_other + z - p_pv|`` (kW summed over blocks).
      violation: comfort violation in the optimiser's (backed-off) band, K summed over blocks and zones.
      comfort_violation: the same against the comfort band itself.
      support_deficit: ``sum_k max(0, support_min - r_k)`` (0 unguarded).
      y: zone temperatures ``[H, 8]`` degC. z: ``p_th`` ``[H, 1]`` kW.
      p_grid: ``p_other + z - p_pv`` ``[H]`` kW.
      r: the support ``[H, 1]`` where guarded, else ``[H, 0]``.
    """

    objective: jax.Array
    grid: jax.Array
    violation: jax.Array
    comfort_violation: jax.Array
    support_deficit: jax.Array
    y: jax.Array
    z: jax.Array
    p_grid: jax.Array
    r: jax.Array


def model_inputs(problem: MpcProblem, u_c: jax.Array) -> jax.Array:
    """The predictor's inputs ``u [H, 12]`` (``u_c``, then the forecast disturbances)."""
    return jnp.concatenate([u_c, jnp.asarray(problem.disturbances, u_c.dtype)], axis=-1)


def evaluate_outputs(problem: MpcProblem, y: jax.Array, z: jax.Array, r: jax.Array | None = None) -> MpcEvaluation:
    """`MpcEvaluation` of predicted ``y [H, 8]``, ``z [H, 1]`` and support ``r [H, n_r]`` (needed where guarded)."""
    cfg = problem.config
    if r is None:
        if cfg.guarded:
            raise ValueError("evaluate_outputs: r: the problem guards the support (MpcConfig.support_min > 0); "
                             "pass the support [H, 1] of the plan")
        r = jnp.zeros((y.shape[0], 0), y.dtype)
    p_grid = problem.p_other + z[:, 0] - problem.p_pv
    grid = jnp.sum(jnp.abs(p_grid))
    violation = jnp.sum(band_violation(y, *cfg.band))
    comfort = jnp.sum(band_violation(y, *cfg.comfort_c))
    deficit = jnp.sum(jnp.maximum(cfg.support_min - r, 0.0))
    return MpcEvaluation(grid + cfg.rho * violation + cfg.support_rho * deficit, grid, violation, comfort, deficit,
                         y, z, p_grid, r)


def evaluate(problem: MpcProblem, u_c: jax.Array) -> MpcEvaluation:
    """The objective of controls ``u_c [H, 9]`` under the predictor (pure JAX; `jax.grad` applies)."""
    u = model_inputs(problem, u_c)
    y, z = problem.predictor.predict(problem.state, u)
    r = jax.vmap(problem.predictor.support)(u, y)[:, None] if problem.config.guarded else None
    return evaluate_outputs(problem, y, z, r)
