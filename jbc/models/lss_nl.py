"""LSS-NL: a linear state-space model of the zone temperatures with an RBF ridge model of ``p_th``.

Paper section 2.1 and appendix A.2: ``y`` (8 zone temperatures) from
``u = (u_c, u_nc)`` (12 inputs) by an order-8 N4SID model whose initial
state comes from the forward-innovation Kalman filter over the last
observed steps; ``z = p_th`` from ``w = (u, y)`` by kernel ridge
regression (RBF, gamma 0.1, alpha 1.0, standardised features). The linear
model works on standardised ``u`` and ``y`` (the scalers are part of the
model).

Memory (an extension; the paper's model has none): ``p_th`` depends on the
building's slow thermal mass as well as on its air temperatures, and an
order-8 model of 8 outputs carries no state beyond those temperatures
(its state is ``y`` itself, up to ``D u``). With ``memory_blocks = (tau_1,
..., tau_j)`` the model also tracks exponential means of its zone
temperatures, ``m_{k+1} = m_k + (y_k - m_k) / tau``, and the ridge reads
``w = (u, y, y - m_1, ..., y - m_j)``: how far the air has moved from the
building's recent temperature. The means are part of the state
(``[order + 8 j]``), so ``step`` stays a recursion the MPC linearises per
block.

The predictor protocol (`jbc.models.protocol.Predictor`): ``init_state(past [n, 21])``
with the columns of `jbc.models.protocol.MODEL_CHANNELS` (u, y, p_th), and
``predict(state, u_future [H, 12]) -> (y [H, 8], z [H, 1])``: pure,
jittable, differentiable in ``u_future``, vmappable over stacked models of
one training size.
"""

from __future__ import annotations

import dataclasses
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
from jbc.pytree import Struct, static_field

MODEL_FORMAT = "jbc.lss_nl"
#: 2: every array has its checksum (`jbc._hdf5.write_array`); 3: the ridge's ``offset`` (centred targets).
#: Version 1 files (no checksums) and 1-2 files (no offset: 0) still load.
#: 4: ``memory_blocks`` and the ridge's linear mean ``coef``. Older files load with neither.
MODEL_VERSION = 4
N_U, N_Y = len(signals.MODEL_INPUTS), len(signals.OUTPUTS)


