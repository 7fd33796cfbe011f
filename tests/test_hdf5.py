"""jbc's HDF5 helpers: atomic writes and checked opening."""

from __future__ import annotations

import h5py
import pytest

from jbc._hdf5 import atomic_write, check_format, open_checked


def test_atomic_write_leaves_nothing_when_interrupted(tmp_path):
    path = tmp_path / "f.h5"
    with atomic_write(path) as f:
        f.attrs.update(format="jbc.test", format_version=1)
    with pytest.raises(RuntimeError, match="stop"), atomic_write(path) as f:
        f.attrs.update(format="jbc.other", format_version=1)
        raise RuntimeError("stop")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.h5"]  # the old file, no .tmp
    with open_checked(path, "reader", "jbc.test", 1) as f:
        assert f.attrs["format"] == "jbc.test"


def test_open_checked_names_what_is_wrong(tmp_path):
    with pytest.raises(ValueError, match="reader: no such file"):
        with open_checked(tmp_path / "missing.h5", "reader"):
            pass
    (tmp_path / "junk.h5").write_bytes(b"not hdf5")
    with pytest.raises(ValueError, match="reader: .*junk.h5 is not a readable HDF5 file"):
        with open_checked(tmp_path / "junk.h5", "reader"):
            pass
    path = tmp_path / "f.h5"
    with h5py.File(path, "w") as f:
        f.attrs.update(format="jbc.test", format_version=3)
    with pytest.raises(ValueError, match=r"format attribute is 'jbc.test', expected 'jbc.x' \(written by w\)"):
        with open_checked(path, "reader", "jbc.x", 1, "w"):
            pass
    with pytest.raises(ValueError, match=r"format_version 3 is not supported \(this jbc reads 1..2\)"):
        with open_checked(path, "reader", "jbc.test", 2):
            pass
    with h5py.File(path, "a") as f:
        assert check_format(f, "jbc.test", 3, "here") == 3
        f.attrs["format_version"] = "x"
        with pytest.raises(ValueError, match="format_version 'x' is not supported"):
            check_format(f, "jbc.test", 3, "here")
