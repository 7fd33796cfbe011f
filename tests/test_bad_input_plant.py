"""Bad input at the plant, the closed loop and the forecast metrics: a clear error or a recorded fallback.

Each case is one that once gave a wrong number without a word: NaN
predictions scored as perfect, controls of the wrong length shifting the
plant's channels, a NaN setpoint meaning "no heating", hand-built drivers
with inf temperatures, a controller returning 8 values stopping the run.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbc import signals
from jbc.constraints import SAFE_ACTION, AdmissibleSet
from jbc.control.protocol import Status
from jbc.control.rule_based import RULE_BASED
from jbc.control.runner import run_closed_loop
from jbc.eval import forecast
from jbc.models.protocol import MODEL_CHANNELS
from jbc.pytree import Struct
from jbc.sims import plant
from jbc.sims.plant import core
from jbc.sims.weather import synthetic_weather

N, WARM, EVERY = 8, 2, 4
START = "02-01 01:00"
RB20 = RULE_BASED["rb20"]
U = np.asarray(RB20.controls(jnp.asarray(10.0)))


@pytest.fixture(scope="module")
def weather():
    return synthetic_weather("barcelona", seed=0).between("02-01", "02-02")


@pytest.fixture(scope="module")
def episode(weather):
    return plant.JaxPlant().reset(weather, weather.start_s + 86400 / 4, 4)


def run(controller, weather, **kwargs):
    options = dict(start=START, n_blocks=N, warmup_blocks=WARM, checkpoint_every=EVERY) | kwargs
    return run_closed_loop(controller, plant.JaxPlant(), weather, **options)


# -- forecast metrics ---------------------------------------------------------------------------------

def test_smrae_of_a_nan_prediction_is_nan():
    assert np.isnan(float(forecast.smrae(jnp.array([1.0, jnp.nan]), jnp.array([1.0, 2.0]))))
    assert np.isnan(float(forecast.smrae(jnp.array([jnp.inf]), jnp.array([1.0]))))
    assert float(forecast.smrae(jnp.array([0.0, 1.0]), jnp.array([0.0, 1.0]))) == 0.0  # both zero: still 0


class NanModel(Struct):
    """A `Predictor` whose power forecast is NaN (as from a model with a NaN scaler)."""

    bias: jax.Array = 0.0

    def init_state(self, past):
        return past[-1, len(signals.MODEL_INPUTS):len(signals.MODEL_INPUTS) + 8]

    def predict(self, state, u):
        y = jnp.broadcast_to(state, (u.shape[0], 8)) + self.bias
        return y, jnp.full((u.shape[0], 1), jnp.nan, y.dtype)


def test_forecast_errors_of_a_nan_model_are_nan():
    rng = np.random.default_rng(0)
    values = 20.0 + rng.standard_normal((60, len(MODEL_CHANNELS)))
    traj = signals.Trajectory(jnp.asarray(values), MODEL_CHANNELS, tuple(signals.CHANNELS[c].unit for c in MODEL_CHANNELS),
                              0.0, 900.0)
    # 60 steps hold 13 windows of 8 + 4: 52 p_th samples, all NaN; 416 finite zone temperatures
    with pytest.warns(RuntimeWarning, match=r"forecast_errors: 0 of 416 zone-temperature and 52 of 52 p_th samples "
                                            r"of the 4-step windows are not finite"):
        e = forecast.forecast_errors(NanModel(), traj, 4, n_past=8)
    assert np.isnan(e.mae_p) and np.isnan(e.smrae_p)
    assert np.isfinite(e.mae_t) and np.isfinite(e.smrae_t)
    with pytest.warns(RuntimeWarning, match=r"evaluate_models: nan: 0 of 416 .* and 52 of 52 p_th"):
        forecast.evaluate_models({"nan": NanModel()}, traj, windows={"one hour": 4}, n_past=8)


# -- the plant's entry points -------------------------------------------------------------------------

_advance_jit = jax.jit(plant.JaxPlant.advance)


@pytest.mark.parametrize("n", [8, 10])
def test_wrong_number_of_controls_is_refused_eagerly_and_under_jit(episode, n):
    u = np.full(n, 20.0)
    jp = plant.JaxPlant()
    with pytest.raises(ValueError, match=r"advance: u_c: expected shape \[9\].*got \[" + str(n) + r"\]"):
        jp.advance(episode.inputs, episode.state, u, 0)
    with pytest.raises(ValueError, match=r"advance: u_c: expected shape \[9\]"):  # at trace time
        _advance_jit(jp, episode.inputs, episode.state, jnp.asarray(u), 0)


def test_step_checks_its_controls_and_drivers(episode):
    params = plant.default_params()
    d = episode.inputs.at(0)
    with pytest.raises(ValueError, match=r"step: u_c: expected shape \[9\]"):
        core.step(params, episode.state, np.full(10, 20.0), d)
    with pytest.raises(ValueError, match=r"step: u_c: sp_zone_1 at index 0 is nan"):
        core.step(params, episode.state, np.r_[np.nan, U[1:]], d)
    with pytest.raises(ValueError, match=r"step: drivers.t_out: expected shape \[\]"):
        core.step(params, episode.state, U, episode.inputs)  # a whole run where one step belongs
    state, out = core.step(params, episode.state, U, d)
    assert np.isfinite(np.asarray(state.t_air)).all()


def test_nan_setpoint_is_refused_eagerly_and_poisons_the_block_under_jit(episode):
    jp = plant.JaxPlant()
    u = U.copy()
    u[0] = np.nan
    with pytest.raises(ValueError, match="sp_zone_1 at index 0 is nan"):
        jp.advance(episode.inputs, episode.state, u, 0)
    state, values = _advance_jit(jp, episode.inputs, episode.state, jnp.asarray(u), 0)
    assert np.isnan(np.asarray(values)).all()  # not a plausible "no heating" block
    assert np.isnan(np.asarray(state.t_air)).all()
    state, values = _advance_jit(jp, episode.inputs, episode.state, jnp.asarray(U), 0)
    assert np.isfinite(np.asarray(values)).all()


def test_out_of_range_setpoint_is_refused(episode):
    u = U.copy()
    u[8] = 70.0
    with pytest.raises(ValueError, match=r"sp_hp at index 0 is 70.0; expected \[40.0, 55.0\]"):
        plant.JaxPlant().advance(episode.inputs, episode.state, u, 0)


def test_drivers_of_the_wrong_length_are_refused_under_jit(episode):
    four = jax.tree_util.tree_map(lambda x: x[:4], episode.inputs)
    with pytest.raises(ValueError, match=r"advance: drivers.t_out: expected shape \[5\], got \[4\]"):
        jax.jit(core.advance)(plant.default_params(), episode.state, jnp.asarray(U), four)


@pytest.mark.parametrize("field, value, match", [
    ("t_out", np.inf, r"Drivers.t_out: expected finite values in \[-90, 60\], got inf at step 3"),
    ("ghi", np.nan, r"Drivers.ghi: expected finite values in \[0, 1500\], got nan at step 3"),
    ("q_solar_w", -5.0, r"Drivers.q_solar_w: expected finite values in \[0, inf\], got -5.0 at step 3"),
])
def test_hand_built_drivers_are_checked(episode, field, value, match):
    arrays = {f.name: np.array(getattr(episode.inputs, f.name)) for f in dataclasses.fields(episode.inputs)
              if not f.metadata.get("static")}
    arrays[field][3] = value
    with pytest.raises(ValueError, match=match):
        dataclasses.replace(episode.inputs, **arrays)


def test_drivers_with_inconsistent_shapes_are_refused(episode):
    with pytest.raises(ValueError, match=r"Drivers.q_solar_w: expected shape \[N, 8\], got \[.*, 7\]"):
        episode.inputs.replace(q_solar_w=np.asarray(episode.inputs.q_solar_w)[:, :7])
    with pytest.raises(ValueError, match=r"Drivers.rh: expected shape \[N\].*other leaves have"):
        episode.inputs.replace(rh=np.asarray(episode.inputs.rh)[:-1])


def test_simulate_refuses_wrong_controls(weather):
    jp = plant.JaxPlant()
    with pytest.raises(ValueError, match=r"simulate_chunked: u_c: expected shape \[K, 9\]"):
        jp.simulate(np.full((4, 8), 20.0), weather, weather.start_s + 3600.0, warmup_days=0)


# -- the closed loop: a bad action is recorded, never applied --------------------------------------

class PythonBad:
    """A plain-Python controller returning a bad action at chosen calls."""

    name = "python bad"
    horizon = 0
    jittable = False

    def __init__(self, bad):
        self.bad, self.calls = bad, 0

    def init(self):
        return ()

    def act(self, state, obs, fc):
        k, self.calls = self.calls, self.calls + 1
        u, _, info = RB20.act((), obs, fc)
        return self.bad.get(k, u), state, info


@pytest.mark.parametrize("bad", [np.full(8, 20.0), np.full(10, 20.0), np.r_[U[:8], np.nan], "twenty"],
                         ids=["8 values", "10 values", "nan", "a string"])
def test_python_controller_with_a_bad_action_is_recorded_as_error(weather, bad):
    ctrl = PythonBad({WARM + 2: bad})
    with pytest.warns(RuntimeWarning, match=r"python bad: 1 of 10 blocks recorded Status.ERROR"):
        res = run(ctrl, weather)
    status = np.asarray(res.trajectory["status"])
    assert list(np.flatnonzero(status == Status.ERROR)) == [2] and res.n_fallback == 1
    np.testing.assert_allclose(np.asarray(res.trajectory.array(signals.CONTROLS))[2], SAFE_ACTION)
    assert np.isfinite(np.asarray(res.trajectory.values)).all()


class JitNan(Struct):
    """A jittable controller returning NaN setpoints in the blocks where the outdoor air is below ``below``."""

    below: jax.Array = 100.0
    n: int = dataclasses.field(default=9, metadata=dict(static=True))
    horizon = 0
    jittable = True
    name = "jit nan"

    def init(self):
        return ()

    def act(self, state, obs, fc):
        u, _, info = RB20.act((), obs, fc)
        u = jnp.where(obs["t_out"] < self.below, jnp.nan, u)
        return jnp.resize(u, (self.n,)), state, info


def test_jittable_controller_returning_nan_is_recorded_as_error_in_the_scan(weather):
    with pytest.warns(RuntimeWarning, match=r"10 of 10 blocks recorded Status.ERROR"):
        res = run(JitNan(), weather)
    assert Status.describe(res.trajectory["status"])["ERROR"] == N
    np.testing.assert_allclose(np.asarray(res.trajectory.array(signals.CONTROLS)),
                               np.broadcast_to(SAFE_ACTION, (N, 9)))
    assert np.isfinite(np.asarray(res.trajectory.values)).all()


def test_jittable_controller_of_the_wrong_shape_is_warned_at_trace_time_and_recorded(weather):
    with pytest.warns(RuntimeWarning) as caught:
        res = run(JitNan(below=-100.0, n=8), weather)
    messages = [str(w.message) for w in caught]
    assert any("act returned an action of shape [8], expected [9]" in m for m in messages), messages
    assert any("10 of 10 blocks recorded Status.ERROR" in m for m in messages), messages
    assert Status.describe(res.trajectory["status"])["ERROR"] == N


# -- the rule-based controllers as the paper defines them -------------------------------------------

def test_rule_based_controllers_are_applied_unchanged_by_default(weather):
    warm = weather.replace(t_out=weather.t_out + 15.0)  # above 13.3 degC the curve asks for less than 45 degC
    res = run(RB20, warm)
    assert res.admissible == AdmissibleSet(tank_hp_margin_k=None) and res.n_projected == 0
    u = np.asarray(res.trajectory.array(signals.CONTROLS))
    assert (u[:, 4:8] > u[:, 8:9] - 5).any()  # the paper's actions, tank rule not applied
    projected = run(RB20, warm, admissible=AdmissibleSet())
    assert projected.n_projected > 0 and projected.admissible == AdmissibleSet()
    with pytest.raises(ValueError, match="admissible: expected a jbc.constraints.AdmissibleSet"):
        run(RB20, warm, admissible="ranges")
