"""A balanced reduction of the predictor's linearised recursion over the horizon, for the condensed QP.

For a predictor with a large state (ENC-DEC's LSTM state, ``2 x 64`` to
``2 x 512``) the recursion linearised along a rollout,
``δx_{k+1} = F_k δx_k + G_k δu_k``, ``δo_k = C_k δx_k + D_k δu_k`` (``o = (y, z, r)``,
``δx_0 = 0``: the initial state is data), is replaced by one of order ``r``,
``ξ_{k+1} = A_k ξ_k + B_k δu_k``, ``δo_k ≈ Cr_k ξ_k + D_k δu_k``, by balanced
truncation of this time-varying system over the horizon:

- square roots of the reachability and observability Gramians,
  ``L_{k+1} L_{k+1}' ≈ F_k L_k L_k' F_k' + G_k G_k'`` (``L_0 = 0``) and
  ``R_k R_k' ≈ F_k' R_{k+1} R_{k+1}' F_k + C_k' C_k`` (``R_H = 0``), each kept at
  ``rank`` columns per block (a low-rank square-root recursion), from the
  eigendecomposition of its small Gram matrix;
- per block, ``R_k' L_k = U Σ V'``, ``T_k = L_k V_r Σ_r^{-1/2}``,
  ``S_k = Σ_r^{-1/2} U_r' R_k'`` (``S_k T_k = I``; ``V`` and ``Σ`` from the
  eigendecomposition of ``M' M``, ``M = R_k' L_k``), and
  ``A_k = S_{k+1} F_k T_k``, ``B_k = S_{k+1} G_k``, ``Cr_k = C_k T_k``.

``F_k`` is never formed: its products are JVPs and VJPs of the predictor's
step (``rank + 9`` tangents forward, ``rank + p`` cotangents backward per
block), so the cost grows with the state size ``n`` only through those
products. Eigendecompositions of Gram matrices instead of SVDs halve the cost on
a CPU (small SVDs are slow there); they square the conditioning, so modes
weaker than about ``1e-8`` of the strongest come back inexact, far below any
kept at the orders used. The Hankel singular values
``Σ`` of an ENC-DEC fall fast: on a small trained instance, order 16 kept
the whole-horizon Jacobian within 2e-3 of its largest entry (1.1), order 24
within 5e-4.

All functions are pure JAX and jittable (``order`` and ``rank`` static).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jbc.pytree import Struct
from jbc.solvers.linearize import flat_step, rollout
from jbc.solvers.mpc_problem import MpcProblem

__all__ = ["ReducedLinearization", "output_vjp", "reduced_adjoint", "reduced_linearize"]

#: Hankel singular values below this fraction of a block's largest are dropped (their directions set to 0):
#: above the noise of ``sqrt(eigh(M' M))``, about ``1e-8`` of the largest in float64.
_HSV_FLOOR = 1e-7


class ReducedLinearization(Struct):
    """The reduced linearised recursion along a rollout (module docstring); ``p = 9 + n_r`` outputs
    ``(y [8], z [1], r [n_r])`` per block.

    Attributes:
      o: the outputs at the rollout ``[H, p]``.
      a: ``[H, r, r]`` (``a[H-1]`` is 0: nothing follows the last block). b: ``[H, r, 9]``.
      c: ``[H, p, r]``. d: ``[H, p, 9]`` (exact: the outputs' own derivative in the block's controls).
      hsv: the kept Hankel singular values per block ``[H, r]`` (0 where dropped; none at block 0).
    """

    o: jax.Array
    a: jax.Array
    b: jax.Array
    c: jax.Array
    d: jax.Array
    hsv: jax.Array


def _block_outputs(step):
    def f(x, u_c, u_nc):
        x_next, y, z, r = step(x, u_c, u_nc)
        return x_next, jnp.concatenate([y, z, r])
    return f


def _truncate(M, rank):
    """A square root of ``M M'`` at rank ``rank``: ``M V`` over the leading eigenvectors ``V`` of ``M' M``
    (``= U Σ`` of the SVD's leading part; one small ``eigh`` is several times cheaper than the SVD of
    ``M [n, k]`` on a CPU, and only directions far below the kept ones lose precision)."""
    _, V = jnp.linalg.eigh(M.T @ M)
    return M @ V[:, ::-1][:, :rank]


def reduced_linearize(problem: MpcProblem, u_c: jax.Array, order: int, rank: int | None = None):
    """``(ReducedLinearization, Rollout)`` of the recursion under ``u_c [H, 9]``, at ``order`` states.

    ``rank``: the columns kept of each Gramian's square root (default ``2 order``), at most the state size.
    """
    x0, step = flat_step(problem)
    f = _block_outputs(step)
    n, m = int(x0.size), int(u_c.shape[-1])
    rank = min(n, 2 * order if rank is None else rank)
    order = min(order, rank)
    ro = rollout(problem, u_c)
    u_nc = jnp.asarray(problem.disturbances)
    dtype = u_c.dtype
    p = 9 + int(ro.r.shape[-1])

    def forward(L, inputs):
        x, u, w = inputs
        _, lin = jax.linearize(lambda x_, u_: f(x_, u_, w), x, u)
        tx = jnp.concatenate([L, jnp.zeros((n, m), dtype)], axis=1)
        tu = jnp.concatenate([jnp.zeros((m, rank), dtype), jnp.eye(m, dtype=dtype)], axis=1)
        dx, do = jax.vmap(lin, in_axes=(1, 1), out_axes=1)(tx, tu)   # [F L, G] [n, rank + m], [C L, D] [p, ...]
        return _truncate(dx, rank), (L, dx, do)

    _, (Ls, FG, CD) = jax.lax.scan(forward, jnp.zeros((n, rank), dtype), (ro.x, u_c, u_nc))

    def backward(R, inputs):
        x, u, w = inputs
        _, vjp = jax.vjp(lambda x_: f(x_, u, w), x)
        cx = jnp.concatenate([R, jnp.zeros((n, p), dtype)], axis=1)
        co = jnp.concatenate([jnp.zeros((p, rank), dtype), jnp.eye(p, dtype=dtype)], axis=1)
        (M,) = jax.vmap(lambda a, b: vjp((a, b)), in_axes=(1, 1), out_axes=1)(cx, co)  # [F' R, C'] [n, rank + p]
        R = _truncate(M, rank)
        return R, R

    _, Rs = jax.lax.scan(backward, jnp.zeros((n, rank), dtype), (ro.x, u_c, u_nc), reverse=True)

    def balance(L, R):
        M = R.T @ L                                                # [rank, rank]: SVD M = U Σ V'
        lam, V = jnp.linalg.eigh(M.T @ M)                          # Σ², V (ascending)
        V = V[:, ::-1][:, :order]
        s = jnp.sqrt(jnp.maximum(lam[::-1][:order], 0.0))
        keep = s > _HSV_FLOOR * s[0]
        inv = jnp.where(keep, 1.0 / jnp.sqrt(jnp.where(keep, s, 1.0)), 0.0)
        W = V * inv                                                # [rank, r]: T = L W = L V Σ^-1/2
        S = (W * jnp.where(keep, 1.0 / jnp.where(keep, s, 1.0), 0.0)).T @ M.T @ R.T  # Σ^-1/2 U' R', U = M V Σ^-1
        return W, S, jnp.where(keep, s, 0.0)

    W, S, hsv = jax.vmap(balance)(Ls, Rs)
    S_next = jnp.concatenate([S[1:], jnp.zeros_like(S[:1])])        # S_{k+1}; S_H = 0 (R_H = 0)
    FL, G = FG[:, :, :rank], FG[:, :, rank:]
    a = jnp.einsum("kan,knj,kjb->kab", S_next, FL, W)
    b = jnp.einsum("kan,knm->kam", S_next, G)
    c = jnp.einsum("kpj,kjb->kpb", CD[:, :, :rank], W)
    d = CD[:, :, rank:]
    o = jnp.concatenate([ro.y, ro.z, ro.r], axis=-1)
    return ReducedLinearization(o, a, b, c, d, hsv), ro


def reduced_adjoint(red: ReducedLinearization, w: jax.Array) -> jax.Array:
    """``[H, 9]``: ``J̃' w``, the gradient in the controls of ``sum_k w_k . δo_k`` through the reduced
    recursion, for output weights ``w [H, p]`` (a backward recursion, no Jacobian formed)."""
    def body(lam, inputs):
        a, b, c, d, wk = inputs                  # lam: the costate of ξ_{k+1}
        g = d.T @ wk + b.T @ lam
        return a.T @ lam + c.T @ wk, g

    r = red.a.shape[-1]
    _, g = jax.lax.scan(body, jnp.zeros(r, red.a.dtype), (red.a, red.b, red.c, red.d, w), reverse=True)
    return g


def output_vjp(problem: MpcProblem, u_c: jax.Array, w: jax.Array) -> jax.Array:
    """``[H, 9]``: ``J' w``, the exact gradient in the controls of ``sum_k w_k . o_k`` (``o = (y, z, r)``,
    ``w [H, p]``), by one VJP of the rollout."""
    def outputs(u):
        ro = rollout(problem, u)
        return jnp.concatenate([ro.y, ro.z, ro.r], axis=-1)

    _, vjp = jax.vjp(outputs, u_c)
    return vjp(w)[0]
