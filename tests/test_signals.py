"""Channel registry and the Trajectory container."""

from __future__ import annotations

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbc import constraints, signals
from jbc.signals import Trajectory, concatenate, merge
from tests.helpers import assert_allclose

START = 1485903600.0  # 2017-02-01 00:00 local standard time (UTC+1), in UTC seconds


def make(n=8, start=START, names=("t_zone_1", "p_th", "sp_hp")):
    cols = {c: np.arange(n, dtype=float) + 10 * j for j, c in enumerate(names)}
    return Trajectory.from_columns(cols, start_s=start, step_s=900.0, utc_offset_h=1.0)


def test_vocabulary_order_and_sizes():
    assert len(signals.CONTROLS) == 9 and signals.CONTROLS[-1] == "sp_hp"
    assert signals.DISTURBANCES == ("ghi", "t_out", "rh")
    assert len(signals.OUTPUTS) == 8
    assert signals.MODEL_INPUTS == signals.CONTROLS + signals.DISTURBANCES and len(signals.MODEL_INPUTS) == 12
    assert list(signals.CHANNELS)[:12] == list(signals.MODEL_INPUTS)
    assert signals.channel("sp_tank_3").low == 35.0 and signals.channel("sp_hp").high == 55.0


def test_unknown_channel_suggests():
    with pytest.raises(ValueError, match="did you mean t_zone_1"):
        signals.channel("t_zone1")


def test_check_controls():
    ok = np.array([20.0] * 4 + [40.0] * 4 + [50.0])
    constraints.check_controls(ok)
    constraints.check_controls(np.stack([ok, ok]))
    bad = ok.copy(); bad[0] = 18.0
    with pytest.raises(ValueError, match=r"sp_zone_1 at index 0 is 18.0; expected \[19.0, 25.0\]"):
        constraints.check_controls(bad)
    bad = ok.copy(); bad[5] = 47.0
    with pytest.raises(ValueError, match="sp_tank_2 .* expected sp_tank_2 <= sp_hp - 5"):
        constraints.check_controls(bad)
    with pytest.raises(ValueError, match=r"expected shape \[..., 9\]"):
        constraints.check_controls(ok[:8])


def test_select_index_and_columns():
    tr = make()
    assert_allclose(tr["p_th"], np.arange(8) + 10)
    sub = tr.select(["sp_hp", "t_zone_1"])
    assert sub.channels == ("sp_hp", "t_zone_1") and sub.units == ("degC", "degC")
    assert_allclose(sub.values[:, 0], tr["sp_hp"])
    assert_allclose(tr.array(["p_th", "sp_hp"]), np.stack([tr["p_th"], tr["sp_hp"]], -1))
    with pytest.raises(ValueError, match="no channel 'p_tH'.*did you mean p_th"):
        tr["p_tH"]


def test_unregistered_channel_needs_unit():
    with pytest.raises(ValueError, match="give its unit"):
        Trajectory.from_columns({"cop": np.ones(3)}, start_s=0.0, step_s=900.0)
    tr = Trajectory.from_columns({"cop": np.ones(3)}, start_s=0.0, step_s=900.0, units={"cop": "-"})
    assert tr.units == ("-",)


def test_time_range_selection():
    tr = make(n=96 * 2)  # two days of 15-minute blocks, first stamp 00:00 of 02-01
    day = tr.between("2017-02-01 00:00", "2017-02-02 00:00")
    # intervals inside (00:00, 24:00]: stamps 00:15 .. 24:00, i.e. 96 of them
    assert day.n_steps == 96
    assert str(day.datetimes()[0]) == "2017-02-01T00:15:00" and str(day.datetimes()[-1]) == "2017-02-02T00:00:00"
    assert tr.between("02-01 06:00", "02-01 07:00").n_steps == 4
    with pytest.raises(ValueError, match="no samples"):
        tr.between("03-01", "03-02")
    with pytest.raises(ValueError, match="must be after"):
        tr.between("02-02", "02-01")


def test_concatenate_and_merge():
    tr = make(n=10)
    joined = concatenate([tr.isel(0, 4), tr.isel(4, 10)])
    assert_allclose(joined.values, tr.values)
    assert joined.start_s == tr.start_s
    with pytest.raises(ValueError, match="one step after"):
        concatenate([tr.isel(0, 4), tr.isel(5, 10)])
    with pytest.raises(ValueError, match="channels"):
        concatenate([tr, tr.select(["p_th"])])
    both = merge([tr.select(["p_th"]), tr.select(["sp_hp"])])
    assert both.channels == ("p_th", "sp_hp")
    with pytest.raises(ValueError, match="collide"):
        merge([tr, tr])


def test_hdf5_round_trip(tmp_path):
    tr = make()
    path = tmp_path / "traj.h5"
    tr.to_hdf5(path, attrs={"controller": "rb20"})
    back = Trajectory.from_hdf5(path)
    assert back.channels == tr.channels and back.units == tr.units
    assert back.start_s == tr.start_s and back.step_s == tr.step_s and back.utc_offset_h == 1.0
    assert_allclose(back.values, tr.values, rtol=0, atol=0)
    with h5py.File(path) as f:
        assert f["trajectory"].attrs["format_version"] == signals.FORMAT_VERSION
        assert f["trajectory"].attrs["controller"] == "rb20"
        assert list(f["trajectory"].attrs["units"]) == ["degC", "kW", "degC"]


def test_hdf5_bad_files(tmp_path):
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all")
    with pytest.raises(ValueError, match="not a readable HDF5"):
        Trajectory.from_hdf5(junk)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.create_group("trajectory").attrs["format"] = "something.else"
    with pytest.raises(ValueError, match="format attribute"):
        Trajectory.from_hdf5(other)
    with pytest.raises(ValueError, match="no group 'nope'"):
        Trajectory.from_hdf5(other, name="nope")
    with pytest.raises(ValueError, match="no such file"):
        Trajectory.from_hdf5(tmp_path / "missing.h5")


def test_csv_export(tmp_path):
    tr = make(n=3)
    path = tmp_path / "t.csv"
    tr.to_csv(path)
    lines = path.read_text().splitlines()
    assert lines[0] == "time_local,time_utc_s,t_zone_1 [degC],p_th [kW],sp_hp [degC]"
    assert lines[1].startswith("2017-02-01T00:00:00,1485903600,0,10,20")
    assert len(lines) == 4


def test_validation_messages():
    with pytest.raises(ValueError, match="'p_th' is nan at sample 2"):
        Trajectory.from_columns({"p_th": np.array([1.0, 2.0, np.nan])}, start_s=START, step_s=900.0)
    with pytest.raises(ValueError, match=r"every column of shape \[T\]"):
        Trajectory.from_columns({"p_th": np.ones(3), "p_pv": np.ones(4)}, start_s=START, step_s=900.0)


def test_pytree_jit_and_vmap():
    tr = make()
    doubled = jax.jit(lambda t: t.values * 2)(tr)
    assert_allclose(doubled, tr.values * 2)
    batch = jax.tree_util.tree_map(lambda v: jnp.stack([v, v + 1]), tr)
    means = jax.vmap(lambda t: t["p_th"].mean())(batch)
    assert_allclose(means, [tr["p_th"].mean(), tr["p_th"].mean() + 1])
