"""N4SID (`jbc.models.n4sid`) against known systems, the `nfoursid` package and JAX transformations.

Shapes are shared between tests so that each compiles once: ``(T=2000, m=2, p=3,
order 6, block_rows 10)`` for the noise-free and reference tests, ``(T=1000 or
16000, m=2, p=2, order 4, block_rows 8)`` for the noisy, transformation and
stability tests.
"""

from __future__ import annotations

import sys
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from jbc.models import LinearStateSpace, N4sidInfo, n4sid, simulate
from tests.helpers import assert_allclose, unordered_lapack_calls

n4sid_module = sys.modules["jbc.models.n4sid"]  # the package re-exports the function under the same name


def stable_system(rng: np.random.Generator, eigenvalues, m: int, p: int):
    """``(A, B, C, D)`` with the given eigenvalues (conjugate pairs as consecutive entries)."""
    n = len(eigenvalues)
    A0, k = np.zeros((n, n)), 0
    while k < n:
        lam = complex(eigenvalues[k])
        if lam.imag == 0:
            A0[k, k] = lam.real
            k += 1
        else:
            A0[k:k + 2, k:k + 2] = [[lam.real, -lam.imag], [lam.imag, lam.real]]
            k += 2
    V = rng.normal(size=(n, n)) + 2 * np.eye(n)  # a random, well-conditioned basis
    A = V @ A0 @ np.linalg.inv(V)
    return A, rng.normal(size=(n, m)), rng.normal(size=(p, n)), rng.normal(size=(p, m))


def innovation_data(A, B, C, D, K, u, e):
    """``y`` of ``x+ = A x + B u + K e``, ``y = C x + D u + e`` from ``x = 0`` (a plain NumPy loop)."""
    x, y = np.zeros(A.shape[0]), np.empty((u.shape[0], C.shape[0]))
    for k in range(u.shape[0]):
        y[k] = C @ x + D @ u[k] + e[k]
        x = A @ x + B @ u[k] + K @ e[k]
    return y


def eigenvalue_error(A_true, A_est) -> float:
    """Largest distance between eigenvalues, matched one-to-one (the "sorted" comparison, robust for pairs).

    ``A_true`` is a matrix ``[n, n]`` or its eigenvalues ``[n]``.
    """
    A_true = np.asarray(A_true)
    e1 = np.linalg.eigvals(A_true) if A_true.ndim == 2 else A_true
    e2 = np.linalg.eigvals(np.asarray(A_est))
    dist = np.abs(e1[:, None] - e2[None, :])
    rows, cols = linear_sum_assignment(dist)
    return float(dist[rows, cols].max())


def markov(A, B, C, D, k: int = 6) -> np.ndarray:
    """Basis-free impulse response ``[D, CB, CAB, ...]`` ``[k, p, m]``."""
    A, B, C, D = (np.asarray(f) for f in (A, B, C, D))
    out, AkB = [D], B
    for _ in range(k - 1):
        out.append(C @ AkB)
        AkB = A @ AkB
    return np.array(out)


def r2(y_hat, y) -> np.ndarray:
    return 1.0 - np.sum((y_hat - y) ** 2, axis=0) / np.sum((y - y.mean(axis=0)) ** 2, axis=0)


EIG_6 = [0.9, 0.7 + 0.4j, 0.7 - 0.4j, -0.6, 0.2 + 0.7j, 0.2 - 0.7j]
EIG_4 = [0.85, 0.5 + 0.5j, 0.5 - 0.5j, -0.6]


@pytest.fixture(scope="module")
def noise_free():
    """Order-6 system, 2 inputs, 3 outputs, white-noise input, T = 2000, no noise; and a validation input."""
    rng = np.random.default_rng(0)
    A, B, C, D = stable_system(rng, EIG_6, 2, 3)
    u, u_val = rng.normal(size=(2000, 2)), rng.normal(size=(500, 2))
    zero = np.zeros((2000, 3))
    no_k = np.zeros((6, 3))
    return {"A": A, "B": B, "C": C, "D": D, "u": u, "y": innovation_data(A, B, C, D, no_k, u, zero),
            "u_val": u_val, "y_val": innovation_data(A, B, C, D, no_k, u_val, zero[:500])}


def fit(u, y, order):
    return n4sid(u, y, order=order, block_rows=10 if order == 6 else 8)


def test_recovers_a_noise_free_system(noise_free):
    d = noise_free
    model, info = fit(d["u"], d["y"], 6)
    assert isinstance(model, LinearStateSpace) and isinstance(info, N4sidInfo)
    assert model.validate() is model
    assert eigenvalue_error(d["A"], model.A) < 1e-6
    # the impulse response is basis-free: exact data give it to rounding (~1e-14 measured)
    assert_allclose(markov(model.A, model.B, model.C, model.D), markov(d["A"], d["B"], d["C"], d["D"]),
                    rtol=1e-8, atol=1e-8)
    sv = np.asarray(info.singular_values)
    assert sv.shape == (3 * 10,) and sv[6] < 1e-9 * sv[5]  # the order shows as a gap
    assert not bool(info.stabilized)
    assert_allclose(info.spectral_radius, 0.9, rtol=1e-8)


