"""Where a model misleads the MPC: each step's predictions of the applied block beside what the plant then did.

An MPC run records, per step (`jbc.control.protocol.StepInfo`), the predicted
``p_el`` and zone temperatures of the block it applied, the plan's predicted
objective over its horizon and its model's support there. `prediction_diagnostics`
sets them beside the recorded plant values; the realised objective of a plan
is the same sum over the same ``H`` blocks of the recorded trajectory (grid
exchange plus ``rho`` times the comfort violation, against the comfort band
itself: the trajectory does not know the back-off). `plot_prediction_diagnostics`
draws predicted against realised ``p_el`` coloured by the supply setpoint,
and the objectives.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jbc.constraints import COMFORT_BAND_C
from jbc.signals import OUTPUTS, Trajectory
from jbc.status import Status

__all__ = ["PredictionDiagnostics", "format_diagnostics", "plot_prediction_diagnostics", "prediction_diagnostics"]


@dataclass(frozen=True)
class PredictionDiagnostics:
    """Per solved step (``T`` of them), predicted beside realised.

    Attributes:
      step: the steps' indices in the trajectory ``[T]``.
      p_el: ``(predicted, realised)`` building electric power of the applied block, ``[T]`` each, kW.
      t_zone: ``(predicted, realised)`` zone temperatures at the block's end, ``[T, 8]`` each, degC.
      sp_hp: the applied supply setpoint ``[T]``, degC.
      objective: ``(predicted, realised)`` over the plan's horizon ``[T]`` each (NaN where the horizon
        runs past the record), kW summed over blocks plus ``rho`` K summed over blocks and zones.
      support: the model's support of the applied block ``[T]`` (-1 where the model has none).
      horizon: ``H``, blocks. rho: the comfort weight of the realised objective.
    """

    step: np.ndarray
    p_el: tuple[np.ndarray, np.ndarray]
    t_zone: tuple[np.ndarray, np.ndarray]
    sp_hp: np.ndarray
    objective: tuple[np.ndarray, np.ndarray]
    support: np.ndarray
    horizon: int
    rho: float

    @property
    def p_el_bias(self) -> float:
        """Mean predicted minus realised ``p_el``, kW (negative: the model thinks power is cheaper)."""
        return float(np.mean(self.p_el[0] - self.p_el[1])) if self.step.size else float("nan")

    @property
    def p_el_mae(self) -> float:
        return float(np.mean(np.abs(self.p_el[0] - self.p_el[1]))) if self.step.size else float("nan")

    @property
    def t_zone_bias(self) -> float:
        """Mean predicted minus realised zone temperature, K (positive: the model thinks zones are warmer)."""
        return float(np.mean(self.t_zone[0] - self.t_zone[1])) if self.step.size else float("nan")

    @property
    def objective_ratio(self) -> float:
        """Median of predicted over realised horizon objective (1: the plans' costs came true)."""
        p, r = self.objective
        ok = np.isfinite(r) & (r > 0)
        return float(np.median(p[ok] / r[ok])) if ok.any() else float("nan")


def prediction_diagnostics(traj: Trajectory, *, horizon: int = 96, rho: float = 100.0,
                           comfort_c: tuple[float, float] = COMFORT_BAND_C) -> PredictionDiagnostics:
    """`PredictionDiagnostics` of an MPC run's recorded trajectory (`jbc.control.runner.ClosedLoopResult.trajectory`).

    Raises:
      ValueError: the trajectory has no per-step prediction records (not an MPC run of this jbc).
    """
    need = ("status", "predicted_p_el", "objective", "support", "p_el", "p_pv", "sp_hp")
    missing = [c for c in need + tuple(f"predicted_{c}" for c in OUTPUTS) if c not in traj.channels]
    if missing:
        raise ValueError(f"prediction_diagnostics: traj: expected an MPC run's records; missing channels {missing}")
    col = lambda c: np.asarray(traj[c], float)  # noqa: E731
    t_zone = np.asarray(traj.array(OUTPUTS), float)
    pred_zone = np.asarray(traj.array(tuple(f"predicted_{c}" for c in OUTPUTS)), float)
    grid = np.abs(col("p_el") - col("p_pv"))
    low, high = comfort_c
    viol = np.sum(np.maximum(low - t_zone, 0.0) + np.maximum(t_zone - high, 0.0), axis=1)
    per_block = grid + rho * viol
    csum = np.concatenate([[0.0], np.cumsum(per_block)])
    n = len(per_block)
    steps = np.flatnonzero(col("status") == Status.OK)
    end = steps + horizon
    realised = np.where(end <= n, csum[np.minimum(end, n)] - csum[steps], np.nan)
    return PredictionDiagnostics(steps, (col("predicted_p_el")[steps], col("p_el")[steps]),
                                 (pred_zone[steps], t_zone[steps]), col("sp_hp")[steps],
                                 (col("objective")[steps], realised), col("support")[steps], int(horizon), float(rho))


def format_diagnostics(d: PredictionDiagnostics) -> str:
    """The diagnostics in three Markdown lines."""
    return (f"- applied block, predicted against realised ({d.step.size} solved steps): p_el bias "
            f"{d.p_el_bias:+.2f} kW, MAE {d.p_el_mae:.2f} kW; zone temperature bias {d.t_zone_bias:+.2f} K\n"
            f"- plan objective over the {d.horizon}-block horizon, predicted / realised: "
            + (f"median {d.objective_ratio:.2f}\n" if np.isfinite(d.objective_ratio)
               else "none known (no plan's horizon ends inside the run)\n")
            + (f"- support of the applied block: median {np.median(d.support):.3g}, 5th percentile "
               f"{np.percentile(d.support, 5):.3g}" if d.step.size and (d.support >= 0).all()
               else "- support: the model has none"))


def plot_prediction_diagnostics(d: PredictionDiagnostics, path, *, title: str = ""):
    """Predicted against realised ``p_el`` coloured by ``sp_hp``, and predicted against realised objectives.

    Writes a PNG and returns the (closed) figure.
    """
    from jbc.eval.figures import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), constrained_layout=True)
    ax = axes[0]
    pred, real = d.p_el
    sc = ax.scatter(real, pred, c=d.sp_hp, s=6, cmap="viridis", vmin=40, vmax=55)
    fig.colorbar(sc, ax=ax, label="heat-pump supply setpoint applied (degC)")
    top = float(np.nanmax(np.concatenate([pred, real, [1.0]])))
    low = min(0.0, float(np.nanmin(np.concatenate([pred, real, [0.0]]))))
    ax.plot([low, top], [low, top], "k--", lw=1, label="predicted = realised")
    ax.set_xlabel("realised building electric power of the block (kW)")
    ax.set_ylabel("predicted (kW)")
    ax.set_title(f"applied blocks: bias {d.p_el_bias:+.2f} kW, MAE {d.p_el_mae:.2f} kW")
    ax.legend(loc="upper left")
    ax = axes[1]
    p, r = d.objective
    ok = np.isfinite(r)
    ax.scatter(r[ok], p[ok], s=6, color="tab:blue", label="one plan")
    if ok.any():
        hi = float(max(np.max(r[ok]), np.max(p[ok])))
        ax.plot([0, hi], [0, hi], "k--", lw=1, label="predicted = realised")
    ax.set_xlabel(f"realised objective over the next {d.horizon} blocks (kW + {d.rho:g} K, summed)")
    ax.set_ylabel("the plan's predicted objective")
    ax.set_title(f"plans: predicted / realised, median {d.objective_ratio:.2f}")
    ax.legend(loc="upper left")
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return fig
