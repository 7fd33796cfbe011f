"""Physical consistency of the plant: energy books, bounds over long runs, the non-linearities."""

from __future__ import annotations

import numpy as np
import pytest

from jbc.sims import plant
from jbc.sims.plant import fidelity, heatpump
from jbc.sims.weather.synthetic import synthetic_weather
from tests.helpers import RB20, const_weather


@pytest.fixture(scope="module")
def params():
    return plant.default_params()


@pytest.fixture(scope="module")
def weather_year():
    return synthetic_weather("barcelona", seed=3)


def random_admissible_controls(rng, k: int) -> np.ndarray:
    """Piecewise-constant random setpoints (1-12 h holds) in the ranges, ``sp_tank <= sp_hp - 5``."""
    u = np.empty((k, 9))
    i = 0
    while i < k:
        n = int(rng.integers(4, 49))
        hp = rng.uniform(40.0, 55.0)
        row = np.concatenate([rng.uniform(19.0, 25.0, 4), rng.uniform(35.0, min(50.0, hp - 5.0), 4), [hp]])
        u[i:i + n] = row
        i += n
    return u


def check_physical(traj, state):
    v = {c: np.asarray(traj[c]) for c in traj.channels}
    assert np.all(np.isfinite(np.asarray(traj.values)))
    zones = np.stack([v[f"t_zone_{j}"] for j in range(1, 9)])
    assert zones.min() > 5.0 and zones.max() < 45.0, (zones.min(), zones.max())
    tanks = np.stack([v[f"t_tank_{i}_{n}"] for i in range(1, 5) for n in ("bottom", "sensor", "top")])
    assert tanks.min() > 0.0 and tanks.max() < 70.0, (tanks.min(), tanks.max())
    for name, lo, hi in (("t_loop", 5.0, 65.0), ("t_supply", 5.0, 65.0), ("t_source", 0.0, 20.0),
                         ("hp_on_frac", 0.0, 1.0), ("hp_enabled_frac", 0.0, 1.0), ("p_th", 0.0, 40.0)):
        assert v[name].min() >= lo and v[name].max() <= hi, (name, v[name].min(), v[name].max())
    for name in ("q_hp", "p_hp", "p_pumps", "p_fans", "p_heaters", "q_dhw", "q_tanks"):
        assert v[name].min() >= -1e-9, name
    assert np.all(np.isfinite(np.asarray(state.t_tank)))


def run_year(params, weather, rng, state):
    drivers = plant.make_drivers(params, weather)
    k = drivers.n_steps // 5
    return plant.simulate_chunked(params, state, random_admissible_controls(rng, k), drivers)


def test_energy_balance_closes_over_a_month(params, weather_year):
    drivers = plant.make_drivers(params, weather_year.between("01-01", "01-31"))  # 30 days
    k = drivers.n_steps // 5
    u = random_admissible_controls(np.random.default_rng(0), k)
    s0 = plant.initial_state(params)
    s1, traj = plant.simulate_chunked(params, s0, u, drivers)
    stored = float(plant.stored_heat_j(params, s1) - plant.stored_heat_j(params, s0))
    heat_in = float(np.sum(np.asarray(traj["heat_in"]))) * 900.0e3
    through = float(np.sum(np.asarray(traj["heat_through"]))) * 900.0e3
    assert through > 1e10  # a month of ~10 kW flows
    assert abs(stored - heat_in) <= 1e-6 * through
    # The loop's book: what the heat pump and the pump put in, less the coils' and tanks' heat, is the
    # modelled EnergyPlus imbalance plus the loop's storage change (1.2 MJ/K over a few K: < 0.01 kW
    # over a month).
    book = fidelity.energy_book(traj)
    imbalance = float(np.mean(np.asarray(traj["q_loop_imbalance"])))
    assert book["q_hp"] > 5.0 and abs(imbalance) > 0.5
    assert book["loop_residual"] + imbalance == pytest.approx(0.0, abs=0.01)
    assert book["q_hp_source"] == pytest.approx(book["q_hp"] - book["p_hp"], rel=1e-9)


def test_a_conserving_loop_needs_less_heat_pump_when_the_loop_loses_nothing(params, weather_year):
    # With the imbalance off the heat pump delivers exactly what the coils and tanks take (less the pump's
    # heat); with it on, in January, it runs longer for the same zone heat.
    drivers = plant.make_drivers(params, weather_year.between("01-01", "01-31"))
    k = drivers.n_steps // 5
    u = np.tile(RB20[None], (k, 1))
    conserving = params.replace(loop=params.loop.replace(hp_heat_lost=0.0 * params.loop.hp_heat_lost,
                                                         imbalance_gain_w=0.0 * params.loop.imbalance_gain_w))
    books = []
    for p in (params, conserving):
        _, traj = plant.simulate_chunked(p, plant.initial_state(p), u, drivers)
        books.append(fidelity.energy_book(traj))
    with_imb, without = books
    assert abs(without["loop_residual"]) < 0.01
    assert with_imb["q_hp"] > without["q_hp"] + 1.0
    assert with_imb["q_coils"] == pytest.approx(without["q_coils"], rel=0.05)


def test_physical_over_months_under_random_admissible_controls(params, weather_year):
    # Four months through the summer (free-floating zones, night ventilation), in 30-day pieces
    # (the shape of the energy test's drivers: nothing new to compile).
    rng, state = np.random.default_rng(1), plant.initial_state(params)
    for a, b in (("04-30", "05-30"), ("05-30", "06-29"), ("06-29", "07-29"), ("07-29", "08-28")):
        drivers = plant.make_drivers(params, weather_year.between(a, b))
        state, traj = plant.simulate_chunked(params, state, random_admissible_controls(rng, 96 * 30), drivers)
        check_physical(traj, state)


