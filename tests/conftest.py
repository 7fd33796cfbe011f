"""Test harness: float64 on, strict tolerances, the paper's data files."""

from __future__ import annotations

import os
from pathlib import Path

# XLA's compilation is most of the suite's time, and the suite's programs are small and short-running: LLVM's
# optimisation passes cost more than they save there (measured: the whole suite 7 min 46 s at level 0 against
# 11 min 7 s at XLA's default, on 2 cores). Set before JAX starts its backend; a level given in XLA_FLAGS wins.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --xla_backend_optimization_level=0".strip()

import jax  # noqa: E402
import pytest  # noqa: E402

from jbc import data  # noqa: E402

# Identification, SQP and solar geometry need float64; entry points turn it on.
jax.config.update("jax_enable_x64", True)

REPO = Path(__file__).resolve().parents[1]
# XLA's compilation is most of the suite's time (measured: about 90 % of it), and many programs compile in
# more than one process (test modules in different pytest-xdist workers, the CLI subprocesses) or more than
# once in one (the same program traced from a new function object). JAX's persistent compilation cache,
# shared by them all, compiles each once. Set JAX_COMPILATION_CACHE_DIR (empty: no cache) to choose; its key
# is the program, the jax version and the machine, so a stale folder is only unused.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(REPO / ".pytest_cache" / "jax-compilation"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.1")
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"] or None)
jax.config.update("jax_persistent_cache_min_compile_time_secs",
                  float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))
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
