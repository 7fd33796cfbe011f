"""Weather pytree, EPW reading/writing and resampling."""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbc import calendar
from jbc.sims.weather import BARCELONA, Location, Weather, read_epw, resample, write_epw
from jbc.sims.weather.epw import read_epw_header
from jbc.sims.weather.resampling import split_interval_means
from tests.helpers import assert_allclose

JAN1 = calendar.parse_local_time("2017-01-01 01:00", year=2017, utc_offset_h=1.0)


def small_weather(days=2, step_s=3600.0) -> Weather:
    n = int(days * 86400 / step_s)
    hours = (np.arange(n) + 1) * step_s / 3600.0
    sun = np.clip(np.sin((hours % 24 - 6.5) / 11 * np.pi), 0, None)
    ghi = np.round(600 * sun)
    return Weather(ghi=jnp.asarray(ghi), dni=jnp.asarray(np.round(500 * sun)), dhi=jnp.asarray(np.round(150 * sun)),
                   t_out=jnp.asarray(np.round(10 + 4 * np.sin(hours / 24 * 2 * np.pi), 1)),
                   rh=jnp.asarray(np.round(70 - 10 * sun)), wind=jnp.asarray(np.full(n, 3.2)),
                   location=BARCELONA, start_s=JAN1 - 3600.0 + step_s, step_s=step_s).validate()


# -- reading the real Barcelona files ------------------------------------------

@pytest.mark.parametrize("name", ["iwec_epw", "tmyx_epw"])
def test_read_epw_matches_pvlib(name, request):
    pvlib_epw = pytest.importorskip("pvlib.iotools")
    path = request.getfixturevalue(name)
    w = read_epw(path)
    df, meta = pvlib_epw.read_epw(path)
    assert w.n_steps == 8760 and w.step_s == 3600.0
    for ours, theirs in [("t_out", "temp_air"), ("rh", "relative_humidity"), ("ghi", "ghi"), ("dni", "dni"),
                         ("dhi", "dhi"), ("wind", "wind_speed")]:
        assert_allclose(getattr(w, ours), df[theirs].to_numpy(), rtol=0, atol=0, err_msg=ours)
    assert (float(w.location.latitude_deg), float(w.location.longitude_deg)) == (meta["latitude"], meta["longitude"])
    assert w.location.utc_offset_h == meta["TZ"] and float(w.location.elevation_m) == meta["altitude"]
    # hour-ending stamps in local standard time; EnergyPlus runs this file as 2017
    assert str(w.datetimes()[0]) == "2017-01-01T01:00:00" and str(w.datetimes()[-1]) == "2018-01-01T00:00:00"
    # pvlib labels each row by the start of its hour: same instants, one hour earlier
    assert (df.index[1:3].hour == [1, 2]).all()


def test_between_selects_february_and_march(iwec_epw):
    feb_mar = read_epw(iwec_epw).between("02-01", "04-01")
    assert feb_mar.n_steps == 59 * 24
    assert str(feb_mar.datetimes()[0]) == "2017-02-01T01:00:00"
    assert str(feb_mar.datetimes()[-1]) == "2017-04-01T00:00:00"


def test_round_trip_real_file(iwec_epw, tmp_path):
    w = read_epw(iwec_epw)
    out = tmp_path / "copy.epw"
    write_epw(out, w, header=read_epw_header(iwec_epw))
    back = read_epw(out)
    assert back.start_s == w.start_s and back.step_s == w.step_s
    for k, v in w.series().items():
        assert_allclose(getattr(back, k), v, rtol=0, atol=0, err_msg=k)
    assert read_epw_header(out).lines[1:7] == read_epw_header(iwec_epw).lines[1:7]


# -- round trips and errors on files made here ------------------------------------

@pytest.mark.parametrize("step_s", [3600.0, 900.0])
def test_round_trip_generated(tmp_path, step_s):
    w = small_weather(step_s=step_s)
    out = tmp_path / "gen.epw"
    write_epw(out, w)
    back = read_epw(out, year=2017)
    assert back.step_s == step_s and back.n_steps == w.n_steps and back.start_s == w.start_s
    for k, v in w.series().items():
        # the file holds temperatures and wind to 0.1, humidity and irradiance to 1
        assert_allclose(getattr(back, k), v, rtol=0, atol=0.051 if k in ("t_out", "wind") else 0.51, err_msg=k)


