"""Identification and forecast evaluation of the paper's models (paper section 2 and appendix A.2-A.4).

`identify_lss_nl` is ``jbc identify``: the paper's multisine training set
from a plant, an LSS-NL fit on it and the model file. `train_enc_dec_files`
is ``jbc train``: the seven-year piecewise-constant set, ENC-DEC instances
trained on it under one `jax.vmap` and their model files. `evaluate_files`
is ``jbc evaluate``: models of either architecture from files on the
January-April test set (made, or read from a dataset file), one-hour and
one-day forecast errors.
"""

from __future__ import annotations

import math
import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jbc._limits import POWER_MODEL, RIDGE_DATA, n4sid_max_order, n4sid_min_points
from jbc._validation import check_int
from jbc.eval.forecast import ForecastErrors, evaluate_models
from jbc.experiments import datasets
from jbc.models.files import load_model
from jbc.models.lss_nl import LssNl, fit_lss_nl, save_lss_nl, training_arrays
from jbc.models.n4sid import N4sidInfo
from jbc.signals import MODEL_INPUTS, OUTPUTS, Trajectory
from jbc.sims.interface import Plant

__all__ = ["Identified", "PAPER_ENCDEC", "PAPER_LSSNL", "TrainedFiles", "closed_loop_samples", "evaluate_files",
           "identify_lss_nl", "model_labels", "refit_ridge", "train_enc_dec_files"]

