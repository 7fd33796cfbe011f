"""The MPC problem and its SQP: derivatives against references, the banded QP, the iterations, bad input."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

from jbc.constraints import LOWER, UPPER, AdmissibleSet, band_violation
from jbc.solvers import (MpcConfig, MpcProblem, QPSolution, SqpSettings, chain, default_backend, default_controls,
                         evaluate, horizon_jacobian, linearize, rollout, solve)
from jbc.solvers.banded_qp import state_scale
from jbc.solvers.condensed_qp import reduced_gradients
from jbc.solvers.linearize import Linearization, horizon_linearize, step_hessians
from jbc.solvers.reduction import output_vjp, reduced_adjoint, reduced_linearize
from jbc.solvers.sqp import _condensed_layout, _layout
from jbc.status import Status
from tests.helpers import assert_allclose, synthetic_lss_nl, synthetic_problem

H = 8
_rollout, _linearize = jax.jit(rollout), jax.jit(linearize)


@pytest.fixture(scope="module")
def model():
    return synthetic_lss_nl(0)


@pytest.fixture(scope="module")
def problem(model):
    return synthetic_problem(model, H)


@pytest.fixture(scope="module")
def guarded(problem, controls):
    """The problem with the support guard at the median support of ``controls``: half the blocks fall short."""
    u = jnp.concatenate([controls, problem.disturbances], axis=1)
    y, _ = problem.predictor.predict(problem.state, u)
    r = jax.vmap(problem.predictor.support)(u, y)
    return dataclasses.replace(problem, config=MpcConfig(support_min=float(jnp.median(r))))


@pytest.fixture(scope="module")
def controls():
    rng = np.random.default_rng(3)
    u = default_controls(H) + rng.uniform(-1.0, 1.0, size=(H, 9))
    return jnp.asarray(AdmissibleSet().project(jnp.asarray(u))[0])


def test_step_scanned_is_predict_and_rollout(model, problem, controls):
    u = jnp.concatenate([controls, problem.disturbances], axis=1)
    y, z = jax.jit(lambda m, x, u: m.predict(x, u))(model, problem.state, u)
    ro = _rollout(problem, controls)
    assert_allclose(ro.y, y, rtol=1e-12)
    assert_allclose(ro.z, z, rtol=1e-12)
    assert_allclose(ro.x[0], problem.state, rtol=0)
    ev = jax.jit(evaluate)(problem, controls)
    assert_allclose(ev.p_grid, problem.p_other + z[:, 0] - problem.p_pv, rtol=1e-12)


def test_chained_per_step_jacobians_equal_the_whole_horizon_jacfwd(problem, controls):
    ro = _rollout(problem, controls)
    dy, dz = jax.jit(chain)(_linearize(problem, ro.x, controls))
    ref_y, ref_z = jax.jit(horizon_jacobian)(problem, controls)
    # the same derivatives by two routes: rounding only
    assert_allclose(dy, ref_y, rtol=1e-9, atol=1e-12)
    assert_allclose(dz, ref_z, rtol=1e-9, atol=1e-12)
    assert np.abs(np.asarray(dy)).max() > 1e-3  # not trivially zero


def test_jacobians_and_hessians_against_finite_differences(problem, controls):
    ro = _rollout(problem, controls)
    lin = _linearize(problem, ro.x, controls)
    k, h = 2, 1e-5
    x_k, u_k, u_nc = ro.x[k], controls[k], problem.disturbances[k]

    @jax.jit
    def step_z(u):
        return problem.predictor.step(x_k, jnp.concatenate([u, u_nc]))[2][0]

    eye = np.eye(9)
    fd = np.array([(step_z(u_k + h * eye[j]) - step_z(u_k - h * eye[j])) / (2 * h) for j in range(9)])
    # central differences: error O(h^2 * z''') ~ 1e-9 against values ~1e-2
    assert_allclose(lin.zu[k, 0], fd, rtol=1e-5, atol=1e-8)
    n = ro.x.shape[1]
    w_f, w_y, w_z = jnp.zeros((H, n)), jnp.zeros((H, 8)), jnp.ones((H, 1))
    hess = jax.jit(step_hessians)(problem, ro.x, controls, w_f, w_y, w_z)[k]
    g = jax.jit(jax.grad(step_z))
    fd_h = np.stack([(g(u_k + h * eye[j]) - g(u_k - h * eye[j])) / (2 * h) for j in range(9)])
    assert_allclose(hess[n:, n:], fd_h, rtol=1e-4, atol=1e-7)


def test_support_is_the_kernel_density_and_its_jacobian_matches_finite_differences(model, guarded, controls):
    ridge = model.ridge
    u = jnp.concatenate([controls, guarded.disturbances], axis=1)
    y, _ = model.predict(guarded.state, u)
    w = np.concatenate([np.asarray(u), np.asarray(y)], axis=1)
    xs = (w - np.asarray(ridge.x_scaler.mean)) / np.asarray(ridge.x_scaler.scale)
    d2 = ((xs[:, None, :] - np.asarray(ridge.x_train)[None]) ** 2).sum(-1)
    ref = np.exp(-float(ridge.gamma) * d2).sum(1)
    # the norm expansion against direct differences: rounding of O(eps * |x|^2) in the exponent
    assert_allclose(jax.vmap(model.support)(u, y), ref, rtol=1e-10)
    ev = jax.jit(evaluate)(guarded, controls)
    s_min = guarded.config.support_min
    assert_allclose(ev.support_deficit, np.maximum(s_min - ref, 0.0).sum(), rtol=1e-10)
    assert 0 < float(ev.support_deficit) and np.isclose(float(ev.objective - ev.grid - 100.0 * ev.violation),
                                                        float(ev.support_deficit), rtol=1e-12)
    ro = _rollout(guarded, controls)
    assert_allclose(ro.r[:, 0], ref, rtol=1e-10)
    lin = _linearize(guarded, ro.x, controls)
    k, h, x_k, u_nc = 2, 1e-5, ro.x[2], guarded.disturbances[2]

    @jax.jit
    def support_of(u):
        full = jnp.concatenate([u, u_nc])
        return model.support(full, model.step(x_k, full)[1])

    eye = np.eye(9)
    fd = np.array([(support_of(controls[k] + h * eye[j]) - support_of(controls[k] - h * eye[j])) / (2 * h)
                   for j in range(9)])
    assert_allclose(lin.ru[k, 0], fd, rtol=1e-5, atol=1e-8)  # central differences, as for z above
    with pytest.raises(ValueError, match="MpcConfig.support_min"):
        MpcConfig(support_min=-1.0)
    with pytest.raises(ValueError, match="MpcConfig.support_rho"):
        MpcConfig(support_rho=0.0)
    no_support = dataclasses.make_dataclass("Plain", [])()
    with pytest.raises(ValueError, match="needs a predictor with a support"):
        dataclasses.replace(guarded, predictor=no_support)


def test_the_support_guard_lifts_the_plans_support(problem, guarded):
    """The guarded SQP's plan falls short of support_min by less than the unguarded plan does, and its merit
    includes the support penalty as `evaluate` computes it."""
    free = solve(problem, settings=SqpSettings(curvature="exact"))
    kept = solve(guarded, settings=SqpSettings(curvature="exact"))
    free_deficit = float(evaluate(guarded, jnp.asarray(free.u_c)).support_deficit)
    assert kept.support_deficit < 0.5 * free_deficit, (kept.support_deficit, free_deficit)
    assert np.isclose(kept.objective, float(evaluate(guarded, jnp.asarray(kept.u_c)).objective), rtol=1e-10)
    assert np.all(np.diff(kept.merits) <= 1e-12) and kept.constraint_violation <= 1e-9


def test_evaluate_jit_vmap_and_grad(model, problem, controls):
    """`evaluate` without jit equals jit; under vmap over stacked models equals a loop; its grad equals
    central differences (the objective is smooth here: the grid exchange keeps its sign at night)."""
    objective = jax.jit(lambda p, u: evaluate(p, u).objective)
    assert_allclose(objective(problem, controls), evaluate(problem, controls).objective, rtol=1e-12)
    other = synthetic_lss_nl(1)
    models = jax.tree_util.tree_map(lambda *x: jnp.stack(x), model, other)
    stacked = jax.jit(jax.vmap(lambda m: objective(dataclasses.replace(problem, predictor=m), controls)))(models)
    loop = [float(objective(dataclasses.replace(problem, predictor=m), controls)) for m in (model, other)]
    assert_allclose(stacked, loop, rtol=1e-12)
    g = jax.jit(jax.grad(lambda u: evaluate(problem, u).objective))(controls)
    d = jnp.zeros_like(controls).at[3, 8].set(1.0)
    h = 1e-6
    fd = (objective(problem, controls + h * d) - objective(problem, controls - h * d)) / (2 * h)
    assert_allclose(g[3, 8], fd, rtol=1e-5)


@pytest.mark.parametrize("with_guard", [False, True])
def test_banded_qp_holds_the_current_point_at_the_merit(problem, guarded, controls, with_guard):
    """At the linearisation point the QP's variables (with t = |grid|, s = violations, σ = support deficits)
    are feasible and the QP's objective is the merit: a sign or offset error in any row breaks this."""
    problem = guarded if with_guard else problem
    cfg = problem.config
    u = np.asarray(controls)
    ro = _rollout(problem, controls)
    lin = jax.tree_util.tree_map(np.asarray, _linearize(problem, ro.x, controls))
    n = ro.x.shape[1]
    scale = state_scale(lin)
    layout = _layout(H, n, 5.0, int(with_guard))
    B = np.zeros((H, n + 9, n + 9))
    qp = layout.build(lin, np.asarray(ro.x), u, B, p_other=np.asarray(problem.p_other),
                      p_pv=np.asarray(problem.p_pv), rho=100.0, band=(19.0, 24.0), radius=1.0, scale=scale,
                      support=(cfg.support_min, cfg.support_rho))
    ev = jax.jit(evaluate)(problem, controls)
    v = _point(layout, u, ev, cfg)
    v[layout.ixn] = np.concatenate([np.asarray(ro.x)[1:], lin.f[-1:]]) / scale
    _assert_feasible_at_the_merit(qp, v, ev, layout.model_value(v, np.asarray(ro.x), u, B, 100.0, scale,
                                                                cfg.support_rho))
    assert (float(ev.support_deficit) > 0) == with_guard


