"""`JaxoptBackend`: a `QP` through jaxopt's BoxOSQP (ADMM, dense, pure JAX), and `box_osqp_solve`, its jit/vmap door.

BoxOSQP solves ``min 0.5 x'Px + q'x`` s.t. ``l <= A x <= u``; a `QP`'s zero
rows become ``l = u = b``, its nonneg rows ``l = -inf, u = b``. Its dual
``y`` satisfies ``P x + q + A' y = 0`` with ``y >= 0`` where the upper bound
is active: Clarabel's convention for ``z``.

`box_osqp_solve` drives BoxOSQP's ADMM step (``BoxOSQP.update``) in its own
loop and tests convergence and infeasibility itself, every ``check_every``
steps. jaxopt 0.8.5's own infeasibility test
(``check_primal_dual_infeasability=True``) accepts a zero step as a
certificate: a problem whose duals do not move in one step (no active
constraint, or an unbounded problem) is reported primal infeasible. The test here is OSQP's, on the
normalised step, which must be nonzero. BoxOSQP's step-size update also
turns NaN when ``x`` stays 0 (0/0); such an update is dropped.

jaxopt is optional (``pip install jaxopt``) and imported on first use.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jbc.solvers.qp import QP, QPSolution
from jbc.status import Status

__all__ = ["BoxOSQPResult", "JaxoptBackend", "box_osqp_data", "box_osqp_solve"]

_RUNNING = -1  # loop code while no test has passed
_EQ_QP_SOLVES = ("lu", "cg", "cg+jacobi")


def _import_jaxopt():
    """``jaxopt``, imported without its "no longer maintained" warning, or an ImportError that says how to get it."""
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="JAXopt is no longer maintained", category=DeprecationWarning)
            import jaxopt
    except ImportError as e:
        raise ImportError("the JAX QP backend needs jaxopt (an optional dependency): pip install jaxopt") from e
    return jaxopt


class BoxOSQPResult(NamedTuple):
    """What `box_osqp_solve` returns (one problem; a batch under ``vmap`` gains a leading axis).

    Attributes:
        x: ``[n]`` primal iterate.
        y: ``[m]`` duals, ``P x + q + A' y = 0``.
        z: ``[m]`` ``A x`` projected on ``[l, u]``.
        status: int, a `jbc.status.Status` code: ``OK``, ``PRIMAL_INFEASIBLE``, ``DUAL_INFEASIBLE`` or
            ``MAX_ITERATIONS``.
        iterations: int, ADMM steps taken.
        error: ``max(|A x - z|_inf, |P x + q + A' y|_inf)`` at the last step.
    """

    x: jax.Array
    y: jax.Array
    z: jax.Array
    status: jax.Array
    iterations: jax.Array
    error: jax.Array


def _inf_norm(v):
    return jnp.max(jnp.abs(v), initial=0.0)


def _classify(P, q, A, l, u, prev, new, error, tol, infeasible_tol):
    """The status code after the step ``prev -> new`` (OSQP's tests on the normalised step)."""
    dx = new.primal[0] - prev.primal[0]
    dy = new.dual_eq - prev.dual_eq
    # primal infeasibility: dy (in the polar of [l, u]'s recession cone) with A' dy = 0 and support < 0
    dy = jnp.where(jnp.isneginf(l), jnp.maximum(dy, 0.0), dy)
    dy = jnp.where(jnp.isposinf(u), jnp.minimum(dy, 0.0), dy)
    ny = _inf_norm(dy)
    dy = dy / jnp.where(ny > 0, ny, 1.0)
    support = jnp.sum(jnp.where(dy > 0, jnp.where(jnp.isinf(u), 0.0, u) * dy, 0.0)) + \
        jnp.sum(jnp.where(dy < 0, jnp.where(jnp.isinf(l), 0.0, l) * dy, 0.0))
    primal_inf = (ny > 0) & (_inf_norm(A.T @ dy) <= infeasible_tol) & (support < -infeasible_tol)
    # dual infeasibility: dx with P dx = 0, q' dx < 0 and A dx in [l, u]'s recession cone
    nx = _inf_norm(dx)
    dx = dx / jnp.where(nx > 0, nx, 1.0)
    Adx = A @ dx
    in_cone = jnp.all((jnp.isposinf(u) | (Adx <= infeasible_tol)) & (jnp.isneginf(l) | (Adx >= -infeasible_tol)))
    dual_inf = (nx > 0) & (_inf_norm(P @ dx) <= infeasible_tol) & (q @ dx < -infeasible_tol) & in_cone
    return jnp.select([error <= tol, primal_inf, dual_inf],
                      [int(Status.OK), int(Status.PRIMAL_INFEASIBLE), int(Status.DUAL_INFEASIBLE)], _RUNNING)


def box_osqp_solve(P, q, A, l, u, *, tol: float = 1e-6, maxiter: int = 4000, check_every: int = 5,
                   infeasible_tol: float = 1e-4, eq_qp_solve: str = "lu") -> BoxOSQPResult:
    """``min 0.5 x'Px + q'x`` s.t. ``l <= A x <= u`` by BoxOSQP, dense; pure, so ``jit`` and ``vmap`` apply.

    Write for one problem and ``vmap`` over a batch of same-shape problems.
    Under ``jit``, ``check_every`` and ``eq_qp_solve`` are static
    (``jax.jit(box_osqp_solve, static_argnames=("check_every", "eq_qp_solve"))``);
    ``tol``, ``maxiter`` and ``infeasible_tol`` may be traced.

    Args:
        P: ``[n, n]`` symmetric PSD (both triangles).
        q: ``[n]``.
        A: ``[m, n]``.
        l, u: ``[m]`` bounds, ``-inf`` / ``inf`` where absent; ``l = u`` for an equality.
        tol: absolute tolerance on the primal and dual residuals (inf-norm).
        maxiter: ADMM step budget (rounded up to a multiple of ``check_every``).
        check_every: steps between two convergence and infeasibility tests.
        infeasible_tol: tolerance of the infeasibility certificates (on the normalised step).
        eq_qp_solve: BoxOSQP's linear solver, ``"lu"`` (direct), ``"cg"`` or ``"cg+jacobi"``.

    Returns:
        A `BoxOSQPResult`; its ``status`` is ``MAX_ITERATIONS`` when no test passed.
    """
    jaxopt = _import_jaxopt()
    solver = jaxopt.BoxOSQP(check_primal_dual_infeasability=False, tol=tol, maxiter=maxiter,
                            eq_qp_solve=eq_qp_solve, jit=True)
    data = dict(params_obj=(P, q), params_eq=A, params_ineq=(l, u))
    params = solver.init_params(None, **data)
    state = solver.init_state(params, **data)

    def step(_, carry):
        params, state = carry
        out = solver.update(params, state, **data)
        # BoxOSQP's step-size update divides by |A x| and |P x|, |A' y|, |q|: 0/0 at x = 0 gives a NaN rho
        # (the step itself used the old rho and is sound); keep the old rho and its factorisation then.
        keep = ~jnp.isfinite(out.state.rho_bar)
        rho, lin = jax.tree.map(lambda old, new: jnp.where(keep, old, new), (state.rho_bar, state.solver_state),
                                (out.state.rho_bar, out.state.solver_state))
        return out.params, out.state._replace(rho_bar=rho, solver_state=lin)

    def block(carry):
        params, state, k, _ = carry
        prev, state = jax.lax.fori_loop(0, check_every - 1, step, (params, state))
        params, state = step(0, (prev, state))
        error = jnp.maximum(_inf_norm(state.primal_residuals), _inf_norm(state.dual_residuals))
        return params, state, k + check_every, _classify(P, q, A, l, u, prev, params, error, tol, infeasible_tol)

    def running(carry):
        return (carry[3] == _RUNNING) & (carry[2] < maxiter)

    params, state, k, code = jax.lax.while_loop(running, block, (params, state, jnp.asarray(0), jnp.asarray(_RUNNING)))
    error = jnp.maximum(_inf_norm(state.primal_residuals), _inf_norm(state.dual_residuals))
    code = jnp.where(code == _RUNNING, int(Status.MAX_ITERATIONS), code)
    return BoxOSQPResult(x=params.primal[0], y=params.dual_eq, z=params.primal[1], status=code, iterations=k,
                         error=error)


_box_osqp_jit = jax.jit(box_osqp_solve, static_argnames=("check_every", "eq_qp_solve"))

_TEXT = {
    Status.OK: "converged",
    Status.PRIMAL_INFEASIBLE: "primal infeasibility certificate",
    Status.DUAL_INFEASIBLE: "dual infeasibility certificate",
    Status.MAX_ITERATIONS: "maxiter reached",
}


@dataclasses.dataclass(frozen=True)
class JaxoptBackend:
    """jaxopt's BoxOSQP (first order: accurate to about ``tol``), dense, through `box_osqp_solve` under ``jit``.

    Attributes:
        tol: absolute tolerance on the primal and dual residuals (inf-norm).
        maxiter: ADMM step budget.
        check_every: steps between two convergence and infeasibility tests.
        infeasible_tol: tolerance of the infeasibility certificates.
        eq_qp_solve: ``"lu"``, ``"cg"`` or ``"cg+jacobi"``.

    ``solve_time_s`` is the wall time of the call, compilation included on
    the first call of a shape. Runs in JAX's default precision: turn float64
    on in the entry point.
    """

    name: ClassVar[str] = "jaxopt"

    tol: float = 1e-6
    maxiter: int = 4000
    check_every: int = 5
    infeasible_tol: float = 1e-4
    eq_qp_solve: str = "lu"

    def __post_init__(self):
        for f in ("tol", "infeasible_tol"):
            v = getattr(self, f)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not (0 < v < 1):
                raise ValueError(f"JaxoptBackend.{f}: expected a tolerance in (0, 1), got {v!r}")
        for f in ("maxiter", "check_every"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"JaxoptBackend.{f}: expected an int >= 1, got {v!r}")
        if self.eq_qp_solve not in _EQ_QP_SOLVES:
            raise ValueError(f"JaxoptBackend.eq_qp_solve: expected one of {_EQ_QP_SOLVES}, got {self.eq_qp_solve!r}")
        _import_jaxopt()  # a missing optional dependency is a configuration error: raised here

    def solve(self, qp: QP) -> QPSolution:
        """Solve ``qp``; every outcome, an exception inside jaxopt or JAX included, comes back as a `QPSolution`."""
        if not isinstance(qp, QP):
            raise TypeError(f"JaxoptBackend.solve: expected a QP, got {type(qp).__name__}")
        t0 = time.perf_counter()
        try:
            P, q, A, l, u = box_osqp_data(qp)
            r = jax.block_until_ready(_box_osqp_jit(P, q, A, l, u, tol=float(self.tol), maxiter=int(self.maxiter),
                                                    check_every=int(self.check_every),
                                                    infeasible_tol=float(self.infeasible_tol),
                                                    eq_qp_solve=self.eq_qp_solve))
        except Exception as e:  # a solver outcome, not a programming error of the caller: returned
            return QPSolution.failure(qp, Status.SOLVER_ERROR, f"BoxOSQP raised {type(e).__name__}: {e}",
                                      solve_time_s=time.perf_counter() - t0)
        elapsed = time.perf_counter() - t0
        status = Status(int(r.status))
        x, y, z = (np.asarray(v, dtype=np.float64) for v in (r.x, r.y[:qp.m], r.z[:qp.m]))
        y = np.where(qp.zero_rows(), y, np.maximum(y, 0.0))  # ADMM's y >= 0 there up to rounding (-1e-17)
        text = f"BoxOSQP: {_TEXT[status]} after {int(r.iterations)} steps, residual {float(r.error):.2e} " \
               f"(tol {self.tol:g})"
        return QPSolution(x=x, z=y, s=qp.b - z, status=status, iterations=int(r.iterations),
                          objective=qp.objective(x) if status.ok else math.nan, solve_time_s=elapsed,
                          message=f"{text}; {status.message}")


def box_osqp_data(qp: QP) -> tuple[jax.Array, ...]:
    """``(P, q, A, l, u)`` of ``qp`` for `box_osqp_solve`: dense JAX arrays, ``P`` with both triangles.

    A QP without rows gets one free row (``-inf <= 0 <= inf``): BoxOSQP cannot take an empty ``A``.
    """
    U = qp.P.toarray()
    P = U + U.T - np.diag(np.diag(U))
    A, l, u = qp.A.toarray(), np.where(qp.zero_rows(), qp.b, -np.inf), qp.b
    if qp.m == 0:
        A, l, u = np.zeros((1, qp.n)), np.array([-np.inf]), np.array([np.inf])
    return tuple(jnp.asarray(v) for v in (P, qp.q, A, l, u))