#: The paper's appendix tables (LSS-NL rows): MAE T (K), MAE P (kW), sMRAE T, sMRAE P.
PAPER_LSSNL = {
    "one hour": {"paper LSS-NL1": (0.64, 3.43, 0.030, 0.54), "paper LSS-NL2": (0.67, 3.24, 0.031, 0.51),
                 "paper LSS-NL3": (0.66, 3.55, 0.031, 0.55), "paper LSS-NL4": (0.77, 3.41, 0.037, 0.54),
                 "paper LSS-NL5": (0.62, 4.32, 0.029, 0.63)},
    "one day": {"paper LSS-NL1": (0.97, 3.57, 0.047, 0.55), "paper LSS-NL2": (0.73, 3.24, 0.035, 0.51),
                "paper LSS-NL3": (0.77, 3.52, 0.037, 0.54), "paper LSS-NL4": (0.81, 3.43, 0.039, 0.54),
                "paper LSS-NL5": (0.71, 4.33, 0.034, 0.63)},
}
#: The same tables' ENC-DEC rows.
PAPER_ENCDEC = {
    "one hour": {"paper ENC-DEC1": (0.22, 2.05, 0.010, 0.40), "paper ENC-DEC2": (0.19, 1.90, 0.009, 0.37),
                 "paper ENC-DEC3": (0.19, 1.93, 0.009, 0.38), "paper ENC-DEC4": (0.24, 2.50, 0.011, 0.54),
                 "paper ENC-DEC5": (0.20, 1.91, 0.009, 0.37)},
    "one day": {"paper ENC-DEC1": (0.29, 2.25, 0.014, 0.46), "paper ENC-DEC2": (0.26, 1.91, 0.012, 0.36),
                "paper ENC-DEC3": (0.28, 1.93, 0.013, 0.38), "paper ENC-DEC4": (0.39, 2.50, 0.019, 0.56),
                "paper ENC-DEC5": (0.36, 2.04, 0.017, 0.39)},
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
                    ridge_mean: str = POWER_MODEL["ridge_mean"], memory: tuple[float, ...] = POWER_MODEL["memory"],
                    ridge_data: str = POWER_MODEL["ridge_data"], ridge_points: int | None = None, add_data=(),
                    progress: bool = False) -> Identified:
    """The paper's multisine training set of ``points`` blocks, an LSS-NL fit on it, written to ``out``.

    Args:
      points, seed: `jbc.experiments.datasets.lssnl_training_set`'s.
      out: the model file (HDF5, `jbc.models.save_lss_nl`).
      plant: where the data come from (default: the JAX plant).
      weather: a `Weather` or EPW path instead of the seeded synthetic default.
      order, block_rows, gamma, alpha, ridge_mean, memory: `jbc.models.fit_lss_nl`'s.
      ridge_data: the power model's training data: ``"multisine"`` (the paper's: the linear model's set)
        or ``"held"`` (`jbc.experiments.datasets.ridge_training_set` of ``ridge_points`` blocks, by
        default ``points``: the instance's data budget; same seed; the linear model stays the multisine's).
        ``ridge_data``, ``ridge_mean`` and ``memory`` default to `jbc._limits.POWER_MODEL` (the chosen
        power model); ``jbc._limits.PAPER_POWER_MODEL`` is the paper's.
      add_data: closed-loop trajectory files (`closed_loop_samples`) whose samples join the ridge's
        training set (closed-loop re-identification); the linear model stays the multisine's.
      progress: a progress bar over data generation.

    Raises:
      ValueError: ``points`` too few for N4SID at ``block_rows`` (`jbc._limits.n4sid_min_points`) or
        ``order`` too large for it, before any data are made; a bad argument (named).
    """
    most = n4sid_max_order(block_rows, len(OUTPUTS))
    if not 1 <= order <= most:
        raise ValueError(f"identify_lss_nl: order: expected 1 to {most} states for block_rows={block_rows} "
                         f"({len(OUTPUTS)} outputs x (block_rows - 1)), got {order!r}")
    least = n4sid_min_points(order, block_rows, len(MODEL_INPUTS))
    if points < least:
        raise ValueError(f"identify_lss_nl: points: expected at least {least} for order={order} and "
                         f"block_rows={block_rows} (N4SID needs ({len(MODEL_INPUTS)} inputs + 2) x block_rows + "
                         f"order - 1), got {points!r}")
    if ridge_data not in RIDGE_DATA:
        raise ValueError(f"identify_lss_nl: ridge_data: expected one of {RIDGE_DATA}, got {ridge_data!r}")
    if ridge_data == "held":
        ridge_points = check_int("ridge_points", points if ridge_points is None else ridge_points, 2,
                                 where="identify_lss_nl")
    extra = closed_loop_samples(add_data) if add_data else None
    traj, meta = datasets.lssnl_training_set(points, seed, weather=weather, plant=plant, progress=progress)
    held = (datasets.ridge_training_set(ridge_points, seed, weather=weather, plant=plant, progress=progress)
            if ridge_data == "held" else None)
    tic = time.perf_counter()
    model, info = fit_lss_nl(traj, order=order, block_rows=block_rows, gamma=gamma, alpha=alpha,
                             ridge_mean=ridge_mean, memory=memory)
    if held is not None or extra is not None:
        sets = [training_arrays(traj if held is None else held.trajectory)] + ([] if extra is None else extra[0])
        model = refit_ridge(model, *sets, gamma=gamma, alpha=alpha, ridge_mean=ridge_mean)
    fit_s = time.perf_counter() - tic
    metadata = {"model": "LSS-NL", "points": points, "seed": seed, "order": order, "block_rows": block_rows,
                "gamma": gamma, "alpha": alpha, "ridge_mean": ridge_mean, "memory_blocks": list(model.memory_blocks),
                "ridge_data": ridge_data,
                "ridge_dataset": None if held is None else held.meta, "plant": meta["plant"],
                "spectral_radius_before": float(info.spectral_radius_before), "stabilized": bool(info.stabilized),
                "fit_wall_s_with_compile": fit_s, "dataset": meta,
                "added_data": [] if extra is None else extra[1]}
    save_lss_nl(model, out, metadata=metadata)
    return Identified(model, info, metadata, fit_s)


def closed_loop_samples(paths) -> tuple[list[tuple[np.ndarray, np.ndarray, np.ndarray]], list[dict]]:
    """The recorded samples of closed-loop trajectory files (``jbc simulate`` / ``jbc mpc`` outputs).

    Returns per file ``(u [N, 12], y [N, 8], z [N, 1])`` (`jbc.signals.MODEL_INPUTS`, `OUTPUTS`,
    `NONLINEAR`; float64; each file its own sequence, for a model with memory) and
    ``{"file", "samples", "start_s"}`` for the model's metadata.

    Raises:
      FileNotFoundError: a file is missing.
      ValueError: a file holds no trajectory, lacks a model channel, or has non-finite samples.
    """
    from jbc import signals

    groups = (signals.MODEL_INPUTS, signals.OUTPUTS, signals.NONLINEAR)
    parts, records = [], []
    for path in map(Path, paths):
        if not path.is_file():
            raise FileNotFoundError(f"--add-data: no such file {path}")
        try:
            traj = Trajectory.from_hdf5(path)
        except (KeyError, OSError, ValueError) as err:
            raise ValueError(f"--add-data: {path} holds no closed-loop trajectory ({err})") from None
        missing = [c for names in groups for c in names if c not in traj.channels]
        if missing:
            raise ValueError(f"--add-data: {path} lacks the model's channels {missing}")
        arrays = [np.asarray(traj.array(names), np.float64) for names in groups]
        if not all(np.all(np.isfinite(a)) for a in arrays):
            raise ValueError(f"--add-data: {path} has non-finite samples in the model's channels")
        parts.append(arrays)
        records.append({"file": path.name, "samples": int(arrays[0].shape[0]), "start_s": float(traj.start_s)})
    if not parts:
        raise ValueError("--add-data: expected at least one trajectory file")
    return [tuple(p) for p in parts], records


