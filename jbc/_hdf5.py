"""jbc's HDF5 files: atomic writes, and opening with the format and version checked.

Every file jbc writes (trajectories, datasets, models, closed-loop
checkpoints) carries ``format`` and ``format_version`` attributes, on the
root or on its group. Writes go to ``PATH.tmp`` and replace ``PATH`` only
once complete, so an interrupted write never leaves a half file.
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

import h5py


@contextmanager
def atomic_write(path):
    """An `h5py.File` open for writing that becomes ``path`` when the block ends without error."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with h5py.File(tmp, "w") as f:
            yield f
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    tmp.replace(path)


@contextmanager
def open_checked(path, where: str, fmt: str | None = None, max_version: int = 1, what: str = ""):
    """``path`` open for reading, its root ``format`` checked against ``fmt`` (unless ``None``).

    Args:
      where: prefix of error messages (the reader's name).
      fmt, max_version: see `check_format`.
      what: what writes this format, for the error message (e.g. ``"jbc.experiments.datasets.save_dataset"``).

    Raises:
      ValueError: no such file, not readable as HDF5, or a wrong format or version.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{where}: no such file {path}")
    try:
        f = h5py.File(path, "r")
    except OSError as err:
        raise ValueError(f"{where}: {path} is not a readable HDF5 file ({err})") from None
    with f:
        if fmt is not None:
            check_format(f, fmt, max_version, f"{where}: {path}", what)
        yield f


def check_format(group: h5py.Group, fmt: str, max_version: int, where: str, what: str = "") -> int:
    """The ``format_version`` of ``group`` after checking ``format == fmt`` and ``1 <= version <= max_version``."""
    found = group.attrs.get("format")
    if found != fmt:
        by = f" (written by {what})" if what else ""
        raise ValueError(f"{where}: format attribute is {found!r}, expected {fmt!r}{by}")
    raw = group.attrs.get("format_version")
    try:
        version = int(raw)
    except (TypeError, ValueError):
        version = None
    if version is None or not 1 <= version <= max_version:
        shown = raw if version is None else version
        raise ValueError(f"{where}: format_version {shown!r} is not supported (this jbc reads 1..{max_version})")
    return version
