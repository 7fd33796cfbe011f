"""The paper's MPC with a model from a file: what ``jbc mpc`` runs (paper section 3 and Table 2).

`mpc_controller` reads a model file (LSS-NL or ENC-DEC) and builds the
`jbc.control.mpc.MpcController` with the paper's problem (grid exchange,
comfort band [19, 24] degC as an L1 penalty of weight 100, H = 96) and a
comfort back-off; `jbc.experiments.closed_loops.run_controllers` runs it
(resumable, with its KPI table and figure).
"""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jbc._limits import MPC_SETTINGS
from jbc.control.mpc import MpcController
from jbc.control.mpc_jit import JitMpcController
from jbc.control.oracle import DEFAULT_TANK_WIDTH_K, DEFAULT_ZONE_WIDTH_K, oracle_for_run
from jbc.models.files import load_model
from jbc.signals import DISTURBANCES
from jbc.sims.forecast_error import forecast_error_level
from jbc.solvers.mpc_problem import MpcConfig, MpcProblem
from jbc.solvers.sqp import SqpSettings

__all__ = ["SETTINGS", "mpc_controller", "oracle_controller", "problem_after_rule_based", "run_label"]

SETTINGS = MPC_SETTINGS  # the closed-loop settings of each model family (`jbc._limits.MPC_SETTINGS`)


def _settings(family: str, **given) -> dict:
    """``SETTINGS[family]`` with the ``given`` values that are not None."""
    return SETTINGS[family] | {k: v for k, v in given.items() if v is not None}


def run_label(model_path, backoff_k: float, support_min: float = 0.0, power_bias_blocks: int = 0,
              forecast_error: str = "perfect", forecast_seed: int = 0) -> str:
    """The file name of a run: ``mpc_<model stem>``, with ``_backoff<K>``, ``_support<S>`` and ``_bias<N>``
    where not 0, and ``_fc<level>`` (``_fc<level>_seed<N>`` for a seed other than 0) where the forecasts
    are not perfect (`jbc.sims.forecast_error.LEVELS`)."""
    return _label(Path(model_path).stem, backoff_k, support_min, power_bias_blocks, forecast_error, forecast_seed)


def _label(stem: str, backoff_k: float, support_min: float, power_bias_blocks: int = 0,
           forecast_error: str = "perfect", forecast_seed: int = 0) -> str:
    return (f"mpc_{stem}" + (f"_backoff{backoff_k:g}".replace(".", "_") if backoff_k else "")
            + (f"_support{support_min:g}".replace(".", "_") if support_min else "")
            + (f"_bias{power_bias_blocks}" if power_bias_blocks else "")
            + (f"_fc{forecast_error}" + (f"_seed{forecast_seed}" if forecast_seed else "")
               if forecast_error != "perfect" else ""))


