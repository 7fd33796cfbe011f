"""Closed-loop re-identification: closed-loop samples join the LSS-NL ridge's training set."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from jbc import signals
from jbc.experiments.identification import closed_loop_samples, refit_ridge
from jbc.models import kernel_ridge as kr
from jbc.models.lss_nl import fit_lss_nl, training_arrays
from jbc.signals import Trajectory
from tests.helpers import assert_allclose

NAMES = signals.MODEL_INPUTS + signals.OUTPUTS + signals.NONLINEAR


def _trajectory(rng, n, shift=0.0) -> Trajectory:
    u = rng.normal(size=(n, len(signals.MODEL_INPUTS))) + shift
    y = 20.0 + np.cumsum(rng.normal(scale=0.05, size=(n, len(signals.OUTPUTS))), axis=0)
    z = 1.0 + np.tanh(u[:, :1]) + 0.1 * (y[:, :1] - 20.0)
    return Trajectory.from_columns(dict(zip(NAMES, np.concatenate([u, y, z], axis=1).T)), start_s=1.4832e9,
                                   step_s=900.0)


@pytest.fixture(scope="module")
def fitted():
    rng = np.random.default_rng(0)
    training = _trajectory(rng, 400)
    model, _ = fit_lss_nl(training, order=4, block_rows=10)
    return model, training


def test_added_samples_refit_the_ridge_only(fitted, tmp_path):
    """The refitted ridge is the ridge of the pooled samples (scikit-learn's semantics: `fit_kernel_ridge`), the
    linear model is unchanged, and the power model now fits where the added data lie (shifted inputs, far from
    the multisine's)."""
    model, training = fitted
    rng = np.random.default_rng(1)
    added = [_trajectory(rng, 120, shift=3.0), _trajectory(rng, 80, shift=-3.0)]
    paths = []
    for i, traj in enumerate(added):
        paths.append(tmp_path / f"run{i}.h5")
        traj.to_hdf5(paths[-1])
    sets, records = closed_loop_samples(paths)
    assert [r["samples"] for r in records] == [120, 80]
    for (u, _, _), traj in zip(sets, added):  # one sequence per file
        assert_allclose(u, np.asarray(traj.array(signals.MODEL_INPUTS)), rtol=0, atol=0)
    samples = [np.concatenate(group) for group in zip(*sets)]  # pooled

    refit = refit_ridge(model, training_arrays(training), *sets, gamma=0.1, alpha=1.0)
    u0, y0, z0 = training_arrays(training)
    w = np.concatenate([np.concatenate([u0, y0], axis=1), np.concatenate(samples[:2], axis=1)])
    expected = kr.fit_kernel_ridge(w, np.concatenate([z0, samples[2]]), gamma=0.1, alpha=1.0)
    assert refit.ridge.x_train.shape == (600, 20)
    assert_allclose(refit.ridge.dual_coef, expected.dual_coef, rtol=1e-10, atol=1e-12)  # the same computation
    for name in "ABCDK":
        assert_allclose(getattr(refit.linear, name), getattr(model.linear, name), rtol=0, atol=0)

    w_added = np.concatenate(samples[:2], axis=1)
    before = np.abs(np.asarray(kr.predict(model.ridge, w_added)) - samples[2]).mean()
    after = np.abs(np.asarray(kr.predict(refit.ridge, w_added)) - samples[2]).mean()
    assert after < 0.5 * before, (before, after)


def test_bad_added_files_are_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match="--add-data: no such file"):
        closed_loop_samples([tmp_path / "missing.h5"])
    empty = tmp_path / "empty.h5"
    with h5py.File(empty, "w") as f:
        f.attrs["x"] = 1
    with pytest.raises(ValueError, match="holds no closed-loop trajectory"):
        closed_loop_samples([empty])
    rng = np.random.default_rng(2)
    partial = tmp_path / "partial.h5"
    _trajectory(rng, 10).select(signals.MODEL_INPUTS).to_hdf5(partial)
    with pytest.raises(ValueError, match="lacks the model's channels"):
        closed_loop_samples([partial])
    with pytest.raises(ValueError, match="at least one"):
        closed_loop_samples([])
