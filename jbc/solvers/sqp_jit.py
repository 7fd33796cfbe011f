"""The SQP of `jbc.solvers.sqp` as one XLA program: every branch a `jax.lax` construct, its QPs solved in JAX.

`solve_jit` runs the same trust-region SQP as `jbc.solvers.sqp.solve` with the banded QP
(``qp_form="banded"``; curvature ``"bfgs"``, ``"exact"`` or ``"none"``): the same merit, the same
acceptance test and radius schedule, the same damped BFGS, the same convergence tests and the same
re-solve without the trust region for a QP reported infeasible inside it. The differences are where the
QPs go and what comes back:

- each QP is written straight into the stage arrays of an `jbc.solvers.ocp_qp.OcpQP` (`banded_ocp`, the
  stage form of `jbc.solvers.banded_qp.BandedLayout.build`'s QP, checked equal to it) and solved by the
  Riccati interior-point method (`jbc.solvers.ocp_qp.solve_ocp_qp`);
- the result is a pytree of arrays (`JitSqpSolution`), with the per-QP records padded to ``max_iter``.

So ``jax.jit(solve_jit)`` compiles one step of the MPC, and ``jax.vmap`` maps it over stacked problems
(several model instances, states, forecasts). Its iterates follow the host SQP's through Clarabel to the
QPs' tolerance. float64, as the host SQP.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jbc.constraints import HP_INDEX, LOWER, TANK_INDICES, UPPER
from jbc.pytree import Struct
from jbc.solvers.banded_qp import N_U, N_Y, stage_rows, state_scale
from jbc.solvers.linearize import linearize, rollout
from jbc.solvers.mpc_problem import MpcProblem, evaluate_outputs
from jbc.solvers.ocp_qp import IpmSettings, OcpQP, solve_ocp_qp
from jbc.solvers.sqp import (SqpSettings, _bfgs_start, _bfgs_update, _curvature, _initial_weights,
                             _lagrangian_gradients, next_radius)
from jbc.status import Status

__all__ = ["JitSqpSolution", "banded_ocp", "solve_jit"]


class JitSqpSolution(Struct):
    """`solve_jit`'s result (arrays; a leading axis under `vmap`).

    Attributes:
      u_c: controls ``[H, 9]``, admissible. status: int32 `jbc.status.Status` code (as `jbc.solvers.sqp.solve`).
      iterations: QPs judged (int32). objective: the merit at ``u_c``.
      merits: ``[max_iter]`` the merit after each QP (NaN past ``iterations``). radii: the radius of each.
      qp_iterations: ``[max_iter]`` interior-point iterations per QP (its re-solve's where there was one).
      y: predicted zone temperatures ``[H, 8]`` degC at ``u_c``. z: predicted ``p_th`` ``[H, 1]`` kW.
      p_grid: predicted grid exchange ``[H]`` kW (as `jbc.solvers.sqp.SqpSolution`'s).
    """

    u_c: jax.Array
    status: jax.Array
    iterations: jax.Array
    objective: jax.Array
    merits: jax.Array
    radii: jax.Array
    qp_iterations: jax.Array
    y: jax.Array
    z: jax.Array
    p_grid: jax.Array


def banded_ocp(lin, x_bar, u_bar, curvature, *, p_other, p_pv, rho, band, radius, scale, tank_margin,
               support=(0.0, 0.0)) -> OcpQP:
    """`jbc.solvers.banded_qp.BandedLayout.build`'s QP in stage form: an `OcpQP` in JAX (traceable).

    The same arguments (``tank_margin``: the layout's; ``None``: no tank rule), the same scaled states
    ``x / D``; stage ``k``'s variables are ``w_k = (u_k, t_k, s_k, σ_k)`` and its state ``x_k`` (``x_0`` is
    data, folded into the first stage's rows: ``x0 = 0``).
    """
    H, n = x_bar.shape
    n_r = lin.r.shape[-1]
    m = N_U + 1 + N_Y + n_r
    D = scale
    f, fx, fu = lin.f / D, lin.fx / D[:, None] * D[None, :], lin.fu / D[:, None]
    yx, zx, rx = lin.yx * D, lin.zx[:, 0] * D, lin.rx * D
    zu, yu, ru = lin.zu[:, 0], lin.yu, lin.ru
    xb = x_bar / D
    Dv = jnp.concatenate([D, jnp.ones(N_U, D.dtype)])
    Bc = curvature * Dv[:, None] * Dv[None, :]
    x_prev = jnp.concatenate([jnp.zeros((1, n), xb.dtype), xb[1:]])  # x̄_k where x_k is a variable
    dt = xb.dtype
    zeros = lambda *s: jnp.zeros(s, dt)  # noqa: E731
    rows = stage_rows(n_r, tank_margin is not None)
    p = rows["box"].stop
    iu, it, is_, ir = slice(0, N_U), N_U, slice(N_U + 1, N_U + 1 + N_Y), slice(N_U + 1 + N_Y, m)

    C, Dm, d = zeros(H, p, n), zeros(H, p, m), zeros(H, p)
    # the epigraph of |p_other + z - p_pv|
    c = p_other - p_pv + lin.z[:, 0] - jnp.einsum("kj,kj->k", zx, x_prev) - jnp.einsum("kj,kj->k", zu, u_bar)
    e = rows["epi"].start
    C = C.at[:, e].set(zx).at[:, e + 1].set(-zx)
    Dm = Dm.at[:, e, iu].set(zu).at[:, e + 1, iu].set(-zu).at[:, e:e + 2, it].set(-1.0)
    d = d.at[:, e].set(-c).at[:, e + 1].set(c)
    # comfort: lb - y - s <= 0, y - ub - s <= 0
    low, high = band
    yo = lin.y - jnp.einsum("kij,kj->ki", yx, x_prev) - jnp.einsum("kij,kj->ki", yu, u_bar)
    cl, ch = rows["comf"].start, rows["comf"].start + N_Y
    eye_y = jnp.eye(N_Y, dtype=dt)
    C = C.at[:, cl:ch].set(-yx).at[:, ch:ch + N_Y].set(yx)
    Dm = Dm.at[:, cl:ch, iu].set(-yu).at[:, ch:ch + N_Y, iu].set(yu)
    Dm = Dm.at[:, cl:ch, is_].set(-eye_y).at[:, ch:ch + N_Y, is_].set(-eye_y)
    d = d.at[:, cl:ch].set(yo - low).at[:, ch:ch + N_Y].set(high - yo)
    # the support: r_min - r - σ <= 0
    r_min, rho_r = support
    if n_r:
        ro_ = lin.r - jnp.einsum("kij,kj->ki", rx, x_prev) - jnp.einsum("kij,kj->ki", ru, u_bar)
        sl = rows["supp"]
        C = C.at[:, sl].set(-rx)
        Dm = Dm.at[:, sl, iu].set(-ru).at[:, sl, ir].set(-jnp.eye(n_r, dtype=dt))
        d = d.at[:, sl].set(ro_ - r_min)
    # -s <= 0, -σ <= 0
    sn = rows["snn"].start
    Dm = Dm.at[:, sn:sn + N_Y, is_].set(-eye_y)
    if n_r:
        Dm = Dm.at[:, sn + N_Y:sn + N_Y + n_r, ir].set(-jnp.eye(n_r, dtype=dt))
    # the tank rule sp_tank_i - sp_hp <= -margin
    if tank_margin is not None:
        tk = rows["tank"].start
        for j, i in enumerate(TANK_INDICES):
            Dm = Dm.at[:, tk + j, i].set(1.0).at[:, tk + j, HP_INDEX].set(-1.0)
        d = d.at[:, rows["tank"]].set(-tank_margin)
    # the box max(low, ū - Δ) <= u <= min(high, ū + Δ)
    bx = rows["box"].start
    eye_u = jnp.eye(N_U, dtype=dt)
    Dm = Dm.at[:, bx:bx + N_U, iu].set(eye_u).at[:, bx + N_U:bx + 2 * N_U, iu].set(-eye_u)
    d = d.at[:, bx:bx + N_U].set(jnp.minimum(UPPER, u_bar + radius))
    d = d.at[:, bx + N_U:bx + 2 * N_U].set(-jnp.maximum(LOWER, u_bar - radius))
    # the cost: sum t + rho sum s + rho_r sum σ + 1/2 (v - v̄)' B (v - v̄) per block in (x_k, u_k)
    Bxx, Bux, Buu = Bc[:, :n, :n], Bc[:, n:, :n], Bc[:, n:, n:]
    Q, S, R = Bxx, zeros(H, m, n).at[:, iu].set(Bux), zeros(H, m, m).at[:, iu, iu].set(Buu)
    q = -(jnp.einsum("kij,kj->ki", Bxx, x_prev) + jnp.einsum("kji,kj->ki", Bux, u_bar))
    r = zeros(H, m).at[:, iu].set(-(jnp.einsum("kij,kj->ki", Bux, x_prev) + jnp.einsum("kij,kj->ki", Buu, u_bar)))
    r = r.at[:, it].set(1.0).at[:, is_].set(rho)
    if n_r:
        r = r.at[:, ir].set(rho_r)
    b = f - jnp.einsum("kij,kj->ki", fx, x_prev) - jnp.einsum("kij,kj->ki", fu, u_bar)
    B = zeros(H, n, m).at[:, :, iu].set(fu)
    return OcpQP(Q=Q, S=S, R=R, q=q, r=r, QH=zeros(n, n), qH=zeros(n), A=fx, B=B, b=b, C=C, D=Dm, d=d,
                 x0=zeros(n))


def _model_value(sol, x_bar, u_bar, curvature, rho, rho_r, scale):
    """The QP's objective at its solution in `BandedLayout.model_value`'s terms (the merit's model)."""
    n = x_bar.shape[1]
    w, xs = sol.w, sol.x[1:-1]  # x_1 .. x_{H-1}, scaled
    dx = jnp.concatenate([jnp.zeros((1, n), w.dtype), xs - x_bar[1:] / scale])
    dv = jnp.concatenate([dx, w[:, :N_U] - u_bar], axis=1)
    Dv = jnp.concatenate([scale, jnp.ones(N_U, scale.dtype)])
    quad = 0.5 * jnp.einsum("ki,kij,kj->", dv, curvature * Dv[:, None] * Dv[None, :], dv)
    n_r = w.shape[1] - N_U - 1 - N_Y
    return (jnp.sum(w[:, N_U]) + rho * jnp.sum(w[:, N_U + 1:N_U + 1 + N_Y])
            + rho_r * jnp.sum(w[:, N_U + 1 + N_Y:N_U + 1 + N_Y + n_r]) + quad)


def _weights(sol, scale, n_r: int, tank: bool):
    """Lagrangian weights ``(w_f, w_y, w_z, w_r)`` from the QP's duals, as `BandedLayout.weights`."""
    rows = stage_rows(n_r, tank)
    lam = sol.lam
    e, cl = rows["epi"].start, rows["comf"].start
    w_y = lam[:, cl + N_Y:cl + 2 * N_Y] - lam[:, cl:cl + N_Y]
    w_z = (lam[:, e] - lam[:, e + 1])[:, None]
    return -sol.nu / scale, w_y, w_z, -lam[:, rows["supp"]]


def solve_jit(problem: MpcProblem, u0: jax.Array, settings: SqpSettings = SqpSettings(),
              ipm: IpmSettings = IpmSettings()) -> JitSqpSolution:
    """`jbc.solvers.sqp.solve` (banded form) as one traceable program, from the controls ``u0 [H, 9]``.

    ``settings`` and ``ipm`` are static (close over them, or ``functools.partial``); ``settings.backend``
    is not used (the QPs go to `solve_ocp_qp` with ``ipm``). Never raises for a solver outcome.
    """
    if not isinstance(settings, SqpSettings) or settings.qp_form != "banded":
        raise ValueError("solve_jit: settings: expected SqpSettings with qp_form='banded' (the stage form of the "
                         "banded QP)")
    if not isinstance(problem, MpcProblem):
        raise ValueError(f"solve_jit: problem: expected an MpcProblem, got {type(problem).__name__}")
    cfg = problem.config
    tank = cfg.admissible.tank_hp_margin_k
    rho, rho_r = cfg.rho, cfg.support_rho
    support = (cfg.support_min, cfg.support_rho)
    p_other, p_pv = jnp.asarray(problem.p_other), jnp.asarray(problem.p_pv)
    K = settings.max_iter

    def evaluate(u):
        ro = rollout(problem, u)
        return ro, evaluate_outputs(problem, ro.y, ro.z, ro.r)

    def curvature_at(ro, u, w):
        n = ro.x.shape[1]
        if settings.curvature == "exact":
            return _curvature(problem, ro.x, u, *w)
        if settings.curvature == "none":
            return jnp.zeros((u.shape[0], n + N_U, n + N_U), u.dtype)
        return None

    u = cfg.admissible.project(jnp.asarray(u0, jnp.result_type(problem.disturbances)))[0]
    ro, ev = evaluate(u)
    n, H = ro.x.shape[1], u.shape[0]
    lin = linearize(problem, ro.x, u)
    scale = state_scale(lin)
    if settings.curvature == "bfgs":
        B = _bfgs_start(settings.bfgs_init, scale, H)
    else:
        B = curvature_at(ro, u, _initial_weights(problem, ev, n, jnp))
    nan = jnp.full((K,), jnp.nan)

    def qp_at(u, x_bar, lin, B, radius):
        return banded_ocp(lin, x_bar, u, B, p_other=p_other, p_pv=p_pv, rho=rho, band=cfg.band, radius=radius,
                          scale=scale, tank_margin=tank, support=support)

    def body(c):
        # one QP per pass, so that under vmap a pass costs one QP per instance: a QP infeasible within its
        # trust region is re-solved without it (module docstring of jbc.solvers.sqp) in a pass of its own,
        # which keeps the iterate and the count
        radius_used = jnp.where(c["retry"], jnp.inf, c["radius"])
        sol = solve_ocp_qp(qp_at(c["u"], c["ro"].x, c["lin"], c["B"], radius_used), ipm)
        retry = (sol.status == Status.PRIMAL_INFEASIBLE) & ~c["retry"]
        return jax.lax.cond(retry, lambda: {**c, "retry": jnp.asarray(True)}, lambda: iterate(c, sol, radius_used))

    def iterate(c, sol, radius_used):
        k, merit = c["k"], c["ev"].objective
        failed = ~((sol.status == Status.OK) | (sol.status == Status.ALMOST_SOLVED))  # as the host SQP judges QPs
        predicted = merit - _model_value(sol, c["ro"].x, c["u"], c["B"], rho, rho_r, scale)
        converged = predicted <= settings.tol_abs + settings.tol_rel * jnp.abs(merit)
        u_new = cfg.admissible.project(sol.w[:, :N_U])[0]
        ro_new, ev_new = evaluate(u_new)
        ratio = (merit - ev_new.objective) / predicted
        accept = (ratio >= settings.eta) & ~failed & ~converged
        step = jnp.max(jnp.abs(u_new - c["u"]))

        def accepted():
            lin_new = linearize(problem, ro_new.x, u_new)
            w = _weights(sol, scale, ro.r.shape[1], tank is not None)
            if settings.curvature == "bfgs":
                v_old = jnp.concatenate([c["ro"].x, c["u"]], axis=-1)
                step_v = (jnp.concatenate([ro_new.x, u_new], axis=-1) - v_old).at[0, :n].set(0.0)
                dgrad = (_lagrangian_gradients(lin_new, *w) - _lagrangian_gradients(c["lin"], *w)).at[0, :n].set(0.0)
                B_new = _bfgs_update(c["B"], step_v, dgrad)
            else:
                B_new = curvature_at(ro_new, u_new, w)
            return u_new, ro_new, lin_new, B_new, ev_new

        u_, ro_, lin_, B_, ev_ = jax.lax.cond(accept, accepted, lambda: (c["u"], c["ro"], c["lin"], c["B"], c["ev"]))
        radius = next_radius(c["radius"], ratio, step, settings)
        small = radius < settings.radius_min
        status = jnp.where(failed, jnp.where(k > 0, Status.NUMERICAL_ERROR, sol.status),
                           jnp.where(converged | small, Status.OK, Status.MAX_ITERATIONS)).astype(jnp.int32)
        done = failed | converged | small
        return dict(u=u_, ro=ro_, lin=lin_, B=B_, ev=ev_, radius=radius, k=k + 1, status=status, done=done,
                    retry=jnp.asarray(False), merits=c["merits"].at[k].set(ev_.objective),
                    radii=c["radii"].at[k].set(radius_used), qp_iterations=c["qp_iterations"].at[k].set(sol.iterations))

    carry = dict(u=u, ro=ro, lin=lin, B=B, ev=ev, radius=jnp.asarray(settings.radius, u.dtype),
                 k=jnp.asarray(0, jnp.int32), status=jnp.asarray(Status.MAX_ITERATIONS, jnp.int32),
                 done=jnp.asarray(False), retry=jnp.asarray(False), merits=nan, radii=nan,
                 qp_iterations=jnp.zeros(K, jnp.int32))
    c = jax.lax.while_loop(lambda c: ~c["done"] & (c["k"] < K), body, carry)
    return JitSqpSolution(u_c=c["u"], status=c["status"], iterations=c["k"], objective=c["ev"].objective,
                          merits=c["merits"], radii=c["radii"], qp_iterations=c["qp_iterations"], y=c["ev"].y,
                          z=c["ev"].z, p_grid=c["ev"].p_grid)
