"""The closed-loop runner: both paths agree, checkpoints resume exactly, failures are data."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from jbc import signals
from jbc.control import runner as runner_mod
from jbc.constraints import SAFE_ACTION, AdmissibleSet
from jbc.control.protocol import Status, StepInfo
from jbc.control.rule_based import RULE_BASED, open_loop_controls, rule_based
from jbc.control.runner import run_closed_loop
from jbc.sims import plant
from jbc.sims.weather import synthetic_weather
from tests.helpers import assert_allclose

N = 12      # recorded blocks: 3 hours
WARM = 3
EVERY = 4   # one chunk length for every scan test, so it compiles once


@pytest.fixture(scope="module")
def setup():
    weather = synthetic_weather("barcelona", seed=0).resample(plant.PLANT_STEP_S).between("02-01", "02-02")
    params = plant.default_params()
    return params, plant.make_drivers(params, weather)


class PythonRB:
    """A non-jittable controller (plain Python) that can be told to fail."""

    name = "python RB"
    horizon = 2
    jittable = False

    def __init__(self, fail_at=(), bad_tanks_at=()):
        self.fail_at, self.bad_tanks_at = set(fail_at), set(bad_tanks_at)
        self.calls = 0

    def init(self):
        return jnp.asarray(0)

    def act(self, state, obs, forecast):
        k = self.calls
        self.calls += 1
        assert forecast.values.shape == (2, 5)
        if k in self.fail_at:
            raise RuntimeError("solver exploded")
        u, _, _ = RULE_BASED["rb20"].act((), obs, forecast)
        if k in self.bad_tanks_at:
            u = u.at[4:8].set(50.0)  # above sp_hp - 5 whatever the curve says
        return u, state + 1, StepInfo(iterations=jnp.asarray(k, jnp.int32))


def test_scan_and_python_paths_agree(setup):
    params, drivers = setup
    a = run_closed_loop(RULE_BASED["rb20"], params, drivers, n_blocks=N, warmup_blocks=WARM, checkpoint_every=EVERY)
    b = run_closed_loop(RULE_BASED["rb20"], params, drivers, n_blocks=N, warmup_blocks=WARM, checkpoint_every=EVERY,
                        use_scan=False)
    plant_cols = len(plant.PLANT_CHANNELS)
    # the same jitted plant block under jit-in-scan and jit alone: equal to rounding
    assert_allclose(a.trajectory.values[:, :plant_cols], b.trajectory.values[:, :plant_cols], rtol=1e-12, atol=1e-10)
    assert a.trajectory.n_steps == N and a.trajectory.step_s == 900.0
    # the first recorded block ends WARM + 2 blocks after the drivers' first 3-minute step begins
    assert a.trajectory.start_s == drivers.start_s - plant.PLANT_STEP_S + (WARM + 2) * 900.0
    assert a.trajectory.channels[-5:] == runner_mod.RUN_CHANNELS


def test_rb_controls_follow_the_curve(setup):
    params, drivers = setup
    tr = run_closed_loop(rule_based(19.5), params, drivers, n_blocks=N, checkpoint_every=EVERY).trajectory
    assert_allclose(tr["sp_zone_3"], 19.5)
    # sp_hp of block k is the curve of t_out at the end of block k-1
    t_prev = np.asarray(tr["t_out"])[:-1]
    assert_allclose(np.asarray(tr["sp_hp"])[1:], np.clip(55 - 0.75 * t_prev, 40, 55), rtol=1e-12)


def test_open_loop_controls_equal_the_closed_loop(setup):
    params, drivers = setup
    res = run_closed_loop(RULE_BASED["rb21"], params, drivers, n_blocks=N, warmup_blocks=WARM,
                          admissible=AdmissibleSet(tank_hp_margin_k=None), checkpoint_every=EVERY)
    u = open_loop_controls(RULE_BASED["rb21"], drivers.t_out, plant.SUBSTEPS)
    assert u.shape == (drivers.n_steps // plant.SUBSTEPS, 9)
    rec = slice(1 + WARM, 1 + WARM + N)  # block 0 is the runner's bootstrap
    assert_allclose(np.asarray(res.trajectory.values[:, :9]), np.asarray(u[rec]), rtol=1e-12)


def test_checkpoint_resume_is_identical(setup, tmp_path, monkeypatch):
    params, drivers = setup
    ref = run_closed_loop(RULE_BASED["rb21"], params, drivers, n_blocks=N, warmup_blocks=WARM,
                          checkpoint_every=EVERY)
    path = tmp_path / "run.h5"
    real_save = runner_mod._save_checkpoint
    saves = []

    def crash_after_second(*args, **kwargs):
        real_save(*args, **kwargs)
        saves.append(1)
        if len(saves) == 2:
            raise KeyboardInterrupt  # the run is killed right after a checkpoint

    monkeypatch.setattr(runner_mod, "_save_checkpoint", crash_after_second)
    with pytest.raises(KeyboardInterrupt):
        run_closed_loop(RULE_BASED["rb21"], params, drivers, n_blocks=N, warmup_blocks=WARM,
                        checkpoint_every=EVERY, checkpoint=path)
    monkeypatch.setattr(runner_mod, "_save_checkpoint", real_save)
    resumed = run_closed_loop(RULE_BASED["rb21"], params, drivers, n_blocks=N, warmup_blocks=WARM,
                              checkpoint_every=EVERY, checkpoint=path)
    plant_cols = len(plant.PLANT_CHANNELS)
    assert_allclose(resumed.trajectory.values[:, :plant_cols], ref.trajectory.values[:, :plant_cols], rtol=0, atol=0)
    # a finished checkpoint is a result: loading it runs nothing and gives the same numbers
    again = run_closed_loop(RULE_BASED["rb21"], params, drivers, n_blocks=N, warmup_blocks=WARM,
                            checkpoint_every=EVERY, checkpoint=path)
    assert_allclose(again.trajectory.values, resumed.trajectory.values, rtol=0, atol=0)
    with pytest.raises(ValueError, match="written by a different run"):
        run_closed_loop(RULE_BASED["rb19"], params, drivers, n_blocks=N, warmup_blocks=WARM,
                        checkpoint_every=EVERY, checkpoint=path)


def test_python_controller_failures_and_projection(setup):
    params, drivers = setup
    ctrl = PythonRB(fail_at={1 + WARM, 3 + WARM}, bad_tanks_at={5 + WARM, 6 + WARM})
    res = run_closed_loop(ctrl, params, drivers, n_blocks=N, warmup_blocks=WARM, checkpoint_every=EVERY)
    tr = res.trajectory
    status = np.asarray(tr["status"])
    assert list(np.flatnonzero(status == Status.ERROR)) == [1, 3]
    assert res.n_fallback == 2
    # a raising controller gets the safe action
    u1 = np.asarray(tr.array(signals.CONTROLS))[1]
    assert_allclose(u1, SAFE_ACTION)
    # tank setpoints above sp_hp - 5 are lowered to it, and counted
    projected = np.asarray(tr["projected"])
    assert res.n_projected == int(projected.sum()) and projected[5] == 1 and projected[6] == 1
    u = np.asarray(tr.array(signals.CONTROLS))
    assert np.all(u[:, 4:8] <= u[:, 8:9] - 5 + 1e-9)
    assert np.all(np.asarray(tr["solve_time_s"]) > 0)


def test_ranges_only_admissible_set_keeps_rb_tanks(setup):
    u = jnp.asarray([20.0] * 4 + [40.0] * 4 + [40.0])
    proj, moved = AdmissibleSet().project(u)
    assert bool(moved) and float(proj[4]) == 35.0
    proj, moved = AdmissibleSet(tank_hp_margin_k=None).project(u)
    assert not bool(moved)
    proj, moved = AdmissibleSet().project(u.at[0].set(jnp.nan))
    assert bool(moved) and np.all(np.isfinite(np.asarray(proj)))


def test_bad_arguments(setup):
    params, drivers = setup
    with pytest.raises(ValueError, match="n_blocks must be >= 1"):
        run_closed_loop(RULE_BASED["rb20"], params, drivers, n_blocks=0)
    with pytest.raises(ValueError, match="drivers cover"):
        run_closed_loop(RULE_BASED["rb20"], params, drivers, n_blocks=10_000)
