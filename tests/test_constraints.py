"""The admissible set: its projection is the exact nearest point (against Clarabel), and empty sets are refused."""

from __future__ import annotations

import functools

import clarabel
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp

from jbc.constraints import (HP_INDEX, LOWER, MAX_TANK_HP_MARGIN_K, SAFE_ACTION, TANK_INDICES, UPPER,
                             AdmissibleSet)
from tests.helpers import assert_allclose

#: margins the set accepts: none (ranges only), 0, the default 5, the bound 20, just below it, and between
MARGINS = (None, 0.0, 2.5, 5.0, 7.3, 12.9, 15.0, 18.0, 19.99, 20.0)


@functools.lru_cache
def _rows(margin: float | None) -> tuple[np.ndarray, np.ndarray]:
    """The set as ``M u <= b``: the tank rule, then the ranges."""
    G, h = (np.asarray(v) for v in AdmissibleSet(tank_hp_margin_k=margin).inequalities())
    eye = np.eye(9)
    return np.vstack([G, eye, -eye]), np.concatenate([h, UPPER, -LOWER])


def clarabel_projection(x: np.ndarray, margin: float | None) -> tuple[np.ndarray, str]:
    """``argmin ||u - x||^2`` over the set, as a QP for Clarabel (the independent reference), and its status.

    Written in the step ``v = u - x`` (``min 1/2 ||v||^2`` s.t. ``M v <= b - M x``), so that the objective is
    the squared distance itself and Clarabel's relative gap is relative to it, not to ``||x||^2``.
    """
    M, b = _rows(margin)
    b = b - M @ x
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-12
    solver = clarabel.DefaultSolver(sp.identity(9, format="csc"), np.zeros(9), sp.csc_matrix(M), b,
                                    [clarabel.NonnegativeConeT(len(b))], settings)
    sol = solver.solve()
    return x + np.array(sol.x), str(sol.status)


