"""Forecast accuracy on sliding windows (paper section 4): MAE and sMRAE of temperatures and power.

At window start ``t`` a model sees the last ``n_past`` observed steps,
estimates its state (`init_state`) and predicts ``m`` steps from the true
future inputs (`predict`); the next window starts at ``t + m``. All windows
of one model run in one vmapped, jitted call. For ``N`` predictions,

    MAE = mean |yhat - y|,   sMRAE = 2/N sum |yhat - y| / (|yhat| + |y|)

with temperatures pooled over the 8 zones (degC) and power ``p_th`` in kW
(points where both are 0 count as 0 in sMRAE). A NaN in a prediction
makes both of its errors NaN: a broken model is never scored as perfect,
and `forecast_errors` warns with the count of such samples.
"""

from __future__ import annotations

import collections
import functools
import warnings
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jbc import signals
from jbc.eval.tables import format_table
from jbc.models.protocol import MODEL_CHANNELS, Predictor
WINDOWS = {"one hour": 4, "one day": 96}


@dataclass(frozen=True)
class ForecastErrors:
    """Errors of one model on one window length; arrays over all predicted points."""

    mae_t: float
    mae_p: float
    smrae_t: float
    smrae_p: float
    t_errors: np.ndarray  # [W * m * 8] predicted minus observed zone temperatures, K
    p_errors: np.ndarray  # [W * m] predicted minus observed p_th, kW


def smrae(pred, obs) -> jax.Array:
    """Symmetric mean relative absolute error of two arrays of one shape.

    Points where both are 0 count as 0; any NaN (or inf) makes the result NaN.
    """
    num = jnp.abs(pred - obs)
    den = jnp.abs(pred) + jnp.abs(obs)
    both_zero = den == 0  # False for NaN: a NaN point stays NaN
    return 2.0 * jnp.mean(jnp.where(both_zero, 0.0, num / jnp.where(both_zero, 1.0, den)))


def window_starts(n_steps: int, m: int, n_past: int) -> np.ndarray:
    """Starts ``n_past, n_past + m, ...`` of every whole window in ``n_steps``."""
    return np.arange(n_past, n_steps - m + 1, m)


@functools.partial(jax.jit, static_argnames=("m", "n_past"))
def _forecast_all(model, data, starts, *, m, n_past):
    n_u = len(signals.MODEL_INPUTS)

    def one(t):
        past = jax.lax.dynamic_slice_in_dim(data, t - n_past, n_past, axis=0)
        future = jax.lax.dynamic_slice_in_dim(data, t, m, axis=0)
        state = model.init_state(past)
        y, z = model.predict(state, future[:, :n_u])
        return y, z

    return jax.vmap(one)(starts)


def forecast_windows(model: Predictor, traj, m: int, *, n_past: int = 96):
    """Predictions and observations on every window of ``m`` steps of ``traj``.

    Args:
      model: a `jbc.models.protocol.Predictor` (``init_state(past [n_past, 21])``,
        ``predict(state, u [m, 12]) -> (y [m, 8], z [m, 1])``; `MODEL_CHANNELS`
        order for the past).
      traj: a 15-minute `Trajectory` holding `MODEL_CHANNELS`.
      m: window length, steps.
      n_past: observed steps before each window.

    Returns:
      ``(y_hat [W, m, 8], z_hat [W, m, 1], y [W, m, 8], z [W, m, 1])``.
    """
    data = jnp.asarray(traj.array(MODEL_CHANNELS))
    starts = window_starts(traj.n_steps, m, n_past)
    if starts.size == 0:
        raise ValueError(f"forecast_windows: {traj.n_steps} steps hold no window of {n_past} + {m}")
    y_hat, z_hat = _forecast_all(model, data, jnp.asarray(starts), m=m, n_past=n_past)
    idx = starts[:, None] + np.arange(m)[None, :]
    n_u, n_y = len(signals.MODEL_INPUTS), len(signals.OUTPUTS)
    obs = np.asarray(data)[idx]
    return np.asarray(y_hat), np.asarray(z_hat), obs[..., n_u:n_u + n_y], obs[..., n_u + n_y:]


