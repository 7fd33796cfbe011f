"""The MPC controller in closed loop: a day on the JAX plant, fallbacks, resume, refused forecasts, the CLI."""

from __future__ import annotations

import dataclasses
import warnings

import jax.numpy as jnp
import numpy as np
import pytest

from jbc.control import Status, run_closed_loop
from jbc.control.mpc import MpcController
from jbc.constraints import AdmissibleSet
from jbc.sims.plant import JaxPlant
from jbc.solvers import QPSolution, SqpSettings
from jbc.solvers.sqp import default_backend
from tests.helpers import assert_allclose, const_weather, synthetic_lss_nl

H, N_PAST = 8, 4


class _FlakyBackend:
    """Clarabel, but every QP of the calls listed in ``fail`` (1-based) fails."""

    name = "flaky"

    def __init__(self, fail=()):
        self.inner, self.fail, self.calls = default_backend(), set(fail), 0

    def solve(self, qp):
        self.calls += 1
        if self.calls in self.fail:
            return QPSolution.failure(qp, Status.NUMERICAL_ERROR, "injected failure")
        return self.inner.solve(qp)


def controller(backend=None, **kw):
    settings = SqpSettings(max_iter=4, backend=backend)
    return MpcController(synthetic_lss_nl(0), horizon=H, n_past=N_PAST, settings=settings, **kw)


@pytest.fixture(scope="module")
def weather():
    return const_weather(t_out=6.0, days=3, start="2017-02-01")


def short(ctl, plant=None, **kw):
    """12 recorded blocks after the past fills, from 2017-02-02 (every short run shares the plant's set-up)."""
    return run_closed_loop(ctl, plant or JaxPlant(), const_weather(t_out=6.0, days=3, start="2017-02-01"),
                           start="2017-02-02", n_blocks=12, warmup_blocks=N_PAST, **kw)


@pytest.fixture(scope="module")
def day(weather):
    """A day of closed loop (after the past fills) on the JAX plant."""
    return run_closed_loop(controller(), JaxPlant(), weather, start="2017-02-02", n_blocks=96,
                           warmup_blocks=N_PAST)


def test_a_day_of_mpc_on_the_jax_plant(day):
    tr = day.trajectory
    status = np.asarray(tr["status"])
    assert day.n_fallback == 0 and np.all(status == Status.OK)
    assert set(np.unique(np.asarray(tr["solver_status"]))) <= {Status.OK, Status.MAX_ITERATIONS}
    u = np.stack([np.asarray(tr[c]) for c in ("sp_zone_1", "sp_zone_2", "sp_zone_3", "sp_zone_4", "sp_tank_1",
                                              "sp_tank_2", "sp_tank_3", "sp_tank_4", "sp_hp")], axis=1)
    assert bool(np.all(AdmissibleSet().contains(jnp.asarray(u), tol=1e-6)))
    assert day.n_projected == 0  # the plan is admissible as it stands
    assert np.all(np.asarray(tr["solve_time_s"]) > 0) and np.all(np.asarray(tr["iterations"]) >= 1)
    # what the plan predicted for each applied block, recorded beside what the plant did
    assert np.all(np.asarray(tr["predicted_p_th"]) > 0)
    assert np.all(np.isfinite(np.asarray(tr["predicted_p_grid"]))) and np.all(np.asarray(tr["objective"]) > 0)


def test_until_the_past_fills_the_fallback_acts(weather):
    # the same run as `short` with its warm-up recorded (the plant's set-up is shared)
    with pytest.warns(RuntimeWarning, match=r"3 of 16 recorded blocks fell back .* the first, at recorded block 0: "
                                            r"observing the past: 1 of 4 blocks"):
        res = run_closed_loop(controller(), JaxPlant(), weather, start="2017-02-01 23:00", n_blocks=N_PAST + 12)
    status = np.asarray(res.trajectory["status"])
    assert np.all(status[:N_PAST - 1] == Status.FALLBACK) and np.all(status[N_PAST:] == Status.OK)


def test_a_failing_qp_falls_back_to_the_previous_plan_and_the_loop_goes_on(weather):
    # each step solves 1-4 QPs (max_iter 4): failing calls 8-13 fail at least one step's first QP
    ctl = controller(backend=_FlakyBackend(fail=range(8, 14)))
    with pytest.warns(RuntimeWarning, match=r"recorded blocks fell back .* the first, at recorded block \d+: QP \d "
                                            r"failed: injected failure"):
        res = short(ctl)
    tr = res.trajectory
    status, solver = np.asarray(tr["status"]), np.asarray(tr["solver_status"])
    assert res.n_fallback >= 1 and np.sum(status == Status.OK) >= 6
    assert np.all(solver[status == Status.FALLBACK] == Status.NUMERICAL_ERROR)
    assert res.trajectory.n_steps == 12