def points(margin: float | None, n: int = 120, seed: int = 0) -> np.ndarray:
    """``[4 n, 9]`` controls: inside the set, near it, far outside, and with non-finite entries."""
    rng = np.random.default_rng(seed)
    margin = -np.inf if margin is None else margin  # no tank rule
    hp = rng.uniform(max(LOWER[HP_INDEX], LOWER[TANK_INDICES[0]] + margin), UPPER[HP_INDEX], n)
    inside = rng.uniform(LOWER, UPPER, (n, 9))
    inside[:, HP_INDEX] = hp
    cap = np.minimum(UPPER[TANK_INDICES[0]], hp - margin)[:, None]
    inside[:, TANK_INDICES] = LOWER[TANK_INDICES] + rng.uniform(0, 1, (n, 4)) * (cap - LOWER[TANK_INDICES])
    inside[: n // 4, TANK_INDICES[0]] = cap[: n // 4, 0]  # on the tank rule
    near = rng.uniform(LOWER - 10.0, UPPER + 10.0, (n, 9))
    far = rng.uniform(-1e3, 1e3, (n, 9)) * rng.choice([1.0, 10.0], (n, 1))
    odd = rng.uniform(LOWER - 10.0, UPPER + 10.0, (n, 9))
    odd[rng.random((n, 9)) < 0.2] = np.nan
    odd[rng.random((n, 9)) < 0.1] = np.inf
    odd[rng.random((n, 9)) < 0.1] = -np.inf
    return np.concatenate([inside, near, far, odd])


@pytest.mark.parametrize("margin", MARGINS)
def test_the_projection_is_the_nearest_point_of_the_set(margin):
    A = AdmissibleSet(tank_hp_margin_k=margin)
    x = points(margin, n=60)
    u, moved = (np.asarray(v) for v in A.project(jnp.asarray(x)))
    assert np.all(np.asarray(A.contains(jnp.asarray(u), tol=0.0)))
    finite = np.isfinite(x)
    target = np.where(finite, x, SAFE_ACTION)  # non-finite setpoints take the safe action's, then project
    was_in = np.asarray(A.contains(jnp.asarray(target), tol=0.0)) & finite.all(axis=1)
    assert_allclose(u[was_in], x[was_in], rtol=0, atol=0)  # points of the set come back bit for bit
    assert not moved[was_in].any() and moved[~finite.all(axis=1)].all()
    d_ours = np.linalg.norm(u - target, axis=1)
    for i in range(len(x)):
        ref, status = clarabel_projection(target[i], margin)
        assert status == "Solved", status
        d_ref = np.linalg.norm(ref - target[i])
        # Clarabel stops at a gap of 1e-12 (absolute and relative to the squared distance) with the rows met
        # to 1e-12: its point may be that much closer by being that much outside, so ours may be farther by
        # rounding only (4.5e-13 relative seen). The points themselves differ by up to sqrt(2 gap) relative
        # (strong convexity: |u - u*|^2 <= d(u)^2 - d(u*)^2): ~1.4e-6, 8.1e-7 seen (an interior point stops
        # short of the active rows by about that)
        assert d_ours[i] <= d_ref + 1e-11 * (1.0 + d_ref), (i, d_ours[i], d_ref)
        assert_allclose(u[i], ref, rtol=0, atol=3e-6 * (1.0 + d_ref), err_msg=f"point {i}")
        assert moved[i] == (not was_in[i] and d_ref > 1e-9 or not finite[i].all())


@pytest.mark.parametrize("margin", (0.0, 5.0, 15.0, 18.0, 19.99, 20.0))
@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_the_projection_is_idempotent_and_in_the_set_in_both_precisions(margin, dtype):
    A = AdmissibleSet(tank_hp_margin_k=margin)
    x = jnp.asarray(points(margin, n=60, seed=1), dtype)
    u, _ = A.project(x)
    assert u.dtype == dtype
    assert bool(jnp.all(A.contains(u, tol=0.0)))
    again, moved = A.project(u)
    assert np.array_equal(np.asarray(again), np.asarray(u)) and not bool(jnp.any(moved))
    u64, _ = A.project(x.astype(jnp.float64))
    # float32 rounds the inputs (up to 1e4 K far) and each sum of the closed form: eps32 * |x| * a few
    scale = 1.0 + np.max(np.abs(np.nan_to_num(np.asarray(x, np.float64), posinf=0, neginf=0)), axis=1)
    tol = 8 * float(jnp.finfo(dtype).eps) * scale
    assert np.all(np.abs(np.asarray(u, np.float64) - np.asarray(u64)) <= tol[:, None])


def test_the_projection_under_jit_and_vmap_is_the_eager_loop():
    A = AdmissibleSet(tank_hp_margin_k=18.0)
    x = jnp.asarray(points(18.0, n=10, seed=2))
    u, moved = A.project(x)
    with jax.disable_jit():  # op by op: the same numbers as the one XLA program
        u_eager, moved_eager = A.project(x)
    # the same operations; fusion may round differently
    assert_allclose(u, u_eager, rtol=1e-14, atol=1e-12)
    assert np.array_equal(np.asarray(moved), np.asarray(moved_eager))
    u_loop, moved_loop = (jnp.stack(v) for v in zip(*[A.project(xi) for xi in x]))
    for fn in (jax.vmap(A.project), jax.jit(jax.vmap(A.project))):
        u_v, moved_v = fn(x)
        assert_allclose(u_v, u_loop, rtol=1e-14, atol=1e-12)
        assert np.array_equal(np.asarray(moved_v), np.asarray(moved_loop))
    assert_allclose(u, u_loop, rtol=1e-14, atol=1e-12)
    u3, moved3 = A.project(x.reshape(4, 10, 9))  # any leading shape
    assert u3.shape == (4, 10, 9) and moved3.shape == (4, 10)
    assert_allclose(u3.reshape(-1, 9), u_loop, rtol=1e-14, atol=1e-12)


def test_the_safe_action_projects_into_the_set_for_every_margin():
    """Issue: with margin 20 the tanks went to 30 degC, below their 35 degC floor (the set was left)."""
    u, moved = AdmissibleSet(tank_hp_margin_k=20.0).project(jnp.asarray(SAFE_ACTION))
    assert_allclose(u, [20.0] * 4 + [35.0] * 4 + [55.0], rtol=0)  # the one point with sp_hp - 20 >= 35
    assert bool(moved)
    u, _ = AdmissibleSet(tank_hp_margin_k=18.0).project(jnp.asarray(SAFE_ACTION))
    # tanks 40 and supply 50 meet at t = h - 18: min (h - 50)^2 + 4 (h - 58)^2 over h <= 55 gives h = 55
    assert_allclose(u, [20.0] * 4 + [37.0] * 4 + [55.0], rtol=0)
    u, _ = AdmissibleSet().project(jnp.asarray([20.0] * 4 + [40.0] * 4 + [40.0]))
    # 4 tanks 5 K too high for a 40 degC supply: the supply rises 4 K, the tanks fall 1 K
    assert_allclose(u, [20.0] * 4 + [39.0] * 4 + [44.0], rtol=0)
    u, moved = AdmissibleSet(tank_hp_margin_k=None).project(jnp.asarray([20.0] * 4 + [40.0] * 4 + [40.0]))
    assert not bool(moved)


def test_margins_that_empty_the_set_are_refused_and_the_bound_is_the_true_one():
    assert MAX_TANK_HP_MARGIN_K == 20.0
    for margin, status in ((20.0, "Solved"), (20.5, "PrimalInfeasible")):  # Clarabel agrees on the bound
        rows = [np.eye(9)[TANK_INDICES[0]] - np.eye(9)[HP_INDEX], np.eye(9), -np.eye(9)]
        A = sp.csc_matrix(np.vstack(rows))
        b = np.concatenate([[-margin], UPPER, -LOWER])
        s = clarabel.DefaultSettings()
        s.verbose = False
        sol = clarabel.DefaultSolver(sp.csc_matrix((9, 9)), np.zeros(9), A, b, [clarabel.NonnegativeConeT(len(b))],
                                     s).solve()
        assert str(sol.status) == status
    AdmissibleSet(tank_hp_margin_k=20.0)
    AdmissibleSet(tank_hp_margin_k=np.float64(7.5))
    for bad in (20.0001, 25, -0.5, float("nan"), float("inf"), True, "5"):
        with pytest.raises(ValueError, match=r"AdmissibleSet.tank_hp_margin_k: expected None or a margin in "
                                             r"\[0, 20\] K .*the set is empty"):
            AdmissibleSet(tank_hp_margin_k=bad)