def _point(layout, u, ev, cfg):
    """The QP variables shared by both forms at the linearisation point: u, t = |grid|, s, σ the deficits."""
    v = np.zeros(layout.n_vars)
    v[layout.iu] = u
    v[layout.it] = np.abs(np.asarray(ev.p_grid))
    v[layout.is_] = np.asarray(band_violation(ev.y, 19.0, 24.0))
    v[layout.ir] = np.maximum(cfg.support_min - np.asarray(ev.r), 0.0)
    return v


def _assert_feasible_at_the_merit(qp, v, ev, model_value):
    r = qp.A @ v - qp.b
    n_eq = qp.cones[0].dim
    assert np.abs(r[:n_eq]).max() < 1e-9
    assert r[n_eq:].max() < 1e-9
    assert np.isclose(qp.objective(v), float(ev.objective), rtol=1e-12)
    assert np.isclose(model_value, float(ev.objective), rtol=1e-12)


@pytest.mark.parametrize("with_guard, lags, order", [(False, None, None), (True, None, None), (True, 2, None),
                                                     (True, None, 3)])
def test_condensed_qp_holds_the_current_point_at_the_merit(problem, guarded, controls, with_guard, lags, order):
    """As the banded test: the outputs as variables at their values, t = |grid|, s and σ the deficits
    (also with the Jacobian truncated to 2 blocks of lag, or through a reduced recursion of order 3 whose
    states are 0 at the point: the point holds for any approximate Jacobian)."""
    problem = guarded if with_guard else problem
    cfg = problem.config
    u = np.asarray(controls)
    hl = jax.tree_util.tree_map(np.asarray, jax.jit(horizon_linearize)(problem, controls))
    ro = _rollout(problem, controls)
    dy, dz = jax.jit(chain)(_linearize(problem, ro.x, controls))
    assert_allclose(hl.gy, dy, rtol=1e-9, atol=1e-12)  # the whole-horizon jacfwd is the chained per-block one
    assert_allclose(hl.gz, dz, rtol=1e-9, atol=1e-12)
    layout = _condensed_layout(H, 5.0, int(with_guard), lags, order)
    if order is not None:
        hl = jax.tree_util.tree_map(np.asarray, jax.jit(reduced_linearize, static_argnums=2)(problem, controls,
                                                                                           order)[0])
    B = np.zeros((H, 9, 9))
    qp = layout.build(hl, u, B, p_other=np.asarray(problem.p_other), p_pv=np.asarray(problem.p_pv), rho=100.0,
                      band=(19.0, 24.0), radius=1.0, support=(cfg.support_min, cfg.support_rho))
    ev = jax.jit(evaluate)(problem, controls)
    v = _point(layout, u, ev, cfg)
    v[layout.iy], v[layout.iz], v[layout.ivr] = ev.y, ev.z[:, 0], ev.r
    _assert_feasible_at_the_merit(qp, v, ev, layout.model_value(v, u, B, 100.0, cfg.support_rho))
    row = qp.A[slice(*layout.rows["out"])][7 * (9 + int(with_guard))].toarray()[0]  # y_7,0: block 7's first
    cols = set(np.flatnonzero(row)) - {layout.iy[7, 0]}
    if order is None:
        first = 0 if lags is None else 7 - lags
        assert cols == set(layout.iu[first:8].ravel())  # the controls of its kept lags
    else:  # its own controls and reduced state, which the state rows tie to the block before
        assert cols == set(layout.iu[7]) | set(layout.ixi[7])
        state = qp.A[slice(*layout.rows["state"])][7 * order].toarray()[0]
        assert set(np.flatnonzero(state)) <= {layout.ixi[7, 0]} | set(layout.ixi[6]) | set(layout.iu[6])


