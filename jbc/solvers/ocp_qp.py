r"""A pure-JAX interior-point solver for QPs with an optimal-control structure (Riccati factorisation).

The problem, over stages ``k = 0 .. H-1`` with states ``x_k [n]`` (``x_0`` data) and stage
variables ``w_k [m]``::

    minimise    sum_k 1/2 x_k' Q_k x_k + w_k' S_k x_k + 1/2 w_k' R_k w_k + q_k' x_k + r_k' w_k
                + 1/2 x_H' Q_H x_H + q_H' x_H
    subject to  x_{k+1} = A_k x_k + B_k w_k + b_k           (duals nu_k [n])
                C_k x_k + D_k w_k <= d_k                    (duals lam_k [p] >= 0, slacks s_k [p])

This is the SQP's banded QP (`jbc.solvers.banded_qp`) with ``w_k`` the block's controls,
epigraph and slack variables and ``x_k`` the predictor's state. Each iteration of the
primal-dual method (Mehrotra's predictor-corrector, infeasible start) eliminates the
inequalities into the stage Hessians, ``R + D' Sigma D`` etc. with ``Sigma = lam / s``, and
solves the remaining equality-constrained problem by a Riccati recursion under `jax.lax.scan`
(as HPIPM and acados do): ``O(H (n + m)^3)`` per iteration instead of a factorisation of the
whole KKT system. Both Newton systems of an iteration share one factorisation.

Pure JAX: `solve_ocp_qp` is jittable, vmappable over stacked problems (a leading axis on
every field of `OcpQP`), and runs in float32 as well as float64 (the tolerances are floored
at ``1000 eps`` of the problem's dtype, 1.2e-4 in float32). Duals follow Clarabel's convention
(`jbc.solvers.qp`): the Lagrangian is
``f + nu_k' (x_{k+1} - A_k x_k - B_k w_k - b_k) + lam_k' (C_k x_k + D_k w_k - d_k)``.

Statuses (`jbc.status.Status` codes, int32): ``OK`` when the relative primal and dual
residuals are below ``tol_feas`` and the duality gap below ``tol_gap_abs + tol_gap_rel |f|``;
``PRIMAL_INFEASIBLE`` when the normalised duals are a Farkas certificate (their linear
residual below ``tol_infeas`` and the dual objective's sign negative); ``MAX_ITERATIONS``;
``NUMERICAL_ERROR`` when an iterate is not finite. Unboundedness is not detected: the
SQP's QPs are bounded (the trust-region box bounds every control).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jax.scipy.linalg import cho_factor, cho_solve

from jbc.pytree import Struct
from jbc.status import Status

__all__ = ["IpmSettings", "OcpQP", "OcpSolution", "solve_ocp_qp"]

_REG = 10.0  # the Riccati factor's regularisation, in eps of the dtype times the data's largest pivot
_DIVERGED = 1e6  # the duals' size past which a Farkas certificate is tested
_FLOOR = 1000.0  # each tolerance's floor, in eps of the dtype (float32: 1.2e-4)


class OcpQP(Struct):
    """A QP in optimal-control form (module docstring); arrays of one float dtype.

    Attributes:
      Q: ``[H, n, n]``, S: ``[H, m, n]``, R: ``[H, m, m]`` (symmetric; the stage Hessian
        ``[[Q, S'], [S, R]]`` PSD), q: ``[H, n]``, r: ``[H, m]``.
      QH: ``[n, n]``, qH: ``[n]``: the terminal state's cost.
      A: ``[H, n, n]``, B: ``[H, n, m]``, b: ``[H, n]``: the dynamics.
      C: ``[H, p, n]``, D: ``[H, p, m]``, d: ``[H, p]``: the inequalities. Every stage variable
        should appear in some inequality (the SQP's do: boxes, epigraph and slack rows), so that
        the eliminated stage Hessian is definite.
      x0: ``[n]``, the initial state.
    """

    Q: jax.Array
    S: jax.Array
    R: jax.Array
    q: jax.Array
    r: jax.Array
    QH: jax.Array
    qH: jax.Array
    A: jax.Array
    B: jax.Array
    b: jax.Array
    C: jax.Array
    D: jax.Array
    d: jax.Array
    x0: jax.Array

    @staticmethod
    def shapes(H: int, n: int, m: int, p: int) -> dict[str, tuple[int, ...]]:
        """Every field's shape for ``H`` stages, ``n`` states, ``m`` stage variables, ``p`` inequality rows."""
        return {"Q": (H, n, n), "S": (H, m, n), "R": (H, m, m), "q": (H, n), "r": (H, m), "QH": (n, n), "qH": (n,),
                "A": (H, n, n), "B": (H, n, m), "b": (H, n), "C": (H, p, n), "D": (H, p, m), "d": (H, p), "x0": (n,)}

    def __check_init__(self) -> None:
        H, n, m = self.B.shape[-3:]
        p = self.C.shape[-2]
        lead = self.B.shape[:-3]
        for name, shape in self.shapes(H, n, m, p).items():
            got = tuple(jnp.shape(getattr(self, name)))
            if got != lead + shape:
                raise ValueError(f"OcpQP.{name}: expected shape {list(lead + shape)} (H={H}, n={n}, m={m}, p={p} "
                                 f"from B and C), got {list(got)}")

    @property
    def dims(self) -> tuple[int, int, int, int]:
        """``(H, n, m, p)``."""
        H, n, m = self.B.shape[-3:]
        return H, n, m, self.C.shape[-2]

    def objective(self, x: jax.Array, w: jax.Array) -> jax.Array:
        """The cost at states ``x [H + 1, n]`` and stage variables ``w [H, m]``."""
        xs = x[:-1]
        stage = (0.5 * jnp.einsum("ki,kij,kj->", xs, self.Q, xs) + jnp.einsum("ki,kij,kj->", w, self.S, xs)
                 + 0.5 * jnp.einsum("ki,kij,kj->", w, self.R, w) + jnp.sum(self.q * xs) + jnp.sum(self.r * w))
        return stage + 0.5 * x[-1] @ self.QH @ x[-1] + self.qH @ x[-1]


class OcpSolution(Struct):
    """`solve_ocp_qp`'s result.

    Attributes:
      x: states ``[H + 1, n]`` (``x[0]`` is the problem's ``x0``). w: ``[H, m]``.
      nu: dynamics duals ``[H, n]``. lam: inequality duals ``[H, p]``. s: their slacks ``[H, p]``.
      status: int32 `jbc.status.Status` code. iterations: int32.
      objective: the cost. primal_residual, dual_residual: the relative residuals at the end (inf norms).
      gap: ``sum s lam``.
    """

    x: jax.Array
    w: jax.Array
    nu: jax.Array
    lam: jax.Array
    s: jax.Array
    status: jax.Array
    iterations: jax.Array
    objective: jax.Array
    primal_residual: jax.Array
    dual_residual: jax.Array
    gap: jax.Array


@dataclasses.dataclass(frozen=True)
class IpmSettings:
    """The interior-point method's budget and tolerances (Clarabel's defaults where they have one).

    Attributes:
      max_iter: iteration budget (a `jax.lax.while_loop` stops earlier at convergence).
      tol_feas: relative primal and dual residual (inf norm, relative to ``1 +`` the data's norm).
      tol_gap_abs, tol_gap_rel: the duality gap ``s' lam`` against ``tol_gap_abs + tol_gap_rel |f|``.
      tol_infeas: the normalised Farkas certificate's residual.
      step_fraction: the fraction of the step to the boundary taken (``< 1`` keeps the iterate interior).
      refine_steps: rounds of iterative refinement of each Newton direction (each: two more scans).
      mu0: the initial complementarity: slacks and duals start at ``sqrt(mu0)`` (slacks at least the rows'
        margins at the start). 100 took the SQP's QPs (penalties 100) from 28-33 iterations at 1 to 12-14,
        as Clarabel's 9-13; 1e4 and 1e6 did no better.
    Each tolerance is floored at ``1000 eps`` of the problem's dtype.
    """

    max_iter: int = 50
    tol_feas: float = 1e-8
    tol_gap_abs: float = 1e-8
    tol_gap_rel: float = 1e-8
    tol_infeas: float = 1e-8
    step_fraction: float = 0.99
    refine_steps: int = 1
    mu0: float = 100.0

    def __post_init__(self):
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, int) or self.max_iter < 1:
            raise ValueError(f"IpmSettings.max_iter: expected an int >= 1, got {self.max_iter!r}")
        for f in ("tol_feas", "tol_gap_abs", "tol_gap_rel", "tol_infeas"):
            v = getattr(self, f)
            if not isinstance(v, (int, float)) or not 0 < v < 1:
                raise ValueError(f"IpmSettings.{f}: expected a tolerance in (0, 1), got {v!r}")
        if isinstance(self.refine_steps, bool) or not isinstance(self.refine_steps, int) or self.refine_steps < 0:
            raise ValueError(f"IpmSettings.refine_steps: expected an int >= 0, got {self.refine_steps!r}")
        if not isinstance(self.mu0, (int, float)) or not 0 < self.mu0 < float("inf"):
            raise ValueError(f"IpmSettings.mu0: expected a positive float, got {self.mu0!r}")
        if not isinstance(self.step_fraction, (int, float)) or not 0 < self.step_fraction < 1:
            raise ValueError(f"IpmSettings.step_fraction: expected a fraction in (0, 1), got {self.step_fraction!r}")


def _mv(M, v):
    """``M @ v`` per stage: ``[H, a, b] x [H, b] -> [H, a]``."""
    return jnp.einsum("kij,kj->ki", M, v)


def _tmv(M, v):
    """``M' @ v`` per stage: ``[H, a, b] x [H, a] -> [H, b]``."""
    return jnp.einsum("kij,ki->kj", M, v)


class _Residuals(Struct):
    rw: jax.Array     # [H, m]  stationarity in w
    rx: jax.Array     # [H, n]  stationarity in x_k (row 0 unused: x_0 is data)
    rxH: jax.Array    # [n]     stationarity in x_H
    rdyn: jax.Array   # [H, n]  x_{k+1} - A x_k - B w_k - b_k
    rin: jax.Array    # [H, p]  C x + D w + s - d


def _residuals(qp: OcpQP, x, w, nu, lam, s, *, linear: bool = False) -> _Residuals:
    """The KKT residuals at an iterate; ``linear``: without the constant terms (the KKT matrix times a
    direction, whose ``x[0]`` is then zero)."""
    on = 0.0 if linear else 1.0
    xs = x[:-1]
    rw = _mv(qp.R, w) + _mv(qp.S, xs) + on * qp.r - _tmv(qp.B, nu) + _tmv(qp.D, lam)
    nu_prev = jnp.concatenate([jnp.zeros_like(nu[:1]), nu[:-1]])
    rx = _mv(qp.Q, xs) + _tmv(qp.S, w) + on * qp.q + nu_prev - _tmv(qp.A, nu) + _tmv(qp.C, lam)
    rx = rx.at[0].set(0.0)
    rxH = qp.QH @ x[-1] + on * qp.qH + nu[-1]
    rdyn = x[1:] - _mv(qp.A, xs) - _mv(qp.B, w) - on * qp.b
    rin = _mv(qp.C, xs) + _mv(qp.D, w) + s - on * qp.d
    return _Residuals(rw, rx, rxH, rdyn, rin)


class _Factor(Struct):
    L: jax.Array  # [H, m, m] Cholesky factors of R + D' Sigma D + B' P B
    K: jax.Array  # [H, m, n] feedback
    P: jax.Array  # [H + 1, n, n] cost-to-go Hessians
    Se: jax.Array  # [H, m, n]


def _factor(qp: OcpQP, sigma) -> _Factor:
    """The Riccati recursion's factorisation for the barrier weights ``sigma = lam / s [H, p]``."""
    Qt = qp.Q + jnp.einsum("kpi,kp,kpj->kij", qp.C, sigma, qp.C)
    St = qp.S + jnp.einsum("kpi,kp,kpj->kij", qp.D, sigma, qp.C)
    Rt = qp.R + jnp.einsum("kpi,kp,kpj->kij", qp.D, sigma, qp.D)

    eps = jnp.finfo(qp.R.dtype).eps
    # a static regularisation at the dtype's precision, on the data's scale (not the barrier's, which
    # grows without bound near the solution), keeps the factor definite in float32
    delta = _REG * eps * (1.0 + jnp.max(jnp.abs(jnp.diagonal(qp.R, axis1=-2, axis2=-1)), axis=-1))  # [H]

    def back(P, stage):
        Q, S, R, A, B, dk = stage
        PA, PB = P @ A, P @ B
        Re = R + B.T @ PB
        Se = S + B.T @ PA
        Qe = Q + A.T @ PA
        Re = 0.5 * (Re + Re.T) + dk * jnp.eye(Re.shape[0], dtype=Re.dtype)
        L = cho_factor(Re, lower=True)[0]
        K = -cho_solve((L, True), Se)
        Pk = Qe + Se.T @ K
        return 0.5 * (Pk + Pk.T), (L, K, P, Se)

    P0, (L, K, P, Se) = jax.lax.scan(back, 0.5 * (qp.QH + qp.QH.T), (Qt, St, Rt, qp.A, qp.B, delta),
                                     reverse=True)
    # P[k] above is the cost-to-go of x_{k+1}: shift so that P[k] is that of x_k
    return _Factor(L, K, jnp.concatenate([P0[None], P]), Se)


def _newton(qp: OcpQP, fac: _Factor, res: _Residuals, sigma, lam, s, rcomp):
    """The Newton direction for the residuals ``res`` and the complementarity target ``s lam -> rcomp``."""
    # eliminated inequalities: dlam = sigma (C dx + D dw) + (lam rin - rcomp) / s
    g = (lam * res.rin - rcomp) / s
    rw = res.rw + _tmv(qp.D, g)
    rx = res.rx + _tmv(qp.C, g)
    c = -res.rdyn  # dx_{k+1} = A dx_k + B dw_k + c_k

    def back(p, stage):
        A, B, P1, L, K, Se_, rwk, rxk, ck = stage
        pc = P1 @ ck + p
        re = rwk + B.T @ pc
        qe = rxk + A.T @ pc
        kff = -cho_solve((L, True), re)
        return qe + Se_.T @ kff, (kff, p)

    P_next = fac.P[1:]
    _, (kff, p_next) = jax.lax.scan(back, res.rxH, (qp.A, qp.B, P_next, fac.L, fac.K, fac.Se, rw, rx, c),
                                    reverse=True)

    def fwd(dx, stage):
        A, B, K, kf, ck, P1, p1 = stage
        dw = K @ dx + kf
        dx1 = A @ dx + B @ dw + ck
        return dx1, (dx, dw, -(P1 @ dx1 + p1))

    dxH, (dx, dw, dnu) = jax.lax.scan(fwd, jnp.zeros_like(qp.x0), (qp.A, qp.B, fac.K, kff, c, P_next, p_next))
    dx_all = jnp.concatenate([dx, dxH[None]])
    ds = -res.rin - _mv(qp.C, dx) - _mv(qp.D, dw)
    dlam = sigma * (_mv(qp.C, dx) + _mv(qp.D, dw)) + g
    return dx_all, dw, dnu, dlam, ds


def _refined(qp: OcpQP, fac: _Factor, res: _Residuals, sigma, lam, s, rcomp, steps: int):
    """`_newton`'s direction with ``steps`` rounds of iterative refinement on the linearised KKT system.

    The factor is regularised (`_factor`) and rounded; each round solves for the residual that the
    direction leaves in the unreduced system (the same factor, two more scans) and adds the correction.
    """
    d = _newton(qp, fac, res, sigma, lam, s, rcomp)
    for _ in range(steps):
        dx, dw, dnu, dlam, ds = d
        left = _residuals(qp, dx, dw, dnu, dlam, ds, linear=True)  # J d without the constant terms
        err = _Residuals(left.rw + res.rw, left.rx + res.rx, left.rxH + res.rxH, left.rdyn + res.rdyn,
                         left.rin + res.rin)
        err_comp = lam * ds + s * dlam + rcomp
        d = tuple(a + b for a, b in zip(d, _newton(qp, fac, err, sigma, lam, s, err_comp), strict=True))
    return d


def _max_step(v, dv):
    """The largest ``alpha`` with ``v + alpha dv >= 0`` (``v > 0``; ``inf`` where no entry decreases)."""
    ratio = jnp.where(dv < 0, -v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
    return jnp.min(ratio)


def solve_ocp_qp(qp: OcpQP, settings: IpmSettings = IpmSettings()) -> OcpSolution:
    """Solve ``qp`` (module docstring) by Mehrotra's predictor-corrector method on a Riccati factorisation.

    Pure and jittable (``settings`` is static: pass it by closure or ``functools.partial``); `vmap` over
    stacked problems. Never raises for a solver outcome: the status says what happened.
    """
    if not isinstance(settings, IpmSettings):
        raise ValueError(f"solve_ocp_qp: settings: expected an IpmSettings, got {type(settings).__name__}")
    H, n, m, p = qp.dims
    dtype = jnp.result_type(qp.B)
    floor = _FLOOR * float(jnp.finfo(dtype).eps)
    tol_feas, tol_abs, tol_rel, tol_inf = (max(float(t), floor) for t in (
        settings.tol_feas, settings.tol_gap_abs, settings.tol_gap_rel, settings.tol_infeas))
    norm = lambda *a: jnp.max(jnp.stack([jnp.max(jnp.abs(v)) for v in a]))  # noqa: E731
    scale_p = 1.0 + norm(qp.b, qp.d, qp.x0)
    scale_d = 1.0 + norm(qp.q, qp.r, qp.qH)

    # infeasible start: the dynamics' rollout of w = 0, slacks and duals at sqrt(mu0)
    def roll(x, stage):
        A, b = stage
        x1 = A @ x + b
        return x1, x1

    _, xr = jax.lax.scan(roll, qp.x0, (qp.A, qp.b))
    x = jnp.concatenate([qp.x0[None], xr])
    w = jnp.zeros((H, m), dtype)
    root = jnp.sqrt(jnp.asarray(settings.mu0, dtype))
    s = jnp.maximum(qp.d - _mv(qp.C, x[:-1]), root)
    lam = jnp.full((H, p), root, dtype)
    nu = jnp.zeros((H, n), dtype)

    def measures(it):
        x, w, nu, lam, s = it
        res = _residuals(qp, x, w, nu, lam, s)
        primal = norm(res.rdyn, res.rin) / scale_p
        dual = norm(res.rw, res.rx, res.rxH) / scale_d
        gap = jnp.sum(s * lam)
        return res, primal, dual, gap

    def certificate(it):
        """Whether ``(nu, lam)``, normalised, is a Farkas certificate of primal infeasibility."""
        x, w, nu, lam, s = it
        size = norm(nu, lam)
        nh, lh = nu / size, lam / size
        nu_prev = jnp.concatenate([jnp.zeros_like(nh[:1]), nh[:-1]])
        lin_w = -_tmv(qp.B, nh) + _tmv(qp.D, lh)
        lin_x = (nu_prev - _tmv(qp.A, nh) + _tmv(qp.C, lh)).at[0].set(0.0)
        # b' z of the rows with x_0 moved to the right-hand side
        bz = (jnp.sum(qp.b[1:] * nh[1:]) + (qp.b[0] + qp.A[0] @ qp.x0) @ nh[0]
              + jnp.sum(qp.d[1:] * lh[1:]) + (qp.d[0] - qp.C[0] @ qp.x0) @ lh[0])
        residual = norm(lin_w, lin_x, nh[-1])
        # and only once the duals have diverged (a feasible problem's stay near its penalties, here <= 1e2-1e3)
        return (residual < tol_inf) & (bz < -tol_inf) & (size > _DIVERGED)

    def status_of(it, k):
        """``(status, residuals)`` of an iterate (-1: go on); the residuals serve the next Newton step."""
        res, primal, dual, gap = measures(it)
        f = qp.objective(it[0], it[1])
        finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(v)) for v in it]))
        converged = (primal < tol_feas) & (dual < tol_feas) & (gap < tol_abs + tol_rel * jnp.abs(f))
        status = jnp.where(~finite, Status.NUMERICAL_ERROR,
                           jnp.where(converged, Status.OK,
                                     jnp.where(certificate(it), Status.PRIMAL_INFEASIBLE,
                                               jnp.where(k >= settings.max_iter, Status.MAX_ITERATIONS, -1))))
        return status, res

    def body(carry):
        it, k, _, res = carry
        x, w, nu, lam, s = it
        sigma = lam / s
        fac = _factor(qp, sigma)
        mu = jnp.sum(s * lam) / (H * p)
        # predictor (affine scaling)
        dx, dw, dnu, dlam, ds = _refined(qp, fac, res, sigma, lam, s, s * lam, settings.refine_steps)
        a_aff = jnp.minimum(1.0, jnp.minimum(_max_step(s, ds), _max_step(lam, dlam)))
        mu_aff = jnp.sum((s + a_aff * ds) * (lam + a_aff * dlam)) / (H * p)
        centring = (mu_aff / mu) ** 3
        # corrector
        dx, dw, dnu, dlam, ds = _refined(qp, fac, res, sigma, lam, s, s * lam + ds * dlam - centring * mu,
                                         settings.refine_steps)
        alpha = jnp.minimum(1.0, settings.step_fraction * jnp.minimum(_max_step(s, ds), _max_step(lam, dlam)))
        new = (x + alpha * dx, w + alpha * dw, nu + alpha * dnu, lam + alpha * dlam, s + alpha * ds)
        finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(v)) for v in new]))
        # a step that is not finite ends the loop at the last finite iterate
        it = jax.tree_util.tree_map(lambda a, b: jnp.where(finite, a, b), new, it)
        status, res = status_of(it, k + 1)
        return it, k + 1, jnp.where(finite, status, Status.NUMERICAL_ERROR), res

    it0 = (x, w, nu, lam, s)
    it, k, status, _ = jax.lax.while_loop(lambda c: c[2] < 0, body, (it0, jnp.asarray(0, jnp.int32),
                                                                    *status_of(it0, 0)))
    x, w, nu, lam, s = it
    _, primal, dual, gap = measures(it)
    return OcpSolution(x=x, w=w, nu=nu, lam=lam, s=s, status=status.astype(jnp.int32), iterations=k,
                       objective=qp.objective(x, w), primal_residual=primal, dual_residual=dual, gap=gap)
