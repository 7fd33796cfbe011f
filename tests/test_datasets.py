"""Data sets: open-loop runs of the plants under the paper's excitations, and their files.

Sizes are small: two-day runs on a cheap hand-made weather (the default synthetic weather is
replaced by it through a stand-in that records the seed asked for), every JAX run on the same
driver shapes so the plant and its drivers compile once; one EnergyPlus day.
"""

from __future__ import annotations

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbc import calendar, constraints, signals
from jbc.experiments import datasets as ds
from jbc.sims import excitation as ex
from jbc.sims.energyplus import EnergyPlusPlant, energyplus_available
from jbc.sims.plant import PLANT_CHANNELS, JaxPlant
from jbc.sims.weather import BARCELONA, Weather
from tests.helpers import assert_allclose

BLOCKS = 150  # 1.6 days: the last chunk of 96 blocks is padded and cut


def _toy_weather(days: int = 59) -> Weather:
    """Hourly weather from 1 January 2017 (local): a clear-sky-like sun, a diurnal temperature cycle."""
    n = 24 * days
    h = np.arange(1, n + 1) - 0.5  # interval mid-points, local hours
    hod = h % 24
    sun = np.clip(np.sin(np.pi * (hod - 7.5) / 10.0), 0.0, None)
    ghi = 550.0 * sun
    dhi = 0.3 * ghi
    start = calendar.parse_local_time("2017-01-01 01:00", year=2017, utc_offset_h=BARCELONA.utc_offset_h)
    f = lambda x: jnp.asarray(x, jnp.float64)  # noqa: E731
    return Weather(ghi=f(ghi), dni=f(1.5 * (ghi - dhi)), dhi=f(dhi),
                   t_out=f(10.0 + 4.0 * np.sin(2 * np.pi * (hod - 9.0) / 24.0)),
                   rh=f(70.0 - 10.0 * np.sin(2 * np.pi * (hod - 9.0) / 24.0)), wind=f(np.full(n, 3.0)),
                   location=BARCELONA, start_s=start, step_s=3600.0).validate()


@pytest.fixture(scope="module")
def toy_weather():
    return _toy_weather()


@pytest.fixture(scope="module")
def weather_calls(toy_weather):
    """Replace the default synthetic weather with the toy weather; the calls made, in order."""
    calls = []

    def fake(location="barcelona", seed=0, years=1, *, start_year=2017, **kw):
        calls.append(dict(location=location, seed=seed, years=years, start_year=start_year))
        return toy_weather

    mp = pytest.MonkeyPatch()
    mp.setattr(ds, "synthetic_weather", fake)
    yield calls
    mp.undo()


@pytest.fixture(scope="module")
def lssnl(weather_calls):
    return ds.lssnl_training_set(BLOCKS, seed=1, progress=False)


def test_lssnl_training_set(lssnl, weather_calls):
    traj, meta = lssnl
    assert traj.channels == PLANT_CHANNELS
    assert traj.n_steps == BLOCKS and traj.step_s == 900.0
    assert str(traj.datetimes()[0]) == "2017-02-01T00:15:00"  # block ends, local standard time
    assert np.isfinite(np.asarray(traj.values)).all()
    # the controls applied are the multisine of the set's excitation key, with the set's options
    u = ex.multisine(ds.excitation_key(1, "lssnl_training"), BLOCKS, **ds.LSSNL_EXCITATION)
    assert meta["excitation_options"] == ds.LSSNL_EXCITATION
    np.testing.assert_array_equal(traj.array(signals.CONTROLS), u)
    constraints.check_controls(traj.array(signals.CONTROLS))
    for name in signals.OUTPUTS:
        assert 10.0 < float(traj[name].min()) and float(traj[name].max()) < 35.0
    assert weather_calls[0] == dict(location="barcelona", seed=1, years=1, start_year=2017)
    assert meta["dataset"] == "lssnl_training" and meta["seed"] == 1 and meta["points"] == BLOCKS
    assert meta["weather_seed"] == 1 and meta["plant"] == "jax" and meta["excitation"] == "multisine"
    assert meta["start_local"] == "2017-02-01T00:00:00"


def test_pieces_carry_the_state(lssnl, toy_weather):
    """Two pieces (a day, then a padded remainder) give the one-piece run, warm-up included."""
    traj, _ = lssnl
    u = traj.array(signals.CONTROLS)
    t0 = calendar.parse_local_time("02-01", year=2017, utc_offset_h=1.0)
    two = JaxPlant().simulate(u, toy_weather, t0, piece_days=1)
    assert two.start_s == traj.start_s and two.channels == traj.channels
    # the drivers of each piece come from its own weather slice: equal to rounding
    assert_allclose(two.values, traj.values, rtol=0, atol=1e-8)