def _reduced_jacobian(red):
    """The whole-horizon Jacobians ``(dy, dz)`` of a `ReducedLinearization`, by `chain` of its recursion."""
    lin = Linearization(None, red.a, red.b, None, red.c[:, :8], red.d[:, :8], None, red.c[:, 8:9], red.d[:, 8:9],
                        None, red.c[:, 9:], red.d[:, 9:])
    return jax.jit(chain)(lin)


def test_the_reduced_recursion_at_full_order_is_exact_and_its_adjoints_are_the_jacobians(problem, controls):
    """At the state size (4) the balanced reduction keeps the whole recursion: its chained Jacobian is the
    whole-horizon jacfwd (rounding only); at order 2 it is an approximation. The reduced recursion's adjoint
    is its transposed Jacobian times the weights, and the rollout's VJP the exact one's."""
    hl = jax.jit(horizon_linearize)(problem, controls)
    J = np.concatenate([hl.gy, hl.gz], axis=1)                     # [H, 9, H, 9]
    w = jnp.asarray(np.random.default_rng(2).normal(size=(H, 9)))
    assert_allclose(jax.jit(output_vjp)(problem, controls, w), np.einsum("ki,kijm->jm", w, J), rtol=1e-9, atol=1e-12)
    errors = {}
    for order in (4, 2):
        red, _ = jax.jit(reduced_linearize, static_argnums=(2, 3))(problem, controls, order, 4)
        assert_allclose(red.o, np.concatenate([hl.y, hl.z], axis=1), rtol=1e-12)
        Jr = np.concatenate(_reduced_jacobian(red), axis=1)
        errors[order] = np.abs(Jr - J).max()
        assert_allclose(jax.jit(reduced_adjoint)(red, w), np.einsum("ki,kijm->jm", w, Jr), rtol=1e-9, atol=1e-12)
    top = np.abs(J).max()
    assert errors[4] < 1e-9 * top and errors[2] > 1e-4 * top  # exact at full order, approximate below