def test_agrees_with_nfoursid(noise_free):
    pd = pytest.importorskip("pandas")
    nfoursid = pytest.importorskip("nfoursid.nfoursid")
    d = noise_free
    rng = np.random.default_rng(1)
    K_true = 0.3 * rng.normal(size=(6, 3))
    while np.max(np.abs(np.linalg.eigvals(d["A"] - K_true @ d["C"]))) > 0.95:
        K_true *= 0.7
    y_noisy = innovation_data(d["A"], d["B"], d["C"], d["D"], K_true, d["u"], 0.05 * rng.normal(size=(2000, 3)))
    zero = jnp.zeros(6)
    scale = np.std(d["y_val"])
    for y, tol in ((d["y"], 1e-8), (y_noisy, 1e-2)):
        # nfoursid (PO-MOESP, NumPy) at the same order; both models simulated from x = 0 (basis-free)
        frame = pd.DataFrame(np.hstack([d["u"], y]), columns=["u0", "u1", "y0", "y1", "y2"])
        ref = nfoursid.NFourSID(frame, output_columns=["y0", "y1", "y2"], input_columns=["u0", "u1"],
                                num_block_rows=10)
        ref.subspace_identification()
        ss, _ = ref.system_identification(rank=6)
        model, _ = fit(d["u"], y, 6)
        ref_model = LinearStateSpace(*map(jnp.asarray, (ss.a, ss.b, ss.c, ss.d, np.zeros((6, 3)))))
        y_ours = np.asarray(simulate(model, zero, jnp.asarray(d["u_val"])))
        y_ref = np.asarray(simulate(ref_model, zero, jnp.asarray(d["u_val"])))
        assert np.all(r2(y_ours, d["y_val"]) > 0.99) and np.all(r2(y_ref, d["y_val"]) > 0.99)
        # noise-free: both are exact for a true order-6 system, so they differ by rounding amplified
        # by the conditioning of the Hankel blocks (1.3e-14 of std(y) measured): 1e-8.
        # 5 % innovation noise: both are consistent, each off by O(sigma_e / sqrt(T)) in a different
        # way (5.5e-5 of std(y) measured): 1e-2.
        assert np.max(np.abs(y_ours - y_ref)) < tol * scale


def test_consistent_under_innovation_noise():
    errors = {}
    for T in (1000, 16000):
        errs = []
        for seed in range(3):
            rng = np.random.default_rng(10 + seed)
            A, B, C, D = stable_system(rng, EIG_4, 2, 2)
            K = 0.5 * rng.normal(size=(4, 2))
            while np.max(np.abs(np.linalg.eigvals(A - K @ C))) > 0.95:
                K *= 0.7
            u, e = rng.normal(size=(T, 2)), 0.3 * rng.normal(size=(T, 2))
            y = innovation_data(A, B, C, D, K, u, e)
            model, info = fit(u, y, 4)
            errs.append(eigenvalue_error(A, model.A))
            if T == 16000:
                # K: the basis-free noise impulse response C A^k K, and the innovation variance. K's bias
                # falls as rho(A - K C)^block_rows (0.90-0.93 here): 0.023-0.034 measured at 15 block rows.
                model, info = n4sid(u, y, order=4, block_rows=15)
                assert_allclose(markov(model.A, model.K, model.C, np.eye(2), 4), markov(A, K, C, np.eye(2), 4),
                                rtol=0, atol=0.06)
                assert_allclose(np.diag(np.asarray(info.R)), 0.09, rtol=0.2)  # ~ var(e) = 0.3^2
        errors[T] = float(np.mean(errs))
    assert errors[16000] < 0.5 * errors[1000]
    assert errors[16000] < 0.01  # 0.0029 measured (0.017 at T = 1000)


def _noisy_batch(n_sets: int = 3, T: int = 1000):
    rng = np.random.default_rng(20)
    A, B, C, D = stable_system(rng, EIG_4, 2, 2)
    K = 0.2 * rng.normal(size=(4, 2))
    us = rng.normal(size=(n_sets, T, 2))
    ys = np.stack([innovation_data(A, B, C, D, K, u, 0.1 * rng.normal(size=(T, 2))) for u in us])
    return us, ys


def test_jit_vmap_equals_a_loop():
    us, ys = _noisy_batch()
    batched = jax.jit(jax.vmap(partial(n4sid, order=4, block_rows=8)))(jnp.asarray(us), jnp.asarray(ys))
    assert batched[0].A.shape == (3, 4, 4) and batched[1].stabilized.shape == (3,)
    for k in range(3):
        single = fit(us[k], ys[k], 4)
        for a, b in zip(jax.tree_util.tree_leaves(batched), jax.tree_util.tree_leaves(single)):
            # the same LAPACK kernels per instance; batching only reorders a few reductions
            assert_allclose(np.asarray(a[k], float), np.asarray(b, float), rtol=1e-9, atol=1e-11)