def _write_rows(tmp_path, edit):
    path = tmp_path / "w.epw"
    write_epw(path, small_weather())
    lines = path.read_text(encoding="latin-1").splitlines()
    edit(lines)
    path.write_text("\n".join(lines) + "\n", encoding="latin-1")
    return path


def _set_field(lines, line_no, col, value):
    fields = lines[line_no - 1].split(",")
    fields[col] = value
    lines[line_no - 1] = ",".join(fields)


def test_malformed_number_names_line_and_field(tmp_path):
    path = _write_rows(tmp_path, lambda ls: _set_field(ls, 12, 6, "warm"))
    with pytest.raises(ValueError, match=r"line 12: dry bulb temperature: expected a number, got 'warm'"):
        read_epw(path)


def test_short_row(tmp_path):
    path = _write_rows(tmp_path, lambda ls: ls.__setitem__(9, "2017,1,1,2,60,x,1.0"))
    with pytest.raises(ValueError, match="line 10: expected 35 comma-separated fields, got 7"):
        read_epw(path)


def test_out_of_sequence(tmp_path):
    path = _write_rows(tmp_path, lambda ls: _set_field(ls, 15, 3, "9"))
    with pytest.raises(ValueError, match="line 15: record out of sequence"):
        read_epw(path)


def test_bad_header(tmp_path):
    path = _write_rows(tmp_path, lambda ls: ls.__setitem__(0, "LOCATION,x,-,-,src,-,95.0,2.0,1.0,5.0"))
    with pytest.raises(ValueError, match=r"line 1: Location.latitude_deg: expected finite values in \[-90, 90\]"):
        read_epw(path)
    path = _write_rows(tmp_path, lambda ls: ls.__setitem__(0, "NOT A LOCATION"))
    with pytest.raises(ValueError, match="line 1: expected 'LOCATION"):
        read_epw(path)


def test_out_of_range_value(tmp_path):
    path = _write_rows(tmp_path, lambda ls: _set_field(ls, 20, 8, "130"))
    with pytest.raises(ValueError, match=r"line 20: relative humidity: 130.0 is outside the admissible \[0.0, 100.0\]"):
        read_epw(path)


def test_missing_codes_filled_or_refused(tmp_path):
    def edit(ls):
        _set_field(ls, 12, 6, "99.9")
        _set_field(ls, 13, 6, "99.9")
    path = _write_rows(tmp_path, edit)
    with pytest.warns(UserWarning, match="filled 2 missing dry bulb temperature"):
        w = read_epw(path)
    t = np.asarray(w.t_out)
    assert_allclose(t[3:5], t[2] + (t[5] - t[2]) * np.array([1, 2]) / 3)
    with pytest.raises(ValueError, match="line 12: dry bulb temperature: missing value 99.9"):
        read_epw(path, fill_missing=False)


def test_file_without_wind(tmp_path):
    w = small_weather()
    path = tmp_path / "nowind.epw"
    write_epw(path, Weather(**{**w.series(), "wind": None}, location=w.location, start_s=w.start_s, step_s=w.step_s))
    assert read_epw(path).wind is None


