"""Plant calibration (`jbc.experiments.calibration`): recovery, vmap == loop, gradient == differences, input checks.

One tiny set-up for the whole module (two one-day runs after a one-day
warm-up, two multipliers), so that the fit's program (`loss_and_grad`) and
the plant's forward run (`replay` under `jit`) compile once each.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbc import calendar, signals
from jbc.experiments import calibration as cal
from jbc.sims import plant
from jbc.sims.weather import BARCELONA, Weather
from tests.helpers import assert_allclose

NAMES = ("infiltration", "fan_coil_ua")
TRUTH = {"infiltration": 1.3, "fan_coil_ua": 0.8}
WIDTH_K = 0.2
WARMUP_DAYS = 1
RB20 = np.array([20.0] * 4 + [40.0] * 4 + [50.0])


def small_weather(days: int = 2) -> Weather:
    """Hourly winter days from local midnight of 10 January 2017: 2-10 degC, a half-sine of sun."""
    hour = np.arange(24 * days) % 24 + 1.0  # interval ends, local hours
    ghi = 400.0 * np.clip(np.sin((hour - 7.5) / 10.0 * np.pi), 0.0, None)
    t_out = 6.0 + 4.0 * np.sin((hour - 9.0) / 24.0 * 2.0 * np.pi)
    f = lambda v: jnp.asarray(np.broadcast_to(v, hour.shape), float)  # noqa: E731
    start_s = calendar.parse_local_time("2017-01-10", year=2017, utc_offset_h=1.0) + 3600.0
    return Weather(ghi=f(ghi), dni=f(0.5 * ghi), dhi=f(0.5 * ghi), t_out=f(t_out), rh=f(70.0), wind=f(2.0),
                   location=BARCELONA, start_s=start_s, step_s=3600.0)


def controls_only(u_c, start_s: float) -> signals.Trajectory:
    """A trajectory of just the controls ``[K, 9]``, its first block starting at ``start_s``."""
    return signals.Trajectory(values=jnp.asarray(u_c), channels=signals.CONTROLS, units=("degC",) * 9,
                              start_s=start_s + plant.CONTROL_STEP_S, step_s=plant.CONTROL_STEP_S,
                              utc_offset_h=1.0)


@pytest.fixture(scope="module")
def setup():
    """Base parameters, weather, two one-day runs, and references made by the plant under `TRUTH`."""
    base = plant.energyplus_params()
    weather = small_weather()
    start_s = float(weather.start_s) - 3600.0  # local midnight
    u1 = np.tile(RB20, (96, 1))
    u2 = u1.copy()
    u2[:48, :4], u2[48:, :4], u2[:, 8] = 21.0, 19.5, 45.0
    relaxed = base.replace(switch_width_k=WIDTH_K)
    replay = jax.jit(cal.replay)
    theta_true = cal.log_multipliers(TRUTH, names=NAMES)
    inputs, refs = [], []
    for u in (u1, u2):
        run = cal.run_inputs(base, controls_only(u, start_s), weather, warmup_days=WARMUP_DAYS)
        traj = replay(theta_true, relaxed, run)
        inputs.append(run)
        refs.append(dataclasses.replace(traj, start_s=start_s + plant.CONTROL_STEP_S, utc_offset_h=1.0))
    return dict(base=base, relaxed=relaxed, weather=weather, replay=replay, inputs=inputs, refs=refs,
                theta_true=theta_true)


@pytest.fixture(scope="module")
def fit(setup):
    return cal.calibrate(setup["base"], setup["refs"], setup["weather"], names=NAMES, steps=30, learning_rate=0.05,
                         width_k=WIDTH_K, warmup_days=WARMUP_DAYS)


def test_calibrate_moves_toward_the_known_multipliers(setup, fit):
    assert fit.loss_history.shape == (31,) and set(fit.term_history) == set(cal.LossScales().terms())
    assert fit.loss_history[-1] < 0.1 * fit.loss_history[0]
    for name in NAMES:
        start_error = abs(float(setup["theta_true"][name]))  # from the defaults, log-multiplier 0
        assert abs(float(fit.theta[name] - setup["theta_true"][name])) < 0.3 * start_error, (name, fit.multipliers)
    # the returned parameters: the base with the fitted multipliers, exact switching as given
    assert fit.params.switch_width_k == 0.0
    assert_allclose(fit.params.envelope.h_inf_w_per_k,
                    setup["base"].envelope.h_inf_w_per_k * fit.multipliers["infiltration"], rtol=1e-12)
    assert_allclose(fit.params.fan_coils.ua_w_per_k,
                    setup["base"].fan_coils.ua_w_per_k * fit.multipliers["fan_coil_ua"], rtol=1e-12)
    assert fit.wall_time_s > 0.0


def test_vmapped_loss_equals_the_mean_of_the_runs_one_by_one(setup, fit):
    """The fit's first loss (both runs under vmap, at the defaults) against each run replayed alone."""
    theta0 = cal.log_multipliers(names=NAMES)
    loss = jax.jit(cal.trajectory_loss)
    one_by_one = [loss(setup["replay"](theta0, setup["relaxed"], run), ref, setup["base"].heat_pump)
                  for run, ref in zip(setup["inputs"], setup["refs"])]
    # loosened from 1e-5/1e-8 to 1e-9 relative: batched and unbatched kernels round differently
    assert_allclose(fit.loss_history[0], np.mean([float(loss) for loss, _ in one_by_one]), rtol=1e-9)
    for term, history in fit.term_history.items():
        assert_allclose(history[0], np.mean([float(t[term]) for _, t in one_by_one]), rtol=1e-9, atol=1e-12)
    assert fit.loss_history[0] > 1.0  # the defaults are far from the truth: the comparison is not 0 == 0