def test_the_reduction_under_vmap_is_a_loop_and_under_jit_the_eager_result(problem, controls):
    u2 = jnp.stack([controls, jnp.asarray(default_controls(H))])
    reduce = jax.jit(lambda u: reduced_linearize(problem, u, 3)[0])
    batched = jax.jit(jax.vmap(lambda u: reduced_linearize(problem, u, 3)[0]))(u2)
    for i in range(2):
        one = reduce(u2[i])
        for a, b in zip(jax.tree_util.tree_leaves(batched), jax.tree_util.tree_leaves(one)):
            assert_allclose(a[i], b, rtol=1e-9, atol=1e-12)
    eager = reduced_linearize(problem, controls, 3)[0]
    for a, b in zip(jax.tree_util.tree_leaves(eager), jax.tree_util.tree_leaves(reduce(controls))):
        assert_allclose(a, b, rtol=1e-9, atol=1e-12)


def test_the_condensed_sqp_follows_the_banded_one(problem):
    """Without curvature both forms solve the same LP in the same trust region: the same iterates, to the
    QP solver's tolerance. With BFGS their curvatures differ (per block in (x, u), or in u only)."""
    banded = solve(problem, settings=SqpSettings(curvature="none"))
    condensed = solve(problem, settings=SqpSettings(curvature="none", qp_form="condensed"))
    assert banded.iterations == condensed.iterations
    assert_allclose(np.asarray(condensed.merits), np.asarray(banded.merits), rtol=1e-6)
    assert_allclose(condensed.u_c, banded.u_c, atol=1e-5)
    bfgs = solve(problem, settings=SqpSettings(qp_form="condensed"))
    start = float(evaluate(problem, default_controls(H)).objective)
    assert bfgs.objective < 0.5 * start and bfgs.constraint_violation <= 1e-9
    assert np.all(np.diff(bfgs.merits) <= 1e-12)


