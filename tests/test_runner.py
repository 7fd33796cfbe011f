"""The closed-loop runner: both paths agree, any plant of the protocol, checkpoints resume exactly (by replay
where the plant cannot save its state), failures are data."""

from __future__ import annotations

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbc import signals
from jbc.control import runner as runner_mod
from jbc.constraints import SAFE_ACTION, AdmissibleSet
from jbc.control.protocol import Status, StepInfo
from jbc.control.rule_based import RULE_BASED, open_loop_controls, rule_based
from jbc.control.runner import rollout, run_closed_loop
from jbc.sims import plant
from jbc.sims.interface import Plant
from jbc.sims.weather import synthetic_weather
from tests.helpers import assert_allclose

N = 12      # recorded blocks: 3 hours
WARM = 3
EVERY = 4   # one chunk length for every scan test, so it compiles once; the last chunk (3 of WARM + N = 15 blocks) runs
            # the same program with its fourth block skipped, which the paths-agree test checks against Python


START = "02-01 01:00"  # the first recorded block; WARM blocks and the plant's own warm-up block come before


@pytest.fixture(scope="module")
def setup():
    weather = synthetic_weather("barcelona", seed=0).between("02-01", "02-02")
    return plant.JaxPlant(), weather


def run(controller, setup, *, on=None, **kwargs):
    """`run_closed_loop` of the module's set-up on the JAX plant (or the plant ``on``)."""
    jax_plant, weather = setup
    options = dict(start=START, n_blocks=N, warmup_blocks=WARM, checkpoint_every=EVERY) | kwargs
    return run_closed_loop(controller, jax_plant if on is None else on, weather, **options)


_jax_advance = jax.jit(plant.JaxPlant.advance)


class PythonPlant:
    """The JAX plant behind a plain-Python door: not jittable, not resumable (as EnergyPlus)."""

    name = "Python plant"
    channels = recorded_channels = plant.PLANT_CHANNELS
    control_step_s, plant_step_s = plant.CONTROL_STEP_S, plant.PLANT_STEP_S
    jittable = resumable = False

    def __init__(self):
        self.inner = plant.JaxPlant()

    def reset(self, weather, start_s, n_blocks, *, horizon=0, u_warmup=None):
        return self.inner.reset(weather, start_s, n_blocks, horizon=horizon, u_warmup=u_warmup)

    def advance(self, inputs, state, u_c, block):
        state, values = _jax_advance(self.inner, inputs, state, jnp.asarray(u_c), block)
        return state, np.asarray(values)

    def simulate(self, u_c, weather, start_s, *, warmup_days=7, progress=False):
        return self.inner.simulate(u_c, weather, start_s, warmup_days=warmup_days, progress=progress)

    def metadata(self):
        return {"plant": "python"}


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


def test_scan_python_and_python_plant_paths_agree(setup):
    a = run(RULE_BASED["rb20"], setup)
    b = run(RULE_BASED["rb20"], setup, use_scan=False)
    c = run(RULE_BASED["rb20"], setup, on=PythonPlant())
    plant_cols = len(plant.PLANT_CHANNELS)
    # the same plant block under jit-in-scan, jit alone and eagerly: equal to rounding
    assert_allclose(a.trajectory.values[:, :plant_cols], b.trajectory.values[:, :plant_cols], rtol=1e-12, atol=1e-10)
    assert_allclose(a.trajectory.values[:, :plant_cols], c.trajectory.values[:, :plant_cols], rtol=1e-12, atol=1e-10)
    assert a.trajectory.n_steps == N and a.trajectory.step_s == 900.0
    # the first recorded block ends 15 minutes after START
    assert str(a.trajectory.datetimes()[0]) == "2017-02-01T01:15:00"
    assert a.trajectory.channels[-len(runner_mod.RUN_CHANNELS):] == runner_mod.RUN_CHANNELS
    assert isinstance(setup[0], Plant) and isinstance(PythonPlant(), Plant)


def test_rollout_is_the_scan_jits_and_differentiates(setup):
    """`rollout` is the runner's scan, under ``jit``, and ``grad`` goes through the controller and the plant:
    d mean(p_th) / d (curve offset, slope) against central differences (steps of 1e-6: no thermostat or
    compressor switch moves, so the KPI is smooth there; loosened to 1e-5 relative for the differences'
    O(eps^2) truncation and round-off)."""
    from jbc.control.rule_based import HeatingCurve, RuleBased

    jax_plant, weather = setup
    rb20 = RULE_BASED["rb20"]
    ref = run(rb20, setup, warmup_blocks=0)
    episode = jax_plant.reset(weather, ref.trajectory.start_s - 900.0, N)
    p_th = plant.PLANT_CHANNELS.index("p_th")

    def mean_p_th(theta):
        ctl = RuleBased(zone_setpoint_c=rb20.zone_setpoint_c, curve=HeatingCurve(offset_c=theta[0], slope=theta[1]))
        _, values, info = rollout(ctl, jax_plant, episode, N)
        return jnp.mean(values[:, p_th]), (values, info)

    theta = jnp.array([rb20.curve.offset_c, rb20.curve.slope])
    f = jax.jit(mean_p_th)
    _, (values, info) = f(theta)  # RB 20 itself
    assert values.shape == (N, len(plant.PLANT_CHANNELS)) and info.shape == (N, len(runner_mod.RUN_CHANNELS))
    assert_allclose(values, ref.trajectory.values[:, :len(plant.PLANT_CHANNELS)], rtol=1e-12, atol=1e-10)
    g, _ = jax.grad(mean_p_th, has_aux=True)(theta)
    eps = 1e-6
    fd = np.array([(f(theta.at[i].add(eps))[0] - f(theta.at[i].add(-eps))[0]) / (2 * eps) for i in range(2)])
    assert np.all(np.abs(np.asarray(g)) > 1e-4)
    assert_allclose(g, fd, rtol=1e-5, atol=1e-8)