def test_loss_gradient_matches_central_differences(setup, fit):
    """Relaxed thermostats make the loss smooth in the multipliers (tank switches stay exact, but a
    1e-6 step in a log-multiplier moves none of them in a day), so the gradient is the derivative."""
    inputs, refs = cal.stack_runs(setup["base"], setup["refs"], setup["weather"], warmup_days=WARMUP_DAYS)
    theta0 = cal.log_multipliers(names=NAMES)
    args = (setup["relaxed"], inputs, refs, cal.LossScales())
    (_, _), grad = cal.loss_and_grad(theta0, *args)  # the program `fit` compiled
    eps = 1e-6
    for name in NAMES:
        up = {**theta0, name: theta0[name] + eps}
        down = {**theta0, name: theta0[name] - eps}
        fd = (float(cal.loss_and_grad(up, *args)[0][0]) - float(cal.loss_and_grad(down, *args)[0][0])) / (2 * eps)
        assert abs(float(grad[name])) > 1.0, name
        # loosened from 1e-5/1e-8: O(eps^2) truncation and ~1e-16 |L| / eps rounding of the difference
        assert_allclose(grad[name], fd, rtol=1e-5, atol=1e-6, err_msg=name)


@pytest.mark.parametrize("change, match", [
    (dict(names=("infiltration", "u_window")), r"unknown multiplier\(s\) \['u_window'\]; known: infiltration, "
                                               r"window_u, f_shade"),
    (dict(names=()), "names: expected a non-empty sequence"),
    (dict(names=("infiltration", "infiltration")), "duplicate"),
    (dict(steps=0), r"steps: expected an int >= 1, got 0"),
    (dict(steps=2.5), "steps: expected an int"),
    (dict(learning_rate=-0.1), "learning_rate: expected a finite number > 0"),
    (dict(width_k=0.0), "width_k: expected a finite number > 0"),
    (dict(warmup_days=-1), "warmup_days: expected an int >= 0"),
    (dict(initial={"ground_c": 1.2}), r"initial: .*\['ground_c'\] not among the names"),
    (dict(initial={"infiltration": 0.0}), r"initial: .*expected a finite multiplier > 0"),
])
def test_calibrate_refuses_bad_knobs(setup, change, match):
    kwargs = dict(names=NAMES, steps=1, warmup_days=WARMUP_DAYS) | change
    with pytest.raises(ValueError, match=match):
        cal.calibrate(setup["base"], setup["refs"], setup["weather"], **kwargs)


