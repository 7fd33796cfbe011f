"""Shared test helpers: one comparison function with named default tolerances."""

from __future__ import annotations

import numpy as np

# Default tolerances under x64 (STYLE.md); loosen per test only with a reason.
RTOL = 1e-5
ATOL = 1e-8


def assert_allclose(actual, desired, rtol: float = RTOL, atol: float = ATOL, err_msg: str = ""):
    """The one comparison helper of the suite (numpy's, with our defaults)."""
    np.testing.assert_allclose(np.asarray(actual), np.asarray(desired), rtol=rtol, atol=atol,
                               err_msg=err_msg)