def mpc_controller(model_path, *, backoff_k: float | None = None, support_min: float = 0.0, horizon: int = 96,
                   max_iter: int | None = None, curvature: str | None = None, rho: float = 100.0,
                   qp_form: str = "auto", jacobian_lags: int | None | str = "auto",
                   reduced_order: int | None | str = "auto", power_bias_blocks: int | None = None,
                   forecast_error: str = "perfect", forecast_seed: int = 0,
                   name: str | None = None, jitted: bool = False) -> tuple[str, MpcController]:
    """``(run label, controller)`` of the MPC with the model in ``model_path``.

    ``jitted``: the same MPC as a pure JAX controller (`jbc.control.JitMpcController`, banded QPs
    solved in JAX), which closed loops run inside ``lax.scan`` and batches under ``vmap``
    (`run_controllers`' ``batch``); LSS-NL only (ENC-DEC's condensed QPs have no jittable solver).

    ``backoff_k``, ``max_iter``, ``curvature``, ``power_bias_blocks``: None takes the model family's
    `SETTINGS`.

    ``name``: the controller's name in tables (default ``"MPC <model stem>"`` with its options).

    ``power_bias_blocks``: the online ``p_th`` bias correction (`MpcController`'s; 0: off).
    ``forecast_error``, ``forecast_seed``: the level (`jbc.sims.forecast_error.LEVELS`) and seed of the
    forecast errors the run will give it (`run_controllers`' arguments), for its label and name only.

    ``qp_form``: the SQP's QP (`jbc.solvers.sqp.SqpSettings.qp_form`); ``"auto"`` takes the faster one
    measured for the architecture: banded for LSS-NL (8 states), condensed for ENC-DEC (an LSTM state of
    2 x 64 or more, BENCHMARKS.md). ``reduced_order`` (condensed only, `SqpSettings.reduced_order`):
    ``"auto"`` is 16 states for ENC-DEC, whose QPs solved 9x faster than with the Jacobian truncated at
    32 blocks of lag (BENCHMARKS.md), ``None`` otherwise. ``jacobian_lags`` (condensed only,
    `SqpSettings.jacobian_lags`, the alternative to ``reduced_order``): ``"auto"`` is ``None``; given (``None``
    included: the whole Jacobian), ``reduced_order`` ``"auto"`` is ``None``.

    Raises:
      ValueError: an unreadable or foreign model file, or a bad setting (named).
    """
    model, _ = load_model(model_path)
    n_past = 96
    family = "ENC-DEC" if type(model).__name__ == "EncDec" else "LSS-NL"
    chosen = _settings(family, backoff_k=backoff_k, max_iter=max_iter, curvature=curvature,
                       power_bias_blocks=power_bias_blocks)
    backoff_k, power_bias_blocks = chosen["backoff_k"], chosen["power_bias_blocks"]
    if family == "ENC-DEC":
        model = model.astype(jnp.float64)  # the SQP works in float64; the model was trained in float32
        n_past = max(n_past, int(model.n_past))
        qp_form = "condensed" if qp_form == "auto" else qp_form
        reduced_order = 16 if reduced_order == "auto" and qp_form == "condensed" and jacobian_lags == "auto" \
            else reduced_order
    qp_form = "banded" if qp_form == "auto" else qp_form
    jacobian_lags = None if jacobian_lags == "auto" else jacobian_lags
    reduced_order = None if reduced_order == "auto" else reduced_order
    settings = SqpSettings(max_iter=chosen["max_iter"], curvature=chosen["curvature"], qp_form=qp_form,
                           jacobian_lags=jacobian_lags, reduced_order=reduced_order)
    if jitted and (family != "LSS-NL" or qp_form != "banded"):
        raise ValueError(f"mpc_controller: jitted: the jittable MPC solves banded QPs (LSS-NL); {model_path} is "
                         f"{family} with {qp_form} QPs")
    return _controller(model, Path(model_path).stem, n_past, settings, backoff_k=backoff_k, support_min=support_min,
                       horizon=horizon, rho=rho, power_bias_blocks=power_bias_blocks, forecast_error=forecast_error,
                       forecast_seed=forecast_seed, name=name, jitted=jitted)


def _controller(model, stem: str, n_past: int, settings: SqpSettings, *, backoff_k: float, support_min: float,
                horizon: int, rho: float, power_bias_blocks: int = 0, forecast_error: str = "perfect",
                forecast_seed: int = 0, name: str | None = None, jitted: bool = False) -> tuple[str, MpcController]:
    forecast_error_level(forecast_error)  # a known level, or ValueError
    config = MpcConfig(rho=float(rho), backoff_k=float(backoff_k), support_min=float(support_min))
    options = ([f"back-off {backoff_k:g} K"] * bool(backoff_k) + [f"support {support_min:g}"] * bool(support_min)
               + [f"p_th bias over {power_bias_blocks} blocks"] * bool(power_bias_blocks)
               + [f"{forecast_error} forecast errors, seed {forecast_seed}"] * (forecast_error != "perfect"))
    name = name or f"MPC {stem}" + (f" ({', '.join(options)})" if options else "")
    if jitted:
        controller = JitMpcController(model, horizon=horizon, n_past=n_past, config=config, settings=settings,
                                      power_bias_blocks=power_bias_blocks, label=name)
    else:
        controller = MpcController(model, horizon=horizon, n_past=n_past, config=config, settings=settings,
                                   power_bias_blocks=power_bias_blocks, name=name)
    return _label(stem, backoff_k, support_min, power_bias_blocks, forecast_error, forecast_seed), controller


