"""Bad weather input: truncated or malformed EPW files are refused, resampling stays admissible.

A clear ``ValueError`` (file, line, what was expected) or an admissible,
energy-conserving result; never a silent wrong number.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbc import calendar
from jbc.sims.pv import PAPER_PV, pv_power
from jbc.sims.weather import BARCELONA, Weather, read_epw, resample, write_epw
from jbc.sims.weather.core import RANGES
from jbc.sims.weather.resampling import split_within_range
from jbc.sims.weather.resampling import split_interval_means
from tests.helpers import assert_allclose


def hourly_weather(days=2, year=2017) -> Weather:
    """A clear-sky-like hourly weather from local midnight of 1 January ``year``."""
    n = 24 * days
    hours = np.arange(n) + 1.0
    sun = np.clip(np.sin((hours % 24 - 6.5) / 11 * np.pi), 0, None)
    start_s = calendar.parse_local_time(f"{year}-01-01", year=year, utc_offset_h=1.0) + 3600.0
    return Weather(ghi=jnp.asarray(np.round(600 * sun)), dni=jnp.asarray(np.round(500 * sun)),
                   dhi=jnp.asarray(np.round(150 * sun)), t_out=jnp.asarray(np.round(10 + 4 * sun, 1)),
                   rh=jnp.asarray(np.round(70 - 10 * sun)), wind=jnp.full((n,), 3.2),
                   location=BARCELONA, start_s=start_s, step_s=3600.0).validate()


def _lines(path):
    return path.read_text(encoding="latin-1").splitlines()


def _write(path, lines):
    path.write_text("\n".join(lines) + "\n", encoding="latin-1")
    return path


# -- (A) truncated and malformed EPW files ----------------------------------------------

def test_full_year_missing_its_last_row(iwec_epw, tmp_path):
    path = _write(tmp_path / "short.epw", _lines(iwec_epw)[:-1])  # 8,759 rows
    with pytest.raises(ValueError, match=r"short\.epw: DATA PERIODS \(line 8\) declares 1/1-12/31 \(365 days, "
                                         r"8760 records at 1 per hour\), found 8759 data rows: the file is "
                                         r"truncated"):
        read_epw(path)


def test_half_year_cut_at_a_row_boundary(iwec_epw, tmp_path):
    path = _write(tmp_path / "half.epw", _lines(iwec_epw)[:8 + 4380])
    with pytest.raises(ValueError, match=r"half\.epw: DATA PERIODS .* declares 1/1-12/31 .* found 4380 data rows"):
        read_epw(path)


def test_last_row_cut_mid_row(iwec_epw, tmp_path):
    lines = _lines(iwec_epw)
    lines[-1] = ",".join(lines[-1].split(",")[:25])  # a download cut inside the last row
    path = _write(tmp_path / "cut.epw", lines)
    with pytest.raises(ValueError, match=r"cut\.epw: line 8768: expected 35 comma-separated fields, got 25 "
                                         r"\(the row is cut short\)"):
        read_epw(path)


def test_generated_file_truncated(tmp_path):
    path = tmp_path / "gen.epw"
    write_epw(path, hourly_weather(days=2))
    _write(path, _lines(path)[:-5])
    with pytest.raises(ValueError, match=r"gen\.epw: DATA PERIODS \(line 8\) declares 1/1-1/2 \(2 days, 48 records "
                                         r"at 1 per hour\), found 43 data rows: the file is truncated"):
        read_epw(path)


def test_sub_hourly_file_truncated(tmp_path):
    w = hourly_weather(days=1).resample(900.0)
    path = tmp_path / "q.epw"
    write_epw(path, w)
    assert read_epw(path, year=2017).n_steps == 96
    _write(path, _lines(path)[:-4])  # the last hour's four records
    with pytest.raises(ValueError, match=r"declares 1/1-1/1 \(1 day, 96 records at 4 per hour\), found 92"):
        read_epw(path)


def test_more_rows_than_declared(tmp_path):
    path = tmp_path / "long.epw"
    write_epw(path, hourly_weather(days=2))
    lines = _lines(path)
    lines[7] = lines[7].rsplit(",", 1)[0] + ", 1/ 1"  # the header says one day
    _write(path, lines)
    with pytest.raises(ValueError, match=r"declares 1/1-1/1 \(1 day, 24 records .* found 48 data rows: the file "
                                         r"holds more than its header declares"):
        read_epw(path)


@pytest.mark.parametrize("n_fields", [22, 34, 36])
def test_row_with_a_wrong_number_of_fields(tmp_path, n_fields):
    path = tmp_path / "w.epw"
    write_epw(path, hourly_weather())
    lines = _lines(path)
    fields = lines[19].split(",")
    lines[19] = ",".join(fields[:n_fields] if n_fields < 35 else fields + ["0"] * (n_fields - 35))
    _write(path, lines)
    with pytest.raises(ValueError, match=rf"w\.epw: line 20: expected 35 comma-separated fields, got {n_fields}"):
        read_epw(path)


def test_first_record_not_on_the_declared_start(tmp_path):
    path = tmp_path / "w.epw"
    write_epw(path, hourly_weather())
    lines = _lines(path)
    lines[7] = lines[7].replace(" 1/ 1,", " 1/ 3,", 1)
    _write(path, lines)
    with pytest.raises(ValueError, match=r"w\.epw: line 9: the first record is on 1/1, the DATA PERIODS line "
                                         r"\(line 8\) declares a start on 1/3"):
        read_epw(path)


@pytest.mark.parametrize("bad", ["DATA PERIODS,1,1,Data,Sunday", "DATA PERIODS,1,1,Data,Sunday,13/1,12/31",
                                 "DATA PERIODS,1,1,Data,Sunday,1/1,Dec"])
def test_malformed_data_periods(tmp_path, bad):
    path = tmp_path / "w.epw"
    write_epw(path, hourly_weather())
    lines = _lines(path)
    lines[7] = bad
    _write(path, lines)
    with pytest.raises(ValueError, match=r"w\.epw: line 8: DATA PERIODS"):
        read_epw(path)


def test_leap_year_file_reads_whole(tmp_path):
    w = hourly_weather(days=366, year=2016)
    path = tmp_path / "leap.epw"
    write_epw(path, w)
    back = read_epw(path, year=2016)
    assert back.n_steps == 8784 and back.start_s == w.start_s
    _write(path, _lines(path)[:-24])  # 31 December missing
    with pytest.raises(ValueError, match=r"declares 1/1-12/31 \(366 days, 8784 records .* found 8760"):
        read_epw(path)


# -- (B) resampling keeps admissible values and each hour's energy ------------------------

def _with_dni(w: Weather, k: int, value: float) -> Weather:
    return dataclasses.replace(w, dni=w.dni.at[k].set(value))


def _check_admissible_and_conserving(coarse: Weather, fine: Weather, n: int):
    for k in ("ghi", "dni", "dhi"):
        f = np.asarray(getattr(fine, k))
        lo, hi = RANGES[k]
        assert f.min() >= lo and f.max() <= hi, k
        # each coarse interval keeps its energy; 1e-12 relative: rounding of the cumulative sums
        assert_allclose(f.reshape(-1, n).mean(axis=1), getattr(coarse, k), rtol=1e-12, atol=1e-9, err_msg=k)


def test_anomalous_hour_resamples_within_range_and_pv_runs(iwec_epw):
    w = read_epw(iwec_epw)
    k = int(np.flatnonzero((np.asarray(w.ghi) == 15.0) & (np.asarray(w.dni) == 0.0))[0])  # a dawn or dusk hour
    bad = _with_dni(w, k, 1186.0)  # admissible (<= 1400 W/m2), but beside dark and dim hours
    assert float(np.max(split_interval_means(bad.dni, 4))) > RANGES["dni"][1]  # the plain interpolant overshoots
    for step_s, n in ((900.0, 4), (180.0, 20)):
        fine = bad.resample(step_s)
        _check_admissible_and_conserving(bad, fine, n)
        assert float(fine.dni.max()) == RANGES["dni"][1]  # the anomalous hour peaks at the bound, no higher
    p = pv_power(PAPER_PV, bad.resample(900.0))  # refused the whole year before
    assert p.shape == (4 * 8760,) and bool(jnp.all(jnp.isfinite(p)))


def test_normal_year_is_bit_for_bit_the_plain_interpolant(iwec_epw):
    w = read_epw(iwec_epw)
    for step_s in (900.0, 180.0):
        ours, plain = w.resample(step_s), resample(w, step_s)
        for k, v in plain.series().items():
            np.testing.assert_array_equal(np.asarray(getattr(ours, k)), np.asarray(v), err_msg=k)
        assert (ours.start_s, ours.step_s) == (plain.start_s, plain.step_s)


def test_isolated_bright_hour_between_dark_ones():
    w = hourly_weather()
    k = int(np.flatnonzero(np.asarray(w.dni) > 0)[0])
    bad = _with_dni(dataclasses.replace(w, dni=w.dni.at[k + 1].set(0.0)), k, 1186.0)  # dark on both sides
    fine = bad.resample(900.0)
    _check_admissible_and_conserving(bad, fine, 4)
    hour = np.asarray(fine.dni).reshape(-1, 4)[k]
    assert hour.max() == RANGES["dni"][1] and np.all(hour > 0)
    # the other hours are the plain interpolant's, untouched
    plain = np.asarray(split_interval_means(bad.dni, 4)).reshape(-1, 4)
    others = np.arange(bad.n_steps) != k
    np.testing.assert_array_equal(np.asarray(fine.dni).reshape(-1, 4)[others], plain[others])


def test_random_admissible_means_stay_admissible(key):
    hi = RANGES["dni"][1]
    means = jax.random.uniform(key, (500,), minval=0.0, maxval=hi)
    means = jnp.where(jax.random.bernoulli(jax.random.fold_in(key, 1), 0.4, (500,)), 0.0, means)  # dark hours
    for n in (4, 20):
        out = np.asarray(split_within_range(means, n, hi))
        assert out.min() >= 0.0 and out.max() <= hi
        assert_allclose(out.reshape(-1, n).mean(axis=1), means, rtol=1e-12, atol=1e-9)


def test_bounded_resampling_is_jittable_and_differentiable():
    w = hourly_weather()
    k = int(np.flatnonzero(np.asarray(w.dni) > 0)[0])
    bad = _with_dni(w, k, 1186.0)
    jitted = jax.jit(lambda w: w.resample(900.0))(bad)
    eager = bad.resample(900.0)
    for name in ("ghi", "dni", "dhi", "t_out"):
        assert_allclose(getattr(jitted, name), getattr(eager, name), rtol=1e-12, atol=1e-9, err_msg=name)
    g = jax.grad(lambda x: split_within_range(x, 4, RANGES["dni"][1]).sum())(bad.dni)
    # the total energy is linear in the means, the blend conserves it: d(sum of 4 sub-means)/d(mean) = 4
    assert_allclose(g, np.full(bad.n_steps, 4.0), rtol=1e-9)


def test_coarsening_and_errors_unchanged():
    w = hourly_weather()
    back = w.resample(900.0).resample(3600.0)
    for k, v in w.series().items():
        assert_allclose(getattr(back, k), v, rtol=1e-12, atol=1e-9, err_msg=k)
    assert w.resample(3600.0) is w
    with pytest.raises(ValueError, match="must divide"):
        w.resample(1000.0)
    with pytest.raises(ValueError, match="whole multiple"):
        w.resample(5000.0)
    with pytest.raises(ValueError, match="must be positive"):
        w.resample(0.0)