def test_a_fallback_applies_the_previous_plan_shifted(weather):
    from jbc.control.protocol import Forecast, Observation
    from jbc.sims.interface import FORECAST_CHANNELS
    from jbc.sims.plant import PLANT_CHANNELS

    ctl = controller(backend=_FlakyBackend(fail=range(1, 100)))
    plan = jnp.asarray(np.linspace(0.0, 1.0, H)[:, None] + np.array([20.0] * 4 + [40.0] * 4 + [50.0]))
    state = dataclasses.replace(ctl.init(), n_seen=jnp.asarray(N_PAST), plan=plan, has_plan=jnp.asarray(True))
    values = np.full(len(PLANT_CHANNELS), 20.0)
    fc = Forecast(jnp.tile(jnp.array([0.0, 6.0, 70.0, 0.0, 0.5]), (H, 1)), FORECAST_CHANNELS)
    u, new, info = ctl.act(state, Observation(jnp.asarray(values), PLANT_CHANNELS), fc)
    assert info.status == Status.FALLBACK and info.solver_status == Status.NUMERICAL_ERROR
    np.testing.assert_array_equal(np.asarray(u), np.asarray(plan[1]))
    np.testing.assert_array_equal(np.asarray(new.plan[:-1]), np.asarray(plan[1:]))


class _Raising:
    """A QP backend that raises ``error`` (a numerical failure, or a bug)."""

    name = "raising"

    def __init__(self, error):
        self.error = error

    def solve(self, qp):
        raise self.error


def _one_step(ctl):
    """One step of ``ctl`` with its past filled: ``act``'s ``(u, state, info)``."""
    from jbc.control.protocol import Forecast, Observation
    from jbc.sims.interface import FORECAST_CHANNELS
    from jbc.sims.plant import PLANT_CHANNELS

    state = dataclasses.replace(ctl.init(), n_seen=jnp.asarray(N_PAST), observed=jnp.ones_like(ctl.init().observed))
    fc = Forecast(jnp.tile(jnp.array([0.0, 6.0, 70.0, 0.0, 0.5]), (H, 1)), FORECAST_CHANNELS)
    return ctl.act(state, Observation(jnp.asarray(np.full(len(PLANT_CHANNELS), 20.0)), PLANT_CHANNELS), fc)


def test_a_solver_that_fails_numerically_falls_back_and_says_why(weather):
    with pytest.warns(RuntimeWarning, match=r"12 of 12 recorded blocks fell back .* the first, at recorded block 0: "
                                            r"the SQP raised LinAlgError: singular KKT"):
        res = short(controller(backend=_Raising(np.linalg.LinAlgError("singular KKT"))))
    assert res.n_fallback == 12
    assert np.all(np.asarray(res.trajectory["solver_status"]) == Status.SOLVER_ERROR)
    assert res.reasons["FALLBACK"] == (0, "the SQP raised LinAlgError: singular KKT")


def test_a_bug_or_float32_inside_the_step_surfaces_from_act():
    """Before, act turned every exception into a SOLVER_ERROR fallback: a bug (a TypeError in the solver) or
    float64 switched off after the controller was built made every step fall back without a word."""
    with pytest.raises(TypeError, match="a bug"):
        _one_step(controller(backend=_Raising(TypeError("a bug"))))
    import jax

    ctl = controller()
    jax.config.update("jax_enable_x64", False)
    try:
        with pytest.raises(ValueError, match="float64"), warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # JAX's own truncation warnings
            _one_step(ctl)
    finally:
        jax.config.update("jax_enable_x64", True)


