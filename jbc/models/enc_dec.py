"""ENC-DEC: an LSTM encoder-decoder with an MLP head (paper section 2.2, appendix A.3).

The encoder, an LSTM cell, reads the last ``n_past`` observed blocks of
``w = (u, y, p_th)`` (standardised) and hands its cell and hidden state
``(c, h)`` to the decoder, a second LSTM cell that reads only the future
inputs ``u``; an MLP maps each decoder output ``h`` to the standardised
``(y, p_th)`` of that block. The decoder's state is the model's state, as
``x`` is LSS-NL's:

    (c, h)_k = dec(u_k, (c, h)_{k-1}),   (y_k, z_k) = mlp(h_k),

with ``(c, h)_{-1}`` the encoder's last state.

The network is written with Flax's Linen cells and layers in the functional
style: `EncDec` holds their parameters as a plain pytree and calls
``module.apply`` inside pure functions, so `jax.jit`, `jax.jacfwd` and
`jax.vmap` over stacked instances work on every method (Flax NNX's RNN does
not go through `jax.jacfwd`, ``reference/ecosystem-notes.md``). It is a
`jbc.models.protocol.RecurrentPredictor`: ``init_state(past [n, 21])``,
``predict(state, u_future [H, 12])`` and the decoder recursion ``step``,
which the MPC's SQP linearises per block.

Sizes (`EncDecConfig`, `CONFIGS`): the paper's (LSTM 512 / 512, MLP 512,
256, 128) and a small one that trains on a CPU in minutes. Parameters are
float32 as trained; with float64 inputs (the MPC's) every operation runs in
float64 (Flax promotes to the inputs' precision).
"""

from __future__ import annotations

import functools
import json

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from jbc import signals
from jbc._hdf5 import atomic_write, open_checked, read_array, write_array
from jbc._validation import is_concrete
from jbc.models.protocol import MODEL_CHANNELS, fill_missing
from jbc.models.scaling import Standardizer
from jbc.pytree import Struct, static_field

__all__ = ["CONFIGS", "EncDec", "EncDecConfig", "EncDecState", "init_enc_dec", "load_enc_dec", "save_enc_dec",
           "stack"]

MODEL_FORMAT = "jbc.enc_dec"
MODEL_VERSION = 1
N_U, N_Y, N_Z = len(signals.MODEL_INPUTS), len(signals.OUTPUTS), len(signals.NONLINEAR)
N_W = N_U + N_Y + N_Z
ACTIVATIONS = {"relu": jax.nn.relu, "tanh": jnp.tanh, "silu": jax.nn.silu, "gelu": jax.nn.gelu}


class EncDecConfig(Struct):
    """The network's sizes (all static).

    Attributes:
      hidden: the LSTM cells' state size ``p`` (encoder and decoder alike; the decoder starts from the
        encoder's state).
      mlp: the head's hidden layer widths, then a linear layer to the 9 outputs.
      activation: the head's activation, one of `ACTIVATIONS` (smooth by default: the SQP's curvature
        comes from second derivatives).
    """

    hidden: int = static_field(default=64)
    mlp: tuple[int, ...] = static_field(default=(64, 64))
    activation: str = static_field(default="silu")

    def __check_init__(self) -> None:
        if isinstance(self.hidden, bool) or not isinstance(self.hidden, int) or self.hidden < 1:
            raise ValueError(f"EncDecConfig.hidden: expected an int >= 1, got {self.hidden!r}")
        if not (isinstance(self.mlp, tuple) and all(isinstance(w, int) and not isinstance(w, bool) and w >= 1
                                                    for w in self.mlp)):
            raise ValueError(f"EncDecConfig.mlp: expected a tuple of layer widths (ints >= 1), got {self.mlp!r}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"EncDecConfig.activation: expected one of {sorted(ACTIVATIONS)}, got "
                             f"{self.activation!r}")

    def as_dict(self) -> dict:
        return {"hidden": self.hidden, "mlp": list(self.mlp), "activation": self.activation}


#: The paper's sizes (appendix A.3) and a small configuration for CPUs.
CONFIGS = {"paper": EncDecConfig(hidden=512, mlp=(512, 256, 128)), "small": EncDecConfig(hidden=64, mlp=(64, 64))}


class _Head(nn.Module):
    widths: tuple[int, ...]
    activation: str

    @nn.compact
    def __call__(self, h):
        act = ACTIVATIONS[self.activation]
        for i, w in enumerate(self.widths):
            h = act(nn.Dense(w, name=f"dense{i}")(h))
        return nn.Dense(N_Y + N_Z, name="out")(h)


def _modules(config: EncDecConfig):
    cell = nn.OptimizedLSTMCell(config.hidden)
    return cell, cell, _Head(config.mlp, config.activation)