def refit_ridge(model: LssNl, *samples, gamma: float = 0.1, alpha: float = 1.0,
                ridge_mean: str = "zero") -> LssNl:
    """``model`` with its ridge refitted on the pooled ``samples``, each a sequence ``(u [N, 12], y [N, 8],
    z [N, 1])`` (the power features of a model with memory run along each sequence on its own,
    `jbc.models.lss_nl.training_features`).

    Closed-loop re-identification: closed-loop data teach the power model where the MPC operates.
    The linear model keeps its open-loop (multisine) identification, since closed-loop data carry
    the controller's feedback and bias a subspace fit.
    """
    from jbc.models import kernel_ridge as kr
    from jbc.models.lss_nl import ridge_training_data

    pairs = [ridge_training_data(model.memory_blocks, jnp.asarray(u, jnp.float64), jnp.asarray(y, jnp.float64),
                                 np.asarray(z)) for u, y, z in samples]
    w, z = (np.concatenate([np.asarray(p[i]) for p in pairs]) for i in (0, 1))
    return model.replace(ridge=kr.fit_kernel_ridge(w, z, gamma=gamma, alpha=alpha, mean=ridge_mean))


def model_labels(paths) -> list[str]:
    """One unique label per model file: its stem, or where stems repeat, the shortest path suffix that tells it apart.

    ``["a.h5", "b/m.h5", "c/m.h5", "m.h5"]`` gives ``["a", "b/m", "c/m", "m"]``
    (suffixes of the paths relative to the folder they share).

    Raises:
      ValueError: one file is given twice (after resolving ``.``, ``..`` and links).
    """
    paths = [Path(p) for p in paths]
    resolved = [p.resolve() for p in paths]
    first: dict[Path, Path] = {}
    for p, r in zip(paths, resolved):
        if r in first:
            raise ValueError(f"MODEL.h5: {first[r]} is given twice" + (f" (also as {p})" if str(p) != str(first[r])
                                                                        else ""))
        first[r] = p
    stems = [p.stem for p in paths]
    labels = list(stems)
    for stem in set(stems):
        group = [i for i, s in enumerate(stems) if s == stem]
        if len(group) == 1:
            continue
        try:
            root = Path(os.path.commonpath([resolved[i].parent for i in group]))
        except ValueError:  # different drives
            root = None
        parts = {i: (resolved[i].relative_to(root) if root is not None else resolved[i]).with_suffix("").parts
                 for i in group}
        for i in group:
            others = [parts[j] for j in group if j != i]
            k = next((k for k in range(1, len(parts[i]) + 1) if all(o[-k:] != parts[i][-k:] for o in others)),
                     len(parts[i]))
            labels[i] = "/".join(parts[i][-k:])
        taken = [labels[i] for i in group]
        for i in group:  # only the suffix differs (m.h5, m.hdf5): the relative path with it
            if taken.count(labels[i]) > 1:
                labels[i] = (resolved[i].relative_to(root) if root is not None else resolved[i]).as_posix()
    return labels