def test_test_set_and_neural_set(weather_calls):
    n_calls = len(weather_calls)
    test, meta = ds.test_set(3, start="02-01", stop="02-03", progress=False)
    assert weather_calls[n_calls]["seed"] == ds.TEST_WEATHER_OFFSET + 3 == meta["weather_seed"]
    assert test.n_steps == 192 and str(test.datetimes()[-1]) == "2017-02-03T00:00:00"
    np.testing.assert_array_equal(test.array(signals.CONTROLS), ex.test_profile(ds.excitation_key(3, "test"), 192))
    neural, meta_n = ds.neural_training_set(seed=3, start="02-01", stop="02-03", progress=False)
    assert weather_calls[n_calls + 1]["seed"] == 3 == meta_n["weather_seed"]
    np.testing.assert_array_equal(neural.array(signals.CONTROLS),
                                  ex.piecewise_constant(ds.excitation_key(3, "neural_training"), 192))
    ridge, meta_r = ds.ridge_training_set(192, 3, start="02-01", progress=False)
    assert weather_calls[n_calls + 2]["seed"] == 3 == meta_r["weather_seed"]
    np.testing.assert_array_equal(ridge.array(signals.CONTROLS),
                                  ex.piecewise_constant(ds.excitation_key(3, "ridge_training"), 192))
    assert ridge.n_steps == 192 and meta_r["points"] == 192 and meta_r["excitation_options"] == {"hold_blocks": [4, 96]}
    assert meta["dataset"] == "test" and meta_n["dataset"] == "neural_training" and meta_r["dataset"] == "ridge_training"
    for traj in (test, neural, ridge):
        assert np.isfinite(np.asarray(traj.values)).all()
    # one seed, four distinct excitation keys
    keys = [ds.excitation_key(3, k) for k in ("lssnl_training", "neural_training", "test", "ridge_training")]
    data = [np.asarray(jax.random.key_data(k)) for k in keys]
    assert len({d.tobytes() for d in data}) == 4


def test_identify_with_a_held_setpoint_ridge(weather_calls, tmp_path, capsys):
    """``jbc identify --ridge-data held``: the linear model the multisine's, the ridge on the held set alone
    (the module's sizes and toy weather: 150 multisine and 192 held blocks)."""
    from jbc.cli import main
    from jbc.models import load_lss_nl

    common = ["--points", str(BLOCKS), "--block-rows", "5", "--seed", "3", "--ridge-mean", "constant", "--memory",
              "none", "--quiet"]
    assert main(["identify", *common, "--ridge-data", "multisine", "--out", str(tmp_path / "m.h5")]) == 0
    assert main(["identify", *common, "--ridge-data", "held", "--ridge-points", "192",
                 "--out", str(tmp_path / "held.h5")]) == 0
    assert "ridge on 192 held-setpoint samples" in capsys.readouterr().out
    (model, meta), (held, held_meta) = load_lss_nl(tmp_path / "m.h5"), load_lss_nl(tmp_path / "held.h5")
    assert meta["ridge_data"] == "multisine" and meta["ridge_dataset"] is None
    assert held_meta["ridge_data"] == "held" and held_meta["ridge_dataset"]["dataset"] == "ridge_training"
    for a, b in zip(jax.tree_util.tree_leaves(held.linear), jax.tree_util.tree_leaves(model.linear)):
        np.testing.assert_array_equal(a, b)
    r = held.ridge  # its training points' controls are the held set's excitation
    x = np.asarray(r.x_train) * np.asarray(r.x_scaler.scale) + np.asarray(r.x_scaler.mean)
    assert x.shape == (192, 20) and np.all(np.asarray(r.offset) != 0.0)  # centred
    assert_allclose(x[:, :len(signals.CONTROLS)], ex.piecewise_constant(ds.excitation_key(3, "ridge_training"), 192),
                    rtol=1e-12, atol=1e-12)


def test_default_spans():
    # the paper's spans, without running anything
    t0, t1, _ = ds._span("01-01", "05-01", None, years=None)
    assert ds._n_blocks(t0, t1) == 120 * 96  # January to April 2017
    t0, t1, _ = ds._span("01-01", None, None, years=7)
    assert ds._n_blocks(t0, t1) == (7 * 365 + 1) * 96  # 2017-2023, one leap day


def test_save_load_round_trip(lssnl, tmp_path):
    traj, meta = lssnl
    path = tmp_path / "lssnl.h5"
    ds.save_dataset(traj, path, **meta, note="round trip", options={"band": (0.1, 0.2)})
    back, meta_back = ds.load_dataset(path)
    np.testing.assert_array_equal(back.values, traj.values)
    assert (back.channels, back.units, back.start_s, back.step_s, back.utc_offset_h) == \
        (traj.channels, traj.units, traj.start_s, traj.step_s, traj.utc_offset_h)
    assert meta_back == {**meta, "note": "round trip", "options": {"band": [0.1, 0.2]}}
    with h5py.File(path) as f:
        assert f.attrs["format"] == ds.FORMAT and f.attrs["format_version"] == ds.FORMAT_VERSION


