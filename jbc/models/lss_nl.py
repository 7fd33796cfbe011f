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
from jbc._hdf5 import atomic_write, open_checked, read_array, write_array
from jbc._lapack import after
from jbc.models import kernel_ridge as kr
from jbc.models.linear import LinearStateSpace, filter_state, simulate
from jbc.models.n4sid import N4sidInfo, n4sid
from jbc.models.protocol import fill_missing
from jbc.models.scaling import Standardizer, fit_standardizer
from jbc.pytree import Struct

MODEL_FORMAT = "jbc.lss_nl"
#: 2: every array has its checksum (`jbc._hdf5.write_array`); 3: the ridge's ``offset`` (centred targets).
#: Version 1 files (no checksums) and 1-2 files (no offset: 0) still load.
MODEL_VERSION = 3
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

    def __check_init__(self) -> None:
        """The parts fit together (12 inputs, 8 outputs, 20 ridge features, 1 target; the same leading
        axes for a stack) and the linear model is stable (spectral radius of ``A`` below 1).

        Each part checks its own fields when it is built; `fit_lss_nl` returns only stable models
        (`jbc.models.n4sid` stabilises the estimate), and an unstable ``A`` would make every
        forecast diverge.
        """
        parts = {"linear": LinearStateSpace, "u_scaler": Standardizer, "y_scaler": Standardizer,
                 "ridge": kr.KernelRidge}
        for name, cls in parts.items():
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"LssNl.{name}: expected a {cls.__name__}, got {type(getattr(self, name)).__name__}")
        lin = self.linear
        batch = tuple(np.shape(lin.A)[:-2])
        counts = {"linear.B (inputs)": (np.shape(lin.B)[-1], N_U), "linear.C (outputs)": (np.shape(lin.C)[-2], N_Y),
                  "u_scaler": (self.u_scaler.n_features, N_U), "y_scaler": (self.y_scaler.n_features, N_Y),
                  "ridge.x_train (features u, y)": (np.shape(self.ridge.x_train)[-1], N_U + N_Y),
                  "ridge.dual_coef (targets)": (np.shape(self.ridge.dual_coef)[-1], len(signals.NONLINEAR))}
        for name, (found, expected) in counts.items():
            if found != expected:
                raise ValueError(f"LssNl.{name}: expected {expected} channels, got {found}")
        leads = {"u_scaler.mean": np.shape(self.u_scaler.mean)[:-1], "y_scaler.mean": np.shape(self.y_scaler.mean)[:-1],
                 "ridge.gamma": np.shape(self.ridge.gamma)}
        for name, lead in leads.items():
            if tuple(lead) != batch:
                raise ValueError(f"LssNl.{name}: expected the leading (stack) axes {list(batch)} of linear.A, "
                                 f"got {list(lead)}")
        rho = spectral_radius(lin.A)
        if np.any(rho >= 1.0):
            raise ValueError(f"LssNl.linear.A: spectral radius {float(np.max(rho)):.6g} >= 1: the linear model is "
                             "unstable and its forecasts diverge (fit_lss_nl returns stable models only)")

    def init_state(self, past: jax.Array) -> jax.Array:
        """State ``[order]`` after the observed ``past [n, 21]`` (u, y, p_th columns).

        Non-finite entries are missing samples (`jbc.models.protocol`): a
        missing output gets no Kalman update (`filter_state`), a missing input
        holds its last observed value (`fill_missing`; the training mean
        before any); ``p_th`` is not read. Shapes are checked always (under
        ``jit`` at trace time): a wrong column count would otherwise broadcast
        into a plausible forecast.
        """
        _check_shape("init_state", "past", past, N_U + N_Y + 1)
        observed = jnp.isfinite(past)
        u_obs, y_obs = observed[:, :N_U], observed[:, N_U:N_U + N_Y]
        # missing entries stand at the mean before scaling, so no NaN reaches the scalers' gradients
        u = fill_missing(self.u_scaler.transform(jnp.where(u_obs, past[:, :N_U], self.u_scaler.mean)), u_obs)
        y = self.y_scaler.transform(jnp.where(y_obs, past[:, N_U:N_U + N_Y], self.y_scaler.mean))
        return filter_state(self.linear, u, y, observed=y_obs)

    def predict(self, state: jax.Array, u_future: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Zone temperatures ``[H, 8]`` (degC) and ``p_th`` ``[H, 1]`` (kW) over ``u_future [H, 12]``.

        Shapes checked as in `init_state`.
        """
        _check_shape("predict", "u_future", u_future, N_U)
        order = np.shape(self.linear.A)[-1]
        if tuple(jnp.shape(state)) != (order,):
            raise ValueError(f"LssNl.predict: state: expected shape [{order}], got {list(jnp.shape(state))}")
        y = self.y_scaler.inverse(simulate(self.linear, state, self.u_scaler.transform(u_future)))
        z = kr.predict(self.ridge, jnp.concatenate([u_future, y], axis=-1))
        return y, z


    def step(self, state: jax.Array, u: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """One block of `predict`: ``(next state [order], y [8] degC, z [1] kW)`` for inputs ``u [12]``.

        `predict` is this step scanned over the horizon (the recursion the
        MPC's SQP linearises per block, `jbc.models.protocol.RecurrentPredictor`).
        """
        if tuple(jnp.shape(u)) != (N_U,):
            raise ValueError(f"LssNl.step: u: expected shape [{N_U}] (jbc.signals.MODEL_INPUTS order), "
                             f"got {list(jnp.shape(u))}")
        lin = self.linear
        u_s = self.u_scaler.transform(u)
        y = self.y_scaler.inverse(lin.C @ state + lin.D @ u_s)
        z = kr.predict(self.ridge, jnp.concatenate([u, y]))
        return lin.A @ state + lin.B @ u_s, y, z

    def support(self, u: jax.Array, y: jax.Array) -> jax.Array:
        """The ridge's training-point density around ``w = (u [12], y [8])`` (`kernel_ridge.support`), scalar.

        `jbc.models.protocol.SupportedPredictor`: the MPC's guard on where the power model has data.
        """
        return kr.support(self.ridge, jnp.concatenate([u, y], axis=-1))


def _check_shape(method: str, name: str, x, columns: int) -> None:
    shape = tuple(jnp.shape(x))
    if len(shape) != 2 or shape[1] != columns:
        raise ValueError(f"LssNl.{method}: {name}: expected shape [n, {columns}] (jbc.models.protocol.MODEL_CHANNELS "
                         f"order), got {list(shape)}")


def spectral_radius(A) -> np.ndarray:
    """``max |eig(A)|`` of ``A [..., n, n]`` (NumPy, host-side; ``[...]``)."""
    a = np.asarray(A, dtype=np.float64)
    if a.shape[-1] == 0:
        return np.zeros(a.shape[:-2])
    return np.max(np.abs(np.linalg.eigvals(a)), axis=-1)


def _fit_arrays(u, y, z, *, order, block_rows, gamma, alpha, center_targets=False):
    u_sc, y_sc = fit_standardizer(u), fit_standardizer(y)
    linear, info = n4sid(u_sc.transform(u), y_sc.transform(y), order=order, block_rows=block_rows)
    u, y, z = after((u, y, z), linear, info)  # one LAPACK call at a time (`jbc._lapack`)
    ridge = kr.fit_kernel_ridge(jnp.concatenate([u, y], axis=-1), z, gamma=gamma, alpha=alpha, center=center_targets)
    return LssNl(linear, u_sc, y_sc, ridge), info


@functools.partial(jax.jit, static_argnames=("order", "block_rows", "center_targets"))
def fit_arrays(u, y, z, *, order: int = 8, block_rows: int = 20, gamma=0.1, alpha=1.0,
               center_targets: bool = False) -> tuple[LssNl, N4sidInfo]:
    """Fit on arrays ``u [T, 12]``, ``y [T, 8]``, ``z [T, 1]`` (float64); jitted, vmappable over datasets."""
    return _fit_arrays(u, y, z, order=order, block_rows=block_rows, gamma=gamma, alpha=alpha,
                       center_targets=center_targets)


def training_arrays(traj) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(u [T, 12], y [T, 8], z [T, 1])`` of a 15-minute `Trajectory`, float64."""
    missing = [c for c in signals.MODEL_INPUTS + signals.OUTPUTS + signals.NONLINEAR if c not in traj.channels]
    if missing:
        raise ValueError(f"training data: the trajectory lacks {missing}")
    return tuple(jnp.asarray(traj.array(names), jnp.float64)
                 for names in (signals.MODEL_INPUTS, signals.OUTPUTS, signals.NONLINEAR))


def fit_lss_nl(traj, *, order: int = 8, block_rows: int = 20, gamma: float = 0.1,
               alpha: float = 1.0, center_targets: bool = False) -> tuple[LssNl, N4sidInfo]:
    """Identify an LSS-NL model from a 15-minute training `Trajectory` (needs float64 enabled).

    ``center_targets``: the ridge regresses ``p_th`` less its mean (`jbc.models.kernel_ridge`); the
    paper's (scikit-learn's) ridge does not.
    """
    if not jax.config.jax_enable_x64:
        raise ValueError("fit_lss_nl: identification needs float64; enable it with "
                         "jax.config.update('jax_enable_x64', True)")
    u, y, z = training_arrays(traj)
    if u.shape[0] <= 2 * block_rows + order + N_U:
        raise ValueError(f"training data: {u.shape[0]} steps; N4SID with block_rows={block_rows} and order={order} "
                         f"needs more than {2 * block_rows + order + N_U}")
    return fit_arrays(u, y, z, order=order, block_rows=block_rows, gamma=gamma, alpha=alpha,
                      center_targets=center_targets)


def stack(models: list[LssNl]) -> LssNl:
    """Models of one training size stacked on a leading axis (for `jax.vmap`)."""
    shapes = {m.ridge.x_train.shape for m in models}
    if len(shapes) != 1:
        raise ValueError(f"stack: models have ridge training sets of different sizes {sorted(shapes)}")
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *models)


# ---------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------
#: The arrays of a model file (group ``params``): the model's leaves by their pytree paths.
_ARRAYS = tuple(f".linear.{k}" for k in "ABCDK") + tuple(f".{sc}.{k}" for sc in ("u_scaler", "y_scaler")
                                                         for k in ("mean", "scale")) \
    + (".ridge.x_train", ".ridge.dual_coef", ".ridge.gamma", ".ridge.x_scaler.mean", ".ridge.x_scaler.scale",
       ".ridge.offset")


def _leaves(model: LssNl) -> dict[str, np.ndarray]:
    flat, _ = jax.tree_util.tree_flatten_with_path(model)
    return {jax.tree_util.keystr(path): np.asarray(leaf) for path, leaf in flat}


def save_lss_nl(model: LssNl, path, *, metadata: dict | None = None) -> None:
    """Write ``model`` to HDF5 (atomically): its arrays (each with a checksum), channel names, format version
    and ``metadata``.

    Raises:
      ValueError: ``model`` is not a valid `LssNl` (`LssNl.validate`), or ``metadata`` is not JSON.
      OSError: the file cannot be written.
    """
    if not isinstance(model, LssNl):
        raise ValueError(f"save_lss_nl: model: expected an LssNl, got {type(model).__name__}")
    model.validate()  # a fitted model comes out of jit unchecked
    try:
        meta_text = json.dumps(metadata or {})
    except (TypeError, ValueError) as err:
        raise ValueError(f"save_lss_nl: metadata: expected JSON-serialisable values ({err})") from None
    leaves = _leaves(model)
    if set(leaves) != set(_ARRAYS):
        raise ValueError(f"save_lss_nl: model: unexpected leaves {sorted(leaves)}")  # the class changed: update _ARRAYS
    with atomic_write(path) as f:
        f.attrs.update(format=MODEL_FORMAT, format_version=MODEL_VERSION,
                       inputs=list(signals.MODEL_INPUTS), outputs=list(signals.OUTPUTS),
                       nonlinear=list(signals.NONLINEAR), metadata=meta_text)
        g = f.create_group("params")
        for k in _ARRAYS:
            write_array(g, k, leaves[k])


def load_lss_nl(path) -> tuple[LssNl, dict]:
    """Read a model written by `save_lss_nl`: ``(model, metadata)``.

    Every array's checksum is verified (files of format version 1 have
    none), and the model is checked as `LssNl` checks it when built:
    shapes that fit together, finite values, positive scales and kernel
    width, a stable linear model.

    Raises:
      ValueError: a missing, foreign, damaged or changed file, or arrays
        that do not make a valid model; the message names the file and
        the array.
    """
    where = f"load_lss_nl: {path}"
    with open_checked(path, "load_lss_nl", MODEL_FORMAT, MODEL_VERSION, "jbc.models.lss_nl.save_lss_nl") as f:
        version = int(f.attrs["format_version"])
        try:
            inputs, outputs = ([str(c) for c in f.attrs[k]] for k in ("inputs", "outputs"))
            metadata = json.loads(f.attrs.get("metadata", "{}"))
            params = f["params"]
        except (KeyError, json.JSONDecodeError) as err:
            raise ValueError(f"{where}: damaged model file ({err})") from None
        extra = sorted(set(params) - set(_ARRAYS))
        if extra:
            raise ValueError(f"{where}: damaged model file (unexpected arrays {extra} in 'params')")
        arrays = {k: read_array(params, k, where, verify=version >= 2) for k in _ARRAYS
                  if k != ".ridge.offset" or version >= 3}
    arrays.setdefault(".ridge.offset", np.zeros(np.shape(arrays[".ridge.dual_coef"])[-1:]))
    if inputs != list(signals.MODEL_INPUTS) or outputs != list(signals.OUTPUTS):
        raise ValueError(f"{where}: the model's channels {inputs} -> {outputs} differ from jbc's "
                         f"{list(signals.MODEL_INPUTS)} -> {list(signals.OUTPUTS)}")
    return _model_from_arrays(arrays, where), metadata


def _model_from_arrays(arrays: dict[str, np.ndarray], where: str) -> LssNl:
    """The `LssNl` of a file's arrays, each part built (and so checked) on its own; errors name the arrays."""
    a = {k: jnp.asarray(v) for k, v in arrays.items()}

    def build(prefix: str, make):
        try:
            return make()
        except ValueError as err:
            raise ValueError(f"{where}: the arrays 'params/{prefix}*' do not make a valid model: {err}") from None

    sc = lambda p: Standardizer(a[f"{p}mean"], a[f"{p}scale"])  # noqa: E731
    linear = build(".linear.", lambda: LinearStateSpace(*(a[f".linear.{k}"] for k in "ABCDK")))
    u_scaler = build(".u_scaler.", lambda: sc(".u_scaler."))
    y_scaler = build(".y_scaler.", lambda: sc(".y_scaler."))
    x_scaler = build(".ridge.x_scaler.", lambda: sc(".ridge.x_scaler."))
    ridge = build(".ridge.", lambda: kr.KernelRidge(a[".ridge.x_train"], a[".ridge.dual_coef"], a[".ridge.gamma"],
                                                    x_scaler, a[".ridge.offset"]))
    return build(".", lambda: LssNl(linear, u_scaler, y_scaler, ridge))
