"""The plant's public surface: names, channels, shapes, time axes, block views, validation."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbc import signals
from jbc.sims import plant
from tests.helpers import RB20, assert_allclose, const_weather

PUBLIC = {
    "BLOCK_CHANNELS", "CONTROL_STEP_S", "DIAGNOSTICS", "Drivers", "EnvelopeParams", "FanCoilParams",
    "GainParams", "GroundParams", "HeatPumpParams", "JaxPlant", "LoopParams", "PLANT_CHANNELS", "PLANT_STEP_S",
    "PLANT_UNITS", "PlantParams", "PlantState", "StepOut", "SUBSTEPS", "TankParams", "advance",
    "default_params", "drivers_to_blocks", "energyplus_params", "initial_state", "make_drivers", "prepare",
    "simulate", "simulate_chunked", "step", "stored_heat_j",
}
@pytest.fixture(scope="module")
def params():
    return plant.default_params()


@pytest.fixture(scope="module")
def drivers(params):
    return plant.make_drivers(params, const_weather(days=3, ghi=150.0))


def test_public_names_are_pinned():
    assert set(plant.__all__) == PUBLIC
    for name in PUBLIC:
        assert hasattr(plant, name)


def test_constants_and_channel_order():
    assert (plant.PLANT_STEP_S, plant.CONTROL_STEP_S, plant.SUBSTEPS) == (180.0, 900.0, 5)
    head = signals.CONTROLS + signals.DISTURBANCES + signals.OUTPUTS + ("p_th", "p_other", "p_pv", "p_el")
    assert plant.PLANT_CHANNELS[:len(head)] == head
    assert len(set(plant.PLANT_CHANNELS)) == len(plant.PLANT_CHANNELS)
    assert len(plant.PLANT_UNITS) == len(plant.PLANT_CHANNELS)
    for name, unit in zip(plant.PLANT_CHANNELS, plant.PLANT_UNITS):
        if name in signals.CHANNELS:
            assert unit == signals.CHANNELS[name].unit, name
    units = dict(zip(plant.PLANT_CHANNELS, plant.PLANT_UNITS))
    assert units["t_tank_3_sensor"] == "degC" and units["q_fc_8"] == "kW" and units["hp_on_frac"] == "1"


def test_make_drivers_shapes_and_time_axis(params, drivers):
    w = const_weather(days=3, ghi=150.0)
    n = 3 * 480
    assert drivers.n_steps == n
    for name in ("t_out", "rh", "ghi", "p_other_kw", "p_pv_kw", "t_mains_c", "inf_extra"):
        assert getattr(drivers, name).shape == (n,), name
    for name in ("q_solar_w", "q_int_w", "q_int_rad_w"):
        assert getattr(drivers, name).shape == (n, 8), name
    assert drivers.dhw_m3_s.shape == (n, 4)
    assert drivers.step_s == 180.0 and drivers.utc_offset_h == 1.0
    assert drivers.start_s == w.start_s - 3600.0 + 180.0
    # Schedules: no appliances before 08:00, the IDF's daily appliance total per day.
    hours = (np.arange(n) * 3 % 1440) / 60.0  # start of each interval, local hours
    p_other = np.asarray(drivers.p_other_kw)
    assert np.all(p_other[(hours >= 0) & (hours < 6)] == 0.0)
    kwh_app = p_other[:480].sum() * 0.05
    assert 29.4 < kwh_app < 29.4 + 8.4  # appliances + lights (dimmed by daylight)
    dhw_l_day = np.asarray(drivers.dhw_m3_s)[:480].sum(axis=0) * 180.0 * 1e3
    assert_allclose(dhw_l_day, [54.3, 104.8, 83.2, 83.2], rtol=5e-3)  # loosened: rounded litres
    assert np.all(np.asarray(drivers.q_solar_w) >= 0.0) and np.all(np.asarray(drivers.q_int_rad_w) >= 0.0)
    assert np.all(np.asarray(drivers.q_int_rad_w) <= np.asarray(drivers.q_int_w))


def test_drivers_of_any_length_are_those_of_the_unpadded_weather(params):
    """`make_drivers` pads the weather to a power-of-two length (one compiled program per such length).
    A 108-hour window has the drivers of the stages run on its own resampled weather, its last hour
    included; a 120-hour window (the same padded length) agrees with it on its first 107 hours (the last
    hour's irradiance depends on the interval after it)."""
    from jbc.sims import pv
    from jbc.sims.plant import envelope

    w = const_weather(days=6, ghi=150.0)
    runs = [plant.make_drivers(params, w.isel(0, h)) for h in (108, 120)]
    assert [d.n_steps for d in runs] == [108 * 20, 120 * 20]
    fine = w.isel(0, 108).resample(plant.PLANT_STEP_S)
    q_win, q_opaque = envelope.solar_gains_w(params.envelope, fine)
    # 1e-9 relative: the same formulas on arrays of another length (XLA fuses them differently)
    for got, want in ((runs[0].ghi, fine.ghi), (runs[0].t_out, fine.t_out), (runs[0].q_solar_w, q_win + q_opaque),
                      (runs[0].p_pv_kw, pv.pv_power(params.pv, fine))):
        assert_allclose(got, want, rtol=1e-9, atol=1e-9)
    n = 107 * 20
    assert runs[1].start_s == runs[0].start_s
    for f in ("t_out", "ghi", "q_solar_w", "q_int_w", "p_other_kw", "p_pv_kw", "dhw_m3_s", "t_mains_c"):
        assert_allclose(getattr(runs[1], f)[:n], getattr(runs[0], f)[:n], rtol=1e-9, atol=1e-9, err_msg=f)


def test_drivers_isel_tile_and_at(drivers):
    sub = drivers.isel(10, 20)
    assert sub.n_steps == 10 and sub.start_s == drivers.start_s + 10 * 180.0
    tiled = sub.tile(3)
    assert tiled.n_steps == 30 and tiled.start_s == sub.start_s
    np.testing.assert_array_equal(tiled.q_solar_w, np.concatenate([sub.q_solar_w] * 3))
    one = drivers.at(3)
    assert one.q_solar_w.shape == (8,) and one.start_s == drivers.start_s


def test_drivers_to_blocks(drivers):
    b = plant.drivers_to_blocks(drivers)
    assert b.channels == plant.BLOCK_CHANNELS and b.step_s == 900.0
    assert b.start_s == drivers.start_s + 4 * 180.0 and b.n_steps == drivers.n_steps // 5
    ghi = np.asarray(drivers.ghi).reshape(-1, 5)
    assert_allclose(b["ghi"], ghi.mean(axis=1))
    assert_allclose(b["t_out"], np.asarray(drivers.t_out)[4::5])
    assert_allclose(b["p_other"], np.asarray(drivers.p_other_kw).reshape(-1, 5).mean(axis=1))


def test_simulate_trajectory_and_consistency_with_advance_and_step(params, drivers):
    k = drivers.n_steps // 5
    u = np.tile(RB20, (k, 1))
    s0 = plant.initial_state(params)
    state, traj = plant.simulate_chunked(params, s0, u, drivers)
    assert isinstance(traj, signals.Trajectory)
    assert traj.channels == plant.PLANT_CHANNELS and traj.units == plant.PLANT_UNITS
    assert traj.values.shape == (k, len(plant.PLANT_CHANNELS))
    assert traj.start_s == drivers.start_s + 4 * 180.0 and traj.step_s == 900.0
    traj.validate()
    assert_allclose(traj.array(signals.CONTROLS), u)
    # advance, block after block == the chunked scan; five steps == one advance.
    advance = jax.jit(plant.advance)
    s = s0
    for k in range(6):
        # start_s is static: keep it fixed so that one compiled program serves every block
        block = dataclasses.replace(drivers.isel(5 * k, 5 * k + 5), start_s=drivers.start_s)
        s, v = advance(params, s, u[k], block)
        assert_allclose(v, traj.values[k], rtol=1e-12, atol=1e-12)
    s_adv, v0 = advance(params, s0, RB20, drivers.isel(0, 5))
    step = jax.jit(plant.step)
    s = s0
    for i in range(5):
        s, out = step(params, s, RB20, drivers.at(i))
    for a, b in zip(jax.tree_util.tree_leaves(s), jax.tree_util.tree_leaves(s_adv)):
        assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    assert_allclose(out.t_air, v0[traj.index("t_zone_1"):traj.index("t_zone_8") + 1], rtol=1e-12)
    assert float(out.p_el_kw) == pytest.approx(float(out.p_th_kw + out.p_other_kw))
    # Chunks report progress; the final state continues the run exactly.
    calls = []
    s_half, _ = plant.simulate_chunked(params, s0, u[:192], drivers, callback=lambda i, n: calls.append((i, n)))
    assert calls == [(96, 192), (192, 192)]
    s_end, rest = plant.simulate_chunked(params, s_half, u[192:], drivers.isel(5 * 192, 5 * 288))
    assert_allclose(rest.values, traj.values[192:], rtol=0, atol=0)
    assert_allclose(s_end.t_tank, state.t_tank, rtol=0, atol=0)


def test_validation_messages(params, drivers):
    s0 = plant.initial_state(params)
    with pytest.raises(ValueError, match=r"u_c: expected shape \[K, 9\]"):
        plant.simulate(params, s0, np.zeros((4, 8)), drivers)
    with pytest.raises(ValueError, match="drivers cover"):
        plant.simulate(params, s0, np.tile(RB20, (drivers.n_steps, 1)), drivers)
    with pytest.raises(ValueError, match=r"advance: u_c: sp_zone_1 at index 0 is nan; expected \[19.0, 25.0\] degC"):
        plant.advance(params, s0, np.full(9, np.nan), drivers.isel(0, 5))
    hot = np.tile(RB20, (4, 1))
    hot[2, 8] = 60.0  # plants take any setpoints within the ranges (jbc.constraints), no others
    with pytest.raises(ValueError, match=r"simulate: u_c: sp_hp at index 2 is 60.0; expected \[40.0, 55.0\]"):
        plant.simulate(params, s0, hot, drivers)
    with pytest.raises(ValueError, match=r"drivers.t_out: expected shape \[5\], got \[4\]"):
        plant.advance(params, s0, RB20, drivers.isel(0, 4))
    with pytest.raises(ValueError, match="wind"):
        plant.make_drivers(params, const_weather(days=1, wind=None))
    bad = const_weather(days=1)
    with pytest.raises(ValueError, match="t_out"):
        plant.make_drivers(params, dataclasses.replace(bad, t_out=bad.t_out.at[3].set(jnp.nan)))
    # A malformed part is refused where it is built.
    with pytest.raises(ValueError, match=r"EnvelopeParams.h_inf_w_per_k: expected shape \[8\]"):
        dataclasses.replace(params.envelope, h_inf_w_per_k=params.envelope.h_inf_w_per_k[:4])
    with pytest.raises(ValueError, match="ua_w_per_k: expected values >= 0"):
        dataclasses.replace(params.fan_coils, ua_w_per_k=-params.fan_coils.ua_w_per_k)
    # Parameters rebuilt from leaves skip construction: the front doors' validate() still refuses them.
    negative = jax.tree_util.tree_map(lambda x: -x, params)
    with pytest.raises(ValueError, match="expected values >= 0"):
        plant.make_drivers(negative, const_weather(days=1))
    with pytest.raises(ValueError, match="expected values >= 0"):
        plant.initial_state(negative)


def test_energyplus_params_differ_only_in_pv():
    a, b = plant.default_params(), plant.energyplus_params()
    assert b.pv.surface_tilt_deg == 32.0 and a.pv.surface_tilt_deg == 40.0
    la, lb = jax.tree_util.tree_leaves(a.replace(pv=None)), jax.tree_util.tree_leaves(b.replace(pv=None))
    for x, y in zip(la, lb):
        assert_allclose(x, y)
