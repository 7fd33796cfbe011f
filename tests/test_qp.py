"""The QP layer: Clarabel and jaxopt's BoxOSQP against each other and closed forms; failures as data; bad input.

Oracles: a closed-form KKT solve (numpy), an LP solved by hand, and the two
backends against each other (an interior-point and a first-order method).
BoxOSQP stops when its residuals' inf-norm is below ``tol``; with
``tol=1e-8`` on these well-conditioned problems (KKT condition numbers of
order 10-100) its ``x``, duals and objective sit within 1e-6 of Clarabel's
(3.6e-7 measured), hence ``JAX_TOL``.
"""

from __future__ import annotations

import sys

import clarabel
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp

from jbc.solvers import QP, ClarabelBackend, Cone, JaxoptBackend, QPBackend, QPSolution
from jbc.solvers.jaxopt_backend import box_osqp_data, box_osqp_solve
from jbc.status import Status
from tests.helpers import assert_allclose

JAX_TOL = dict(rtol=1e-6, atol=1e-6)  # BoxOSQP at tol=1e-8 (module docstring)
N, M_EQ, M_IN = 20, 4, 16  # one shape: one compilation of BoxOSQP for all random problems


def random_qp(seed: int, n: int = N, m_eq: int = M_EQ, m_in: int = M_IN, density: float = 0.25) -> QP:
    """A feasible strictly convex QP with sparse ``P`` and ``A``; about half its inequalities active at ``x0``."""
    rng = np.random.default_rng(seed)
    M = sp.random(n, n, density=density, random_state=rng)
    P = sp.triu(M @ M.T + 0.5 * sp.eye(n), format="csc")
    A = sp.random(m_eq + m_in, n, density=density, random_state=rng).toarray()
    A[np.arange(m_eq + m_in), rng.integers(0, n, m_eq + m_in)] += 1.0 + rng.normal(size=m_eq + m_in)
    x0 = rng.normal(size=n)
    slack = np.where(rng.random(m_in) < 0.5, 0.0, rng.random(m_in))
    b = A @ x0 + np.r_[np.zeros(m_eq), slack]
    return QP(P, 3.0 * rng.normal(size=n), sp.csc_array(A), b, (Cone("zero", m_eq), Cone("nonneg", m_in)))


def csc(M) -> sp.csc_array:
    return sp.csc_array(np.asarray(M, dtype=np.float64))


def with_values(qp: QP, seed: int) -> QP:
    """``qp`` with new values on the same pattern (P stays PD, b stays feasible)."""
    rng = np.random.default_rng(seed)
    P, A = qp.P.copy(), qp.A.copy()
    d = rng.uniform(0.5, 2.0, qp.n)  # D P D keeps P positive definite
    P.data = P.data * d[P.indices] * d[np.repeat(np.arange(qp.n), np.diff(P.indptr))]
    A.data = A.data * rng.uniform(0.5, 2.0, A.nnz)
    x0 = rng.normal(size=qp.n)
    b = A @ x0 + np.where(qp.zero_rows(), 0.0, rng.random(qp.m))
    return QP(P, qp.q + rng.normal(size=qp.n), A, b, qp.cones)


@pytest.fixture(scope="module")
def clarabel_qp():
    return ClarabelBackend()


@pytest.fixture(scope="module")
def jaxopt_qp():
    return JaxoptBackend(tol=1e-8)


def check_kkt(qp: QP, sol: QPSolution, atol: float):
    """Stationarity, primal feasibility, dual sign and complementarity of ``sol`` (Clarabel's convention)."""
    Pf = qp.P + qp.P.T - sp.diags(qp.P.diagonal())
    nonneg = ~qp.zero_rows()
    assert_allclose(Pf @ sol.x + qp.q + qp.A.T @ sol.z, 0.0, atol=atol, err_msg="stationarity")
    assert_allclose(qp.A @ sol.x + sol.s, qp.b, atol=atol, err_msg="A x + s = b")
    assert_allclose(sol.s[~nonneg], 0.0, atol=atol)
    assert (sol.s[nonneg] >= -atol).all() and (sol.z[nonneg] >= 0).all()
    assert_allclose(sol.z[nonneg] * sol.s[nonneg], 0.0, atol=atol, err_msg="complementarity")


# ---------------------------------------------------------------- agreement with oracles