def forecast_errors(model: Predictor, traj, m: int, *, n_past: int = 96) -> ForecastErrors:
    """MAE and sMRAE of temperatures and power over all windows of ``m`` steps.

    Warns:
      RuntimeWarning: some predicted (or observed) samples are not finite,
        with their count; the errors they enter are NaN.
    """
    return _errors(model, traj, m, n_past, "forecast_errors")


def _errors(model: Predictor, traj, m: int, n_past: int, who: str) -> ForecastErrors:
    """`forecast_errors`, its warning from ``who`` (called from the public function's own body)."""
    y_hat, z_hat, y, z = forecast_windows(model, traj, m, n_past=n_past)
    bad_t, bad_p = (int(np.sum(~(np.isfinite(a) & np.isfinite(b)))) for a, b in ((y_hat, y), (z_hat, z)))
    if bad_t or bad_p:
        warnings.warn(f"{who}: {bad_t} of {y_hat.size} zone-temperature and {bad_p} of {z_hat.size} p_th samples "
                      f"of the {m}-step windows are not finite (NaN or inf); the MAE and sMRAE they enter are NaN",
                      RuntimeWarning, stacklevel=3)
    return ForecastErrors(mae_t=float(np.mean(np.abs(y_hat - y))), mae_p=float(np.mean(np.abs(z_hat - z))),
                          smrae_t=float(smrae(y_hat, y)), smrae_p=float(smrae(z_hat, z)),
                          t_errors=(y_hat - y).reshape(-1), p_errors=(z_hat - z).reshape(-1))


def evaluate_models(models: dict[str, Predictor], traj, *, windows: dict = WINDOWS, n_past: int = 96) -> dict:
    """``{model name: {window name: ForecastErrors}}`` for each model and window length.

    Warns as `forecast_errors` does, naming the model.
    """
    results = {}
    for name, mdl in models.items():  # loops, not comprehensions: the warnings point at the caller
        results[name] = {}
        for w, m in windows.items():
            results[name][w] = _errors(mdl, traj, m, n_past, f"evaluate_models: {name}")
    return results


def format_forecast_table(results: dict, window: str, *, title: str | None = None, reference: dict | None = None) -> str:
    """The appendix table for one window: MAE T, MAE P, sMRAE T, sMRAE P per model.

    ``reference`` (optional): ``{row name: (mae_t, mae_p, smrae_t, smrae_p)}``
    rows (e.g. the paper's) appended for comparison.
    """
    header = ["model", "MAE T (K)", "MAE P (kW)", "sMRAE T", "sMRAE P"]
    rows = [[name, r[window].mae_t, r[window].mae_p, r[window].smrae_t, r[window].smrae_p]
            for name, r in results.items()]
    for name, vals in (reference or {}).items():
        rows.append([name, *map(float, vals)])
    return format_table(header, rows, digits=[0, 2, 2, 3, 2], title=title)


def plot_error_distributions(results: dict, path, *, window: str = "one day", title: str = ""):
    """Histograms of temperature errors (and power errors) per model for one window length, one colour per
    model family (the name less its trailing number: ``lssnl3`` and ``lssnl5`` share one)."""
    from jbc.eval.figures import _family, pyplot

    plt = pyplot()

    counts = collections.Counter(_family(name) for name in results)   # in first-seen order
    colours = {f: f"C{i}" for i, f in enumerate(counts)}
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    labelled = set()
    for name, r in results.items():
        e, family = r[window], _family(name)
        label = None if family in labelled else (f"{family} ({counts[family]})" if counts[family] > 1 else name)
        labelled.add(family)
        style = dict(histtype="step", density=True, color=colours[family], alpha=0.8, label=label)
        ax[0].hist(e.t_errors, bins=np.linspace(-4, 4, 161), **style)
        ax[1].hist(e.p_errors, bins=np.linspace(-15, 15, 121), **style)
    ax[0].set_xlabel(f"zone temperature error, {window} ahead (K)")
    ax[1].set_xlabel(f"p_th error, {window} ahead (kW)")
    for a in ax:
        a.set_ylabel("density")
        a.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(Path(path), dpi=110)
    plt.close(fig)
    return fig