@pytest.mark.parametrize("approximation, within", [(dict(reduced_order=4), 1.0), (dict(jacobian_lags=5), 1.05),
                                                   (dict(reduced_order=3), 2.0)])
def test_the_sqp_over_approximate_condensed_jacobians(problem, approximation, within):
    """At full order (4) the reduced recursion is exact: the whole Jacobian's iterates. Below it the SQP
    still judges each step on the exact merit: the merit never rises and hard constraints hold, but where
    it stops depends on the approximation. Active comfort rows are kinks of the exact L1 merit that an
    approximate Jacobian misplaces, so the trust region can stall short of the exact solution: on this
    random model (4 states of similar weight) 5 blocks of lag end 2 % above the whole Jacobian's
    objective, order 3 at 1.9x (an ENC-DEC's Hankel singular values fall far faster, `jbc.solvers.reduction`)."""
    whole = solve(problem, settings=SqpSettings(curvature="none", qp_form="condensed", max_iter=40))
    sol = solve(problem, settings=SqpSettings(curvature="none", qp_form="condensed", max_iter=40, **approximation))
    assert whole.status == sol.status == Status.OK, (whole.message, sol.message)
    if approximation.get("reduced_order") == 4:
        assert sol.iterations == whole.iterations
        assert_allclose(np.asarray(sol.merits), np.asarray(whole.merits), rtol=1e-6)
    assert np.all(np.diff(sol.merits) <= 1e-12) and sol.constraint_violation <= 1e-9
    assert sol.objective <= within * whole.objective * (1 + 1e-9)


def test_the_lag_correction_is_the_dropped_part_of_the_gradient(problem, controls):
    """``correction(w)`` plus the gradient through the kept blocks is the whole Jacobian's ``J' w``."""
    hl = jax.tree_util.tree_map(np.asarray, jax.jit(horizon_linearize)(problem, controls))
    rng = np.random.default_rng(6)
    w_y, w_z, w_r = rng.normal(size=(H, 8)), rng.normal(size=(H, 1)), np.zeros((H, 0))
    layout = _condensed_layout(H, 5.0, 0, 2)
    k, j = np.arange(H)[:, None], np.arange(H)[None, :]
    kept = ((k >= j) & (k - j <= 2)).astype(float)
    kept_gradient = (np.einsum("ki,kijm,kj->jm", w_y, hl.gy, kept) + np.einsum("ki,kijm,kj->jm", w_z, hl.gz, kept))
    assert_allclose(layout.correction(hl, w_y, w_z, w_r) + kept_gradient, reduced_gradients(hl, w_y, w_z, w_r),
                    rtol=1e-12, atol=1e-14)
    assert _condensed_layout(H, 5.0, 0, None).correction(hl, w_y, w_z, w_r) is None


