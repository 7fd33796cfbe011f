"""RBF kernel ridge (`jbc.models.kernel_ridge`) and the standardiser against scikit-learn."""

from __future__ import annotations

import operator

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from sklearn.kernel_ridge import KernelRidge as SkKernelRidge
from sklearn.metrics.pairwise import rbf_kernel as sk_rbf_kernel
from sklearn.preprocessing import StandardScaler

from jbc.models.kernel_ridge import (
    KernelRidge,
    fit_kernel_ridge,
    kernel_matvec,
    predict,
    predict_grad,
    rbf_kernel,
)
from jbc.models.scaling import Standardizer, fit_standardizer
from tests.helpers import assert_allclose

# Against scikit-learn: both compute the same expansion ||a||^2 + ||b||^2 - 2ab and
# solve the same SPD system (cond <= N / alpha + 1 ~ 500), so LAPACK vs XLA rounding
# differences of ~1e-16 grow to ~1e-13 at most; 1e-8 leaves a wide margin.
RTOL_SK = 1e-8
# Analytic Jacobian vs autodiff of `predict`: same maths, different summation order;
# autodiff of the expansion sums terms of size |x_s| |c| that cancel to ~1e-14.
RTOL_GRAD = 1e-10

# Eager dispatch compiles each op for each new shape (slow on a busy 2-core box);
# the tests call the jitted front doors except where they compare against eager.
predict_jit = jax.jit(predict)


def features(rng: np.random.Generator, n: int) -> np.ndarray:
    """``w = (u, y)`` ``[n, 20]`` on the channels' own scales (degC, W/m2, %)."""
    sp_zone = rng.uniform(19.0, 25.0, (n, 4))
    sp_tank = rng.uniform(35.0, 50.0, (n, 4))
    sp_hp = rng.uniform(40.0, 55.0, (n, 1))
    ghi = np.maximum(rng.normal(200.0, 300.0, (n, 1)), 0.0)
    t_out = rng.uniform(2.0, 20.0, (n, 1))
    rh = rng.uniform(40.0, 95.0, (n, 1))
    t_zone = rng.uniform(17.0, 26.0, (n, 8))
    return np.concatenate([sp_zone, sp_tank, sp_hp, ghi, t_out, rh, t_zone], axis=1)


def targets(rng: np.random.Generator, w: np.ndarray, k: int) -> np.ndarray:
    """A smooth non-linear ``p_th``-like target ``[n, k]`` (kW), plus noise."""
    heat = np.maximum(w[:, :4].mean(1) - w[:, 13], 0.0) * (1.0 + 0.02 * (w[:, 8] - 40.0))
    z = [0.4 * heat + 0.01 * w[:, 4:8].mean(1) + 0.1 * rng.normal(size=len(w))]
    if k == 2:
        z.append(np.sin(w[:, 12] / 300.0) + 0.05 * (w[:, 14:].mean(1) - 21.0) ** 2)
    return np.stack(z, axis=1)


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    x = features(rng, 500)
    y = targets(rng, x, 2)
    xq = features(rng, 64)
    return x, y, xq


def sk_fit_predict(x, y, xq, gamma=0.1, alpha=1.0):
    sc = StandardScaler().fit(x)
    kr = SkKernelRidge(kernel="rbf", gamma=gamma, alpha=alpha).fit(sc.transform(x), y)
    return kr, kr.predict(sc.transform(xq))


# --- standardiser ---------------------------------------------------------------------