def test_an_interrupted_run_resumes_to_identical_results(weather, tmp_path):
    ckpt = tmp_path / "mpc.h5"
    ref = short(controller())

    class Stops(MpcController):
        calls = 0

        def act(self, state, observation, forecast):
            Stops.calls += 1
            if Stops.calls == 11:
                raise KeyboardInterrupt  # as Ctrl-C would, between checkpoints
            return super().act(state, observation, forecast)

    stopping = Stops(synthetic_lss_nl(0), horizon=H, n_past=N_PAST, settings=SqpSettings(max_iter=4))
    with pytest.raises(KeyboardInterrupt):
        short(stopping, checkpoint=ckpt, checkpoint_every=4)
    assert ckpt.exists()
    resumed = short(controller(), checkpoint=ckpt, checkpoint_every=4)
    keep = [c for c in ref.trajectory.channels if c != "solve_time_s"]
    np.testing.assert_array_equal(np.asarray(resumed.trajectory.array(keep)), np.asarray(ref.trajectory.array(keep)))
    # another controller (a different back-off) refuses this checkpoint
    other = controller(config=dataclasses.replace(controller().config, backoff_k=0.5), name="MPC")
    with pytest.raises(ValueError, match="different run"):
        short(other, checkpoint=ckpt, checkpoint_every=4)
    # and so does one with the support guard on; an unguarded controller identifies itself as before the
    # guard existed (no support fields), so that runs checkpointed then resume
    guarded = controller(config=dataclasses.replace(controller().config, support_min=1.0), name="MPC")
    assert "support" in guarded.fingerprint()[1] and "support" not in controller().fingerprint()[1]
    with pytest.raises(ValueError, match="different run"):
        short(guarded, checkpoint=ckpt, checkpoint_every=4)


def test_the_power_bias_is_the_running_mean_of_the_applied_blocks_errors(weather):
    """With ``power_bias_blocks`` the plans carry the mean error of the predictor's applied-block ``p_th``:
    recomputed here from the records (each step's raw prediction is its recorded one less the bias it used)."""
    from jbc.control.mpc import PowerBias

    n = 5
    # the run of `test_until_the_past_fills_the_fallback_acts` (its fallbacks recorded: they predict nothing)
    with pytest.warns(RuntimeWarning, match="fell back"):
        res = run_closed_loop(controller(power_bias_blocks=n), JaxPlant(), weather, start="2017-02-01 23:00",
                              n_blocks=N_PAST + 12)
    tr = res.trajectory
    ok = np.asarray(tr["status"]) == Status.OK
    assert np.all(ok[N_PAST - 1:]) and not np.any(ok[:N_PAST - 1])
    predicted, measured = np.asarray(tr["predicted_p_th"]), np.asarray(tr["p_th"])
    b, count, biases = 0.0, 0, []
    for k in np.flatnonzero(ok):
        biases.append(b)
        raw = predicted[k] - b
        count = min(count + 1, n)
        b += (measured[k] - raw - b) / count
    final = res.controller_state.p_th_bias
    assert_allclose(float(final.value), biases[-1], rtol=1e-12, atol=1e-12)
    assert int(final.count) == n and abs(biases[-1]) > 0.5  # learned: the synthetic model is biased here
    assert biases[0] == 0.0
    assert_allclose(float(final.predicted), predicted[-1] - biases[-1], rtol=0, atol=1e-12)
    # running mean, then exponential; a missing measurement or prediction leaves it
    pb = PowerBias(jnp.asarray(0.0), jnp.asarray(0, jnp.int32), jnp.asarray(1.0))
    pb = pb.update(3.0, 2)
    assert float(pb.value) == 2.0 and int(pb.count) == 1 and np.isnan(float(pb.predicted))
    assert float(pb.update(9.0, 2).value) == 2.0  # no prediction
    pb = pb.replace(predicted=jnp.asarray(0.0)).update(6.0, 2)
    assert float(pb.value) == 4.0 and int(pb.count) == 2
    pb = pb.replace(predicted=jnp.asarray(0.0)).update(8.0, 2)
    assert float(pb.value) == 6.0 and int(pb.count) == 2  # exponential with weight 1/2
    assert float(pb.replace(predicted=jnp.asarray(0.0)).update(jnp.nan, 2).value) == 6.0
    # off (the default): no state for it, as before it existed, so older checkpoints resume
    assert controller().init().p_th_bias is None and "power_bias" not in controller().fingerprint()[1]
    assert "power_bias_blocks=5" in controller(power_bias_blocks=5).fingerprint()[1]
    with pytest.raises(ValueError, match="power_bias_blocks"):
        controller(power_bias_blocks=-1)


def test_a_nan_or_short_forecast_is_refused_before_the_run(weather):
    class BadForecast(JaxPlant):
        def reset(self, *args, **kw):
            ep = super().reset(*args, **kw)
            return dataclasses.replace(ep, forecast=ep.forecast.at[5, 1].set(jnp.nan))

    with pytest.raises(ValueError, match="forecast"):
        short(controller(), BadForecast())

    class ShortForecast(JaxPlant):
        def reset(self, *args, **kw):
            ep = super().reset(*args, **kw)
            return dataclasses.replace(ep, forecast=ep.forecast[:-2])

    with pytest.raises(ValueError, match="forecast"):
        short(controller(), ShortForecast())