def test_wrong_and_corrupt_files(lssnl, tmp_path):
    traj, meta = lssnl
    with pytest.raises(ValueError, match="no such file"):
        ds.load_dataset(tmp_path / "missing.h5")
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not an HDF5 file" * 100)
    with pytest.raises(ValueError, match="not a readable HDF5"):
        ds.load_dataset(junk)
    plain = tmp_path / "plain.h5"
    traj.to_hdf5(plain)  # a trajectory file, not a data set
    with pytest.raises(ValueError, match="format"):
        ds.load_dataset(plain)
    good = tmp_path / "good.h5"
    ds.save_dataset(traj, good, **meta)
    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ValueError):
        ds.load_dataset(truncated)
    newer = tmp_path / "newer.h5"
    ds.save_dataset(traj, newer)
    with h5py.File(newer, "a") as f:
        f.attrs["format_version"] = ds.FORMAT_VERSION + 1
    with pytest.raises(ValueError, match="format_version"):
        ds.load_dataset(newer)
    with h5py.File(newer, "a") as f:
        f.attrs["format_version"] = ds.FORMAT_VERSION
        f.attrs["meta"] = "{not json"
    with pytest.raises(ValueError, match="meta"):
        ds.load_dataset(newer)
    with h5py.File(newer, "a") as f:
        f.attrs["meta"] = "{}"
        del f["trajectory"]["values"]
    with pytest.raises(ValueError, match="values"):
        ds.load_dataset(newer)
    with pytest.raises(ValueError, match="meta"):
        ds.save_dataset(traj, tmp_path / "bad_meta.h5", when=object())


def test_generate_validates(toy_weather):
    u = np.tile(np.array([20.0] * 4 + [40.0] * 4 + [50.0]), (96, 1))
    with pytest.raises(ValueError, match="u_c"):
        ds.generate(u[:, :8], toy_weather, "02-01")
    with pytest.raises(ValueError, match="sp_zone_1"):
        ds.generate(np.where(np.arange(9) == 0, 30.0, u), toy_weather, "02-01")
    with pytest.raises(ValueError, match="plant"):
        ds.generate(u, toy_weather, "02-01", plant="trnsys")  # not a jbc.sims.interface.Plant
    with pytest.raises(ValueError, match="weather"):
        ds.generate(u, {"t_out": 1.0}, "02-01")
    with pytest.raises(ValueError, match="weather: covers"):
        ds.generate(u, toy_weather, "06-01")
    with pytest.raises(ValueError, match="start"):
        ds.generate(u, toy_weather, "02-30")
    with pytest.raises(ValueError, match="JaxPlant.params: expected a jbc.sims.plant.PlantParams"):
        JaxPlant(params="default")
    with pytest.raises(ValueError, match="warmup_days"):
        ds.generate(u, toy_weather, "02-01", warmup_days=-1)
    with pytest.raises(ValueError, match="points"):
        ds.lssnl_training_set(1, seed=0, weather=toy_weather)
    with pytest.raises(ValueError, match="seed"):
        ds.lssnl_training_set(100, seed=-1, weather=toy_weather)
    with pytest.raises(ValueError, match="stop"):
        ds.test_set(0, start="03-01", stop="02-01", weather=toy_weather)
    off_grid = toy_weather.start_s + 7 * 60.0  # 7 minutes past a full hour
    with pytest.raises(ValueError, match="start"):
        ds.generate(u, toy_weather, off_grid + 31 * 86400.0, warmup_days=0)


@pytest.mark.skipif(not energyplus_available(), reason='needs EnergyPlus 25.2: pip install "jbc[energyplus]"')
def test_energyplus_day(energym_dir, iwec_epw):
    """One EnergyPlus day: 90 blocks run as a whole day and cut, in the mapped channels."""
    u = np.asarray(ex.multisine(jax.random.key(5), 90))
    plant = EnergyPlusPlant(energym_dir / "Apartments_heavy_th.idf")
    traj = ds.generate(u, iwec_epw, "02-01", plant=plant, progress=False)
    assert traj.channels == plant.recorded_channels
    assert {*signals.CONTROLS, *signals.OUTPUTS, "p_th", "p_el", "p_pv", "t_out"} <= set(traj.channels)
    assert traj.n_steps == 90 and str(traj.datetimes()[0]) == "2017-02-01T00:15:00"
    assert_allclose(traj.array(signals.CONTROLS), u)
    assert np.isfinite(np.asarray(traj.values)).all()
    with pytest.raises(ValueError, match="midnight"):
        ds.generate(u, iwec_epw, "02-01 06:00", plant=plant)
