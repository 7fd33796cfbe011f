"""Corrupt, changed and invalid files: every jbc file kind fails with a ValueError naming the file and the array.

File kinds: trajectory (`Trajectory.to_hdf5`), data set (`save_dataset`), LSS-NL model
(`save_lss_nl`), closed-loop checkpoint (`run_closed_loop`). Damage is made with h5py: a flipped
bit (the array read, one byte changed, written back, its checksum attribute untouched), an edited
attribute, or a forged array written with a fresh checksum (a consistent file with invalid
contents, which the value checks must catch); plus garbage and truncated files.
"""

from __future__ import annotations

import re
import shutil

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jbc import signals
from jbc._hdf5 import CHECKSUM_ATTR, atomic_write, read_array, write_array
from jbc.control.rule_based import RULE_BASED
from jbc.control.runner import run_closed_loop
from jbc.experiments.datasets import load_dataset, save_dataset
from jbc.models.kernel_ridge import KernelRidge
from jbc.models.linear import LinearStateSpace
from jbc.models.lss_nl import LssNl, load_lss_nl, save_lss_nl
from jbc.models.scaling import Standardizer
from jbc.signals import Trajectory
from jbc.sims.plant import JaxPlant
from jbc.sims.weather import synthetic_weather

N_U, N_Y = len(signals.MODEL_INPUTS), len(signals.OUTPUTS)
FAILS = "fails its checksum \\(the file was changed or corrupted\\)"


# -- helpers ------------------------------------------------------------------------------------------------


def _names(path) -> str:
    return re.escape(str(path))


def _flip(path, name, index=0, bit=4) -> None:
    """Flip one bit of byte ``index`` of array ``name`` (read, change, write back; the checksum is kept)."""
    with h5py.File(path, "a") as f:
        a = np.array(f[name][()])
        raw = a.reshape(-1).view(np.uint8)
        raw[index] ^= 1 << bit
        f[name][...] = raw.view(a.dtype).reshape(a.shape)


def _forge(path, name, value, **kw) -> None:
    """Replace array ``name`` by ``value`` with a fresh, valid checksum (only the value checks can object)."""
    parent, _, key = name.rpartition("/")
    with h5py.File(path, "a") as f:
        group = f[parent or "/"]
        del group[key]
        write_array(group, key, np.asarray(value), **kw)


def _copy(src, tmp_path, name):
    dst = tmp_path / name
    shutil.copyfile(src, dst)
    return dst


def _downgrade(path, group, version) -> None:
    """An older layout: ``format_version`` set back and every checksum attribute removed."""
    with h5py.File(path, "a") as f:
        f[group].attrs["format_version"] = version

        def strip(_, obj):
            if isinstance(obj, h5py.Dataset) and CHECKSUM_ATTR in obj.attrs:
                del obj.attrs[CHECKSUM_ATTR]
        f.visititems(strip)