def test_bad_controllers_are_refused():
    import jax

    model = synthetic_lss_nl(0)
    jax.config.update("jax_enable_x64", False)
    try:
        with pytest.raises(ValueError, match="float64"):
            MpcController(model)
    finally:
        jax.config.update("jax_enable_x64", True)
    with pytest.raises(ValueError, match="recurrent predictor"):
        MpcController(object())
    with pytest.raises(ValueError, match="horizon"):
        MpcController(synthetic_lss_nl(0), horizon=0)
    with pytest.raises(ValueError, match="settings"):
        MpcController(synthetic_lss_nl(0), settings={"max_iter": 3})


def test_cli_mpc_runs_and_refuses_bad_input(tmp_path, capsys):
    from jbc.cli import main
    from jbc.models import save_lss_nl

    model = tmp_path / "m.h5"
    save_lss_nl(synthetic_lss_nl(0), model)
    out = tmp_path / "run"
    code = main(["mpc", "--model", str(model), "--horizon", "8", "--max-iter", "3", "--start", "02-03",
                 "--days", "0.05", "--warmup-days", "1.02", "--out", str(out), "--quiet"])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    # the LSS-NL family's defaults (jbc._limits.MPC_SETTINGS): no back-off, the online power bias over 96 blocks
    assert "| MPC m (p_th bias over 96 blocks)" in printed.out
    assert (out / "mpc_m_bias96.h5").is_file() and (out / "kpis.md").is_file()
    assert not (out / "mpc_m_bias96.checkpoint.h5").exists()  # removed once the run is written
    assert main(["mpc", "--model", str(tmp_path / "absent.h5"), "--out", str(out)]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["mpc", "--model", str(model), "--backoff", "-1", "--out", str(out)]) == 2
    assert "--backoff" in capsys.readouterr().err
    assert main(["mpc", "--model", str(model), "--support-min", "-1", "--out", str(out)]) == 2
    assert "--support-min" in capsys.readouterr().err
    assert main(["mpc", "--model", str(model), "--power-bias", "1.5", "--out", str(out)]) == 2
    assert "--power-bias" in capsys.readouterr().err
    (tmp_path / "foreign.h5").write_bytes(b"not hdf5")
    assert main(["mpc", "--model", str(tmp_path / "foreign.h5"), "--out", str(out)]) == 2
    assert "error" in capsys.readouterr().err


def test_prediction_diagnostics_of_a_day(day, tmp_path):
    """Each solved step's applied-block predictions beside the plant, and the plan's realised objective: the
    same sum of the recorded grid exchange and comfort violation over its horizon, computed by hand here."""
    from jbc.eval.diagnostics import format_diagnostics, plot_prediction_diagnostics, prediction_diagnostics

    tr = day.trajectory
    d = prediction_diagnostics(tr, horizon=H, rho=100.0)
    assert d.step.size == int(np.sum(np.asarray(tr["status"]) == Status.OK)) > 0
    np.testing.assert_array_equal(d.p_el[1], np.asarray(tr["p_el"])[d.step])
    k = int(d.step[0])
    zones = np.asarray(tr.array(tuple(f"t_zone_{i}" for i in range(1, 9))))[k:k + H]
    by_hand = np.sum(np.abs(np.asarray(tr["p_el"]) - np.asarray(tr["p_pv"]))[k:k + H]) \
        + 100.0 * np.sum(np.maximum(19.0 - zones, 0) + np.maximum(zones - 24.0, 0))
    np.testing.assert_allclose(d.objective[1][0], by_hand, rtol=1e-12)
    assert np.isnan(d.objective[1][-1]) == (d.step[-1] + H > tr.values.shape[0])  # past the record: unknown
    assert (d.support >= 0).all()  # LSS-NL: its ridge's kernel density
    assert "p_el bias" in format_diagnostics(d)
    fig = plot_prediction_diagnostics(d, tmp_path / "p.png", title="a day")
    assert (tmp_path / "p.png").stat().st_size > 0
    assert any("supply setpoint" in a.get_ylabel() for a in fig.axes)  # the colour bar
    with pytest.raises(ValueError, match="missing channels"):
        prediction_diagnostics(tr.select(("p_el", "p_pv")))
