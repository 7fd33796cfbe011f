"""Each Python block of the README runs on its own, as a new user would paste it.

Every block gets a fresh namespace and starts with JAX's default
configuration (float64 off), so a block that needs float64 must turn it on
itself; ``../shared`` paths point at the reference data.
"""

from __future__ import annotations

import re

import jax
import pytest

from jbc.sims.energyplus import energyplus_available
from tests.conftest import ENERGYM, REPO, SHARED

BLOCKS = re.findall(r"```python\n(.*?)```", (REPO / "README.md").read_text(), re.S)


def _name(block: str) -> str:
    first = next((line for line in block.splitlines() if line.startswith(("from jbc", "import jbc"))), block[:30])
    return first.split(" import")[0].removeprefix("from ").strip()


@pytest.fixture
def default_precision():
    """JAX as a fresh interpreter has it (float64 off) during the test; the suite's float64 after it."""
    before = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", False)
    yield
    jax.config.update("jax_enable_x64", before)


def test_readme_has_blocks():
    assert len(BLOCKS) >= 4


def _param(i: int, block: str):
    # the EnergyPlus block runs EnergyPlus for minutes; tests/test_energyplus_plant.py runs the same loop and replay;
    # the MPC block compiles a day-ahead SQP (a minute): tests/test_sqp.py and test_mpc.py run its paths;
    # the ENC-DEC block makes two data sets and trains (minutes on 2 cores): tests/test_enc_dec.py runs its paths
    slow = ("EnergyPlusPlant", "import SqpSettings, solve", "train_enc_dec(")
    marks = [pytest.mark.slow] if any(k in block for k in slow) else []
    return pytest.param(block, id=f"{i}-{_name(block)}", marks=marks)


@pytest.mark.parametrize("block", [_param(i, b) for i, b in enumerate(BLOCKS)])
def test_readme_block_runs_alone(block, default_precision, monkeypatch, tmp_path):
    if "../shared" in block and not (ENERGYM / "ESP_Barcelona.081810_IWEC.epw").exists():
        pytest.skip("this README block reads ../shared/energym; absent here")
    if "EnergyPlusPlant" in block and not energyplus_available():
        pytest.skip("this README block needs the optional EnergyPlus extra")
    monkeypatch.chdir(tmp_path)  # files the examples write land here
    code = block.replace("../shared", str(SHARED))
    exec(compile(code, "README.md", "exec"), {"__name__": "__readme__"})
