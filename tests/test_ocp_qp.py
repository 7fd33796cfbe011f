"""The pure-JAX Riccati interior-point method (`jbc.solvers.ocp_qp`) and its backend against Clarabel."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp

from jbc.solvers import SqpSettings, default_controls, linearize, rollout, solve
from jbc.solvers.banded_qp import state_scale
from jbc.solvers.clarabel_backend import ClarabelBackend
from jbc.solvers.ocp_qp import IpmSettings, OcpQP, solve_ocp_qp
from jbc.solvers.qp import QP, Cone, StageStructure
from jbc.solvers.riccati_backend import RiccatiBackend, to_ocp
from jbc.solvers.sqp import _layout
from jbc.status import Status
from tests.helpers import assert_allclose, synthetic_lss_nl, synthetic_problem

H, N, M, P_ROWS = 10, 4, 3, 8
_solve = jax.jit(solve_ocp_qp)


def random_ocp(seed: int, H: int = H, n: int = N, m: int = M, p: int = P_ROWS, ridge: float = 1e-3) -> OcpQP:
    """A feasible, strictly convex OCP (Hessian eigenvalues at least ``ridge``): stable dynamics, a box on every
    stage variable, random other rows."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(H, n, n))
    A = 0.9 * A / np.max(np.abs(np.linalg.eigvals(A)), axis=-1)[:, None, None]
    G = rng.normal(size=(H, n + m, n + m)) * 0.3
    hess = np.einsum("kij,klj->kil", G, G) + ridge * np.eye(n + m)
    C = rng.normal(size=(H, p, n)) * 0.5
    C[:, :2 * m] = 0.0  # the boxes are on w alone
    eye = np.tile(np.eye(m), (H, 1, 1))
    D = np.concatenate([eye, -eye, rng.normal(size=(H, p - 2 * m, m))], axis=1)
    return OcpQP(Q=hess[:, :n, :n], S=hess[:, n:, :n], R=hess[:, n:, n:], q=rng.normal(size=(H, n)),
                 r=rng.normal(size=(H, m)), QH=0.5 * np.eye(n), qH=rng.normal(size=n), A=A,
                 B=rng.normal(size=(H, n, m)), b=0.1 * rng.normal(size=(H, n)), C=C, D=D,
                 d=np.abs(rng.normal(size=(H, p))) + 0.5, x0=0.3 * rng.normal(size=n))