def test_calibrate_refuses_bad_references(setup):
    base, w, (r1, r2) = setup["base"], setup["weather"], setup["refs"]
    calibrate = lambda refs, **kw: cal.calibrate(base, refs, w, names=NAMES, steps=1, **kw)  # noqa: E731
    two_days = dataclasses.replace(r1, values=jnp.concatenate([r1.values, r1.values]))
    with pytest.raises(ValueError, match=r"references: expected runs of equal length .* got \[96, 192\] blocks"):
        calibrate([r1, two_days])
    with pytest.raises(ValueError, match=r"references\[0\]: expected whole days .* got 95 blocks"):
        calibrate([r1.isel(0, 95)])
    with pytest.raises(ValueError, match=r"references\[1\]: the loss terms .* need channels \['p_th'\]"):
        calibrate([r1, r2.select([c for c in r2.channels if c != "p_th"])])
    with pytest.raises(ValueError, match=r"references\[0\]: the controls applied are needed.*sp_hp"):
        calibrate([r1.select([c for c in r1.channels if c != "sp_hp"])])
    with pytest.raises(ValueError, match="references: expected a Trajectory or a non-empty sequence"):
        calibrate([])
    late = dataclasses.replace(r1, start_s=r1.start_s + 1.5 * 86400.0)  # half of it past the weather's end
    with pytest.raises(ValueError, match="weather: covers 12 h of the 24 h"):
        calibrate([late])
    with pytest.raises(ValueError, match="weather: expected one Weather for all runs or 2, got 3"):
        cal.calibrate(base, [r1, r2], [w] * 3, names=NAMES, steps=1)


def test_loss_scales_and_multipliers_check_their_fields():
    with pytest.raises(ValueError, match=r"LossScales.zone_k: expected a tolerance > 0 or None, got -0.2"):
        cal.LossScales(zone_k=-0.2)
    with pytest.raises(ValueError, match="every term is None"):
        cal.LossScales(zone_k=None, fan_coil_day_kw=None, fan_coil_profile_kw=None, p_th_day_kw=None, source_k=None)
    assert cal.LossScales(source_k=None).terms() == ("zones", "fan_coil_day", "fan_coil_profile", "p_th_day")
    with pytest.raises(ValueError, match=r"apply_multipliers: unknown multiplier\(s\) \['mass'\]; known: "):
        cal.apply_multipliers(plant.default_params(), {"mass": jnp.asarray(0.0)})
    assert set(cal.MULTIPLIERS) == set(plant.params.FITTED)


def test_source_temperature_from_cop_inverts_the_heat_pump_curves():
    """The closed form against the curves themselves: COP(t_return, t_source) read back to t_source."""
    from jbc.sims.plant import heatpump

    hp = plant.default_params().heat_pump
    t_ret = jnp.array([30.0, 40.0, 50.0, 45.0, 45.0])
    t_src = jnp.array([8.0, 11.0, 14.0, 12.0, 12.0])
    q, p = heatpump.full_load(hp, t_ret, t_src)
    running = jnp.array([1.0, 1.0, 1.0, 0.0, 1.0])
    p_kw = (p * 1e-3).at[4].set(0.05)  # last: compressor below 0.1 kW, not read
    t, ok = jax.jit(cal.source_temperature_from_cop)(hp, q * 1e-3, p_kw, t_ret, running)
    np.testing.assert_array_equal(np.asarray(ok), [True, True, True, False, False])
    assert_allclose(t[:3], t_src[:3], rtol=1e-10)


@pytest.mark.parametrize("name, field", [
    ("infiltration", ("envelope", "h_inf_w_per_k")), ("window_u", ("envelope", "h_win_w_per_k")),
    ("f_shade", ("envelope", "f_shade")), ("fan_coil_ua", ("fan_coils", "ua_w_per_k")),
    ("mass_capacity", ("envelope", "c_mass_j_per_k")), ("air_mass_coupling", ("envelope", "h_air_mass_w_per_k")),
    ("ground_c", ("ground", "c_j_per_k")), ("ground_h", ("ground", "h_w_per_k")),
    ("roof_u", ("envelope", "h_roof_w_per_k")), ("exposed_floor_u", ("envelope", "h_exposed_floor_w_per_k")),
    ("interfloor_u", ("envelope", "h_floor_w_per_k")), ("ground_t", ("ground", "t_undisturbed_c")),
    ("loop_loss", ("loop", "hp_heat_lost")), ("loop_gain", ("loop", "imbalance_gain_w"))])
def test_each_multiplier_scales_its_field_and_nothing_else(name, field):
    base = plant.energyplus_params()
    scaled = cal.apply_multipliers(base, {name: jnp.log(2.0)})
    part, leaf = field
    assert_allclose(getattr(getattr(scaled, part), leaf), 2.0 * getattr(getattr(base, part), leaf), rtol=1e-12)
    changed = [jax.tree_util.keystr(path) for (path, a), b in
               zip(jax.tree_util.tree_leaves_with_path(base), jax.tree_util.tree_leaves(scaled))
               if not np.array_equal(a, b)]
    assert len(changed) == 1, (name, changed)
