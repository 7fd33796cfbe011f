"""Test harness: float64 on, strict tolerances, the shared reference data."""

from __future__ import annotations

import os
from pathlib import Path

import jax
import pytest

# Identification, SQP and solar geometry need float64; entry points turn it on.
jax.config.update("jax_enable_x64", True)

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("JBC_SHARED", REPO.parent / "shared"))
ENERGYM = SHARED / "energym"

@pytest.fixture
def key():
    return jax.random.key(0)


@pytest.fixture(scope="session")
def energym_dir() -> Path:
    """``../shared/energym`` (the paper's building and Barcelona weather), or skip."""
    if not (ENERGYM / "ESP_Barcelona.081810_IWEC.epw").exists():
        pytest.skip(f"needs the shared reference data ({ENERGYM} is absent)")
    return ENERGYM


@pytest.fixture(scope="session")
def iwec_epw(energym_dir) -> Path:
    return energym_dir / "ESP_Barcelona.081810_IWEC.epw"


@pytest.fixture(scope="session")
def tmyx_epw(energym_dir) -> Path:
    return energym_dir / "ESP_CT_Barcelona-El.Prat.AP.081810_TMYx.epw"