def _garbage_and_truncated(good, tmp_path, load) -> None:
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(range(256)) * 8)
    with pytest.raises(ValueError, match=f"{_names(junk)} is not a readable HDF5 file"):
        load(junk)
    short = tmp_path / "short.h5"
    short.write_bytes(good.read_bytes()[: good.stat().st_size * 2 // 3])
    with pytest.raises(ValueError, match=f"{_names(short)}"):
        load(short)


# -- the helper module ------------------------------------------------------------------------------------------


def test_checksums_catch_any_change(tmp_path):
    path = tmp_path / "a.h5"
    a = np.arange(12.0).reshape(3, 4)
    with atomic_write(path) as f:
        write_array(f.create_group("g"), "x", a, bound="axis 1")
    with h5py.File(path) as f:
        np.testing.assert_array_equal(read_array(f["g"], "x", "reader a.h5", bound="axis 1"), a)
        with pytest.raises(ValueError, match=f"reader a.h5: array 'g/x' {FAILS}"):
            read_array(f["g"], "x", "reader a.h5", bound="axis 2")  # what the array means changed
        with pytest.raises(ValueError, match="reader a.h5: no array 'g/y'"):
            read_array(f["g"], "y", "reader a.h5")
    _flip(path, "g/x", index=17)
    with h5py.File(path) as f:
        with pytest.raises(ValueError, match=f"array 'g/x' {FAILS}"):
            read_array(f["g"], "x", "reader", bound="axis 1")
        read_array(f["g"], "x", "reader", verify=False)  # an older version: no check
    with h5py.File(path, "a") as f:  # same bytes, other shape: refused
        del f["g"]["x"]
        f["g"].create_dataset("x", data=a.reshape(4, 3)).attrs[CHECKSUM_ATTR] = "0" * 64
    with h5py.File(path) as f, pytest.raises(ValueError, match=FAILS):
        read_array(f["g"], "x", "reader", bound="axis 1")
    with h5py.File(path, "a") as f:
        del f["g"]["x"].attrs[CHECKSUM_ATTR]
    with h5py.File(path) as f, pytest.raises(ValueError, match="array 'g/x' has no checksum"):
        read_array(f["g"], "x", "reader")


def test_atomic_write_errors_are_one_clear_oserror(tmp_path, monkeypatch):
    target = tmp_path / "out.h5"
    # a full disk while writing: one OSError naming the target, nothing chained, no .tmp left
    with pytest.raises(OSError, match=f"cannot write {_names(target)}: No space left on device") as info:
        with atomic_write(target) as f:
            f.attrs["x"] = 1
            raise OSError(28, "No space left on device")
    assert info.value.errno == 28 and info.value.__cause__ is None and info.value.__suppress_context__
    assert list(tmp_path.iterdir()) == []
    # a missing folder (as a read-only one): the same kind of error
    with pytest.raises(OSError, match=f"cannot write {_names(tmp_path / 'no' / 'out.h5')}"):
        with atomic_write(tmp_path / "no" / "out.h5"):
            pass
    # the clean-up itself fails (read-only disk): the original error surfaces, nothing from the unlink
    monkeypatch.setattr(type(target), "unlink", lambda self, missing_ok=False: (_ for _ in ()).throw(
        PermissionError(13, "Read-only file system")))
    with pytest.raises(RuntimeError, match="stop") as info:
        with atomic_write(target):
            raise RuntimeError("stop")
    assert info.value.__context__ is None


# -- trajectories ----------------------------------------------------------------------------------------------


def _trajectory(n=16) -> Trajectory:
    cols = {c: 20.0 + np.sin(np.arange(n) / 3.0 + j) for j, c in enumerate(("t_zone_1", "p_th", "sp_hp"))}
    return Trajectory.from_columns(cols, start_s=1.4859e9, step_s=900.0, utc_offset_h=1.0)


@pytest.fixture(scope="module")
def traj_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("traj") / "traj.h5"
    _trajectory().to_hdf5(path)
    return path


def test_trajectory_file(traj_file, tmp_path):
    tr = _trajectory()
    np.testing.assert_array_equal(Trajectory.from_hdf5(traj_file).values, tr.values)
    flipped = _copy(traj_file, tmp_path, "flipped.h5")
    _flip(flipped, "trajectory/values", index=8 * 5 + 6)  # an exponent bit of sample 1, sp_hp
    with pytest.raises(ValueError, match=f"{_names(flipped)}: array 'trajectory/values' {FAILS}"):
        Trajectory.from_hdf5(flipped)
    edited = _copy(traj_file, tmp_path, "edited.h5")
    with h5py.File(edited, "a") as f:
        f["trajectory"].attrs["start_s"] = tr.start_s + 3600.0  # the values moved by an hour
    with pytest.raises(ValueError, match=f"{_names(edited)}: array 'trajectory/values' {FAILS}"):
        Trajectory.from_hdf5(edited)
    with h5py.File(edited, "a") as f:
        f["trajectory"].attrs["start_s"] = tr.start_s
        f["trajectory"].attrs["channels"] = ["p_th", "t_zone_1", "sp_hp"]  # columns renamed
    with pytest.raises(ValueError, match=f"array 'trajectory/values' {FAILS}"):
        Trajectory.from_hdf5(edited)
    nan = _copy(traj_file, tmp_path, "nan.h5")
    v = np.array(tr.values)
    v[3, 0] = np.nan
    _forge(nan, "trajectory/values", v, bound=tr._axis_text())
    with pytest.raises(ValueError, match=f"{_names(nan)}: array 'trajectory/values' makes no valid trajectory: "
                                         "Trajectory.values: channel 't_zone_1' is nan at sample 3"):
        Trajectory.from_hdf5(nan)
    narrow = _copy(traj_file, tmp_path, "narrow.h5")
    _forge(narrow, "trajectory/values", np.asarray(tr.values)[:, :2], bound=tr._axis_text())
    with pytest.raises(ValueError, match=f"{_names(narrow)}: array 'trajectory/values' makes no valid trajectory: "
                                         r"Trajectory.values: expected shape \[T, 3\]"):
        Trajectory.from_hdf5(narrow)
    _garbage_and_truncated(traj_file, tmp_path, Trajectory.from_hdf5)


def test_trajectory_of_version_1_still_loads(traj_file, tmp_path):
    old = _copy(traj_file, tmp_path, "v1.h5")
    _downgrade(old, "trajectory", 1)
    np.testing.assert_array_equal(Trajectory.from_hdf5(old).values, _trajectory().values)
    _downgrade(old, "trajectory", 2)  # the current version without its checksum: refused
    with pytest.raises(ValueError, match=f"{_names(old)}: array 'trajectory/values' has no checksum"):
        Trajectory.from_hdf5(old)


# -- data sets ---------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def dataset_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("ds") / "set.h5"
    save_dataset(_trajectory(), path, dataset="test", seed=3)
    return path


def test_dataset_file(dataset_file, tmp_path):
    traj, meta = load_dataset(dataset_file)
    assert meta == {"dataset": "test", "seed": 3}
    flipped = _copy(dataset_file, tmp_path, "flipped.h5")
    _flip(flipped, "trajectory/values", index=8 * 3 + 7, bit=1)  # the sign-side byte of one sample
    with pytest.raises(ValueError, match=f"{_names(flipped)}: array 'trajectory/values' {FAILS}"):
        load_dataset(flipped)
    edited = _copy(dataset_file, tmp_path, "edited.h5")
    with h5py.File(edited, "a") as f:
        v = f["trajectory/values"][()]
        v[5, 2] = 45.0  # a plausible value, silently wrong without the checksum
        f["trajectory/values"][...] = v
    with pytest.raises(ValueError, match=f"{_names(edited)}: array 'trajectory/values' {FAILS}"):
        load_dataset(edited)
    old_group = _copy(dataset_file, tmp_path, "old_group.h5")
    _downgrade(old_group, "trajectory", 1)  # a version-2 data set cannot hold an unchecked trajectory
    with pytest.raises(ValueError, match=f"load_dataset: {_names(old_group)}: group 'trajectory' has "
                                         "format_version 1, expected >= 2"):
        load_dataset(old_group)
    wide = _copy(dataset_file, tmp_path, "wide.h5")
    _forge(wide, "trajectory/values", np.ones((16, 4)), bound=traj._axis_text())
    with pytest.raises(ValueError, match=f"{_names(wide)}: array 'trajectory/values' makes no valid trajectory"):
        load_dataset(wide)
    _garbage_and_truncated(dataset_file, tmp_path, load_dataset)


def test_dataset_of_version_1_still_loads(dataset_file, tmp_path):
    old = _copy(dataset_file, tmp_path, "v1.h5")
    _downgrade(old, "trajectory", 1)
    _downgrade(old, "/", 1)
    traj, meta = load_dataset(old)
    np.testing.assert_array_equal(traj.values, _trajectory().values)


# -- LSS-NL models ------------------------------------------------------------------------------------------------


def _model(rho=0.5, n=3, points=6) -> LssNl:
    """A small valid LSS-NL model built directly (no fit): order ``n``, ``points`` ridge training points."""
    rng = np.random.default_rng(0)
    arr = lambda *shape: jnp.asarray(rng.normal(size=shape))  # noqa: E731
    sc = lambda d: Standardizer(arr(d), jnp.asarray(rng.uniform(0.5, 2.0, size=d)))  # noqa: E731
    A = jnp.asarray(np.diag(np.linspace(rho, -0.2, n)))
    lin = LinearStateSpace(A, arr(n, N_U), arr(N_Y, n), arr(N_Y, N_U), 0.1 * arr(n, N_Y))
    ridge = KernelRidge(arr(points, N_U + N_Y), arr(points, 1), jnp.asarray(0.1), sc(N_U + N_Y))
    return LssNl(lin, sc(N_U), sc(N_Y), ridge)


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "m.h5"
    save_lss_nl(_model(), path, metadata={"points": 6})
    return path


def test_model_file_flipped_and_edited_arrays(model_file, tmp_path):
    model, meta = load_lss_nl(model_file)
    assert meta == {"points": 6}
    for name in ("params/.ridge.x_train", "params/.linear.A", "params/.ridge.gamma", "params/.u_scaler.scale"):
        flipped = _copy(model_file, tmp_path, "flipped.h5")
        _flip(flipped, name, index=7, bit=0)
        with pytest.raises(ValueError, match=f"load_lss_nl: {_names(flipped)}: array '{re.escape(name)}' {FAILS}"):
            load_lss_nl(flipped)
    # inverted bytes on disk, written past h5py: the incident that evaluated as if nothing happened
    raw = _copy(model_file, tmp_path, "raw.h5")
    with h5py.File(raw) as f:
        ds = f["params/.ridge.x_train"]
        offset, size = ds.id.get_offset(), ds.id.get_storage_size()
    data = bytearray(raw.read_bytes())
    data[offset:offset + 16] = bytes(255 - b for b in data[offset:offset + 16])
    raw.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=f"{_names(raw)}: array 'params/.ridge.x_train' {FAILS}"):
        load_lss_nl(raw)
    assert size == 6 * 20 * 8
    _garbage_and_truncated(model_file, tmp_path, load_lss_nl)


@pytest.mark.parametrize("name, value, message", [
    ("params/.ridge.dual_coef", np.ones((5, 1)),
     r"'params/\.ridge\.\*' do not make a valid model: KernelRidge\.dual_coef: expected shape \[N, k\] with N = 6 "
     r"training points"),
    ("params/.ridge.gamma", np.asarray(-0.1),
     r"'params/\.ridge\.\*' do not make a valid model: KernelRidge\.gamma: expected finite values in \(0\.0, inf\)"),
    ("params/.ridge.gamma", np.ones(2), r"'params/\.ridge\.\*' .*KernelRidge\.gamma: expected a scalar"),
    ("params/.u_scaler.scale", np.r_[np.ones(11), 0.0],
     r"'params/\.u_scaler\.\*' do not make a valid model: Standardizer\.scale: expected finite values in \(0\.0"),
    ("params/.ridge.x_scaler.scale", -np.ones(20), r"'params/\.ridge\.x_scaler\.\*' .*Standardizer\.scale"),
    ("params/.y_scaler.mean", np.ones(7), r"'params/\.y_scaler\.\*' .*Standardizer\.scale: expected the shape "
                                         r"of mean, \[7\]"),
    ("params/.linear.A", np.diag([1.2, 0.5, 0.1]),
     r"'params/\.\*' do not make a valid model: LssNl\.linear\.A: spectral radius 1\.2 >= 1: the linear model is "
     r"unstable"),
    ("params/.linear.A", np.eye(4) * 0.5, r"'params/\.linear\.\*' .*LinearStateSpace\.B: expected shape"),
    ("params/.linear.C", np.ones((7, 3)), r"'params/\.linear\.\*' .*LinearStateSpace\.D: expected shape"),
    ("params/.linear.K", np.full((3, 8), np.nan), r"'params/\.linear\.\*' .*LinearStateSpace\.K: expected finite"),
    ("params/.ridge.x_train", np.ones((6, 19)), r"'params/\.ridge\.\*' .*KernelRidge\.x_scaler: expected 19 features"),
])
def test_model_file_with_invalid_arrays(model_file, tmp_path, name, value, message):
    bad = _copy(model_file, tmp_path, "bad.h5")
    _forge(bad, name, value)
    with pytest.raises(ValueError, match=f"load_lss_nl: {_names(bad)}: the arrays {message}"):
        load_lss_nl(bad)


def test_model_channel_counts(model_file, tmp_path):
    """A consistent linear model of 11 inputs (B, D and the scaler cut together) is not an LSS-NL model."""
    bad = _copy(model_file, tmp_path, "bad.h5")
    model, _ = load_lss_nl(model_file)
    _forge(bad, "params/.linear.B", np.asarray(model.linear.B)[:, :11])
    _forge(bad, "params/.linear.D", np.asarray(model.linear.D)[:, :11])
    with pytest.raises(ValueError, match=f"{_names(bad)}: the arrays 'params/\\.\\*' .*LssNl\\.linear\\.B \\(inputs\\): "
                                         "expected 12 channels, got 11"):
        load_lss_nl(bad)
    with h5py.File(bad, "a") as f:
        f["params"].create_dataset("extra", data=1.0)
    with pytest.raises(ValueError, match=r"unexpected arrays \['extra'\]"):
        load_lss_nl(bad)


def test_model_of_version_1_still_loads(model_file, tmp_path):
    old = _copy(model_file, tmp_path, "v1.h5")
    _downgrade(old, "/", 1)
    model, _ = load_lss_nl(old)
    np.testing.assert_array_equal(model.ridge.x_train, load_lss_nl(model_file)[0].ridge.x_train)
    _downgrade(old, "/", 2)
    with pytest.raises(ValueError, match=f"{_names(old)}: array 'params/.linear.A' has no checksum"):
        load_lss_nl(old)
    _downgrade(old, "/", 1)  # an old file is still validated: a negative gamma is refused
    with h5py.File(old, "a") as f:
        f["params/.ridge.gamma"][()] = -1.0
    with pytest.raises(ValueError, match=r"KernelRidge\.gamma"):
        load_lss_nl(old)


def test_model_of_version_3_loads_without_memory_or_linear_mean(model_file, tmp_path):
    """A version-3 file (before the ridge's linear mean and the memory): no ``coef``, no ``memory_blocks``."""
    old = _copy(model_file, tmp_path, "v3.h5")
    with h5py.File(old, "a") as f:
        f.attrs["format_version"] = 3
        del f["params/.ridge.coef"]
        del f.attrs["memory_blocks"]
    model, _ = load_lss_nl(old)
    assert model.memory_blocks == () and np.shape(model.ridge.coef) == () and float(model.ridge.coef) == 0.0
    np.testing.assert_array_equal(model.ridge.dual_coef, load_lss_nl(model_file)[0].ridge.dual_coef)


def test_building_a_model_from_bad_arrays_fails_the_same_way():
    good = _model()
    r = good.ridge
    with pytest.raises(ValueError, match=r"KernelRidge\.dual_coef: expected shape \[N, k\] with N = 6"):
        KernelRidge(r.x_train, r.dual_coef[:5], r.gamma, r.x_scaler)
    with pytest.raises(ValueError, match=r"KernelRidge\.gamma: expected finite values in \(0\.0, inf\)"):
        KernelRidge(r.x_train, r.dual_coef, jnp.asarray(-0.1), r.x_scaler)
    with pytest.raises(ValueError, match=r"KernelRidge\.gamma"):
        KernelRidge(r.x_train, r.dual_coef, jnp.asarray(np.nan), r.x_scaler)
    with pytest.raises(ValueError, match=r"Standardizer\.scale: expected finite values in \(0\.0, inf\)"):
        Standardizer(jnp.zeros(3), jnp.asarray([1.0, 0.0, 1.0]))
    with pytest.raises(ValueError, match=r"Standardizer\.mean: expected finite values"):
        Standardizer(jnp.asarray([0.0, np.inf]), jnp.ones(2))
    with pytest.raises(ValueError, match=r"LssNl\.linear\.A: spectral radius 1\.05 >= 1"):
        _model(rho=1.05)
    with pytest.raises(ValueError, match=r"LssNl\.linear\.A: spectral radius 1 >= 1"):
        _model(rho=1.0)  # marginal: refused too
    with pytest.raises(ValueError, match=r"LssNl\.u_scaler: expected 12 channels, got 8"):
        LssNl(good.linear, good.y_scaler, good.y_scaler, good.ridge)
    # a model made by a transformation (tree_map, jit) is unchecked until saved: save_lss_nl refuses it
    unstable = jax.tree_util.tree_map(lambda x: x * 4 if x is good.linear.A else x, good)
    with pytest.raises(ValueError, match=r"LssNl\.linear\.A: spectral radius 2 >= 1"):
        save_lss_nl(unstable, "never-written.h5")


# -- closed-loop checkpoints -------------------------------------------------------------------------------------

RUN = dict(start="02-01 01:00", n_blocks=4, warmup_blocks=0, checkpoint_every=2)


@pytest.fixture(scope="module")
def loop(tmp_path_factory):
    """A finished 4-block rule-based run with its checkpoint (a complete checkpoint resumes to the result)."""
    weather = synthetic_weather("barcelona", seed=0).between("02-01", "02-02")
    path = tmp_path_factory.mktemp("loop") / "run.ckpt.h5"
    jax_plant = JaxPlant()
    res = run_closed_loop(RULE_BASED["rb20"], jax_plant, weather, checkpoint=path, **RUN)

    def again(checkpoint):
        return run_closed_loop(RULE_BASED["rb20"], jax_plant, weather, checkpoint=checkpoint, **RUN)
    return path, res, again


def test_checkpoint_with_a_flipped_bit_is_refused(loop, tmp_path):
    path, res, again = loop
    np.testing.assert_array_equal(again(path).trajectory.values, res.trajectory.values)
    hot = _copy(path, tmp_path, "hot.ckpt.h5")
    _flip(hot, "carry/0", index=6, bit=6)  # an exponent bit of zone 1 air: about 20 degC becomes about 320
    with h5py.File(hot) as f:
        assert f["carry/0"][0] > 200.0
    with pytest.raises(ValueError, match=f"checkpoint {_names(hot)}: array 'carry/0' {FAILS}"):
        again(hot)
    for name in ("values", "info", "carry/3"):
        flipped = _copy(path, tmp_path, "flipped.ckpt.h5")
        _flip(flipped, name, index=5)
        with pytest.raises(ValueError, match=f"checkpoint {_names(flipped)}: array '{name}' {FAILS}"):
            again(flipped)
    moved = _copy(path, tmp_path, "moved.ckpt.h5")
    with h5py.File(moved, "a") as f:
        f.attrs["next_block"] = 2  # resume from the middle: the rows say otherwise
    with pytest.raises(ValueError, match=f"checkpoint {_names(moved)}: array 'values' {FAILS}"):
        again(moved)
    _garbage_and_truncated(path, tmp_path, again)


def test_checkpoint_with_invalid_carries_is_refused(loop, tmp_path):
    path, _, again = loop
    with h5py.File(path) as f:
        t_air = f["carry/0"][()]
        values, n_carry = f["values"][()], len(f["carry"])
    nan = _copy(path, tmp_path, "nan.ckpt.h5")
    _forge(nan, "carry/0", np.where(np.arange(8) == 0, np.nan, t_air))
    with pytest.raises(ValueError, match=f"checkpoint {_names(nan)}: array 'carry/0' holds NaN or inf"):
        again(nan)
    short = _copy(path, tmp_path, "short.ckpt.h5")
    _forge(short, "carry/0", t_air[:7])
    with pytest.raises(ValueError, match=rf"checkpoint {_names(short)}: array 'carry/0' has shape \[7\], expected \[8\]"):
        again(short)
    rows = _copy(path, tmp_path, "rows.ckpt.h5")
    _forge(rows, "values", values[:3], bound="next_block=4|complete=True")
    with pytest.raises(ValueError, match=rf"checkpoint {_names(rows)}: arrays 'values' \[3, \d+\] and 'info'"):
        again(rows)
    lost = _copy(path, tmp_path, "lost.ckpt.h5")
    with h5py.File(lost, "a") as f:
        del f["carry"][str(n_carry - 1)]
    with pytest.raises(ValueError, match=f"checkpoint {_names(lost)}: group 'carry' holds {n_carry - 1} arrays"):
        again(lost)


def test_checkpoint_of_an_older_version_is_refused(loop, tmp_path):
    """Version 4 added per-step records (solver status, predictions); an older checkpoint cannot resume."""
    path, res, again = loop
    old = _copy(path, tmp_path, "v3.ckpt.h5")
    _downgrade(old, "/", 3)
    with pytest.raises(ValueError, match="older jbc .format version 3.*delete it"):
        again(old)


def test_predictor_refuses_inputs_of_the_wrong_width_under_jit():
    model = _model()
    past, u = jnp.zeros((10, N_U + N_Y + 1)), jnp.zeros((4, N_U))
    state = jax.jit(model.init_state)(past)
    assert jax.jit(model.predict)(state, u)[0].shape == (4, N_Y)
    with pytest.raises(ValueError, match=r"LssNl.predict: u_future: expected shape \[n, 12\].*got \[4, 1\]"):
        jax.jit(model.predict)(state, u[:, :1])  # would broadcast into a plausible forecast
    with pytest.raises(ValueError, match=r"LssNl.init_state: past: expected shape \[n, 21\]"):
        jax.jit(model.init_state)(past[:, :20])
    with pytest.raises(ValueError, match=r"LssNl.predict: state: expected shape \[3\]"):
        model.predict(jnp.zeros(4), u)
