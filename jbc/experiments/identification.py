"""Identification and forecast evaluation of LSS-NL models (paper section 2 and appendix A.2).

`identify_lss_nl` is ``jbc identify``: the paper's multisine training set
from a plant, an LSS-NL fit on it and the model file. `evaluate_files` is
``jbc evaluate``: models from files on the January-April test set (made,
or read from a dataset file), one-hour and one-day forecast errors.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from jbc.eval.forecast import ForecastErrors, evaluate_models
from jbc.experiments import datasets
from jbc.models.lss_nl import LssNl, fit_lss_nl, load_lss_nl, save_lss_nl
from jbc.models.n4sid import N4sidInfo
from jbc.signals import Trajectory
from jbc.sims.interface import Plant

__all__ = ["Identified", "PAPER_LSSNL", "evaluate_files", "identify_lss_nl", "model_labels"]

#: The paper's appendix tables (LSS-NL rows): MAE T (K), MAE P (kW), sMRAE T, sMRAE P.
PAPER_LSSNL = {
    "one hour": {"paper LSS-NL1": (0.64, 3.43, 0.030, 0.54), "paper LSS-NL2": (0.67, 3.24, 0.031, 0.51),
                 "paper LSS-NL3": (0.66, 3.55, 0.031, 0.55), "paper LSS-NL4": (0.77, 3.41, 0.037, 0.54),
                 "paper LSS-NL5": (0.62, 4.32, 0.029, 0.63)},
    "one day": {"paper LSS-NL1": (0.97, 3.57, 0.047, 0.55), "paper LSS-NL2": (0.73, 3.24, 0.035, 0.51),
                "paper LSS-NL3": (0.77, 3.52, 0.037, 0.54), "paper LSS-NL4": (0.81, 3.43, 0.039, 0.54),
                "paper LSS-NL5": (0.71, 4.33, 0.034, 0.63)},
}


@dataclass(frozen=True)
class Identified:
    """What `identify_lss_nl` returns: the model, N4SID's diagnostics, the metadata written with it, fit time (s)."""

    model: LssNl
    info: N4sidInfo
    metadata: dict
    fit_s: float


def identify_lss_nl(points: int, seed: int, *, out: str | Path, plant: Plant | None = None, weather=None,
                    order: int = 8, block_rows: int = 20, gamma: float = 0.1, alpha: float = 1.0,
                    progress: bool = False) -> Identified:
    """The paper's multisine training set of ``points`` blocks, an LSS-NL fit on it, written to ``out``.

    Args:
      points, seed: `jbc.experiments.datasets.lssnl_training_set`'s.
      out: the model file (HDF5, `jbc.models.save_lss_nl`).
      plant: where the data come from (default: the JAX plant).
      weather: a `Weather` or EPW path instead of the seeded synthetic default.
      order, block_rows, gamma, alpha: `jbc.models.fit_lss_nl`'s.
      progress: a progress bar over data generation.
    """
    traj, meta = datasets.lssnl_training_set(points, seed, weather=weather, plant=plant, progress=progress)
    tic = time.perf_counter()
    model, info = fit_lss_nl(traj, order=order, block_rows=block_rows, gamma=gamma, alpha=alpha)
    fit_s = time.perf_counter() - tic
    metadata = {"model": "LSS-NL", "points": points, "seed": seed, "order": order, "block_rows": block_rows,
                "gamma": gamma, "alpha": alpha, "plant": meta["plant"],
                "spectral_radius_before": float(info.spectral_radius_before), "stabilized": bool(info.stabilized),
                "fit_wall_s_with_compile": fit_s, "dataset": meta}
    save_lss_nl(model, out, metadata=metadata)
    return Identified(model, info, metadata, fit_s)


def model_labels(paths) -> list[str]:
    """One label per model file: its stem, or its path where two stems are equal."""
    stems = [Path(p).stem for p in paths]
    return [s if stems.count(s) == 1 else str(p) for s, p in zip(stems, paths)]


def evaluate_files(paths, test: Trajectory) -> dict[str, dict[str, ForecastErrors]]:
    """Forecast errors of the models in ``paths`` on ``test``: ``{label: {window: ForecastErrors}}`` (`model_labels`)."""
    models = {label: load_lss_nl(p)[0] for label, p in zip(model_labels(paths), paths)}
    return evaluate_models(models, test)