def oracle_controller(plant, weather, *, start: str = "02-01", days: float = 59.0, warmup_days: float = 7.0,
                      backoff_k: float | None = None, horizon: int = 96, max_iter: int | None = None,
                      curvature: str | None = None, rho: float = 100.0, qp_form: str = "auto",
                      zone_width_k: float = DEFAULT_ZONE_WIDTH_K, tank_width_k: float = DEFAULT_TANK_WIDTH_K,
                      power_bias_blocks: int | None = None,
                      forecast_error: str = "perfect", forecast_seed: int = 0,
                      name: str | None = None) -> tuple[str, MpcController]:
    """``(run label, controller)`` of the oracle MPC for the run `run_controllers` makes of these arguments.

    The predictor is the plant itself, relaxed (`jbc.control.oracle`), on the run's own drivers; it reads
    the plant's state at every block. ``plant`` must be the JAX plant the run uses, ``weather``, ``start``,
    ``days`` and ``warmup_days`` the run's. ``qp_form`` ``"auto"`` is banded (the oracle's 35 states).
    ``name``: as `mpc_controller`'s. ``backoff_k``, ``max_iter``, ``curvature``, ``power_bias_blocks``:
    None takes ``SETTINGS["oracle"]``.
    ``forecast_error``, ``forecast_seed``: as `mpc_controller`'s (label and name only).
    """
    chosen = _settings("oracle", backoff_k=backoff_k, max_iter=max_iter, curvature=curvature,
                       power_bias_blocks=power_bias_blocks)
    from jbc.control.runner import start_seconds
    from jbc.experiments.closed_loops import days_to_blocks
    from jbc.sims.interface import CONTROL_STEP_S
    from jbc.sims.plant.jax_plant import as_weather

    w = as_weather(weather)
    n_warm = days_to_blocks("warmup_days", warmup_days)
    t_run = start_seconds(start, w) - n_warm * CONTROL_STEP_S
    model = oracle_for_run(plant, w, t_run, n_warm + days_to_blocks("days", days), horizon=horizon,
                           zone_width_k=zone_width_k, tank_width_k=tank_width_k)
    settings = SqpSettings(max_iter=chosen["max_iter"], curvature=chosen["curvature"],
                           qp_form="banded" if qp_form == "auto" else qp_form)
    return _controller(model, "oracle", 1, settings, backoff_k=chosen["backoff_k"], support_min=0.0, horizon=horizon,
                       rho=rho, power_bias_blocks=chosen["power_bias_blocks"], forecast_error=forecast_error,
                       forecast_seed=forecast_seed, name=name)


def problem_after_rule_based(predictor, weather, *, start: str = "02-10", horizon: int = 96, n_past: int = 96,
                             plant=None, config: MpcConfig = MpcConfig(), setpoint_c: float = 20.0) -> MpcProblem:
    """One MPC problem as the controller would meet it after ``n_past`` blocks of rule-based control.

    The plant (default: the JAX plant) runs RB ``setpoint_c`` from ``n_past`` blocks before ``start``; the
    predictor's state comes from those observed blocks, the forecasts are the plant's perfect ones for
    the ``horizon`` blocks from ``start``. A fixed, reproducible instance for benchmarks and examples.
    """
    from jbc.control.rule_based import rule_based
    from jbc.control.runner import run_closed_loop, start_seconds
    from jbc.models.protocol import MODEL_CHANNELS
    from jbc.sims.interface import CONTROL_STEP_S, FORECAST_CHANNELS
    from jbc.sims.plant import JaxPlant
    from jbc.sims.plant.jax_plant import as_weather

    plant = JaxPlant() if plant is None else plant
    w = as_weather(weather)
    t0 = start_seconds(start, w)
    res = run_closed_loop(rule_based(setpoint_c), plant, w, start=t0 - n_past * CONTROL_STEP_S, n_blocks=n_past)
    past = jnp.asarray(res.trajectory.array(MODEL_CHANNELS))
    episode = plant.reset(w, t0, 1, horizon=horizon)
    fc = np.asarray(episode.forecast)[:horizon]
    col = {c: fc[:, FORECAST_CHANNELS.index(c)] for c in FORECAST_CHANNELS}
    u_nc = jnp.asarray(np.stack([col[c] for c in DISTURBANCES], axis=-1))
    return MpcProblem(predictor, predictor.init_state(past), u_nc, jnp.asarray(col["p_other"]),
                      jnp.asarray(col["p_pv"]), config)