def test_backends_satisfy_the_protocol(clarabel_qp, jaxopt_qp):
    assert isinstance(clarabel_qp, QPBackend) and isinstance(jaxopt_qp, QPBackend)
    assert {clarabel_qp.name, jaxopt_qp.name} == {"clarabel", "jaxopt"}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_qps_agree(seed, clarabel_qp, jaxopt_qp):
    qp = random_qp(seed)
    c, j = clarabel_qp.solve(qp), jaxopt_qp.solve(qp)
    assert c.status is Status.OK and j.status is Status.OK, (c.message, j.message)
    assert c.x.shape == (qp.n,) and c.z.shape == c.s.shape == (qp.m,)
    assert (c.z[M_EQ:] > 1e-6).sum() >= 2  # some inequalities active: the duals are tested
    check_kkt(qp, c, atol=1e-7)
    check_kkt(qp, j, atol=1e-7)
    assert_allclose(c.objective, qp.objective(c.x), rtol=1e-7)  # Clarabel's objective vs ours
    assert_allclose(j.x, c.x, **JAX_TOL)
    assert_allclose(j.z, c.z, **JAX_TOL)
    assert_allclose(j.objective, c.objective, **JAX_TOL)
    assert c.iterations > 0 and j.iterations > 0 and c.solve_time_s > 0 and j.solve_time_s > 0


def test_equality_constrained_least_squares_matches_the_kkt_solve(clarabel_qp, jaxopt_qp):
    """``min 0.5 |C x - d|^2 s.t. E x = f``: ``[[C'C, E'], [E, 0]] [x; z] = [C'd; f]``."""
    rng = np.random.default_rng(7)
    C, d, E, f = rng.normal(size=(9, 6)), rng.normal(size=9), rng.normal(size=(2, 6)), rng.normal(size=2)
    K = np.block([[C.T @ C, E.T], [E, np.zeros((2, 2))]])
    xz = np.linalg.solve(K, np.r_[C.T @ d, f])
    qp = QP(sp.triu(csc(C.T @ C), format="csc"), -C.T @ d, csc(E), f, (Cone("zero", 2),))
    for sol, tol in ((clarabel_qp.solve(qp), dict(rtol=1e-7, atol=1e-8)), (jaxopt_qp.solve(qp), JAX_TOL)):
        assert sol.status is Status.OK, sol.message
        assert_allclose(sol.x, xz[:6], **tol)
        assert_allclose(sol.z, xz[6:], **tol)
        assert_allclose(sol.objective, 0.5 * np.sum((C @ xz[:6] - d) ** 2) - 0.5 * d @ d, **tol)


def test_lp(clarabel_qp, jaxopt_qp):
    """``min x1 + 2 x2`` s.t. ``x >= 0, x1 + x2 >= 1, x1 <= 3``: ``x = (1, 0)``, duals ``(0, 1, 1, 0)`` by hand."""
    qp = QP(sp.csc_array((2, 2)), [1.0, 2.0], csc([[-1, 0], [0, -1], [-1, -1], [1, 0]]), [0.0, 0, -1, 3],
            (Cone("nonneg", 4),))
    for sol, tol in ((clarabel_qp.solve(qp), dict(atol=1e-7)), (jaxopt_qp.solve(qp), JAX_TOL)):
        assert sol.status is Status.OK, sol.message
        assert_allclose(sol.x, [1.0, 0.0], **tol)
        assert_allclose(sol.z, [0.0, 1.0, 1.0, 0.0], **tol)
        assert_allclose(sol.objective, 1.0, **tol)


def test_unconstrained(clarabel_qp, jaxopt_qp):
    """No rows: ``x = -P^-1 q`` (BoxOSQP gets one free row, dropped again)."""
    Pf = np.array([[2.0, 0.5], [0.5, 1.0]])
    qp = QP(sp.triu(csc(Pf), format="csc"), [1.0, -1.0], sp.csc_array((0, 2)), np.zeros(0), ())
    for sol, tol in ((clarabel_qp.solve(qp), dict(atol=1e-8)), (jaxopt_qp.solve(qp), JAX_TOL)):
        assert sol.status is Status.OK and sol.z.shape == sol.s.shape == (0,), sol.message
        assert_allclose(sol.x, np.linalg.solve(Pf, [-1.0, 1.0]), **tol)


# ---------------------------------------------------------------- failures are data