def test_standardizer_matches_sklearn(data):
    x = data[0].copy()
    x[:, 3] = 20.3            # constant, not exactly representable: rounding leaves var ~ 1e-30
    x[:, 5] = 1e6 + 0.1       # constant with a large offset
    x[:, 7] = 30.0 + 1e-3 * np.arange(len(x)) / len(x)  # small but genuine spread
    sc = StandardScaler().fit(x)
    s = fit_standardizer(jnp.asarray(x))
    assert isinstance(s, Standardizer)
    # the means differ by summation order only: a few hundred ulp of |x| (1e6 -> ~1e-8)
    assert_allclose(s.mean, sc.mean_, rtol=1e-13)
    assert_allclose(s.scale, sc.scale_, rtol=1e-12)
    assert s.scale[3] == 1.0 and s.scale[5] == 1.0 and s.scale[7] != 1.0
    # (x - mean) / scale inherits that error, amplified by |x| / scale (1e5 for column 7)
    cond_atol = 256 * np.finfo(np.float64).eps * np.abs(x).max(0) / sc.scale_
    err = np.abs(np.asarray(s.transform(x)) - sc.transform(x))
    assert np.all(err <= cond_atol), (err / cond_atol).max()
    err = np.abs(np.asarray(s.inverse(s.transform(x))) - x)  # a few ulp of each column's size
    assert np.all(err <= 4 * np.finfo(np.float64).eps * np.abs(x).max(0))
    # any leading shape
    assert_allclose(s.transform(x[:6].reshape(2, 3, -1)).reshape(6, -1),
                               s.transform(x[:6]), rtol=1e-15)


def test_standardizer_min_scale_and_errors():
    x = jnp.asarray([[0.0, 1.0], [1e-13, 2.0], [2e-13, 3.0]])
    assert fit_standardizer(x).scale[0] == 1.0                  # below min_scale
    assert fit_standardizer(x, min_scale=0.0).scale[0] < 1e-12  # kept when allowed
    with pytest.raises(ValueError, match="x: expected samples"):
        fit_standardizer(jnp.ones(3))
    with pytest.raises(ValueError, match="x: expected finite"):
        fit_standardizer(x.at[0, 0].set(jnp.nan))


# --- kernel and fit vs scikit-learn ---------------------------------------------------

