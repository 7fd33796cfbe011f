"""LSS-NL: a linear state-space model of the zone temperatures with an RBF ridge model of ``p_th``.

Paper section 2.1 and appendix A.2: ``y`` (8 zone temperatures) from
``u = (u_c, u_nc)`` (12 inputs) by an order-8 N4SID model whose initial
state comes from the forward-innovation Kalman filter over the last
observed steps; ``z = p_th`` from ``w = (u, y)`` by kernel ridge
regression (RBF, gamma 0.1, alpha 1.0, standardised features). The linear
model works on standardised ``u`` and ``y`` (the scalers are part of the
model).

The predictor protocol (`jbc.models.protocol.Predictor`): ``init_state(past [n, 21])``
with the columns of `jbc.models.protocol.MODEL_CHANNELS` (u, y, p_th), and
``predict(state, u_future [H, 12]) -> (y [H, 8], z [H, 1])``: pure,
jittable, differentiable in ``u_future``, vmappable over stacked models of
one training size.
"""

from __future__ import annotations

import functools
import json

import jax
import jax.numpy as jnp
import numpy as np

from jbc import signals
from jbc._hdf5 import atomic_write, open_checked
from jbc._lapack import after
from jbc.models import kernel_ridge as kr
from jbc.models.linear import LinearStateSpace, filter_state, simulate
from jbc.models.n4sid import N4sidInfo, n4sid
from jbc.models.scaling import Standardizer, fit_standardizer
from jbc.pytree import Struct

MODEL_FORMAT = "jbc.lss_nl"
MODEL_VERSION = 1
N_U, N_Y = len(signals.MODEL_INPUTS), len(signals.OUTPUTS)


class LssNl(Struct):
    """An LSS-NL predictor (a pytree of arrays).

    Attributes:
      linear: `LinearStateSpace` on standardised ``u`` and ``y``.
      u_scaler, y_scaler: `Standardizer` of the 12 inputs and 8 outputs.
      ridge: `jbc.models.kernel_ridge.KernelRidge` from raw ``w = (u, y)`` to ``p_th`` (kW).
    """

    linear: LinearStateSpace
    u_scaler: Standardizer
    y_scaler: Standardizer
    ridge: kr.KernelRidge

    def init_state(self, past: jax.Array) -> jax.Array:
        """State ``[order]`` after the observed ``past [n, 21]`` (u, y, p_th columns)."""
        u = self.u_scaler.transform(past[:, :N_U])
        y = self.y_scaler.transform(past[:, N_U:N_U + N_Y])
        return filter_state(self.linear, u, y)

    def predict(self, state: jax.Array, u_future: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Zone temperatures ``[H, 8]`` (degC) and ``p_th`` ``[H, 1]`` (kW) over ``u_future [H, 12]``."""
        y = self.y_scaler.inverse(simulate(self.linear, state, self.u_scaler.transform(u_future)))
        z = kr.predict(self.ridge, jnp.concatenate([u_future, y], axis=-1))
        return y, z


def _fit_arrays(u, y, z, *, order, block_rows, gamma, alpha):
    u_sc, y_sc = fit_standardizer(u), fit_standardizer(y)
    linear, info = n4sid(u_sc.transform(u), y_sc.transform(y), order=order, block_rows=block_rows)
    u, y, z = after((u, y, z), linear, info)  # one LAPACK call at a time (`jbc._lapack`)
    ridge = kr.fit_kernel_ridge(jnp.concatenate([u, y], axis=-1), z, gamma=gamma, alpha=alpha)
    return LssNl(linear, u_sc, y_sc, ridge), info


@functools.partial(jax.jit, static_argnames=("order", "block_rows"))
def fit_arrays(u, y, z, *, order: int = 8, block_rows: int = 20, gamma=0.1, alpha=1.0) -> tuple[LssNl, N4sidInfo]:
    """Fit on arrays ``u [T, 12]``, ``y [T, 8]``, ``z [T, 1]`` (float64); jitted, vmappable over datasets."""
    return _fit_arrays(u, y, z, order=order, block_rows=block_rows, gamma=gamma, alpha=alpha)


def training_arrays(traj) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(u [T, 12], y [T, 8], z [T, 1])`` of a 15-minute `Trajectory`, float64."""
    missing = [c for c in signals.MODEL_INPUTS + signals.OUTPUTS + signals.NONLINEAR if c not in traj.channels]
    if missing:
        raise ValueError(f"training data: the trajectory lacks {missing}")
    return tuple(jnp.asarray(traj.array(names), jnp.float64)
                 for names in (signals.MODEL_INPUTS, signals.OUTPUTS, signals.NONLINEAR))


def fit_lss_nl(traj, *, order: int = 8, block_rows: int = 20, gamma: float = 0.1,
               alpha: float = 1.0) -> tuple[LssNl, N4sidInfo]:
    """Identify an LSS-NL model from a 15-minute training `Trajectory` (needs float64 enabled)."""
    if not jax.config.jax_enable_x64:
        raise ValueError("fit_lss_nl: identification needs float64; enable it with "
                         "jax.config.update('jax_enable_x64', True)")
    u, y, z = training_arrays(traj)
    if u.shape[0] <= 2 * block_rows + order + N_U:
        raise ValueError(f"training data: {u.shape[0]} steps; N4SID with block_rows={block_rows} and order={order} "
                         f"needs more than {2 * block_rows + order + N_U}")
    return fit_arrays(u, y, z, order=order, block_rows=block_rows, gamma=gamma, alpha=alpha)


def stack(models: list[LssNl]) -> LssNl:
    """Models of one training size stacked on a leading axis (for `jax.vmap`)."""
    shapes = {m.ridge.x_train.shape for m in models}
    if len(shapes) != 1:
        raise ValueError(f"stack: models have ridge training sets of different sizes {sorted(shapes)}")
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *models)