def test_infeasible_is_returned_on_both(clarabel_qp, jaxopt_qp):
    qp = QP(csc([[1.0]]), [0.0], csc([[-1.0], [1.0]]), [-1.0, -1.0], (Cone("nonneg", 2),))  # x >= 1, x <= -1
    for sol in (clarabel_qp.solve(qp), jaxopt_qp.solve(qp)):
        assert sol.status is Status.PRIMAL_INFEASIBLE, sol.message
        assert not sol.status.ok and np.isnan(sol.objective) and "infeasible" in sol.message


def test_unbounded_is_returned_on_both(clarabel_qp, jaxopt_qp):
    qp = QP(sp.csc_array((1, 1)), [-1.0], csc([[-1.0]]), [0.0], (Cone("nonneg", 1),))  # min -x s.t. x >= 0
    for sol in (clarabel_qp.solve(qp), jaxopt_qp.solve(qp)):
        assert sol.status is Status.DUAL_INFEASIBLE, sol.message


def test_a_problem_solved_at_the_start_is_not_called_infeasible(jaxopt_qp):
    """x = 0 is optimal and no step moves: jaxopt's own test would call this infeasible, and its rho 0/0."""
    qp = QP(csc(np.eye(2)), [0.0, 0.0], csc(np.eye(2)), [1.0, 1.0], (Cone("nonneg", 2),))
    sol = jaxopt_qp.solve(qp)
    assert sol.status is Status.OK, sol.message
    assert_allclose(sol.x, 0.0)


def test_iteration_budget():
    sol = ClarabelBackend(max_iter=1).solve(random_qp(0))
    assert sol.status is Status.MAX_ITERATIONS and sol.iterations == 1 and "MaxIterations" in sol.message
    sol = JaxoptBackend(maxiter=5).solve(random_qp(0))
    assert sol.status is Status.MAX_ITERATIONS and sol.iterations == 5


def test_an_exception_inside_clarabel_is_a_solver_error(monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("factorisation exploded")

    monkeypatch.setattr(clarabel, "DefaultSolver", broken)
    qp = random_qp(0)
    sol = ClarabelBackend().solve(qp)
    assert sol.status is Status.SOLVER_ERROR and "factorisation exploded" in sol.message
    assert sol.x.shape == (qp.n,) and np.isnan(sol.x).all() and np.isnan(sol.z).all()


def test_an_exception_inside_jax_is_a_solver_error(monkeypatch):
    import jbc.solvers.jaxopt_backend as jb

    def broken(*args, **kwargs):
        raise RuntimeError("XLA fell over")

    monkeypatch.setattr(jb, "_box_osqp_jit", broken)
    sol = JaxoptBackend().solve(random_qp(0))
    assert sol.status is Status.SOLVER_ERROR and "XLA fell over" in sol.message


def test_missing_jaxopt_names_the_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "jaxopt", None)
    with pytest.raises(ImportError, match="pip install jaxopt"):
        JaxoptBackend()


# ---------------------------------------------------------------- setup reuse


def test_same_pattern_updates_and_matches_a_fresh_setup():
    backend = ClarabelBackend(equilibrate_enable=False)
    qps = [random_qp(0)] + [with_values(random_qp(0), seed) for seed in (1, 2, 3)]
    assert len({qp.pattern_key for qp in qps}) == 1
    for k, qp in enumerate(qps):
        sol, fresh = backend.solve(qp), ClarabelBackend(equilibrate_enable=False).solve(qp)
        assert sol.status is Status.OK and backend.n_setups == 1 and backend.n_updates == k
        assert_allclose(sol.x, fresh.x, rtol=0, atol=1e-10)
        assert_allclose(sol.z, fresh.z, rtol=0, atol=1e-10)
    other = random_qp(5)
    assert other.pattern_key != qps[0].pattern_key
    backend.solve(other)
    assert backend.n_setups == 2 and backend.n_updates == 3


def test_equilibrated_solves_set_up_afresh():
    """Clarabel's update keeps the first setup's equilibration: its answer then differs from a fresh setup's."""
    qp0, qp1 = random_qp(0), with_values(random_qp(0), 1)
    backend = ClarabelBackend()
    backend.solve(qp0)
    sol = backend.solve(qp1)
    assert backend.n_setups == 2 and backend.n_updates == 0
    # the reason, on Clarabel itself: an updated equilibrated solver parts from a fresh one
    settings = backend.settings()
    cones = [clarabel.ZeroConeT(M_EQ), clarabel.NonnegativeConeT(M_IN)]
    solver = clarabel.DefaultSolver(qp0.P, qp0.q, qp0.A, qp0.b, cones, settings)
    solver.solve()
    solver.update(P=qp1.P.data, q=qp1.q, A=qp1.A.data, b=qp1.b)
    updated = np.array(solver.solve().x)
    assert np.abs(updated - sol.x).max() > 1e-10, "Clarabel now re-equilibrates on update: allow reuse then"
    assert_allclose(updated, sol.x, atol=1e-6)


