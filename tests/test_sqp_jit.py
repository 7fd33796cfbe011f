"""The jittable SQP (`jbc.solvers.sqp_jit`): its QP is the banded layout's, its iterates the host SQP's, under vmap."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbc.constraints import LOWER, UPPER
from jbc.solvers import ClarabelBackend, MpcConfig, RiccatiBackend, SqpSettings, default_controls, linearize, \
    riccati_backend, rollout, solve, sqp_jit
from jbc.solvers.banded_qp import N_U, state_scale
from jbc.solvers.riccati_backend import to_ocp
from jbc.solvers.sqp import _layout
from jbc.solvers.sqp_jit import banded_ocp, solve_jit
from jbc.status import Status
from tests.helpers import assert_allclose, synthetic_lss_nl, synthetic_problem

H = 8


@pytest.fixture(scope="module")
def model():
    return synthetic_lss_nl(0)


@pytest.mark.parametrize("support_min, margin", [(0.0, 5.0), (1.0, None)])
def test_banded_ocp_is_the_layouts_qp_in_stage_form(model, support_min, margin):
    """Every stage array of `banded_ocp` against `to_ocp` of `BandedLayout.build` at the same point, with a
    random PSD curvature, with and without the support guard and the tank rule (round-off: 1e-12)."""
    problem = synthetic_problem(model, H, config=MpcConfig(support_min=support_min))
    u = jnp.asarray(default_controls(H))
    ro = jax.jit(rollout)(problem, u)
    lin = jax.tree_util.tree_map(np.asarray, jax.jit(linearize)(problem, ro.x, u))
    n, n_r = ro.x.shape[1], ro.r.shape[1]
    rng = np.random.default_rng(1)
    G = rng.normal(size=(H, n + 9, n + 9))
    B = np.einsum("kij,klj->kil", G, G)
    kw = dict(p_other=np.asarray(problem.p_other), p_pv=np.asarray(problem.p_pv), rho=100.0, band=(19.0, 24.0),
              radius=1.5, scale=state_scale(lin), support=(support_min, 2.0))
    ref = to_ocp(_layout(H, n, margin, n_r).build(lin, np.asarray(ro.x), np.asarray(u), B, **kw))
    got = jax.jit(functools.partial(banded_ocp, band=(19.0, 24.0), tank_margin=margin, rho=100.0,
                                    support=(support_min, 2.0)))(
        jax.tree_util.tree_map(jnp.asarray, lin), jnp.asarray(ro.x), u, jnp.asarray(B), p_other=kw["p_other"],
        p_pv=kw["p_pv"], radius=1.5, scale=jnp.asarray(kw["scale"]))
    for name in ("Q", "S", "R", "q", "r", "A", "B", "b", "C", "D", "d"):
        want, have = np.asarray(getattr(ref, name)), np.asarray(getattr(got, name))
        sl = slice(1, None) if name in ("Q", "S", "q", "A", "C") else slice(None)  # stage 0's state is data
        assert have.shape == want.shape, name
        assert_allclose(have[sl], want[sl], rtol=1e-12, atol=1e-12 * max(1.0, np.abs(want).max()), err_msg=name)


@pytest.fixture(scope="module")
def batched(model):
    """Two problems (two pasts, two forecasts) stacked, and `solve_jit` under `jit(vmap)` on them (BFGS, 5 QPs)."""
    problems = [synthetic_problem(model, H, seed=seed, sun=sun) for seed, sun in ((0, 0.0), (1, 400.0))]
    settings = SqpSettings(max_iter=5)
    stack = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *problems)
    u0 = jnp.stack([jnp.asarray(default_controls(H))] * 2)
    out = jax.jit(jax.vmap(functools.partial(solve_jit, settings=settings)))(stack, u0)
    return problems, settings, out


def test_the_jitted_sqp_under_vmap_follows_the_host_sqp(batched):
    """Each instance of the batch against the host SQP through the same QP solver (`RiccatiBackend`): the
    same status, QP count, merits and controls to round-off (1e-9: the same arithmetic, in one program)."""
    problems, settings, out = batched
    for i, problem in enumerate(problems):
        host = solve(problem, default_controls(H), settings=dataclasses.replace(settings, backend=RiccatiBackend()))
        assert int(out.status[i]) == host.status and int(out.iterations[i]) == host.iterations
        assert_allclose(out.merits[i][:host.iterations], host.merits, rtol=1e-9)
        assert_allclose(out.u_c[i], host.u_c, rtol=0, atol=1e-9)
        assert np.all(np.isnan(np.asarray(out.merits[i][host.iterations:])))
        for name in ("y", "z", "p_grid"):  # the plan's predictions
            assert_allclose(getattr(out, name)[i], getattr(host, name), rtol=0, atol=1e-8, err_msg=name)


def test_the_jitted_sqp_against_the_clarabel_path(batched):
    """Against the default path (Clarabel): the same status and QP count, merits within 1e-3 relative (measured
    1.7e-4 after 5 QPs: the two QP solvers' solutions differ within their gap tolerance, `tests/test_ocp_qp.py`,
    and the paths drift apart from there)."""
    problems, settings, out = batched
    for i, problem in enumerate(problems):
        host = solve(problem, default_controls(H),
                     settings=dataclasses.replace(settings, backend=ClarabelBackend(equilibrate_enable=False)))
        assert int(out.status[i]) == host.status and int(out.iterations[i]) == host.iterations
        assert_allclose(out.merits[i][:host.iterations], host.merits, rtol=1e-3)
        assert float(out.objective[i]) <= float(out.merits[i][0]) + 1e-9  # the merit never rises


def _trust_region_infeasible(solve_qp):
    """``solve_qp`` (an `OcpQP` solver) reporting every QP whose control box is the trust region's (a row
    tighter than the controls' bounds; the box is the last row group) as primal infeasible."""
    def wrapped(ocp, *args, **kwargs):
        sol = solve_qp(ocp, *args, **kwargs)
        bx = ocp.d.shape[-1] - 2 * N_U
        boxed = jnp.any(ocp.d[:, bx:bx + N_U] < UPPER) | jnp.any(-ocp.d[:, bx + N_U:] > LOWER)
        return dataclasses.replace(sol, status=jnp.where(boxed, Status.PRIMAL_INFEASIBLE, sol.status).astype(
            sol.status.dtype))
    return wrapped


