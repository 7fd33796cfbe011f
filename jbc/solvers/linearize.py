"""Derivatives of a recurrent predictor over the horizon, for the SQP.

The predictor's recursion (`jbc.models.protocol.RecurrentPredictor.step`)
``x_{k+1} = f(x_k, u_k)``, ``(y_k, z_k) = g(x_k, u_k)`` (and the support ``r_k`` where the problem
guards it, `jbc.solvers.mpc_problem.MpcConfig.support_min`) is linearised per
block with `jax.jacfwd` under `jax.vmap` over the blocks, in the controls
only (the forecast disturbances are data). The states are flattened
(`jax.flatten_util.ravel_pytree`), so any state pytree works. Chaining the
per-block Jacobians through the recursion (`chain`) gives the
whole-horizon Jacobian that `horizon_jacobian` computes directly with
`jax.jacfwd` of ``predict``: the checked reference, far slower.

All functions are pure JAX and jittable.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from jbc.pytree import Struct
from jbc.solvers.mpc_problem import MpcProblem, model_inputs

__all__ = ["HorizonLinearization", "Linearization", "Rollout", "chain", "horizon_jacobian", "horizon_linearize",
           "linearize", "rollout", "step_hessians"]


class Rollout(Struct):
    """The predictor's recursion over the horizon under ``u_c``.

    Attributes:
      x: flattened states ``[H, n]`` at the start of each block (``x[0]`` is the problem's state).
      y: ``[H, 8]`` degC. z: ``[H, 1]`` kW.
      r: the predictor's support ``[H, 1]`` where the problem guards it, else ``[H, 0]``.
    """

    x: jax.Array
    y: jax.Array
    z: jax.Array
    r: jax.Array


class Linearization(Struct):
    """Per-block values and Jacobians of the recursion at ``(x_k, u_k)``.

    Attributes:
      f: next states ``[H, n]``; fx ``[H, n, n]``, fu ``[H, n, 9]``.
      y: outputs ``[H, 8]``; yx ``[H, 8, n]``, yu ``[H, 8, 9]``.
      z: ``[H, 1]``; zx ``[H, 1, n]``, zu ``[H, 1, 9]``.
      r: the support ``[H, n_r]`` (``n_r`` 1 where guarded, else 0); rx ``[H, n_r, n]``, ru ``[H, n_r, 9]``.
    """

    f: jax.Array
    fx: jax.Array
    fu: jax.Array
    y: jax.Array
    yx: jax.Array
    yu: jax.Array
    z: jax.Array
    zx: jax.Array
    zu: jax.Array
    r: jax.Array
    rx: jax.Array
    ru: jax.Array


class HorizonLinearization(Struct):
    """Outputs over the horizon and their whole-horizon Jacobians in the controls (the condensed QP's data).

    Attributes:
      y: ``[H, 8]``; gy ``dy/du_c [H, 8, H, 9]``. z: ``[H, 1]``; gz ``[H, 1, H, 9]``.
      r: the support ``[H, n_r]``; gr ``[H, n_r, H, 9]``.
    """

    y: jax.Array
    gy: jax.Array
    z: jax.Array
    gz: jax.Array
    r: jax.Array
    gr: jax.Array


def flat_step(problem: MpcProblem):
    """``(x0 [n], step(x [n], u_c [9], u_nc [3]) -> (x' [n], y [8], z [1], r [n_r]))`` on flattened states.

    ``r`` is the predictor's support of the block (``[1]``) where the problem guards it, else empty.
    """
    x0, unravel = ravel_pytree(problem.state)
    predictor = problem.predictor
    guarded = problem.config.guarded

    def step(x, u_c, u_nc):
        u = jnp.concatenate([u_c, u_nc.astype(u_c.dtype)])
        state, y, z = predictor.step(unravel(x), u)
        r = predictor.support(u, y)[None] if guarded else jnp.zeros(0, y.dtype)
        return ravel_pytree(state)[0], y, z, r

    return x0, step


def rollout(problem: MpcProblem, u_c: jax.Array) -> Rollout:
    """`Rollout` of the controls ``u_c [H, 9]``."""
    x0, step = flat_step(problem)

    def body(x, inputs):
        x_next, y, z, r = step(x, *inputs)
        return x_next, (x, y, z, r)

    _, (x, y, z, r) = jax.lax.scan(body, x0.astype(u_c.dtype), (u_c, jnp.asarray(problem.disturbances)))
    return Rollout(x, y, z, r)


def linearize(problem: MpcProblem, x: jax.Array, u_c: jax.Array) -> Linearization:
    """Per-block Jacobians at states ``x [H, n]`` and controls ``u_c [H, 9]`` (`jax.jacfwd` under `jax.vmap`)."""
    _, step = flat_step(problem)
    values = jax.vmap(step)(x, u_c, jnp.asarray(problem.disturbances))
    jac = jax.vmap(jax.jacfwd(step, argnums=(0, 1)))(x, u_c, jnp.asarray(problem.disturbances))
    (fx, fu), (yx, yu), (zx, zu), (rx, ru) = jac
    return Linearization(values[0], fx, fu, values[1], yx, yu, values[2], zx, zu, values[3], rx, ru)


def _weighted_step(problem: MpcProblem, n: int):
    """``L(v = (x, u_c), u_nc, w_f, w_y, w_z, w_r) = w_f . f + w_y . y + w_z . z + w_r . r`` of one block."""
    _, step = flat_step(problem)

    def weighted(v, u_nc, wf, wy, wz, wr):
        f, y, z, r = step(v[:n], v[n:], u_nc)
        return wf @ f + wy @ y + wz @ z + wr @ r

    return weighted


def step_hessians(problem: MpcProblem, x: jax.Array, u_c: jax.Array, w_f: jax.Array, w_y: jax.Array,
                  w_z: jax.Array, w_r: jax.Array | None = None) -> jax.Array:
    """Per-block Hessians ``[H, n + 9, n + 9]`` in ``(x_k, u_k)`` of ``w_f . f + w_y . y + w_z . z + w_r . r``.

    Weights ``w_f [H, n]``, ``w_y [H, 8]``, ``w_z [H, 1]``, ``w_r [H, n_r]``
    (the support's, `Linearization`; default 0). With the QP's multipliers as
    weights this is the Hessian of the Lagrangian, block by block (the
    problem is separable per block once the states are variables).
    """
    weighted = _weighted_step(problem, x.shape[-1])
    v = jnp.concatenate([x, u_c], axis=-1)
    if w_r is None:
        w_r = jnp.zeros((x.shape[0], 1 if problem.config.guarded else 0), x.dtype)
    return jax.vmap(jax.hessian(weighted))(v, jnp.asarray(problem.disturbances), w_f, w_y, w_z, w_r)


def chain(lin: Linearization) -> tuple[jax.Array, jax.Array]:
    """Whole-horizon Jacobians ``dy/du_c [H, 8, H, 9]`` and ``dz/du_c [H, 1, H, 9]`` from per-block ones.

    ``S_0 = 0``, ``S_{k+1} = fx_k S_k + fu_k E_k`` (``S_k = dx_k / du_c``),
    ``dy_k/du_c = yx_k S_k + yu_k E_k`` and likewise for ``z``.
    """
    H, n, m = lin.fu.shape
    eye = jnp.eye(H, dtype=lin.fu.dtype)

    def body(S, k):
        E = eye[k][:, None, None] * jnp.eye(m, dtype=lin.fu.dtype)  # [H, m, m]: du_k / du_c
        # S: [n, H, m]
        dy = jnp.einsum("pn,nhm->phm", lin.yx[k], S) + jnp.einsum("pj,hjm->phm", lin.yu[k], E)
        dz = jnp.einsum("pn,nhm->phm", lin.zx[k], S) + jnp.einsum("pj,hjm->phm", lin.zu[k], E)
        S = jnp.einsum("ab,bhm->ahm", lin.fx[k], S) + jnp.einsum("aj,hjm->ahm", lin.fu[k], E)
        return S, (dy, dz)

    _, (dy, dz) = jax.lax.scan(body, jnp.zeros((n, H, m), lin.fu.dtype), jnp.arange(H))
    return dy, dz


def horizon_linearize(problem: MpcProblem, u_c: jax.Array) -> HorizonLinearization:
    """`HorizonLinearization` at ``u_c [H, 9]``: `jax.jacfwd` of the rollout's ``(y, z, r)`` (``H 9`` tangents).

    For a predictor with a large state this is cheaper than the per-block
    Jacobians, whose ``fx`` alone is ``[H, n, n]``.
    """
    def outputs(u):
        ro = rollout(problem, u)
        return (ro.y, ro.z, ro.r), (ro.y, ro.z, ro.r)

    (gy, gz, gr), (y, z, r) = jax.jacfwd(outputs, has_aux=True)(u_c)
    return HorizonLinearization(y, gy, z, gz, r, gr)


def horizon_jacobian(problem: MpcProblem, u_c: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``dy/du_c [H, 8, H, 9]`` and ``dz/du_c [H, 1, H, 9]`` by `jax.jacfwd` of ``predict`` (the reference)."""
    def outputs(u):
        return problem.predictor.predict(problem.state, model_inputs(problem, u))

    return jax.jacfwd(outputs)(u_c)