def as_qp(o: OcpQP) -> QP:
    """The same problem as a generic `QP` with its `StageStructure` (blocks ``[w_k, x_{k+1}]``, x_0 folded in),
    written densely and independently of `to_ocp`."""
    o = jax.tree_util.tree_map(np.asarray, o)
    H, n, m, p = o.dims
    nb = m + n
    iw = np.arange(H)[:, None] * nb + np.arange(m)
    ix = np.arange(H)[:, None] * nb + m + np.arange(n)
    Pm, q = np.zeros((H * nb, H * nb)), np.zeros(H * nb)
    Aeq, beq = np.zeros((H * n, H * nb)), np.zeros(H * n)
    Ain, bin_ = np.zeros((H * p, H * nb)), np.zeros(H * p)
    for k in range(H):
        Pm[np.ix_(iw[k], iw[k])] += o.R[k]
        q[iw[k]] += o.r[k]
        rows, rin = slice(k * n, (k + 1) * n), slice(k * p, (k + 1) * p)
        Aeq[rows, ix[k]] = np.eye(n)
        Aeq[rows, iw[k]] = -o.B[k]
        beq[rows] = o.b[k]
        Ain[rin, iw[k]] = o.D[k]
        bin_[rin] = o.d[k]
        if k:
            xi = ix[k - 1]
            Pm[np.ix_(xi, xi)] += o.Q[k]
            Pm[np.ix_(iw[k], xi)] += o.S[k]
            Pm[np.ix_(xi, iw[k])] += o.S[k].T
            q[xi] += o.q[k]
            Aeq[rows, xi] = -o.A[k]
            Ain[rin, xi] = o.C[k]
        else:
            q[iw[0]] += o.S[0] @ o.x0
            beq[rows] += o.A[0] @ o.x0
            bin_[rin] -= o.C[0] @ o.x0
    Pm[np.ix_(ix[-1], ix[-1])] += o.QH
    q[ix[-1]] += o.qH
    stages = StageStructure(H, n, m, p, np.repeat(np.arange(H), p), np.tile(np.arange(p), H))
    return QP(sp.triu(sp.csc_matrix(Pm), format="csc"), q, sp.csc_matrix(np.vstack([Aeq, Ain])),
              np.concatenate([beq, bin_]), (Cone("zero", H * n), Cone("nonneg", H * p)), stages)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_feasible_problems_against_clarabel(seed):
    """Solution, duals and objective against Clarabel on the same QP. Both stop at relative residuals and gaps
    of 1e-8; on these conditioned problems (Hessian eigenvalues >= 1e-3) their solutions agree to ~1e-5."""
    o = random_ocp(seed)
    qp = as_qp(o)
    ref = ClarabelBackend().solve(qp)
    sol = _solve(o)
    assert ref.status == Status.OK and int(sol.status) == Status.OK
    ours = RiccatiBackend().solve(qp)
    assert ours.status == Status.OK
    assert_allclose(ours.x, ref.x, atol=1e-4)
    assert_allclose(ours.z, ref.z, atol=1e-4)
    assert_allclose(ours.objective, ref.objective, rtol=1e-7)
    # the backend's gather is the solver's own solution
    assert_allclose(ours.x.reshape(H, -1)[:, :M], sol.w, rtol=1e-12, atol=1e-12)
    assert_allclose(ours.x.reshape(H, -1)[:, M:], sol.x[1:], rtol=1e-12, atol=1e-12)


def test_to_ocp_recovers_the_stage_arrays():
    """`to_ocp` of `as_qp` gives back the problem (its initial state folded into the first stage's rows)."""
    o = random_ocp(3)
    back = to_ocp(as_qp(o))
    for name in ("Q", "R", "A", "B", "C", "D", "QH", "qH"):
        got, want = getattr(back, name), np.asarray(getattr(o, name))
        sl = slice(1, None) if name in ("Q", "A", "C") else slice(None)  # stage 0's x-terms are data
        assert_allclose(got[sl], want[sl], rtol=0, atol=1e-15, err_msg=name)
    assert_allclose(back.S[1:], o.S[1:], rtol=0, atol=1e-15)
    assert_allclose(back.d[0], o.d[0] - o.C[0] @ o.x0, rtol=1e-14)


def test_an_infeasible_problem_has_a_certificate_as_clarabel_finds():
    """Stage 3's first variable at most 0.2 and at least 1: both solvers report it primal infeasible."""
    o = random_ocp(4)
    d = np.array(o.d)
    d[3, 0], d[3, M] = 0.2, -1.0
    o = o.replace(d=d)
    assert ClarabelBackend().solve(as_qp(o)).status == Status.PRIMAL_INFEASIBLE
    sol = _solve(o)
    assert int(sol.status) == Status.PRIMAL_INFEASIBLE
    assert RiccatiBackend().solve(as_qp(o)).status == Status.PRIMAL_INFEASIBLE


def test_vmap_is_a_loop_and_jit_the_eager_result():
    problems = [random_ocp(seed) for seed in range(3)]  # the shapes of the tests above: _solve is compiled
    stack = jax.tree_util.tree_map(lambda *a: jnp.stack([jnp.asarray(v) for v in a]), *problems)
    out = jax.jit(jax.vmap(solve_ocp_qp))(stack)
    for i, o in enumerate(problems):
        one = _solve(o)
        assert int(out.iterations[i]) == int(one.iterations)
        assert_allclose(out.w[i], one.w, rtol=1e-10, atol=1e-12)
    eager = solve_ocp_qp(problems[0])
    assert_allclose(eager.w, _solve(problems[0]).w, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1])