def _crash_after_checkpoints(monkeypatch, n):
    """Make the run raise KeyboardInterrupt right after its n-th checkpoint, as a killed run; undo with the return."""
    real_save = runner_mod._save_checkpoint
    saves = []

    def crash(*args, **kwargs):
        real_save(*args, **kwargs)
        saves.append(1)
        if len(saves) == n:
            raise KeyboardInterrupt

    monkeypatch.setattr(runner_mod, "_save_checkpoint", crash)
    return lambda: monkeypatch.setattr(runner_mod, "_save_checkpoint", real_save)


def test_a_plant_that_cannot_resume_replays_its_checkpoint(setup, tmp_path, monkeypatch):
    """A plant whose state cannot be saved (as EnergyPlus') resumes by replaying the recorded actions."""
    rb = RULE_BASED["rb21"]
    ref = run(rb, setup, on=PythonPlant())
    path = tmp_path / "x.h5"
    undo = _crash_after_checkpoints(monkeypatch, 2)
    with pytest.raises(KeyboardInterrupt):
        run(rb, setup, on=PythonPlant(), checkpoint=path)
    undo()
    calls = []
    replaying = PythonPlant()
    real_advance = replaying.advance
    replaying.advance = lambda *a: calls.append(a[-1]) or real_advance(*a)
    resumed = run(rb, setup, on=replaying, checkpoint=path)
    total = N + WARM
    assert calls == list(range(2 * EVERY)) + list(range(2 * EVERY, total))  # replayed, then run
    plant_cols = len(plant.PLANT_CHANNELS)
    assert_allclose(resumed.trajectory.values[:, :plant_cols], ref.trajectory.values[:, :plant_cols], rtol=0, atol=0)
    # a plant that does not repeat the recorded blocks is refused, naming the block and channel
    undo = _crash_after_checkpoints(monkeypatch, 1)
    with pytest.raises(KeyboardInterrupt):
        run(rb, setup, on=PythonPlant(), checkpoint=tmp_path / "y.h5")
    undo()
    other = PythonPlant()  # the same start, then zone 1 a millikelvin warmer from block 1 on
    exact_advance = other.advance

    def warmer_advance(inputs, state, u_c, block):
        state, values = exact_advance(inputs, state, u_c, block)
        return state, values + 1e-3 * (block >= 1) * (np.arange(values.size) == plant.PLANT_CHANNELS.index("t_zone_1"))

    other.advance = warmer_advance
    with pytest.raises(ValueError, match=r"did not repeat the recorded run: block 1, t_zone_1"):
        run(rb, setup, on=other, checkpoint=tmp_path / "y.h5")
    with pytest.raises(ValueError, match="use_scan: .* cannot run inside lax.scan"):
        run(RULE_BASED["rb20"], setup, on=PythonPlant(), use_scan=True)


def test_rb_controls_follow_the_curve(setup):
    tr = run(rule_based(19.5), setup, warmup_blocks=0).trajectory
    assert_allclose(tr["sp_zone_3"], 19.5)
    # sp_hp of block k is the curve of t_out at the end of block k-1
    t_prev = np.asarray(tr["t_out"])[:-1]
    assert_allclose(np.asarray(tr["sp_hp"])[1:], np.clip(55 - 0.75 * t_prev, 40, 55), rtol=1e-12)