# ---------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------
def _leaves(model: LssNl) -> dict[str, np.ndarray]:
    flat, _ = jax.tree_util.tree_flatten_with_path(model)
    return {jax.tree_util.keystr(path): np.asarray(leaf) for path, leaf in flat}


def save_lss_nl(model: LssNl, path, *, metadata: dict | None = None) -> None:
    """Write ``model`` to HDF5 (atomically): its arrays, channel names, format version and ``metadata``."""
    with atomic_write(path) as f:
        f.attrs.update(format=MODEL_FORMAT, format_version=MODEL_VERSION,
                       inputs=list(signals.MODEL_INPUTS), outputs=list(signals.OUTPUTS),
                       nonlinear=list(signals.NONLINEAR), metadata=json.dumps(metadata or {}))
        g = f.create_group("params")
        for k, v in _leaves(model).items():
            g.create_dataset(k, data=v)


def load_lss_nl(path) -> tuple[LssNl, dict]:
    """Read a model written by `save_lss_nl`; ``ValueError`` for a missing, foreign or damaged file."""
    where = f"load_lss_nl: {path}"
    with open_checked(path, "load_lss_nl", MODEL_FORMAT, MODEL_VERSION, "jbc.models.lss_nl.save_lss_nl") as f:
        try:
            inputs, outputs = ([str(c) for c in f.attrs[k]] for k in ("inputs", "outputs"))
            arrays = {k: np.asarray(f["params"][k]) for k in f["params"]}
            metadata = json.loads(f.attrs.get("metadata", "{}"))
        except (KeyError, OSError, json.JSONDecodeError) as err:
            raise ValueError(f"{where}: damaged model file ({err})") from None
    if inputs != list(signals.MODEL_INPUTS) or outputs != list(signals.OUTPUTS):
        raise ValueError(f"{where}: the model's channels {inputs} -> {outputs} differ from jbc's "
                         f"{list(signals.MODEL_INPUTS)} -> {list(signals.OUTPUTS)}")
    template = _template(arrays)
    flat, treedef = jax.tree_util.tree_flatten_with_path(template)
    try:
        leaves = [jnp.asarray(arrays[jax.tree_util.keystr(p)]) for p, _ in flat]
    except KeyError as err:
        raise ValueError(f"{where}: damaged model file (no array {err})") from None
    model = jax.tree_util.tree_unflatten(treedef, leaves)
    model.validate()  # built by tree_unflatten, which runs no checks
    return model, metadata


def _template(arrays: dict) -> LssNl:
    """A model of the stored shapes (only the tree structure and keys matter)."""
    z = np.zeros
    n = arrays.get(".linear.A", z((8, 8))).shape[-1]
    lin = LinearStateSpace(z((n, n)), z((n, N_U)), z((N_Y, n)), z((N_Y, N_U)), z((n, N_Y)))
    sc = lambda d: Standardizer(z(d), z(d))  # noqa: E731
    ridge = kr.KernelRidge(z((1, N_U + N_Y)), z((1, 1)), z(()), sc(N_U + N_Y))
    return LssNl(lin, sc(N_U), sc(N_Y), ridge)