def test_float32(seed):
    """In float32 the tolerances floor at 1000 eps (1.2e-4): on a well-conditioned problem (Hessian eigenvalues
    from 0.1) the solution is float32 and near float64's."""
    o = random_ocp(seed, ridge=0.1)
    sol64 = _solve(o)
    sol32 = _solve(jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), o))
    assert sol32.w.dtype == jnp.float32
    assert int(sol32.status) == Status.OK
    # residuals of 1e-4 through a condition of ~10-100
    assert_allclose(sol32.w, sol64.w, atol=1e-2)


@pytest.fixture(scope="module")
def mpc_qp():
    """A banded QP of the SQP (`BandedLayout`) at the default controls of a synthetic LSS-NL problem."""
    problem = synthetic_problem(synthetic_lss_nl(0), 8)
    u = jnp.asarray(default_controls(8))
    ro = jax.jit(rollout)(problem, u)
    lin = jax.tree_util.tree_map(np.asarray, jax.jit(linearize)(problem, ro.x, u))
    n = ro.x.shape[1]
    layout = _layout(8, n, 5.0, 0)
    B = np.broadcast_to(np.eye(n + 9), (8, n + 9, n + 9))
    return problem, layout.build(lin, np.asarray(ro.x), np.asarray(u), B, p_other=np.asarray(problem.p_other),
                                 p_pv=np.asarray(problem.p_pv), rho=100.0, band=(19.0, 24.0), radius=2.0,
                                 scale=state_scale(lin))


def test_the_sqps_banded_qp_against_clarabel(mpc_qp):
    """The QP the SQP builds carries its stages; solved through them it has Clarabel's objective."""
    _, qp = mpc_qp
    assert qp.stages is not None
    ref, ours = ClarabelBackend().solve(qp), RiccatiBackend().solve(qp)
    assert ref.status == ours.status == Status.OK
    assert_allclose(ours.objective, ref.objective, rtol=1e-8, atol=1e-6)
    assert_allclose(ours.x[qp.stages.m - 1::qp.stages.m + qp.stages.n], ref.x[qp.stages.m - 1::qp.stages.m +
                    qp.stages.n], atol=1e-4)


def test_the_sqp_through_the_riccati_backend(mpc_qp):
    """The same SQP, 4 QPs, through either backend: the same statuses and iterations, and merits within 1e-4.

    The banded QP's objective carries large constant-like terms (``-B v̄`` in ``q``), so both solvers' relative
    gap of 1e-8 leaves their QP solutions ~1e-4 apart (measured 3e-5 relative in the merits), not 1e-8."""
    problem, _ = mpc_qp
    settings = SqpSettings(max_iter=4)
    ref = solve(problem, settings=dataclasses.replace(settings, backend=ClarabelBackend(equilibrate_enable=False)))
    ours = solve(problem, settings=dataclasses.replace(settings, backend=RiccatiBackend()))
    assert ours.status == ref.status and ours.iterations == ref.iterations
    assert_allclose(ours.merits, ref.merits, rtol=1e-4)
    assert_allclose(ours.u_c, ref.u_c, atol=1e-2)  # K; measured 5e-3


def test_a_qp_without_stages_is_a_solver_error():
    qp = as_qp(random_ocp(0, H=2))
    bare = QP(qp.P, qp.q, qp.A, qp.b, qp.cones)
    sol = RiccatiBackend().solve(bare)
    assert sol.status == Status.SOLVER_ERROR and "stages" in sol.message
    with pytest.raises(ValueError, match="QP.stages"):
        QP(qp.P, qp.q, qp.A, qp.b, (Cone("nonneg", qp.m),), qp.stages)


@pytest.mark.parametrize("field, value", [("max_iter", 0), ("tol_feas", 0.0), ("step_fraction", 1.0),
                                          ("refine_steps", -1), ("mu0", 0.0)])
def test_bad_settings_name_the_field(field, value):
    with pytest.raises(ValueError, match=f"IpmSettings.{field}"):
        IpmSettings(**{field: value})
    with pytest.raises(ValueError, match="OcpQP.d"):
        random_ocp(0).replace(d=np.zeros((H, P_ROWS + 1)))