@pytest.mark.slow
def test_physical_over_seven_years_under_random_admissible_controls(params):
    weather = synthetic_weather("barcelona", seed=11, years=7)
    rng = np.random.default_rng(7)
    state = plant.initial_state(params)
    for year in range(2017, 2024):
        state, traj = run_year(params, weather.between(f"{year}-01-01", f"{year + 1}-01-01"), rng, state)
        check_physical(traj, state)


def test_cop_falls_with_supply_temperature(params):
    t = np.linspace(30.0, 58.0, 15)
    cop = np.asarray(heatpump.cop(params.heat_pump, t, 11.0))
    assert np.all(np.diff(cop) < 0)
    assert 4.7 < cop[0] < 5.3 and 2.3 < cop[-1] < 2.8  # [CAL] table: 5.0 at 30 degC, 2.5 at 55 degC (10 degC source)


@pytest.fixture(scope="module")
def cold_runs(params):
    drivers = plant.make_drivers(params, const_weather(t_out=0.0, days=3))
    k = drivers.n_steps // 5
    out = {}
    for sp_hp in (40.0, 55.0):
        u = np.tile(RB20, (k, 1))
        u[:, 8] = sp_hp
        out[sp_hp] = plant.simulate_chunked(params, plant.initial_state(params), u, drivers)[1]
    return out


def test_low_supply_saturates_fan_coils_on_cold_days(cold_runs):
    def last_day_zone_means(traj):
        return np.array([np.asarray(traj[f"t_zone_mean_{j}"])[-96:].mean() for j in range(1, 9)])

    low, high = last_day_zone_means(cold_runs[40.0]), last_day_zone_means(cold_runs[55.0])
    assert np.all(high > 20.0 - 0.5)  # 55 degC holds every zone in the thermostat band
    assert low.min() < 20.0 - 1.5  # 40 degC: the coils saturate, the worst zone falls well below
    assert np.sum(low < 20.0 - 0.5) >= 2
    # Saturated coils run continuously; the higher supply lowers the COP.
    assert np.asarray(cold_runs[40.0]["hp_cop"]).mean() > np.asarray(cold_runs[55.0]["hp_cop"]).mean() + 0.8


def test_hysteresis_makes_the_heat_pump_cycle(params):
    # A mild, sunny spell: the zones ride the thermostat band, the EMS enable switches on and off.
    drivers = plant.make_drivers(params, const_weather(t_out=14.0, days=3, ghi=120.0))
    k = drivers.n_steps // 5
    _, traj = plant.simulate_chunked(params, plant.initial_state(params), np.tile(RB20, (k, 1)), drivers)
    en = np.asarray(traj["hp_enabled_frac"])[96:]
    on = np.asarray(traj["hp_on_frac"])[96:]
    hourly = en.reshape(-1, 4).mean(axis=1)
    assert 0.05 < en.mean() < 0.95
    assert np.sum((hourly > 0.0) & (hourly < 1.0)) >= 12  # partial hours: on-fraction strictly inside (0, 1)
    switches = np.sum(np.abs(np.diff((en > 0.5).astype(int))))
    assert switches >= 10
    assert 0.0 < on.mean() < en.mean()  # the compressor runs a fraction of the enabled time
    fc = np.asarray(traj["q_fc_1"])[96:]
    assert np.sum(np.abs(np.diff((fc > 1e-6).astype(int)))) >= 6  # the zone thermostat cycles too


def test_the_loop_imbalance_gain_never_heats_the_loop_past_its_setpoint(params):
    lp, dt = params.loop, 180.0
    # no draw, loop 0.5 K below setpoint (2.4 kW short after the pump's heat): the gain covers it,
    # the compressor stays off
    f, t_new, _, _, q_pump, q_imb = heatpump.dispatch(lp, 49.5, 1.0, 30e3, 0.0, 0.0, 50.0, dt)
    assert float(f) == 0.0 and float(t_new) == pytest.approx(50.0, abs=1e-9)
    assert 0.0 < float(q_imb) < float(lp.imbalance_gain_w)
    # loop above its setpoint: no gain, no compressor, it just keeps its heat (plus the pump's)
    f, t_new, _, _, q_pump, q_imb = heatpump.dispatch(lp, 51.0, 1.0, 30e3, 0.0, 0.0, 50.0, dt)
    assert float(f) == 0.0 and float(q_imb) == 0.0 and float(t_new) > 51.0
    # a large draw: the full gain, then the compressor, whose lost share is booked
    g, k = 1000.0, 1000.0 * 30.0  # 20 kW at a 50 degC supply
    f, t_new, _, _, q_pump, q_imb = heatpump.dispatch(lp, 50.0, 1.0, 30e3, g, k, 50.0, dt)
    assert 0.0 < float(f) <= 1.0
    assert float(q_imb) == pytest.approx(float(lp.imbalance_gain_w) - float(lp.hp_heat_lost) * float(f) * 30e3)


def test_a_loop_that_loses_all_the_heat_pumps_heat_is_refused(params):
    with pytest.raises(ValueError, match="LoopParams.hp_heat_lost: expected a share in"):
        params.loop.replace(hp_heat_lost=params.loop.hp_heat_lost * 0.0 + 1.0)