@pytest.mark.parametrize("stabilize", [True, False])
def test_vmapped_n4sid_runs_one_lapack_call_at_a_time(stabilize):
    # unordered batched LAPACK calls deadlock XLA's CPU runtime (`jbc._lapack`)
    run = jax.jit(jax.vmap(partial(n4sid, order=4, block_rows=8, stabilize=stabilize)))
    assert unordered_lapack_calls(run.lower(jnp.zeros((3, 200, 2)), jnp.zeros((3, 200, 3))).compile().as_text()) == []


@pytest.mark.slow
def test_eager_equals_jit():
    us, ys = _noisy_batch(1)
    jitted = fit(us[0], ys[0], 4)
    with jax.disable_jit():  # op by op: compiles every primitive for these shapes (~20 s here)
        eager = fit(us[0], ys[0], 4)
    for a, b in zip(jax.tree_util.tree_leaves(eager), jax.tree_util.tree_leaves(jitted)):
        assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-9, atol=1e-11)


def test_stabilizes_an_unstable_estimate():
    # an open-loop unstable system (one real mode at 1.005), noise-free: the least-squares A is
    # unstable too, and the returned one has that mode reflected to 1/1.005, the others kept
    rng = np.random.default_rng(30)
    A, B, C, D = stable_system(rng, [1.005, 0.5 + 0.3j, 0.5 - 0.3j, -0.6], 2, 2)
    u = rng.normal(size=(1000, 2))
    model, info = fit(u, innovation_data(A, B, C, D, np.zeros((4, 2)), u, np.zeros((1000, 2))), 4)
    assert bool(info.stabilized)
    assert_allclose(info.spectral_radius_before, 1.005, rtol=1e-8)
    rho = np.max(np.abs(np.linalg.eigvals(np.asarray(model.A))))
    assert rho < 1.0
    assert_allclose(info.spectral_radius, rho, rtol=1e-12)
    assert eigenvalue_error([1 / 1.005, 0.5 + 0.3j, 0.5 - 0.3j, -0.6], model.A) < 1e-6
    assert np.max(np.abs(np.linalg.eigvals(np.asarray(model.A - model.K @ model.C)))) < 1.0


@pytest.mark.parametrize("A, expected", [
    (np.diag([1.0, 0.5]), [0.999, 0.5]),  # marginal: pulled in to 0.999
    (np.array([[1.2, 0.0], [0.3, -0.4]]), [1 / 1.2, -0.4]),  # unstable: reflected
    (np.array([[1.1, 1.0], [0.0, 1.1]]), None),  # defective: eigenvectors useless, scaling takes over
])
def test_stabilized_a_moves_only_the_unstable_modes(A, expected):
    rho = np.max(np.abs(np.linalg.eigvals(A)))
    A_s = np.asarray(n4sid_module._stabilized_a(jnp.asarray(A), jnp.asarray(rho)))
    lam = np.linalg.eigvals(A_s)
    assert np.all(np.isfinite(A_s)) and np.max(np.abs(lam)) < 1.0
    if expected is not None:
        assert_allclose(np.sort(lam.real), np.sort(expected), rtol=1e-9, atol=1e-12)


def test_refuses_bad_input():
    rng = np.random.default_rng(40)
    u, y = rng.normal(size=(1000, 2)), rng.normal(size=(1000, 2))
    with pytest.raises(ValueError, match=r"u must be float64.*float32"):
        n4sid(u.astype(np.float32), y, order=4, block_rows=8)
    with pytest.raises(ValueError, match=r"y must be float64.*float32"):
        n4sid(u, jnp.asarray(y, jnp.float32), order=4, block_rows=8)
    with pytest.raises(ValueError, match=r"y: expected shape \[T, p\] = \[1000, p\]"):
        n4sid(u, y[:999], order=4, block_rows=8)
    with pytest.raises(ValueError, match=r"u: expected shape \[T, m\]"):
        n4sid(u[:, 0], y, order=4, block_rows=8)
    with pytest.raises(ValueError, match=r"expected T > 2 \* block_rows \+ order \+ m = 22"):
        n4sid(u[:22], y[:22], order=4, block_rows=8)
    with pytest.raises(ValueError, match=r"order: expected an integer in \[1, p \* \(block_rows - 1\)\]"):
        n4sid(u, y, order=15, block_rows=8)
    with pytest.raises(ValueError, match=r"block_rows: expected an integer >= 2"):
        n4sid(u, y, order=1, block_rows=1)
    with pytest.raises(ValueError, match=r"u: expected finite values"):
        n4sid(np.where(np.arange(1000)[:, None] == 3, np.nan, u), y, order=4, block_rows=8)
