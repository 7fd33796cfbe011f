"""Training ENC-DEC models with optax, as the paper (appendix A.3), several instances under one `jax.vmap`.

Each iteration draws one decoding length ``L`` from `DECODE_LENGTHS` and,
per instance, a batch of windows from the training part of the data: the
encoder reads ``n_past`` blocks of ``w = (u, y, p_th)``, the decoder the next
``L`` blocks of ``u``, and the loss is the mean squared error of the
standardised ``(y, p_th)`` over those ``L`` blocks. Adam (learning rate
1e-4) after clipping the gradient's global norm at 1.

The instances (different seeds, encoder lengths) are one stacked `EncDec`
and train in one compiled program per decoding length (11 programs; padding
every batch to 144 blocks instead measured about 1.9x slower,
``reference/ecosystem-notes.md``). Every ``eval_every`` iterations each
instance is scored on a fixed set of validation windows (the last
``validation_fraction`` of the data, decoding ``validation_length`` blocks);
each keeps its best parameters, and training stops when no instance has
improved for ``patience`` evaluations, or after ``iterations``.

Randomness is a function of the iteration: instance ``i``'s windows come
from ``fold_in(key(seed_i), iteration)`` and the decoding length from a
NumPy generator seeded with ``(length_seed, iteration)``. So a training
resumed from its checkpoint (written at evaluations, `train_enc_dec`'s
``checkpoint``) reaches the same parameters as one that never stopped.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jbc._hdf5 import array_digest, atomic_write, open_checked, read_array, write_array
from jbc._progress import Progress
from jbc.models import enc_dec as ed
from jbc.models.protocol import MODEL_CHANNELS
from jbc.models.scaling import fit_standardizer

__all__ = ["DECODE_LENGTHS", "TrainSettings", "Trained", "train_enc_dec", "training_windows"]

#: The paper's decoding lengths, blocks (30 min to 36 h).
DECODE_LENGTHS = (2, 4, 6, 8, 10, 16, 24, 32, 64, 88, 144)
CHECKPOINT_FORMAT = "jbc.enc_dec_training"
CHECKPOINT_VERSION = 1
N_U = ed.N_U


@dataclass(frozen=True)
class TrainSettings:
    """How `train_enc_dec` trains (the paper's values by default where it gives them).

    Attributes:
      iterations: the most iterations (batches); the paper's instances ran 3e4 to 8e4.
      batch: windows per batch and instance (200).
      learning_rate: Adam's (1e-4). clip_norm: the gradient's global norm bound (1).
      decode_lengths: the decoding lengths drawn from, blocks.
      validation_fraction: the last part of the data held out for validation, in (0, 0.5].
      validation_windows, validation_length: the fixed validation windows and their decoding length.
      eval_every: iterations between validations (and checkpoints).
      patience: validations without improvement (in every instance) before stopping.
      length_seed: seeds the draw of decoding lengths.
    """

    iterations: int = 20_000
    batch: int = 200
    learning_rate: float = 1e-4
    clip_norm: float = 1.0
    decode_lengths: tuple[int, ...] = DECODE_LENGTHS
    validation_fraction: float = 0.1
    validation_windows: int = 200
    validation_length: int = 96
    eval_every: int = 250
    patience: int = 10
    length_seed: int = 0

    def __post_init__(self) -> None:
        for name, lo in (("iterations", 1), ("batch", 1), ("validation_windows", 1), ("validation_length", 1),
                         ("eval_every", 1), ("patience", 1), ("length_seed", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ValueError(f"TrainSettings.{name}: expected an int >= {lo}, got {v!r}")
        for name in ("learning_rate", "clip_norm"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"TrainSettings.{name}: expected a finite float > 0, got {v!r}")
        if not (isinstance(self.decode_lengths, tuple) and self.decode_lengths
                and all(isinstance(n, int) and n >= 1 for n in self.decode_lengths)):
            raise ValueError(f"TrainSettings.decode_lengths: expected a non-empty tuple of ints >= 1, got "
                             f"{self.decode_lengths!r}")
        if not (isinstance(self.validation_fraction, float) and 0.0 < self.validation_fraction <= 0.5):
            raise ValueError(f"TrainSettings.validation_fraction: expected a float in (0, 0.5], got "
                             f"{self.validation_fraction!r}")

    def as_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    def decode_length(self, iteration: int) -> int:
        """The decoding length of ``iteration`` (a function of ``length_seed`` and ``iteration`` only)."""
        rng = np.random.default_rng([self.length_seed, int(iteration)])
        return int(self.decode_lengths[rng.integers(len(self.decode_lengths))])


@dataclass(frozen=True)
class Trained:
    """What `train_enc_dec` returns.

    Attributes:
      models: each instance's best `EncDec` (by validation loss), in the order of ``seeds``.
      iterations: iterations run. best_iteration: per instance, where its best validation loss was.
      history: ``{"iteration": [E], "train_loss": [E, I], "val_loss": [E, I]}`` at each validation
        (``train_loss`` the mean over the iterations since the last one).
      stopped: why training ended (``"patience"`` or ``"iterations"``).
      wall_s: training time of this call (s), compilation included; windows_per_s: training windows
        (all instances) per second after the first validation (so without most compilation).
    """

    models: list
    iterations: int
    best_iteration: list
    history: dict
    stopped: str
    wall_s: float
    windows_per_s: float


def training_windows(w: jax.Array, key: jax.Array, *, batch: int, n_enc: int, length: int, low: int, high: int):
    """``batch`` random windows of ``w [T, 21]``: encoder rows ``[batch, n_enc, 21]``, decoder inputs
    ``[batch, length, 12]`` and targets ``[batch, length, 9]``; the decoder's first block starts in
    ``[low, high)``."""
    starts = jax.random.randint(key, (batch,), low, high)

    def one(s):
        enc = jax.lax.dynamic_slice_in_dim(w, s - n_enc, n_enc)
        dec = jax.lax.dynamic_slice_in_dim(w, s, length)
        return enc, dec[:, :N_U], dec[:, N_U:]

    return jax.vmap(one)(starts)


def _window_loss(model: ed.EncDec, enc, u, target) -> jax.Array:
    pred = jax.vmap(lambda e, v: ed.decode(model, ed.encode(model, e), v))(enc, u)
    return jnp.mean(jnp.square(pred - target))


def _optimizer(learning_rate, clip_norm):
    return optax.chain(optax.clip_by_global_norm(clip_norm), optax.adam(learning_rate))


@functools.partial(jax.jit, static_argnames=("batch", "n_enc", "length", "high"))
def _train_step(models, opt_states, keys, iteration, w, learning_rate, clip_norm, *, batch: int, n_enc: int,
                length: int, high: int):
    # the learning rate and clipping norm are traced: settings that differ only there share the program
    opt = _optimizer(learning_rate, clip_norm)

    def one(model, opt_state, key):
        enc, u, target = training_windows(w, jax.random.fold_in(key, iteration), batch=batch, n_enc=n_enc,
                                          length=length, low=n_enc, high=high)
        loss, grads = jax.value_and_grad(lambda p: _window_loss(model.replace(params=p), enc, u, target))(model.params)
        updates, opt_state = opt.update(grads, opt_state, model.params)
        return model.replace(params=optax.apply_updates(model.params, updates)), opt_state, loss

    return jax.vmap(one)(models, opt_states, keys)


@jax.jit
def _validation_loss(models, enc, u, target):
    return jax.vmap(lambda m: _window_loss(m, enc, u, target))(models)


def _best(better, new, old):
    return jax.tree_util.tree_map(lambda a, b: jnp.where(better.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), new, old)


def train_enc_dec(traj, *, seeds=(0,), n_past=96, config: ed.EncDecConfig = ed.CONFIGS["small"],
                  settings: TrainSettings = TrainSettings(), checkpoint: str | Path | None = None,
                  progress: bool = True) -> Trained:
    """Train one ENC-DEC instance per seed on a 15-minute `Trajectory` (the neural training set).

    Args:
      traj: the data, with every `jbc.models.protocol.MODEL_CHANNELS` channel.
      seeds: one instance per seed (its initial parameters and its windows).
      n_past: encoder length, blocks: one int for all, or one per seed.
      config: the network's sizes (`jbc.models.enc_dec.CONFIGS`).
      settings: `TrainSettings`.
      checkpoint: an HDF5 file written at each validation; when it exists at the start, training
        resumes from it (it must be of the same data, seeds, sizes and settings).
      progress: a progress bar with the training and validation losses.

    Raises:
      ValueError: malformed arguments, data too short for the windows, or a checkpoint of another training.
    """
    seeds = [int(s) for s in (seeds if isinstance(seeds, (list, tuple)) else [seeds])]
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"train_enc_dec: seeds: expected distinct ints, got {seeds}")
    n_pasts = [int(n) for n in (n_past if isinstance(n_past, (list, tuple)) else [n_past] * len(seeds))]
    if len(n_pasts) != len(seeds) or min(n_pasts) < 1:
        raise ValueError(f"train_enc_dec: n_past: expected one int >= 1 or one per seed ({len(seeds)}), got {n_past}")
    missing = [c for c in MODEL_CHANNELS if c not in traj.channels]
    if missing:
        raise ValueError(f"train_enc_dec: the training data lack the channels {missing}")
    raw = np.asarray(traj.array(MODEL_CHANNELS), np.float64)
    if not np.all(np.isfinite(raw)):
        raise ValueError("train_enc_dec: the training data hold NaN or inf")
    n_enc, longest = max(n_pasts), max(max(settings.decode_lengths), settings.validation_length)
    t_val = int(round(raw.shape[0] * (1.0 - settings.validation_fraction)))
    if t_val - n_enc - longest < settings.batch or raw.shape[0] - t_val - n_enc - settings.validation_length < 1:
        raise ValueError(f"train_enc_dec: {raw.shape[0]} blocks are too few for encoder windows of {n_enc}, decoding "
                         f"lengths up to {longest} and a validation part of {settings.validation_fraction:g}")
    scaler = fit_standardizer(jnp.asarray(raw[:t_val]))  # float64 statistics, the model keeps them in float32
    w = np.asarray(scaler.transform(jnp.asarray(raw)), np.float32)
    w_train, w_val = jnp.asarray(w[:t_val]), jnp.asarray(w[t_val:])
    scaler = scaler.replace(mean=jnp.asarray(scaler.mean, jnp.float32), scale=jnp.asarray(scaler.scale, jnp.float32))
    models = ed.stack([ed.init_enc_dec(jax.random.key(s), scaler, config=config, n_past=n)
                       for s, n in zip(seeds, n_pasts)])
    opt_states = jax.vmap(_optimizer(settings.learning_rate, settings.clip_norm).init)(models.params)
    keys = jax.vmap(jax.random.key)(jnp.asarray(seeds))
    val = training_windows(w_val, jax.random.key(seeds[0] + 7919), batch=settings.validation_windows, n_enc=n_enc,
                           length=settings.validation_length, low=n_enc,
                           high=w_val.shape[0] - settings.validation_length + 1)
    fingerprint = _fingerprint(w, seeds, n_pasts, config, settings)
    state = {"iteration": 0, "models": models, "opt": opt_states, "best": models,
             "best_val": np.full(len(seeds), np.inf), "best_iteration": np.zeros(len(seeds), np.int64),
             "since": np.zeros(len(seeds), np.int64),
             "history": {"iteration": [], "train_loss": [], "val_loss": []}}
    if checkpoint is not None and Path(checkpoint).exists():
        state = _load_checkpoint(checkpoint, state, fingerprint)
    tic = time.perf_counter()
    it = state["iteration"]
    stopped = "iterations"
    losses: list = []
    timed_from, timed_windows = None, 0
    note = "compiling"
    with Progress(settings.iterations, f"ENC-DEC x{len(seeds)}", unit="it", disable=not progress,
                  initial=it) as bar:
        if np.all(state["since"] >= settings.patience) and it > 0:
            stopped = "patience"
        while it < settings.iterations and stopped != "patience":
            length = settings.decode_length(it)
            state["models"], state["opt"], loss = _train_step(
                state["models"], state["opt"], keys, it, w_train, settings.learning_rate, settings.clip_norm,
                batch=settings.batch, n_enc=n_enc, length=length, high=t_val - length + 1)
            losses.append(loss)
            it += 1
            if timed_from is not None:
                timed_windows += settings.batch * len(seeds)
            if it % settings.eval_every == 0 or it == settings.iterations:
                v = np.asarray(_validation_loss(state["models"], *val), np.float64)
                tl = np.mean(np.asarray(jnp.stack(losses), np.float64), axis=0)
                losses = []
                better = v < state["best_val"]
                state["best"] = _best(jnp.asarray(better), state["models"], state["best"])
                state["best_val"] = np.where(better, v, state["best_val"])
                state["best_iteration"] = np.where(better, it, state["best_iteration"])
                state["since"] = np.where(better, 0, state["since"] + 1)
                h = state["history"]
                h["iteration"].append(it), h["train_loss"].append(tl), h["val_loss"].append(v)
                state["iteration"] = it
                if checkpoint is not None:
                    _save_checkpoint(checkpoint, state, fingerprint)
                if np.all(state["since"] >= settings.patience):
                    stopped = "patience"
                if timed_from is None:
                    timed_from = time.perf_counter()
                note = (f"train {float(np.mean(tl)):.4f}, val {float(np.mean(v)):.4f} "
                        f"(best {float(np.mean(state['best_val'])):.4f})")
            if it % 10 == 0 or it % settings.eval_every == 0 or stopped == "patience":
                bar.update(it - bar.bar.n)
                bar.note(note)
    elapsed = time.perf_counter() - (timed_from or tic)
    history = {k: np.asarray(v) for k, v in state["history"].items()}
    return Trained(ed.unstack(state["best"]), it, [int(b) for b in state["best_iteration"]], history, stopped,
                   time.perf_counter() - tic, timed_windows / elapsed if timed_windows else float("nan"))


# ---------------------------------------------------------------------------
# Checkpoints
# ---------------------------------------------------------------------------


def _fingerprint(w, seeds, n_pasts, config, settings) -> str:
    text = json.dumps({"seeds": seeds, "n_past": n_pasts, "config": config.as_dict(),
                       "settings": {k: v for k, v in settings.as_dict().items() if k != "iterations"}}, sort_keys=True)
    return array_digest(w, text)


def _trees(state) -> dict:
    return {"models": state["models"], "opt": state["opt"], "best": state["best"]}


def _save_checkpoint(path, state, fingerprint: str) -> None:
    with atomic_write(path) as f:
        f.attrs.update(format=CHECKPOINT_FORMAT, format_version=CHECKPOINT_VERSION, fingerprint=fingerprint,
                       iteration=int(state["iteration"]))
        for name, tree in _trees(state).items():
            g = f.create_group(name)
            for i, leaf in enumerate(jax.tree_util.tree_leaves(tree)):
                write_array(g, f"{i:04d}", np.asarray(leaf))
        g = f.create_group("progress")
        for name in ("best_val", "best_iteration", "since"):
            write_array(g, name, np.asarray(state[name]))
        for name, rows in state["history"].items():
            write_array(g, f"history_{name}", np.asarray(rows))


def _load_checkpoint(path, state, fingerprint: str) -> dict:
    where = f"train_enc_dec: checkpoint {path}"
    with open_checked(path, "train_enc_dec: checkpoint", CHECKPOINT_FORMAT, CHECKPOINT_VERSION) as f:
        if f.attrs.get("fingerprint") != fingerprint:
            raise ValueError(f"{where} is of another training (its data, seeds, encoder lengths, sizes or settings "
                             f"differ); remove it to start afresh")
        out = dict(state, iteration=int(f.attrs["iteration"]))
        for name, tree in _trees(state).items():
            leaves, treedef = jax.tree_util.tree_flatten(tree)
            loaded = [read_array(f[name], f"{i:04d}", where) for i in range(len(leaves))]
            for i, (a, b) in enumerate(zip(loaded, leaves)):
                if a.shape != np.shape(b) or a.dtype != np.asarray(b).dtype:
                    raise ValueError(f"{where}: array '{name}/{i:04d}' has shape {list(a.shape)} {a.dtype}, expected "
                                     f"{list(np.shape(b))} {np.asarray(b).dtype}")
            out[name] = jax.tree_util.tree_unflatten(treedef, [jnp.asarray(a) for a in loaded])
        g = f["progress"]
        for name in ("best_val", "best_iteration", "since"):
            out[name] = read_array(g, name, where)
        n = len(state["best_val"])
        out["history"] = {name: [row for row in read_array(g, f"history_{name}", where).reshape(-1, *(
            () if name == "iteration" else (n,)))] for name in state["history"]}
    return out