@pytest.mark.slow  # a second compiled SQP under vmap (20-30 s in the suite) for a rarely taken branch
def test_a_qp_infeasible_within_its_trust_region_is_solved_again_without_it(batched, monkeypatch):
    """With every QP inside a trust region reported infeasible, in both paths: the jitted SQP under vmap
    re-solves each without the region (in a pass of its own, keeping the iterate and the count) and still
    follows the host SQP, which re-solves it in the same iteration (1e-9, as above)."""
    problems, settings, _ = batched
    monkeypatch.setattr(sqp_jit, "solve_ocp_qp", _trust_region_infeasible(sqp_jit.solve_ocp_qp))
    stack = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *problems)
    out = jax.jit(jax.vmap(functools.partial(solve_jit, settings=settings)))(
        stack, jnp.stack([jnp.asarray(default_controls(H))] * 2))
    host_qp = jax.jit(_trust_region_infeasible(functools.partial(riccati_backend.solve_ocp_qp,
                                                                 settings=RiccatiBackend().settings)))
    monkeypatch.setattr(riccati_backend, "_compiled", lambda ipm: host_qp)
    for i, problem in enumerate(problems):
        host = solve(problem, default_controls(H), settings=dataclasses.replace(settings, backend=RiccatiBackend()))
        assert host.radii[0] == settings.radius and host.radii[1] == np.inf  # the host re-solved
        assert int(out.status[i]) == host.status and int(out.iterations[i]) == host.iterations
        assert np.all(np.asarray(out.radii[i][:host.iterations]) == np.inf)
        assert_allclose(out.merits[i][:host.iterations], host.merits, rtol=1e-9)
        assert_allclose(out.u_c[i], host.u_c, rtol=0, atol=1e-9)


@pytest.mark.slow
def test_exact_curvature_jitted_is_the_host_sqp(model):
    problem = synthetic_problem(model, H)
    settings = SqpSettings(max_iter=6, curvature="exact")
    out = jax.jit(functools.partial(solve_jit, settings=settings))(problem, jnp.asarray(default_controls(H)))
    host = solve(problem, default_controls(H), settings=dataclasses.replace(settings, backend=RiccatiBackend()))
    assert int(out.status) == host.status == Status.OK and int(out.iterations) == host.iterations
    assert_allclose(out.u_c, host.u_c, rtol=0, atol=1e-9)


def test_bad_settings():
    with pytest.raises(ValueError, match="qp_form='banded'"):
        solve_jit(None, None, SqpSettings(qp_form="condensed"))