def test_rbf_kernel_matches_sklearn(data):
    x, _, xq = data
    s = fit_standardizer(x)
    a, b = np.asarray(s.transform(xq)), np.asarray(s.transform(x))
    assert_allclose(rbf_kernel(a, b, 0.1), sk_rbf_kernel(a, b, gamma=0.1),
                               rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("k", [1, 2])
def test_fit_predict_matches_sklearn(data, k):
    x, y, xq = data
    y = y[:, :k]
    kr, z_sk = sk_fit_predict(x, y, xq)
    model = fit_kernel_ridge(x, y)
    assert isinstance(model, KernelRidge)
    assert model.dual_coef.shape == (500, k) and model.x_train.shape == (500, 20)
    assert_allclose(model.dual_coef, kr.dual_coef_, rtol=RTOL_SK,
                               atol=RTOL_SK * np.abs(kr.dual_coef_).max())
    z = predict_jit(model, xq)
    assert z.shape == (64, k) and z.dtype == jnp.float64
    assert_allclose(z, z_sk, rtol=RTOL_SK, atol=RTOL_SK * np.abs(z_sk).max())
    # training points too (the kernel's diagonal), one point, and any leading shape
    z_train_sk = kr.predict(StandardScaler().fit(x).transform(x[:50]))
    assert_allclose(predict_jit(model, x[:50]), z_train_sk, rtol=RTOL_SK,
                               atol=RTOL_SK * np.abs(z_sk).max())
    assert_allclose(predict_jit(model, xq[3]), z[3], rtol=1e-13)
    assert_allclose(predict_jit(model, xq[:6].reshape(2, 3, 20)), z[:6].reshape(2, 3, k),
                               rtol=1e-13)


def test_one_dimensional_targets_and_no_standardize(data):
    x, y, xq = data
    m1 = fit_kernel_ridge(x, y[:, 0], gamma=0.05, alpha=0.5)
    _, z_sk = sk_fit_predict(x, y[:, 0], xq, gamma=0.05, alpha=0.5)
    assert m1.dual_coef.shape == (500, 1)
    assert_allclose(predict_jit(m1, xq)[:, 0], z_sk, rtol=RTOL_SK,
                               atol=RTOL_SK * np.abs(z_sk).max())
    # without standardisation: sklearn on the raw features (kept to unit-scale data)
    xr, xqr = x[:, 14:] - 21.0, xq[:, 14:] - 21.0
    m2 = fit_kernel_ridge(xr, y, standardize=False)
    np.testing.assert_array_equal(m2.x_scaler.scale, np.ones(6))
    z2_sk = SkKernelRidge(kernel="rbf", gamma=0.1, alpha=1.0).fit(xr, y).predict(xqr)
    assert_allclose(predict_jit(m2, xqr), z2_sk, rtol=RTOL_SK,
                               atol=RTOL_SK * np.abs(z2_sk).max())


# --- gradients ------------------------------------------------------------------------

def test_kernel_matvec_derivatives_are_those_of_its_formula():
    """`kernel_matvec`'s own JVP against autodiff of ``rbf_kernel(a, b, gamma) @ c``: forward and reverse in
    every argument, and second order in the query points (the exact curvature's). Same maths, other
    summation order: agreement to ~1e-15, checked at RTOL_GRAD."""
    rng = np.random.default_rng(3)
    a, b, c = (jnp.asarray(rng.normal(size=shape)) for shape in ((5, 4), (30, 4), (30, 2)))
    gamma = jnp.asarray(0.3)

    def plain(a, b, c, gamma):
        return rbf_kernel(a, b, gamma) @ c

    args = (a, b, c, gamma)
    assert_allclose(kernel_matvec(*args), plain(*args), rtol=1e-14)
    for transform in (jax.jacfwd, jax.jacrev):
        ours = jax.jit(transform(kernel_matvec, argnums=(0, 1, 2, 3)))(*args)
        ref = jax.jit(transform(plain, argnums=(0, 1, 2, 3)))(*args)
        for name, got, want in zip("a b c gamma".split(), ours, ref, strict=True):
            assert_allclose(got, want, rtol=RTOL_GRAD, atol=RTOL_GRAD * float(jnp.max(jnp.abs(want))),
                            err_msg=f"{transform.__name__} in {name}")
    hess = jax.jit(jax.hessian(lambda a: jnp.sum(kernel_matvec(a, b, c, gamma) ** 2)))(a)
    hess_ref = jax.jit(jax.hessian(lambda a: jnp.sum(plain(a, b, c, gamma) ** 2)))(a)
    assert_allclose(hess, hess_ref, rtol=RTOL_GRAD, atol=RTOL_GRAD * float(jnp.max(jnp.abs(hess_ref))))


def test_predict_is_differentiable_in_the_model(data):
    """Gradients in the fitted ridge's arrays (fine-tuning a model for control) against central differences."""
    x, y, xq = data
    model = fit_kernel_ridge(x[:60], y[:60, :1])
    points = jnp.asarray(xq[:4])

    def loss(m):
        return jnp.sum(predict(m, points) ** 2)

    grads = jax.jit(jax.grad(loss))(model)
    rng = np.random.default_rng(4)
    for field in ("dual_coef", "x_train", "gamma"):
        value = getattr(model, field)
        direction = jnp.asarray(rng.normal(size=np.shape(value)))
        h = 1e-6 * max(1.0, float(jnp.max(jnp.abs(value))))
        up, down = (loss(model.replace(**{field: value + sign * h * direction})) for sign in (1.0, -1.0))
        fd = (up - down) / (2 * h)
        # central differences of a smooth function at h ~ 1e-6: truncation ~h^2, rounding ~eps / h ~ 1e-10
        assert_allclose(jnp.sum(getattr(grads, field) * direction), fd, rtol=1e-6, err_msg=field)

def test_predict_grad_matches_autodiff(data):
    x, y, xq = data
    k = 2  # the Jacobian covers both rows; jax.grad checks the scalar (k = 1) path on row 0
    model = fit_kernel_ridge(x, y[:, :k])
    jac = jax.jit(jax.jacfwd(predict, argnums=1))
    grad_an = jax.jit(predict_grad)
    grad0 = jax.jit(jax.grad(lambda m, p: predict(m, p)[0], argnums=1))
    for point in (xq[0], xq[1], x[7]):  # x[7] is a training point (distance ~ 0 there)
        g = grad_an(model, point)
        assert g.shape == (k, 20)
        tol = RTOL_GRAD * np.abs(g).max()
        assert_allclose(g, jac(model, point), rtol=RTOL_GRAD, atol=tol)
        assert_allclose(g[0], grad0(model, point), rtol=RTOL_GRAD, atol=tol)
    # an independent check of the formula: central differences in raw units
    p = jnp.asarray(xq[2])
    h = 1e-5 * model.x_scaler.scale
    steps = jnp.diag(h)  # [20, 20], one raw-unit step per feature
    fd = ((predict_jit(model, p + steps) - predict_jit(model, p - steps)) / (2 * h[:, None])).T
    # central differences: truncation ~ h^2 |z'''|, here ~1e-10 relative
    assert_allclose(grad_an(model, p), fd, rtol=1e-6,
                               atol=1e-8 * np.abs(fd).max())


# --- transformations ------------------------------------------------------------------

def test_jit_equals_eager(data):
    x, y, xq = data
    # fit_kernel_ridge validates, then calls its own compiled core; under an outer jit the
    # checks run at trace time and the core is inlined (jax.disable_jit runs it op by op
    # in Python and takes seconds, so the eager side here is the front door as called)
    eager = fit_kernel_ridge(x, y)
    jitted = jax.jit(fit_kernel_ridge, static_argnames="standardize")(x, y, gamma=0.1, alpha=1.0)
    for a, b in zip(jax.tree_util.tree_leaves(eager), jax.tree_util.tree_leaves(jitted)):
        # XLA fuses the jitted kernel differently: rounding differs at ~1e-15, cond ~500
        assert_allclose(a, b, rtol=1e-11, atol=1e-11 * np.abs(a).max())
    assert_allclose(predict_jit(jitted, xq), predict(eager, xq), rtol=1e-11,
                               atol=1e-13)


def test_vmap_over_datasets_equals_loop():
    rng = np.random.default_rng(1)
    xs = np.stack([features(rng, 200) for _ in range(3)])
    ys = np.stack([targets(rng, xi, 2) for xi in xs])
    xq = features(rng, 10)
    models = jax.jit(jax.vmap(fit_kernel_ridge))(xs, ys)  # jit: eager vmap dispatches op by op
    assert models.x_train.shape == (3, 200, 20) and models.gamma.shape == (3,)
    zb = jax.jit(jax.vmap(predict, in_axes=(0, None)))(models, xq)
    for i in range(3):
        mi = fit_kernel_ridge(xs[i], ys[i])
        ti = jax.tree_util.tree_map(operator.itemgetter(i), models)
        for a, b in zip(jax.tree_util.tree_leaves(mi), jax.tree_util.tree_leaves(ti)):
            assert_allclose(b, a, rtol=1e-11, atol=1e-11 * np.abs(a).max())
        assert_allclose(zb[i], predict_jit(mi, xq), rtol=1e-11, atol=1e-13)


# --- validation -----------------------------------------------------------------------

def test_bad_input_errors(data):
    x, y, _ = data
    with pytest.raises(ValueError, match=r"x: .*float64, got float32"):
        fit_kernel_ridge(x.astype(np.float32), y)
    with pytest.raises(ValueError, match=r"y: .*float64, got float32"):
        fit_kernel_ridge(x, y.astype(np.float32))
    with pytest.raises(ValueError, match=r"x: expected features of shape \[N, d\]"):
        fit_kernel_ridge(x[0], y)
    with pytest.raises(ValueError, match=r"y: expected targets"):
        fit_kernel_ridge(x, y[:-1])
    with pytest.raises(ValueError, match=r"y: expected targets"):
        fit_kernel_ridge(x, y[:, :, None])
    with pytest.raises(ValueError, match="x: expected finite"):
        fit_kernel_ridge(np.where(np.arange(20) == 3, np.nan, x), y)
    with pytest.raises(ValueError, match="y: expected finite"):
        fit_kernel_ridge(x, np.full_like(y, np.inf))
    with pytest.raises(ValueError, match="gamma"):
        fit_kernel_ridge(x, y, gamma=0.0)
    with pytest.raises(ValueError, match="alpha"):
        fit_kernel_ridge(x, y, alpha=-1.0)
    model = fit_kernel_ridge(x[:20], y[:20])
    with pytest.raises(ValueError, match=r"x: expected features of shape \[\.\.\., 20\]"):
        predict(model, x[:3, :12])
    with pytest.raises(ValueError, match=r"x: expected one point"):
        predict_grad(model, x[:3])
    # dtype is checked at trace time too: float32 never reaches the solve
    with pytest.raises(ValueError, match="float64"):
        jax.jit(fit_kernel_ridge)(jnp.asarray(x, jnp.float32), y)


def test_centred_targets_match_sklearn_on_centred_targets_and_decay_to_the_mean(data):
    x, y, xq = data
    model = fit_kernel_ridge(jnp.asarray(x), jnp.asarray(y), mean="constant")
    mean = y.mean(axis=0)
    _, ref = sk_fit_predict(x, y - mean, xq)
    # the same Cholesky solve as the uncentred case (see the tolerance of the sklearn test above)
    assert_allclose(predict(model, jnp.asarray(xq)), ref + mean, rtol=1e-9, atol=1e-9)
    assert_allclose(model.offset, mean, rtol=1e-12)
    far = jnp.asarray(x[:1] + 1e3)  # far from every centre: the kernel vanishes
    assert_allclose(predict(model, far)[0], mean, rtol=1e-12)
    assert_allclose(predict(fit_kernel_ridge(jnp.asarray(x), jnp.asarray(y)), far)[0], 0.0, atol=1e-12)


def test_linear_mean_matches_sklearn_ridge_then_kernel_ridge_and_follows_the_trend_far_away(data):
    from sklearn.linear_model import Ridge

    x, y, xq = data
    model = fit_kernel_ridge(jnp.asarray(x), jnp.asarray(y), mean="linear")
    sc = StandardScaler().fit(x)
    lin = Ridge(alpha=1.0).fit(sc.transform(x), y)  # unpenalised intercept, penalty alpha on the slopes
    _, ref = sk_fit_predict(x, y - lin.predict(sc.transform(x)), xq)
    # the linear solve is a (d+1) x (d+1) normal-equation system with a condition number of about
    # N (standardised features): its error is far below the kernel solve's (see the sklearn test)
    assert_allclose(model.offset, lin.intercept_, rtol=1e-9)
    assert_allclose(model.coef, lin.coef_.T, rtol=1e-8, atol=1e-10)
    assert_allclose(predict(model, jnp.asarray(xq)), ref + lin.predict(sc.transform(xq)), rtol=1e-9, atol=1e-9)
    far = x[:1] + 1e3  # the kernel vanishes: the prediction is the linear trend
    assert_allclose(predict(model, jnp.asarray(far)), lin.predict(sc.transform(far)), rtol=1e-9)
    grad = predict_grad(model, jnp.asarray(xq[0]))
    assert_allclose(grad, jax.jacfwd(lambda q: predict(model, q))(jnp.asarray(xq[0])), rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="mean: expected one of"):
        fit_kernel_ridge(jnp.asarray(x), jnp.asarray(y), mean="centred")
