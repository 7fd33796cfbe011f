"""Boundary checks shared by the public front doors (never inside jitted code)."""

from __future__ import annotations

import jax
import numpy as np


def is_concrete(*trees) -> bool:
    """True when no leaf of ``trees`` is a tracer (so values can be checked)."""
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(trees))


def check_int(name: str, value, lo: int, hi: int | None = None, *, where: str = "") -> int:
    """``value`` as an ``int`` (bools refused) in ``[lo, hi]`` (``hi=None``: no upper bound), or ``ValueError``.

    The message names ``where: name`` (or ``name`` alone without ``where``).
    """
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo or \
            (hi is not None and value > hi):
        span = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(f"{where + ': ' if where else ''}{name}: expected an int {span}, got {value!r}")
    return int(value)


def check_range(owner: str, name: str, value, lo: float, hi: float, *, lo_open: bool = False,
                hi_open: bool = False) -> None:
    """Raise ``ValueError`` naming ``owner.name`` unless every element is finite and in range.

    Traced values are skipped (their values are unknown until run time).
    """
    if isinstance(value, jax.core.Tracer):
        return
    v = np.asarray(value, dtype=np.float64)
    bad = ~np.isfinite(v) | (v <= lo if lo_open else v < lo) | (v >= hi if hi_open else v > hi)
    if np.any(bad):
        lb, rb = ("(" if lo_open else "["), (")" if hi_open else "]")
        raise ValueError(f"{owner}.{name}: expected finite values in {lb}{lo}, {hi}{rb}, got {v}")


def check_array(owner: str, name: str, value, shape: tuple[int, ...] | None = None, *,
                nonnegative: bool = False) -> None:
    """Raise ``ValueError`` naming ``owner.name`` unless ``value`` has ``shape`` and finite values.

    ``shape=None`` accepts any shape; ``nonnegative`` also refuses values
    below 0. Traced values are skipped (their values are unknown until run
    time).
    """
    if isinstance(value, jax.core.Tracer):
        return
    a = np.asarray(value, dtype=np.float64)
    if shape is not None and a.shape != tuple(shape):
        raise ValueError(f"{owner}.{name}: expected shape {list(shape)}, got {list(a.shape)}")
    if not np.isfinite(a).all():
        raise ValueError(f"{owner}.{name}: expected finite values, got {a}")
    if nonnegative and (a < 0).any():
        raise ValueError(f"{owner}.{name}: expected values >= 0, got {a}")