# ---------------------------------------------------------------- batching


def test_box_osqp_solve_under_vmap_equals_separate_solves():
    kw = dict(tol=1e-8, maxiter=4000, check_every=5, infeasible_tol=1e-4, eq_qp_solve="lu")  # the fixture's
    problems = [box_osqp_data(random_qp(seed)) for seed in (0, 1, 2)]
    batch = [jnp.stack(a) for a in zip(*problems)]
    out = jax.jit(jax.vmap(lambda *a: box_osqp_solve(*a, **kw)))(*batch)
    single = jax.jit(box_osqp_solve, static_argnames=("check_every", "eq_qp_solve"))
    for i, p in enumerate(problems):
        one = single(*p, **kw)
        assert int(out.status[i]) == int(one.status) == Status.OK
        assert int(out.iterations[i]) == int(one.iterations)
        for field in ("x", "y", "z"):
            assert_allclose(getattr(out, field)[i], getattr(one, field), rtol=1e-10, atol=1e-12)


# ---------------------------------------------------------------- bad input


def test_pattern_key_tells_patterns_apart():
    qp = random_qp(0)
    assert qp.pattern_key == with_values(qp, 1).pattern_key
    hash(qp.pattern_key)
    swapped = QP(qp.P, qp.q, qp.A, qp.b, (Cone("zero", M_EQ - 1), Cone("nonneg", M_IN + 1)))
    assert swapped.pattern_key != qp.pattern_key


def _fields(qp: QP) -> dict:
    return dict(P=qp.P, q=qp.q, A=qp.A, b=qp.b, cones=qp.cones)


@pytest.mark.parametrize("change, match", [
    (dict(b=np.zeros(M_EQ + M_IN + 1)), r"QP\.b: expected shape \[20\]"),
    (dict(q=np.r_[np.nan, np.zeros(N - 1)]), r"QP\.q: expected finite"),
    (dict(P=sp.csc_array(np.tril(np.ones((N, N))))), r"QP\.P: expected the upper triangle"),
    (dict(P=sp.csr_array(np.eye(N))), r"QP\.P: expected a scipy.sparse CSC matrix"),
    (dict(P=np.eye(N)), r"QP\.P: expected a scipy.sparse CSC matrix"),
    (dict(A=sp.csc_array(np.ones((M_EQ + M_IN, N + 1)))), r"QP\.A: expected shape \[m, 20\]"),
    (dict(b=np.full(M_EQ + M_IN, np.inf)), r"QP\.b: expected finite"),
    (dict(cones=(Cone("zero", M_EQ), Cone("nonneg", M_IN - 1))), r"QP\.cones: expected dims summing to m = 20"),
    (dict(cones=("zero", 20)), r"QP\.cones: expected a tuple of Cone"),
])
def test_bad_qp_names_the_field(change, match):
    with pytest.raises(ValueError, match=match):
        QP(**{**_fields(random_qp(0)), **change})


@pytest.mark.parametrize("make, match", [
    (lambda: Cone("box", 3), r"Cone\.kind: expected one of"),
    (lambda: Cone("zero", 0), r"Cone\.dim: expected an int >= 1"),
    (lambda: ClarabelBackend(max_iter=0), r"ClarabelBackend\.max_iter"),
    (lambda: ClarabelBackend(tol_feas=-1.0), r"ClarabelBackend\.tol_feas"),
    (lambda: ClarabelBackend(direct_solve_method="mkl"), r"ClarabelBackend\.direct_solve_method"),
    (lambda: ClarabelBackend(verbose=1), r"ClarabelBackend\.verbose: expected a bool"),
    (lambda: JaxoptBackend(tol=0.0), r"JaxoptBackend\.tol"),
    (lambda: JaxoptBackend(maxiter=2.5), r"JaxoptBackend\.maxiter"),
    (lambda: JaxoptBackend(eq_qp_solve="qr"), r"JaxoptBackend\.eq_qp_solve"),
])
def test_bad_settings_name_the_field(make, match):
    with pytest.raises(ValueError, match=match):
        make()
