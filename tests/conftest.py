"""Test harness: float64 on, strict tolerances, the paper's data files."""

from __future__ import annotations

import os
from pathlib import Path

import jax
import pytest

from jbc import data

# Identification, SQP and solar geometry need float64; entry points turn it on.
jax.config.update("jax_enable_x64", True)

REPO = Path(__file__).resolve().parents[1]
# The data files (`jbc.data`): $JBC_DATA, else the reference copy beside the checkout, else jbc's cache;
# set here for the whole session, subprocesses included.
if not os.environ.get(data.ENV) and (REPO.parent / "shared" / "energym").is_dir():
    os.environ[data.ENV] = str(REPO.parent / "shared" / "energym")
ENERGYM = data.data_dir()

@pytest.fixture
def key():
    return jax.random.key(0)


@pytest.fixture(scope="session")
def energym_dir() -> Path:
    """The folder of the paper's building and Barcelona weather (`jbc.data.data_dir`), or skip."""
    try:
        return data.path("ESP_Barcelona.081810_IWEC.epw").parent
    except FileNotFoundError as err:
        pytest.skip(f"needs the paper's data files: {err}")


@pytest.fixture(scope="session")
def iwec_epw(energym_dir) -> Path:
    return energym_dir / "ESP_Barcelona.081810_IWEC.epw"


@pytest.fixture(scope="session")
def tmyx_epw(energym_dir) -> Path:
    return energym_dir / "ESP_CT_Barcelona-El.Prat.AP.081810_TMYx.epw"