def test_reduced_gradients_are_the_lagrangian_gradient_in_the_controls(problem, controls):
    hl = jax.tree_util.tree_map(np.asarray, jax.jit(horizon_linearize)(problem, controls))
    rng = np.random.default_rng(5)
    w_y, w_z = rng.normal(size=(H, 8)), rng.normal(size=(H, 1))

    def lagrangian(u):
        ro = rollout(problem, u)
        return jnp.sum(w_y * ro.y) + jnp.sum(w_z * ro.z)

    g = jax.jit(jax.grad(lagrangian))(controls)
    assert_allclose(reduced_gradients(hl, w_y, w_z, np.zeros((H, 0))), g, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("curvature", ["bfgs", "exact", "none"])
def test_sqp_decreases_the_merit_and_keeps_every_hard_constraint(problem, curvature):
    start = float(evaluate(problem, default_controls(H)).objective)
    sol = solve(problem, settings=SqpSettings(curvature=curvature))
    assert sol.status in (Status.OK, Status.MAX_ITERATIONS), sol.message
    assert sol.objective < 0.5 * start
    assert np.all(np.diff(sol.merits) <= 1e-12)  # the accepted iterates' merits never rise
    assert sol.constraint_violation <= 1e-9
    bad = sol.u_c.copy()
    bad[2, 5], bad[2, 8] = 52.0, 50.0  # 2 K over the tank range, 7 K over the tank rule
    assert AdmissibleSet().violation(bad) == pytest.approx(7.0)
    assert AdmissibleSet(tank_hp_margin_k=None).violation(bad) == pytest.approx(2.0)
    assert bool(np.all(AdmissibleSet().contains(jnp.asarray(sol.u_c), tol=1e-9)))
    assert sol.u_c.shape == (H, 9) and sol.y.shape == (H, 8) and sol.z.shape == (H, 1)
    assert set(sol.time_s) == {"model", "derivatives", "qp_build", "qp_solve", "total"}
    assert_allclose(sol.objective, evaluate(problem, jnp.asarray(sol.u_c)).objective, rtol=1e-12)


def test_sqp_against_slsqp_on_a_small_smooth_instance(model):
    """A second solver on the same NLP: scipy's SLSQP on the epigraph form (controls, t >= |grid|, comfort
    slacks), from the same start, converged. Both are local methods on a non-convex problem: the SQP must
    end no worse than SLSQP, and near it (on this night-time instance, where the grid exchange keeps its
    sign, they end 0.1 % apart)."""
    Hs = H
    problem = synthetic_problem(model, Hs, seed=1)
    sol = solve(problem, settings=SqpSettings(max_iter=100, curvature="exact", tol_abs=1e-9, tol_rel=1e-9))
    rho, (low, high) = problem.config.rho, problem.config.band
    G, hvec = (np.asarray(a) for a in AdmissibleSet().inequalities())
    nu = Hs * 9

    def outputs(u):
        return rollout(problem, u.reshape(Hs, 9))

    def cons(v):
        u, t, s = v[:nu], v[nu:nu + Hs], v[nu + Hs:].reshape(Hs, 8)
        ro = outputs(u)
        e = problem.p_other + ro.z[:, 0] - problem.p_pv
        return jnp.concatenate([t - e, t + e, (s - (low - ro.y)).ravel(), (s - (ro.y - high)).ravel(),
                                (hvec - u.reshape(Hs, 9) @ G.T).ravel()])

    cons_j, jac_j = jax.jit(cons), jax.jit(jax.jacfwd(cons))
    cost = np.concatenate([np.zeros(nu), np.ones(Hs), rho * np.ones(Hs * 8)])
    v0 = np.concatenate([default_controls(Hs).ravel(), np.full(Hs, 10.0), np.full(Hs * 8, 1.0)])
    bounds = [(lo, hi) for lo, hi in zip(np.tile(LOWER, Hs), np.tile(UPPER, Hs))] + [(0, None)] * (Hs * 9)
    ref = scipy.optimize.minimize(lambda v: cost @ v, v0, jac=lambda v: cost, method="SLSQP", bounds=bounds,
                                  constraints=[{"type": "ineq", "fun": lambda v: np.asarray(cons_j(v)),
                                                "jac": lambda v: np.asarray(jac_j(v))}],
                                  options={"maxiter": 500, "ftol": 1e-10})
    ref_obj = float(evaluate(problem, jnp.asarray(ref.x[:nu].reshape(Hs, 9))).objective)
    # 8: "positive directional derivative for linesearch", SLSQP's stop at the limit of its precision
    assert ref.status in (0, 8), ref.message
    assert sol.objective <= ref_obj * (1 + 1e-9), (sol.objective, ref_obj)
    assert sol.objective >= 0.99 * ref_obj, (sol.objective, ref_obj)


class _FailingBackend:
    """A QP backend that fails from its ``fail_from``-th QP on (counting from 1)."""

    name = "failing"

    def __init__(self, fail_from: int):
        from jbc.solvers.sqp import default_backend

        self.inner, self.fail_from, self.calls = default_backend(), fail_from, 0

    def solve(self, qp):
        self.calls += 1
        if self.calls >= self.fail_from:
            return QPSolution.failure(qp, Status.NUMERICAL_ERROR, "injected failure")
        return self.inner.solve(qp)


def test_a_failing_qp_is_a_status_never_an_exception(problem):
    u0 = default_controls(H)
    first = solve(problem, u0, settings=SqpSettings(backend=_FailingBackend(1)))
    assert first.status == Status.NUMERICAL_ERROR and not first.status.ok and "injected" in first.message
    assert_allclose(first.u_c, u0, rtol=0)  # nothing solved: the (projected) start comes back
    later = solve(problem, u0, settings=SqpSettings(backend=_FailingBackend(3)))
    assert later.status == Status.NUMERICAL_ERROR and later.iterations == 3
    assert later.objective < float(evaluate(problem, jnp.asarray(u0)).objective)  # the iterate so far is kept


@pytest.fixture(scope="module")
def wide_margin(model):
    """A short problem whose tank rule (18 K) leaves the cold start's tanks (40 degC) out of reach."""
    return synthetic_problem(model, 4, config=MpcConfig(admissible=AdmissibleSet(tank_hp_margin_k=18.0)))


@pytest.mark.parametrize("qp_form", ["banded", "condensed"])
def test_a_wide_tank_margin_is_solved_within_its_own_set(wide_margin, qp_form):
    """Issue: with an 18 K margin the start was projected below the tank floor (32 degC), the first QP's trust
    region could not reach the set, and the SQP reported PRIMAL_INFEASIBLE with controls outside it."""
    admissible = wide_margin.config.admissible
    start = default_controls(4)
    start[1] = [30.0, np.nan, 21.0, 21.0, 60.0, 40.0, np.inf, 30.0, 20.0]  # outside and non-finite too
    for u0 in (None, start):
        sol = solve(wide_margin, u0, settings=SqpSettings(max_iter=4, qp_form=qp_form))
        assert sol.status in (Status.OK, Status.MAX_ITERATIONS), sol.message
        assert sol.constraint_violation == 0.0
        assert bool(jnp.all(admissible.contains(jnp.asarray(sol.u_c), tol=0.0)))
        assert sol.objective <= float(evaluate(wide_margin, admissible.project(jnp.asarray(start))[0]).objective)


class _InfeasibleBackend:
    """Clarabel, except that the QPs numbered in ``infeasible`` (from 1) come back primal infeasible."""

    name = "infeasible"

    def __init__(self, infeasible):
        self.inner, self.infeasible, self.calls = default_backend(), infeasible, 0

    def solve(self, qp):
        self.calls += 1
        if self.calls in self.infeasible:
            return QPSolution.failure(qp, Status.PRIMAL_INFEASIBLE, "injected certificate")
        return self.inner.solve(qp)


def test_a_qp_infeasible_in_its_trust_region_is_solved_again_without_it(problem, wide_margin):
    # the mechanism: linearised at controls outside the set (the old start: tanks 32 degC under an 18 K margin),
    # the trust region (2 K) holds no admissible point; without it the same QP is solved
    H4, u_out = wide_margin.horizon, default_controls(wide_margin.horizon)
    u_out[:, 4:8] = 32.0
    ro = _rollout(wide_margin, jnp.asarray(u_out))
    lin = jax.tree_util.tree_map(np.asarray, _linearize(wide_margin, ro.x, jnp.asarray(u_out)))
    layout = _layout(H4, int(ro.x.shape[-1]), 18.0, 0)
    n = layout.n
    build = dict(p_other=np.asarray(wide_margin.p_other), p_pv=np.asarray(wide_margin.p_pv), rho=100.0,
                 band=wide_margin.config.band, scale=state_scale(lin), support=(0.0, 1.0))
    for radius, expected in ((2.0, Status.PRIMAL_INFEASIBLE), (np.inf, Status.OK)):
        qp = layout.build(lin, np.asarray(ro.x), u_out, np.zeros((H4, n + 9, n + 9)), radius=radius, **build)
        assert default_backend().solve(qp).status == expected
    # the SQP: an infeasible trust-region QP is solved again without the box, and the iterations go on
    sol = solve(problem, settings=SqpSettings(backend=_InfeasibleBackend({1}), max_iter=4))
    assert sol.status in (Status.OK, Status.MAX_ITERATIONS), sol.message
    assert sol.radii[:2] == (2.0, np.inf) and len(sol.qp_iterations) == len(sol.radii) == sol.iterations + 1
    assert sol.objective < float(evaluate(problem, default_controls(H)).objective)
    # infeasible without the trust region too: a certificate for the problem itself, and the start comes back
    backend = _InfeasibleBackend({1, 2})
    sol = solve(problem, settings=SqpSettings(backend=backend))
    assert sol.status == Status.PRIMAL_INFEASIBLE and backend.calls == 2 and sol.radii == (2.0, np.inf)
    assert "without the trust region" in sol.message
    assert_allclose(sol.u_c, default_controls(H), rtol=0)
    assert sol.constraint_violation == 0.0


def test_the_qp_pattern_is_built_once_and_its_values_updated(problem):
    from jbc.solvers.sqp import default_backend

    backend = default_backend()
    sol = solve(problem, settings=SqpSettings(backend=backend, max_iter=6, tol_abs=0.0, tol_rel=0.0))
    assert backend.n_setups == 1 and backend.n_updates == sol.iterations - 1


def test_backoff_tightens_the_band_the_optimiser_sees(model):
    hot = synthetic_problem(model, H, config=MpcConfig(comfort_c=(19.0, 24.0), backoff_k=1.0))
    assert hot.config.band == (20.0, 23.0)
    ev = evaluate(hot, default_controls(H))
    assert float(ev.violation) >= float(ev.comfort_violation)


def test_bad_problems_and_settings_are_refused(model, problem):
    with pytest.raises(ValueError, match="float64"):
        solve(dataclasses.replace(problem, disturbances=problem.disturbances.astype(jnp.float32)))
    with pytest.raises(ValueError, match="u0: expected shape"):
        solve(problem, np.zeros((H + 1, 9)))
    with pytest.raises(ValueError, match="recurrent predictor"):
        solve(dataclasses.replace(problem, predictor=object()))
    nan = problem.p_other.at[2].set(jnp.nan)
    with pytest.raises(ValueError, match="MpcProblem.p_other"):
        MpcProblem(model, problem.state, problem.disturbances, nan, problem.p_pv)
    with pytest.raises(ValueError, match="MpcProblem.disturbances: expected shape"):
        MpcProblem(model, problem.state, problem.disturbances[:, :2], problem.p_other, problem.p_pv)
    with pytest.raises(ValueError, match="MpcProblem.p_pv: expected shape"):
        MpcProblem(model, problem.state, problem.disturbances, problem.p_other, problem.p_pv[:-1])
    with pytest.raises(ValueError, match="MpcConfig.rho"):
        MpcConfig(rho=0.0)
    with pytest.raises(ValueError, match="MpcConfig.backoff_k"):
        MpcConfig(backoff_k=2.5)
    with pytest.raises(ValueError, match="MpcConfig.comfort_c"):
        MpcConfig(comfort_c=(24.0, 19.0))
    with pytest.raises(ValueError, match="SqpSettings.curvature"):
        SqpSettings(curvature="newton")
    with pytest.raises(ValueError, match="SqpSettings.max_iter"):
        SqpSettings(max_iter=0)
    with pytest.raises(ValueError, match="SqpSettings.backend"):
        SqpSettings(backend="clarabel")
    with pytest.raises(ValueError, match="SqpSettings.qp_form"):
        SqpSettings(qp_form="dense")
    with pytest.raises(ValueError, match="SqpSettings.jacobian_lags: only the condensed form"):
        SqpSettings(jacobian_lags=4)
    with pytest.raises(ValueError, match="SqpSettings.jacobian_lags: expected None or an int >= 0"):
        SqpSettings(jacobian_lags=-1, qp_form="condensed")
    with pytest.raises(ValueError, match="SqpSettings.reduced_order: only the condensed form"):
        SqpSettings(reduced_order=4)
    with pytest.raises(ValueError, match="SqpSettings.reduced_order: expected None or an int >= 1"):
        SqpSettings(reduced_order=0, qp_form="condensed")
    with pytest.raises(ValueError, match="SqpSettings.reduced_order: give it or jacobian_lags"):
        SqpSettings(reduced_order=4, jacobian_lags=2, qp_form="condensed")
    with pytest.raises(ValueError, match="'exact' needs qp_form='banded'"):
        SqpSettings(curvature="exact", qp_form="condensed")


def test_the_jax_qp_backend_serves_the_sqp(model):
    """The SQP over BoxOSQP (pure JAX, first-order) follows Clarabel's iterates to its tolerance."""
    from jbc.solvers import JaxoptBackend

    small = synthetic_problem(model, 3)
    ref = solve(small, settings=SqpSettings(max_iter=4))
    sol = solve(small, settings=SqpSettings(max_iter=4, backend=JaxoptBackend(tol=1e-8, maxiter=20000)))
    assert sol.iterations == ref.iterations and sol.status == ref.status
    # ADMM to 1e-8 in the QP's residuals: the merits agree to about 1e-5 after 4 QPs
    assert_allclose(sol.objective, ref.objective, rtol=1e-4)