class LssNl(Struct):
    """An LSS-NL predictor (a pytree of arrays).

    Attributes:
      linear: `LinearStateSpace` on standardised ``u`` and ``y``.
      u_scaler, y_scaler: `Standardizer` of the 12 inputs and 8 outputs.
      ridge: `jbc.models.kernel_ridge.KernelRidge` from raw ``w = (u, y, y - m_1, ..., y - m_j)`` to
        ``p_th`` (kW).
      memory_blocks: the time constants ``tau`` of the zone-temperature means ``m`` (blocks, a tuple of
        ``j`` floats; static: a hyperparameter, like the order); ``()`` for the paper's model (module
        docstring).
    """

    linear: LinearStateSpace
    u_scaler: Standardizer
    y_scaler: Standardizer
    ridge: kr.KernelRidge
    memory_blocks: tuple[float, ...] = static_field(default=())

    @property
    def n_memory(self) -> int:
        """``j``, the number of zone-temperature means."""
        return len(self.memory_blocks)

    @property
    def state_size(self) -> int:
        """The state's length: the linear model's order plus ``8 j`` means."""
        return int(np.shape(self.linear.A)[-1]) + N_Y * self.n_memory

    def __check_init__(self) -> None:
        """The parts fit together (12 inputs, 8 outputs, ``20 + 8 j`` ridge features, 1 target; the same
        leading axes for a stack), the memory's time constants are at least one block, and the linear
        model is stable (spectral radius of ``A`` below 1).

        Each part checks its own fields when it is built; `fit_lss_nl` returns only stable models
        (`jbc.models.n4sid` stabilises the estimate), and an unstable ``A`` would make every
        forecast diverge.
        """
        parts = {"linear": LinearStateSpace, "u_scaler": Standardizer, "y_scaler": Standardizer,
                 "ridge": kr.KernelRidge}
        for name, cls in parts.items():
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"LssNl.{name}: expected a {cls.__name__}, got {type(getattr(self, name)).__name__}")
        check_memory("LssNl.memory_blocks", self.memory_blocks)
        lin = self.linear
        batch = tuple(np.shape(lin.A)[:-2])
        counts = {"linear.B (inputs)": (np.shape(lin.B)[-1], N_U), "linear.C (outputs)": (np.shape(lin.C)[-2], N_Y),
                  "u_scaler": (self.u_scaler.n_features, N_U), "y_scaler": (self.y_scaler.n_features, N_Y),
                  "ridge.x_train (features u, y, y - m)": (np.shape(self.ridge.x_train)[-1],
                                                           N_U + N_Y + N_Y * self.n_memory),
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
        """State ``[state_size]`` after the observed ``past [n, 21]`` (u, y, p_th columns).

        The linear state comes from the Kalman filter; each zone-temperature
        mean (with memory) starts at the window's mean and follows the
        observed ``y`` through the window.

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
        x = filter_state(self.linear, u, y, observed=y_obs)
        if not self.n_memory:
            return x
        y_held = self.y_scaler.inverse(fill_missing(y, y_obs))  # a missing output holds its last value
        m0 = jnp.broadcast_to(jnp.mean(y_held, axis=0), (self.n_memory, N_Y))
        _, m = memory_means(self.memory_blocks, y_held, m0)
        return jnp.concatenate([x, m.reshape(-1)])

    def predict(self, state: jax.Array, u_future: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Zone temperatures ``[H, 8]`` (degC) and ``p_th`` ``[H, 1]`` (kW) over ``u_future [H, 12]``.

        Shapes checked as in `init_state`.
        """
        _check_shape("predict", "u_future", u_future, N_U)
        self._check_state("predict", state)
        x, m0 = self._split(state)
        y = self.y_scaler.inverse(simulate(self.linear, x, self.u_scaler.transform(u_future)))
        m, _ = memory_means(self.memory_blocks, y, m0)
        return y, kr.predict(self.ridge, power_features(u_future, y, m))

    def _check_state(self, method: str, state) -> None:
        if tuple(jnp.shape(state)) != (self.state_size,):
            raise ValueError(f"LssNl.{method}: state: expected shape [{self.state_size}] (order "
                             f"{np.shape(self.linear.A)[-1]} + 8 x {self.n_memory} means), got {list(jnp.shape(state))}")

    def _split(self, state: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``(x [order], m [j, 8])`` of a state."""
        order = np.shape(self.linear.A)[-1]
        return state[:order], state[order:].reshape(self.n_memory, N_Y)

    def step(self, state: jax.Array, u: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """One block of `predict`: ``(next state [state_size], y [8] degC, z [1] kW)`` for inputs ``u [12]``.

        `predict` is this step scanned over the horizon (the recursion the
        MPC's SQP linearises per block, `jbc.models.protocol.RecurrentPredictor`).
        """
        if tuple(jnp.shape(u)) != (N_U,):
            raise ValueError(f"LssNl.step: u: expected shape [{N_U}] (jbc.signals.MODEL_INPUTS order), "
                             f"got {list(jnp.shape(u))}")
        self._check_state("step", state)
        lin = self.linear
        x, m = self._split(state)
        u_s = self.u_scaler.transform(u)
        y = self.y_scaler.inverse(lin.C @ x + lin.D @ u_s)
        z = kr.predict(self.ridge, power_features(u, y, m))
        m_next = m + (y - m) / jnp.asarray(self.memory_blocks, y.dtype)[:, None]
        return jnp.concatenate([lin.A @ x + lin.B @ u_s, m_next.reshape(-1)]), y, z

    def support(self, u: jax.Array, y: jax.Array) -> jax.Array:
        """The ridge's training-point density around ``(u [12], y [8])`` (`kernel_ridge.support`), scalar.

        With memory, the density of the training points' ``(u, y)`` columns (the memory features
        describe the path there, not the operating point). `jbc.models.protocol.SupportedPredictor`:
        the MPC's guard on where the power model has data.
        """
        w = jnp.concatenate([u, y], axis=-1)
        r, n = self.ridge, N_U + N_Y
        if not self.n_memory:
            return kr.support(r, w)
        w_s = (w - r.x_scaler.mean[:n]) / r.x_scaler.scale[:n]
        return kr.density(w_s.reshape(-1, n), r.x_train[:, :n], r.gamma).reshape(w.shape[:-1])


def check_memory(name: str, memory_blocks) -> tuple[float, ...]:
    """``memory_blocks`` as a tuple of finite time constants of at least one block, or a ``ValueError`` naming
    ``name``."""
    try:
        taus = tuple(float(t) for t in memory_blocks)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a tuple of time constants (blocks), got {memory_blocks!r}") from None
    if any(not np.isfinite(t) or t < 1 for t in taus):
        raise ValueError(f"{name}: expected time constants of at least 1 block, got {list(taus)}")
    return taus


def memory_means(memory_blocks, y: jax.Array, m0: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The zone-temperature means along ``y [T, 8]`` from ``m0 [j, 8]``: ``(m [T, j, 8], m_T [j, 8])``.

    ``m[k]`` is the mean before block ``k`` (read with ``y[k]``), ``m_{k+1} = m_k + (y_k - m_k) / tau``;
    ``m_T`` follows the last block. ``memory_blocks``: the time constants ``tau [j]`` (blocks).
    """
    rate = 1.0 / jnp.asarray(memory_blocks, y.dtype).reshape(-1, 1)

    def body(m, y_k):
        return m + rate * (y_k - m), m

    m_T, m = jax.lax.scan(body, m0, y)
    return m, m_T


def power_features(u: jax.Array, y: jax.Array, m: jax.Array) -> jax.Array:
    """The ridge's raw features ``(u, y, y - m_1, ..., y - m_j)`` ``[..., 20 + 8 j]`` of ``u [..., 12]``,
    ``y [..., 8]`` and the means ``m [..., j, 8]``."""
    gaps = (y[..., None, :] - m).reshape(*y.shape[:-1], -1)
    return jnp.concatenate([u, y, gaps], axis=-1)


def training_features(memory_blocks, u: jax.Array, y: jax.Array) -> jax.Array:
    """The ridge's features ``[T - burn, 20 + 8 j]`` along a training sequence ``u [T, 12]``, ``y [T, 8]``.

    The means start at ``y[0]`` and the first `memory_burn_in` blocks are dropped, so that every kept
    sample's means have forgotten their start. ``memory_blocks``: concrete time constants ``[j]``.
    """
    taus = tuple(memory_blocks)
    burn = memory_burn_in(taus)
    if y.shape[0] <= burn:
        raise ValueError(f"training data: {y.shape[0]} steps; memory_blocks {list(taus)} need more than {burn} "
                         "(the means' burn-in)")
    m, _ = memory_means(taus, y, jnp.broadcast_to(y[0], (len(taus), y.shape[1])))
    return power_features(u, y, m)[burn:]


def ridge_training_data(memory_blocks, u: jax.Array, y: jax.Array, z) -> tuple[jax.Array, jax.Array]:
    """The ridge's features and targets along a training sequence: `training_features` and ``z`` after the
    same burn-in (``z [T, k]``)."""
    return training_features(memory_blocks, u, y), z[memory_burn_in(memory_blocks):]


def memory_burn_in(memory_blocks) -> int:
    """Blocks dropped from the start of a training sequence: three of the longest time constant (0 without
    memory); the start's weight in the means is then at most ``e^-3``."""
    return int(np.ceil(3 * max(memory_blocks))) if memory_blocks else 0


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


def _fit_arrays(u, y, z, *, order, block_rows, gamma, alpha, ridge_mean="zero", memory=()):
    u_sc, y_sc = fit_standardizer(u), fit_standardizer(y)
    linear, info = n4sid(u_sc.transform(u), y_sc.transform(y), order=order, block_rows=block_rows)
    u, y, z = after((u, y, z), linear, info)  # one LAPACK call at a time (`jbc._lapack`)
    ridge = kr.fit_kernel_ridge(*ridge_training_data(memory, u, y, z), gamma=gamma, alpha=alpha, mean=ridge_mean)
    return LssNl(linear, u_sc, y_sc, ridge, tuple(memory)), info


@functools.partial(jax.jit, static_argnames=("order", "block_rows", "ridge_mean", "memory"))
def fit_arrays(u, y, z, *, order: int = 8, block_rows: int = 20, gamma=0.1, alpha=1.0,
               ridge_mean: str = "zero", memory: tuple[float, ...] = ()) -> tuple[LssNl, N4sidInfo]:
    """Fit on arrays ``u [T, 12]``, ``y [T, 8]``, ``z [T, 1]`` (float64); jitted, vmappable over datasets.

    ``ridge_mean``: the ridge's prior mean (`jbc.models.kernel_ridge.fit_kernel_ridge`); ``memory``: the
    time constants of the zone-temperature means (blocks; module docstring), static.
    """
    return _fit_arrays(u, y, z, order=order, block_rows=block_rows, gamma=gamma, alpha=alpha,
                       ridge_mean=ridge_mean, memory=tuple(memory))


def training_arrays(traj) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(u [T, 12], y [T, 8], z [T, 1])`` of a 15-minute `Trajectory`, float64."""
    missing = [c for c in signals.MODEL_INPUTS + signals.OUTPUTS + signals.NONLINEAR if c not in traj.channels]
    if missing:
        raise ValueError(f"training data: the trajectory lacks {missing}")
    return tuple(jnp.asarray(traj.array(names), jnp.float64)
                 for names in (signals.MODEL_INPUTS, signals.OUTPUTS, signals.NONLINEAR))


def fit_lss_nl(traj, *, order: int = 8, block_rows: int = 20, gamma: float = 0.1,
               alpha: float = 1.0, ridge_mean: str = "zero",
               memory: tuple[float, ...] = ()) -> tuple[LssNl, N4sidInfo]:
    """Identify an LSS-NL model from a 15-minute training `Trajectory` (needs float64 enabled).

    ``ridge_mean``: the ridge's prior mean, ``"zero"`` (the paper's, scikit-learn's), ``"constant"``
    (``p_th`` less its mean) or ``"linear"`` (`jbc.models.kernel_ridge`). ``memory``: the time constants
    (blocks, each at least 1) of the zone-temperature means the ridge reads (module docstring); ``()``
    for the paper's model.
    """
    if not jax.config.jax_enable_x64:
        raise ValueError("fit_lss_nl: identification needs float64; enable it with "
                         "jax.config.update('jax_enable_x64', True)")
    u, y, z = training_arrays(traj)
    if u.shape[0] <= 2 * block_rows + order + N_U:
        raise ValueError(f"training data: {u.shape[0]} steps; N4SID with block_rows={block_rows} and order={order} "
                         f"needs more than {2 * block_rows + order + N_U}")
    memory = check_memory("fit_lss_nl: memory", memory)
    if ridge_mean not in kr.MEANS:
        raise ValueError(f"fit_lss_nl: ridge_mean: expected one of {kr.MEANS}, got {ridge_mean!r}")
    if u.shape[0] <= memory_burn_in(memory) + 1:
        raise ValueError(f"training data: {u.shape[0]} steps; memory {list(memory)} needs more than "
                         f"{memory_burn_in(memory) + 1} (the means' burn-in)")
    return fit_arrays(u, y, z, order=order, block_rows=block_rows, gamma=gamma, alpha=alpha,
                      ridge_mean=ridge_mean, memory=memory)


#: where `stack` puts a padded ridge's extra training points (standardised units): far enough that their
#: kernel is 0 in float64 at any point the model meets (exp(-gamma 1e6) for gamma 0.1), so that they
#: change neither a prediction (their coefficients are 0) nor the kernel density
PAD_POINT = 1e3


def stack(models: list[LssNl], *, pad: bool = False) -> LssNl:
    """Models stacked on a leading axis (for `jax.vmap`).

    Their ridges must hold training sets of one size, unless ``pad``: then the smaller ones get extra
    points at `PAD_POINT` with coefficients 0, which leave every prediction, derivative and kernel
    density as they were (the paper's instances have 750 to 4,000 points).
    """
    shapes = {m.ridge.x_train.shape for m in models}
    if len(shapes) != 1 and not pad:
        raise ValueError(f"stack: models have ridge training sets of different sizes {sorted(shapes)}; "
                         "pass pad=True to pad them to the largest")
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *padded_to_one_size(models))


def padded_to_one_size(models: list[LssNl]) -> list[LssNl]:
    """``models``, those whose ridges hold fewer training points than the largest `padded` to its size."""
    size = max(m.ridge.x_train.shape[0] for m in models)
    return [m if m.ridge.x_train.shape[0] == size else padded(m, size) for m in models]


def padded(model: LssNl, size: int) -> LssNl:
    """``model`` with its ridge padded to ``size`` training points, as `stack` pads (the same predictions)."""
    r = model.ridge
    if size < r.x_train.shape[0]:
        raise ValueError(f"padded: size: expected at least the ridge's {r.x_train.shape[0]} points, got {size}")
    extra = size - r.x_train.shape[0]
    x = jnp.concatenate([r.x_train, jnp.full((extra, r.x_train.shape[1]), PAD_POINT, r.x_train.dtype)])
    c = jnp.concatenate([r.dual_coef, jnp.zeros((extra, r.dual_coef.shape[1]), r.dual_coef.dtype)])
    return dataclasses.replace(model, ridge=dataclasses.replace(r, x_train=x, dual_coef=c))


# ---------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------
#: The arrays of a model file (group ``params``): the model's leaves by their pytree paths.
_ARRAYS = tuple(f".linear.{k}" for k in "ABCDK") + tuple(f".{sc}.{k}" for sc in ("u_scaler", "y_scaler")
                                                         for k in ("mean", "scale")) \
    + (".ridge.x_train", ".ridge.dual_coef", ".ridge.gamma", ".ridge.x_scaler.mean", ".ridge.x_scaler.scale",
       ".ridge.offset", ".ridge.coef")
#: The format version each array first appeared in, and its value in older files.
_ADDED = {".ridge.offset": (3, lambda a: np.zeros(np.shape(a[".ridge.dual_coef"])[-1:])),
          ".ridge.coef": (4, lambda a: np.zeros(()))}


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
                       nonlinear=list(signals.NONLINEAR), metadata=meta_text,
                       memory_blocks=np.asarray(model.memory_blocks, np.float64))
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
            memory = tuple(np.asarray(f.attrs["memory_blocks"], np.float64).reshape(-1)) if version >= 4 else ()
            params = f["params"]
        except (KeyError, json.JSONDecodeError) as err:
            raise ValueError(f"{where}: damaged model file ({err})") from None
        extra = sorted(set(params) - set(_ARRAYS))
        if extra:
            raise ValueError(f"{where}: damaged model file (unexpected arrays {extra} in 'params')")
        arrays = {k: read_array(params, k, where, verify=version >= 2) for k in _ARRAYS
                  if version >= _ADDED.get(k, (1,))[0]}
    for k, (_, default) in _ADDED.items():
        arrays.setdefault(k, default(arrays))
    if inputs != list(signals.MODEL_INPUTS) or outputs != list(signals.OUTPUTS):
        raise ValueError(f"{where}: the model's channels {inputs} -> {outputs} differ from jbc's "
                         f"{list(signals.MODEL_INPUTS)} -> {list(signals.OUTPUTS)}")
    return _model_from_arrays(arrays, memory, where), metadata


def _model_from_arrays(arrays: dict[str, np.ndarray], memory: tuple[float, ...], where: str) -> LssNl:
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
                                                    x_scaler, a[".ridge.offset"], a[".ridge.coef"]))
    return build(".", lambda: LssNl(linear, u_scaler, y_scaler, ridge, tuple(float(t) for t in memory)))