class EncDecState(Struct):
    """The LSTM state ``(c [p], h [p])`` (leading axes for a batch)."""

    c: jax.Array
    h: jax.Array


class EncDec(Struct):
    """An ENC-DEC predictor (a pytree of arrays; module docstring).

    Attributes:
      params: the network's parameters ``{"encoder", "decoder", "head"}`` (Flax parameter dicts).
      scaler: `Standardizer` of the 21 `jbc.models.protocol.MODEL_CHANNELS` (u, y, p_th); the
        decoder reads the first 12, the head predicts the last 9.
      n_past: encoder steps (int array): ``init_state`` reads the last ``n_past`` rows of the past
        it is given. An array, so that instances of different encoder lengths stack and train under
        one `jax.vmap` (the encoder skips the rows before its window).
      config: `EncDecConfig` (static).
    """

    params: dict
    scaler: Standardizer
    n_past: jax.Array
    config: EncDecConfig = static_field(default=CONFIGS["small"])

    def __check_init__(self) -> None:
        if not isinstance(self.config, EncDecConfig):
            raise ValueError(f"EncDec.config: expected an EncDecConfig, got {type(self.config).__name__}")
        if not isinstance(self.scaler, Standardizer) or self.scaler.n_features != N_W:
            raise ValueError(f"EncDec.scaler: expected a Standardizer of the {N_W} MODEL_CHANNELS, got "
                             f"{type(self.scaler).__name__} of {getattr(self.scaler, 'n_features', '?')} features")
        n = np.asarray(self.n_past)
        if not np.issubdtype(n.dtype, np.integer) or np.any(n < 1):
            raise ValueError(f"EncDec.n_past: expected integer encoder lengths >= 1, got {n!r}")
        lead = n.shape
        expected = _param_shapes(self.config)
        found = _leaf_shapes(self.params)
        if set(found) != set(expected):
            raise ValueError(f"EncDec.params: expected the parameters {sorted(expected)} of {self.config}, got "
                             f"{sorted(found)}")
        for name, shape in expected.items():
            if found[name] != lead + shape:
                raise ValueError(f"EncDec.params{name}: expected shape {list(lead + shape)}, got {list(found[name])}")
        if is_concrete(self.params) and not all(bool(np.all(np.isfinite(np.asarray(v))))
                                                for v in jax.tree_util.tree_leaves(self.params)):
            raise ValueError("EncDec.params: expected finite values, found NaN or inf")

    # -- the predictor protocol ---------------------------------------------------------------------

    def init_state(self, past: jax.Array) -> EncDecState:
        """The encoder's state after the last ``n_past`` rows of ``past [n, 21]`` (`MODEL_CHANNELS`).

        Non-finite entries are missing samples (`jbc.models.protocol`): the
        encoder reads each as its channel's last observed value in ``past``
        (`jbc.models.protocol.fill_missing`; the training mean before any).
        The last value rather than the model's own prediction: the encoder
        predicts nothing, and over one 15-minute block the zone temperatures
        move little; ``p_th`` may switch, which one sample costs once.

        Raises:
          ValueError: a wrong shape, or (when concrete) fewer than ``n_past`` rows.
        """
        shape = tuple(jnp.shape(past))
        if len(shape) != 2 or shape[1] != N_W:
            raise ValueError(f"EncDec.init_state: past: expected shape [n, {N_W}] (jbc.models.protocol."
                             f"MODEL_CHANNELS order), got {list(shape)}")
        if is_concrete(self.n_past) and shape[0] < int(np.max(np.asarray(self.n_past))):
            raise ValueError(f"EncDec.init_state: past: expected at least n_past = {int(np.max(self.n_past))} rows "
                             f"(the encoder's length), got {shape[0]}")
        observed = jnp.isfinite(past)
        # missing entries stand at the mean before scaling, so no NaN reaches the scaler's gradients
        return encode(self, fill_missing(self.scaler.transform(jnp.where(observed, past, self.scaler.mean)),
                                         observed))

    def step(self, state: EncDecState, u: jax.Array) -> tuple[EncDecState, jax.Array, jax.Array]:
        """One decoder block: ``(next state, y [8] degC, z [1] kW)`` for inputs ``u [12]``."""
        if tuple(jnp.shape(u)) != (N_U,):
            raise ValueError(f"EncDec.step: u: expected shape [{N_U}] (jbc.signals.MODEL_INPUTS order), "
                             f"got {list(jnp.shape(u))}")
        state, out = decode_step(self, state, self._scale_u(u))
        return state, *self._unscale(out)

    def predict(self, state: EncDecState, u_future: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Zone temperatures ``[H, 8]`` (degC) and ``p_th`` ``[H, 1]`` (kW) over ``u_future [H, 12]``."""
        shape = tuple(jnp.shape(u_future))
        if len(shape) != 2 or shape[1] != N_U:
            raise ValueError(f"EncDec.predict: u_future: expected shape [H, {N_U}] (jbc.signals.MODEL_INPUTS "
                             f"order), got {list(shape)}")
        return self._unscale(decode(self, state, self._scale_u(u_future)))

    # -- scaling --------------------------------------------------------------------------------------

    def _scale_u(self, u):
        return (u - self.scaler.mean[:N_U]) / self.scaler.scale[:N_U]

    def _unscale(self, out):
        v = out * self.scaler.scale[N_U:] + self.scaler.mean[N_U:]
        return v[..., :N_Y], v[..., N_Y:]

    def astype(self, dtype) -> "EncDec":
        """The same model with floating leaves in ``dtype`` (e.g. float64 for the MPC)."""
        cast = lambda a: a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a  # noqa: E731
        return jax.tree_util.tree_map(cast, self)


# ---------------------------------------------------------------------------
# The network on standardised arrays (the training loss uses these directly)
# ---------------------------------------------------------------------------


def encode(model: EncDec, w_s: jax.Array) -> EncDecState:
    """Encoder state after standardised ``w_s [n, 21]``; rows before the last ``n_past`` leave it at zero."""
    cell, _, _ = _modules(model.config)
    p = model.params["encoder"]
    n = w_s.shape[0]
    zeros = jnp.zeros((model.config.hidden,), jnp.result_type(w_s, *jax.tree_util.tree_leaves(p)))

    def body(carry, inputs):
        t, w = inputs
        new, _ = cell.apply({"params": p}, carry, w)
        keep = t >= n - model.n_past
        return jax.tree_util.tree_map(lambda a, b: jnp.where(keep, a, b), new, carry), None

    (c, h), _ = jax.lax.scan(body, (zeros, zeros), (jnp.arange(n), w_s))
    return EncDecState(c, h)


def decode_step(model: EncDec, state: EncDecState, u_s: jax.Array) -> tuple[EncDecState, jax.Array]:
    """One decoder step on standardised ``u_s [12]``: ``(next state, standardised (y, z) [9])``."""
    _, cell, head = _modules(model.config)
    (c, h), _ = cell.apply({"params": model.params["decoder"]}, (state.c, state.h), u_s)
    return EncDecState(c, h), head.apply({"params": model.params["head"]}, h)


def decode(model: EncDec, state: EncDecState, u_s: jax.Array) -> jax.Array:
    """Standardised ``(y, z) [H, 9]`` over standardised inputs ``u_s [H, 12]`` from ``state``.

    The same as `decode_step` in a loop; the head reads the decoder's ``H`` outputs at once after the
    recursion (a few large matrix products instead of ``H`` small ones)."""
    _, cell, head = _modules(model.config)
    p = model.params["decoder"]

    def body(carry, u):
        carry, h = cell.apply({"params": p}, carry, u)
        return carry, h

    _, h = jax.lax.scan(body, (state.c, state.h), u_s)
    return head.apply({"params": model.params["head"]}, h)


# ---------------------------------------------------------------------------
# Construction
# ---------------------------------------------------------------------------


def init_params(key: jax.Array, config: EncDecConfig) -> dict:
    """Fresh parameters (Flax's default initialisers, float32) for ``config``."""
    enc, dec, head = _modules(config)
    k_enc, k_dec, k_head = jax.random.split(key, 3)
    p = config.hidden
    carry = (jnp.zeros((p,)), jnp.zeros((p,)))
    return {"encoder": enc.init(k_enc, carry, jnp.zeros((N_W,)))["params"],
            "decoder": dec.init(k_dec, carry, jnp.zeros((N_U,)))["params"],
            "head": head.init(k_head, jnp.zeros((p,)))["params"]}


def init_enc_dec(key: jax.Array, scaler: Standardizer, *, config: EncDecConfig = CONFIGS["small"],
                 n_past: int = 96) -> EncDec:
    """An untrained `EncDec` of ``config`` with the data's ``scaler`` (21 channels) and encoder length ``n_past``."""
    if isinstance(n_past, bool) or not isinstance(n_past, (int, np.integer)) or n_past < 1:
        raise ValueError(f"init_enc_dec: n_past: expected an int >= 1, got {n_past!r}")
    return EncDec(init_params(key, config), scaler, jnp.asarray(n_past, jnp.int32), config)


def stack(models: list[EncDec]) -> EncDec:
    """Models of one configuration stacked on a leading axis (for `jax.vmap`)."""
    configs = {m.config for m in models}
    if len(configs) != 1:
        raise ValueError(f"stack: the models have different configurations {sorted(map(str, configs))}")
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *models)


def unstack(model: EncDec) -> list[EncDec]:
    """The instances of a stacked model (leading axis), each validated."""
    n = int(np.shape(model.n_past)[0]) if np.ndim(model.n_past) else 0
    if n == 0:
        raise ValueError("unstack: the model is not a stack (n_past has no leading axis)")
    return [jax.tree_util.tree_map(lambda a, i=i: a[i], model).validate() for i in range(n)]


def _leaf_shapes(params) -> dict[str, tuple]:
    flat, _ = jax.tree_util.tree_flatten_with_path(params)
    return {jax.tree_util.keystr(path): tuple(np.shape(leaf)) for path, leaf in flat}


@functools.lru_cache(maxsize=16)
def _param_shapes(config: EncDecConfig) -> dict[str, tuple]:
    return _leaf_shapes(jax.eval_shape(lambda: init_params(jax.random.key(0), config)))


def parameter_count(config: EncDecConfig) -> int:
    """The number of trainable parameters of ``config``."""
    return int(sum(np.prod(s) for s in _param_shapes(config).values()))


# ---------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------


def save_enc_dec(model: EncDec, path, *, metadata: dict | None = None) -> None:
    """Write ``model`` (one instance) to HDF5 atomically: its parameters and scaler (each array with a
    checksum), configuration, encoder length, channel names, format version and ``metadata`` (JSON).

    Raises:
      ValueError: ``model`` is not a valid single `EncDec`, or ``metadata`` is not JSON.
      OSError: the file cannot be written.
    """
    if not isinstance(model, EncDec):
        raise ValueError(f"save_enc_dec: model: expected an EncDec, got {type(model).__name__}")
    model.validate()
    if np.ndim(model.n_past) != 0:
        raise ValueError("save_enc_dec: model: expected one instance, got a stack (save each of unstack(model))")
    try:
        meta_text = json.dumps(metadata or {})
    except (TypeError, ValueError) as err:
        raise ValueError(f"save_enc_dec: metadata: expected JSON-serialisable values ({err})") from None
    flat, _ = jax.tree_util.tree_flatten_with_path(model.params)
    with atomic_write(path) as f:
        f.attrs.update(format=MODEL_FORMAT, format_version=MODEL_VERSION, channels=list(MODEL_CHANNELS),
                       config=json.dumps(model.config.as_dict()), n_past=int(model.n_past), metadata=meta_text)
        g = f.create_group("params")
        for p, leaf in flat:
            write_array(g, jax.tree_util.keystr(p), np.asarray(leaf))
        s = f.create_group("scaler")
        write_array(s, "mean", np.asarray(model.scaler.mean))
        write_array(s, "scale", np.asarray(model.scaler.scale))


def load_enc_dec(path) -> tuple[EncDec, dict]:
    """Read a model written by `save_enc_dec`: ``(model, metadata)``.

    Every array's checksum is verified and the model is checked as `EncDec`
    checks it when built (the parameters its configuration needs, in their
    shapes, finite).

    Raises:
      ValueError: a missing, foreign, damaged or changed file; the message names the file and what is wrong.
    """
    where = f"load_enc_dec: {path}"
    with open_checked(path, "load_enc_dec", MODEL_FORMAT, MODEL_VERSION, "jbc.models.enc_dec.save_enc_dec") as f:
        try:
            channels = [str(c) for c in f.attrs["channels"]]
            config = EncDecConfig(**{k: tuple(v) if k == "mlp" else v
                                     for k, v in json.loads(f.attrs["config"]).items()})
            n_past = int(f.attrs["n_past"])
            metadata = json.loads(f.attrs.get("metadata", "{}"))
            group, sgroup = f["params"], f["scaler"]
        except (KeyError, TypeError, json.JSONDecodeError) as err:
            raise ValueError(f"{where}: damaged model file ({err!r})") from None
        except ValueError as err:
            raise ValueError(f"{where}: damaged model file ({err})") from None
        if channels != list(MODEL_CHANNELS):
            raise ValueError(f"{where}: the model's channels {channels} differ from jbc's {list(MODEL_CHANNELS)}")
        expected = _param_shapes(config)
        extra = sorted(set(group) - set(expected))
        if extra:
            raise ValueError(f"{where}: damaged model file (unexpected arrays {extra} in 'params')")
        arrays = {k: read_array(group, k, where) for k in expected}
        mean, scale = (read_array(sgroup, k, where) for k in ("mean", "scale"))
    template = jax.eval_shape(lambda: init_params(jax.random.key(0), config))
    paths, treedef = jax.tree_util.tree_flatten_with_path(template)
    params = jax.tree_util.tree_unflatten(treedef, [jnp.asarray(arrays[jax.tree_util.keystr(p)]) for p, _ in paths])
    try:
        model = EncDec(params, Standardizer(jnp.asarray(mean), jnp.asarray(scale)), jnp.asarray(n_past, jnp.int32),
                       config)
    except ValueError as err:
        raise ValueError(f"{where}: the arrays do not make a valid model: {err}") from None
    return model, metadata