def test_open_loop_controls_equal_the_closed_loop(setup):
    jax_plant, weather = setup
    res = run(RULE_BASED["rb21"], setup, admissible=AdmissibleSet(tank_hp_margin_k=None))
    first = res.trajectory.start_s - (WARM + 2) * 900.0  # the start of the plant's warm-up block
    drivers = plant.make_drivers(jax_plant.params, weather.resample(plant.PLANT_STEP_S).between(first, weather.end_s))
    u = open_loop_controls(RULE_BASED["rb21"], drivers.t_out, plant.SUBSTEPS)
    assert u.shape == (drivers.n_steps // plant.SUBSTEPS, 9)
    rec = slice(1 + WARM, 1 + WARM + N)  # block 0 is the plant's warm-up block
    assert_allclose(np.asarray(res.trajectory.values[:, :9]), np.asarray(u[rec]), rtol=1e-12)


def test_checkpoint_resume_is_identical(setup, tmp_path, monkeypatch):
    ref = run(RULE_BASED["rb21"], setup)
    path = tmp_path / "run.h5"
    undo = _crash_after_checkpoints(monkeypatch, 2)  # the run is killed right after its second checkpoint
    with pytest.raises(KeyboardInterrupt):
        run(RULE_BASED["rb21"], setup, checkpoint=path)
    undo()
    resumed = run(RULE_BASED["rb21"], setup, checkpoint=path)
    plant_cols = len(plant.PLANT_CHANNELS)
    assert_allclose(resumed.trajectory.values[:, :plant_cols], ref.trajectory.values[:, :plant_cols], rtol=0, atol=0)
    # a finished checkpoint is a result: loading it runs nothing and gives the same numbers
    again = run(RULE_BASED["rb21"], setup, checkpoint=path)
    assert_allclose(again.trajectory.values, resumed.trajectory.values, rtol=0, atol=0)
    with pytest.raises(ValueError, match="written by a different run"):
        run(RULE_BASED["rb19"], setup, checkpoint=path)


def test_python_controller_failures_and_projection(setup):
    ctrl = PythonRB(fail_at={1 + WARM, 3 + WARM}, bad_tanks_at={5 + WARM, 6 + WARM})
    with pytest.warns(RuntimeWarning, match=r"2 of .* blocks recorded Status.ERROR .*; the first, at recorded "
                                            r"block 1: act raised RuntimeError: solver exploded"):
        res = run(ctrl, setup)
    assert res.reasons == {"ERROR": (1, "act raised RuntimeError: solver exploded")}
    tr = res.trajectory
    status = np.asarray(tr["status"])
    assert list(np.flatnonzero(status == Status.ERROR)) == [1, 3]
    assert res.n_fallback == 2
    assert {k: v for k, v in Status.describe(status).items() if v} == {"OK": N - 2, "ERROR": 2}
    assert "raised" in Status(int(status[1])).message
    # a raising controller gets the safe action
    u1 = np.asarray(tr.array(signals.CONTROLS))[1]
    assert_allclose(u1, SAFE_ACTION)
    # tank setpoints above sp_hp - 5 are lowered to it, and counted
    projected = np.asarray(tr["projected"])
    assert res.n_projected == int(projected.sum()) and projected[5] == 1 and projected[6] == 1
    u = np.asarray(tr.array(signals.CONTROLS))
    assert np.all(u[:, 4:8] <= u[:, 8:9] - 5 + 1e-9)
    assert np.all(np.asarray(tr["solve_time_s"]) > 0)


def test_a_nan_setpoint_reaching_the_jitted_plant_stops_the_run_at_its_chunk(setup, tmp_path):
    """Under jit a NaN setpoint poisons the plant's block instead of raising: the runner checks each chunk's
    values, names the first non-finite block and channel, and stops there with its checkpoint before that chunk
    (not at the end of the run). The check follows every chunk of both paths; this plant's block is the jitted
    JAX plant's, compiled once for the module."""
    at = WARM + 3  # in the second chunk (blocks 4..7)
    nan_plant = PythonPlant()
    exact_advance = nan_plant.advance

    def nan_advance(inputs, state, u_c, block):  # the plant's own loop turns sp_hp into NaN in block `at`
        return exact_advance(inputs, state, jnp.asarray(u_c).at[8].set(jnp.nan) if block == at else u_c, block)

    nan_plant.advance = nan_advance
    path = tmp_path / "nan.h5"
    with pytest.raises(ValueError, match=r"run_closed_loop: the Python plant returned sp_zone_1 = nan in block 6 of "
                                         r"the run \(recorded block 3, ending 2017-02-01T02:00:00 local standard "
                                         r"time; 75 of 75 recorded channels not finite\)"):
        run(RULE_BASED["rb20"], setup, on=nan_plant, checkpoint=path)
    with h5py.File(path) as f:
        assert int(f.attrs["next_block"]) == EVERY  # the first chunk, all finite


def test_ranges_only_admissible_set_keeps_rb_tanks():
    u = jnp.asarray([20.0] * 4 + [40.0] * 4 + [40.0])
    proj, moved = AdmissibleSet().project(u)
    assert bool(moved) and float(proj[4]) == 39.0 and float(proj[8]) == 44.0  # the nearest point: both move
    proj, moved = AdmissibleSet(tank_hp_margin_k=None).project(u)
    assert not bool(moved)
    proj, moved = AdmissibleSet().project(u.at[0].set(jnp.nan))
    assert bool(moved) and np.all(np.isfinite(np.asarray(proj)))


def test_bad_arguments(setup):
    with pytest.raises(ValueError, match="run_closed_loop: n_blocks: expected an int >= 1, got 0"):
        run(RULE_BASED["rb20"], setup, n_blocks=0)
    with pytest.raises(ValueError, match="weather: covers .* the run needs weather from"):
        run(RULE_BASED["rb20"], setup, n_blocks=10_000)
    with pytest.raises(ValueError, match="start: expected a local time string"):
        run(RULE_BASED["rb20"], setup, start=[1.0])