def test_no_such_file(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        read_epw(tmp_path / "nope.epw")


# -- the Weather pytree ------------------------------------------------------------

def test_validate_messages():
    w = small_weather()
    with pytest.raises(ValueError, match="Weather.ghi: sample 3 .* is nan"):
        Weather(**{**w.series(), "ghi": w.ghi.at[3].set(jnp.nan)}, location=w.location, start_s=w.start_s,
                step_s=w.step_s).validate()
    with pytest.raises(ValueError, match=r"Weather.rh: expected shape \[T\]"):
        Weather(**{**w.series(), "rh": w.rh[:, None]}, location=w.location, start_s=w.start_s,
                step_s=w.step_s).validate()
    with pytest.raises(ValueError, match="Weather.dni: expected 48 samples"):
        Weather(**{**w.series(), "dni": w.dni[:10]}, location=w.location, start_s=w.start_s,
                step_s=w.step_s).validate()
    with pytest.raises(ValueError, match=r"Weather.t_out: sample 0 .* outside the admissible"):
        Weather(**{**w.series(), "t_out": w.t_out.at[0].set(99.0)}, location=w.location, start_s=w.start_s,
                step_s=w.step_s).validate()
    with pytest.raises(ValueError, match="Location.utc_offset_h"):
        Location(0.0, 0.0, 0.0, utc_offset_h=20.0).validate()


def test_weather_is_a_pytree():
    w = small_weather()
    total = jax.jit(lambda w: w.ghi.sum() + w.location.latitude_deg)(w)
    assert_allclose(total, float(np.sum(w.ghi)) + 41.28)
    batch = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), w)
    assert jax.vmap(lambda w: w.t_out.mean())(batch).shape == (2,)


# -- resampling ---------------------------------------------------------------------

def test_upsampling_conserves_irradiation_and_interpolates_temperature():
    w = small_weather()
    fine = resample(w, 180.0)
    assert fine.n_steps == w.n_steps * 20 and fine.step_s == 180.0
    # the same intervals: first fine interval ends 3 min after the first hour starts
    assert fine.start_s == w.start_s - 3600 + 180 and fine.times_s()[-1] == w.times_s()[-1]
    for k in ("ghi", "dni", "dhi"):
        hourly = np.asarray(getattr(fine, k)).reshape(-1, 20).mean(axis=1)
        assert_allclose(hourly, getattr(w, k), rtol=1e-12, atol=1e-9, err_msg=k)
        assert np.all(np.asarray(getattr(fine, k)) >= 0)
    night = np.asarray(w.ghi) == 0
    # a dark hour between dark hours stays exactly dark
    inner = night & np.roll(night, 1) & np.roll(night, -1)
    assert np.all(np.asarray(fine.ghi).reshape(-1, 20)[inner] == 0)
    # instantaneous values: the fine grid hits the hourly stamps exactly, linear in between
    assert_allclose(np.asarray(fine.t_out)[19::20], w.t_out)
    assert_allclose(np.asarray(fine.t_out)[20 + 9], w.t_out[0] + (w.t_out[1] - w.t_out[0]) * 10 / 20)


def test_upsampled_profile_is_smooth():
    # a smooth day resampled from hourly means comes close to the true 3-minute profile
    t = (np.arange(24 * 20) + 0.5) / 20  # hours, mid-interval
    truth = 800 * np.clip(np.sin((t - 6) / 12 * np.pi), 0, None)
    hourly = truth.reshape(24, 20).mean(axis=1)
    fine = np.asarray(split_interval_means(jnp.asarray(hourly), 20))
    assert np.max(np.abs(fine - truth)) < 0.015 * truth.max()  # piecewise-constant errs by 12 %


def test_downsampling_and_inverse():
    w = small_weather()
    fine = resample(w, 900.0)
    back = resample(fine, 3600.0)
    assert back.start_s == w.start_s and back.n_steps == w.n_steps
    for k, v in w.series().items():
        assert_allclose(getattr(back, k), v, rtol=1e-12, atol=1e-9, err_msg=k)


def test_resample_errors():
    w = small_weather()
    with pytest.raises(ValueError, match="must divide"):
        resample(w, 1000.0)
    with pytest.raises(ValueError, match="whole multiple"):
        resample(w, 5000.0)


def test_resample_jit_and_grad():
    w = small_weather()
    jitted = jax.jit(resample, static_argnums=1)(w, 900.0)
    eager = resample(w, 900.0)
    assert_allclose(jitted.ghi, eager.ghi)
    g = jax.grad(lambda x: split_interval_means(x, 5).sum())(w.ghi)
    # total energy is linear in the hourly means: d(sum of 5 sub-means)/d(mean) = 5
    assert_allclose(g, np.full(w.n_steps, 5.0), rtol=1e-10)