def evaluate_files(paths, test: Trajectory) -> dict[str, dict[str, ForecastErrors]]:
    """Forecast errors of the models in ``paths`` on ``test``: ``{label: {window: ForecastErrors}}`` (`model_labels`).

    A model whose errors come out NaN (its predictions hold NaN or inf)
    gets a `UserWarning` naming it and its file.
    """
    labels = model_labels(paths)
    models = {label: load_model(p)[0] for label, p in zip(labels, paths)}
    results = evaluate_models(models, test)
    for label, p in zip(labels, paths):
        bad = [w for w, e in results[label].items()
               if any(math.isnan(float(v)) for v in (e.mae_t, e.mae_p, e.smrae_t, e.smrae_p))]
        if bad:
            warnings.warn(f"model {label} ({p}): its forecasts hold NaN, so its errors are NaN ({', '.join(bad)} "
                          f"ahead)", UserWarning, stacklevel=2)
    return results


@dataclass(frozen=True)
class TrainedFiles:
    """What `train_enc_dec_files` returns: the training's result and where each model and the figure went."""

    trained: object  # jbc.models.enc_dec_training.Trained
    paths: list
    figure: Path
    dataset: Path


def train_enc_dec_files(out: str | Path, *, config: str = "small", instances: int = 5, years: int = 7, seed: int = 0,
                        n_past: int = 96, settings=None, plant: Plant | None = None, weather=None,
                        progress: bool = False) -> TrainedFiles:
    """The paper's ENC-DEC instances: the neural training set, ``instances`` models trained under one `jax.vmap`.

    Writes into the folder ``out``: ``neural_training.h5`` (the data set, reused when the run starts
    again), ``training.checkpoint.h5`` (so that an interrupted training resumes to the same
    parameters), then ``enc_dec1.h5`` ... (instance ``i`` from seed ``i``) and ``training.png``
    (the loss curves).

    Args:
      config: ``"small"`` or ``"paper"`` (`jbc.models.enc_dec.CONFIGS`).
      instances: how many instances (seeds 1 .. ``instances``).
      years, seed: `jbc.experiments.datasets.neural_training_set`'s.
      n_past: the encoder length, blocks.
      settings: a `jbc.models.enc_dec_training.TrainSettings` (default: the paper's).
      plant, weather: where the data come from (default: the JAX plant, synthetic weather).
      progress: progress bars over data generation and training.
    """
    from jbc.eval.figures import plot_training
    from jbc.models import enc_dec as ed
    from jbc.models.enc_dec_training import TrainSettings, train_enc_dec

    if config not in ed.CONFIGS:
        raise ValueError(f"config: expected one of {sorted(ed.CONFIGS)}, got {config!r}")
    settings = TrainSettings() if settings is None else settings
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    data_path = folder / "neural_training.h5"
    if data_path.exists():
        traj, meta = datasets.load_dataset(data_path)
        if meta.get("dataset") != "neural_training" or meta.get("years") != years or meta.get("seed") != seed:
            raise ValueError(f"{data_path}: a data set of {meta.get('dataset')!r}, years {meta.get('years')}, seed "
                             f"{meta.get('seed')}; this run asks for neural_training, years {years}, seed {seed} "
                             f"(remove the file or choose another folder)")
    else:
        traj, meta = datasets.neural_training_set(years, seed, plant=plant, weather=weather, progress=progress)
        datasets.save_dataset(traj, data_path, **meta)
    seeds = list(range(1, int(instances) + 1))
    trained = train_enc_dec(traj, seeds=seeds, n_past=n_past, config=ed.CONFIGS[config], settings=settings,
                            checkpoint=folder / "training.checkpoint.h5", progress=progress)
    paths = []
    h = trained.history
    for i, (s, model) in enumerate(zip(seeds, trained.models)):
        best = int(np.argmin(h["val_loss"][:, i])) if len(h["iteration"]) else None
        metadata = {"model": "ENC-DEC", "config": config, "sizes": ed.CONFIGS[config].as_dict(), "seed": s,
                    "n_past": int(n_past), "iterations": trained.iterations,
                    "best_iteration": trained.best_iteration[i],
                    "val_loss": float(h["val_loss"][best, i]) if best is not None else None,
                    "stopped": trained.stopped, "settings": settings.as_dict(), "plant": meta["plant"],
                    "dataset": meta}
        path = folder / f"enc_dec{s}.h5"
        ed.save_enc_dec(model, path, metadata=metadata)
        paths.append(path)
    figure = folder / "training.png"
    plot_training(h, figure, labels=[f"ENC-DEC{s}" for s in seeds],
                  title=f"ENC-DEC ({config}), {len(seeds)} instances under one vmap")
    return TrainedFiles(trained, paths, figure, data_path)
