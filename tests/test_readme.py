"""Each Python block of the README runs on its own, as a new user would paste it.

Every block gets a fresh namespace and starts with JAX's default
configuration (float64 off), so a block that needs float64 must turn it on
itself. No block downloads: those that read the paper's data files do so
through `jbc.data.path`, and stop with its `FileNotFoundError` (run
``jbc data fetch``) where the files are absent; the others run with no data
folder at all.
"""

from __future__ import annotations

import re

import jax
import pytest

from jbc import data
from jbc.sims.energyplus import energyplus_available
from tests.conftest import REPO

BLOCKS = re.findall(r"```python\n(.*?)```", (REPO / "README.md").read_text(), re.S)
READS_DATA = "data.path("


def _name(block: str) -> str:
    first = next((line for line in block.splitlines() if line.startswith(("from jbc", "import jbc"))), block[:30])
    return first.split(" import")[0].removeprefix("from ").strip()


def _run(block: str) -> None:
    exec(compile(block, "README.md", "exec"), {"__name__": "__readme__"})


def _have_data() -> bool:
    try:
        data.path("ESP_Barcelona.081810_IWEC.epw")
    except FileNotFoundError:
        return False
    return True


@pytest.fixture
def default_precision():
    """JAX as a fresh interpreter has it (float64 off) during the test; the suite's float64 after it."""
    before = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", False)
    yield
    jax.config.update("jax_enable_x64", before)


def test_readme_has_blocks():
    assert len(BLOCKS) >= 4
    assert sum(READS_DATA in b for b in BLOCKS) >= 2  # the Data section's and the EnergyPlus one
    assert not [b for b in BLOCKS if "shared" in b], "README blocks read data files through jbc.data.path only"


def _param(i: int, block: str):
    # the EnergyPlus block runs EnergyPlus for minutes; tests/test_energyplus_plant.py runs the same loop and replay;
    # the MPC block compiles a day-ahead SQP (a minute): tests/test_sqp.py and test_mpc.py run its paths;
    # the ENC-DEC block makes two data sets and trains (minutes on 2 cores): tests/test_enc_dec.py runs its paths
    slow = ("EnergyPlusPlant", "import SqpSettings, solve", "train_enc_dec(")
    marks = [pytest.mark.slow] if any(k in block for k in slow) else []
    return pytest.param(block, id=f"{i}-{_name(block)}", marks=marks)


@pytest.mark.parametrize("block", [_param(i, b) for i, b in enumerate(BLOCKS)])
def test_readme_block_runs_alone(block, default_precision, monkeypatch, tmp_path):
    if "EnergyPlusPlant" in block and not energyplus_available():
        pytest.skip("this README block needs the optional EnergyPlus extra")
    monkeypatch.chdir(tmp_path)  # files the examples write land here
    if READS_DATA not in block:
        monkeypatch.setenv(data.ENV, str(tmp_path / "no-data"))  # it must not need any
    elif not _have_data():
        with pytest.raises(FileNotFoundError, match="run `jbc data fetch`"):
            _run(block)
        return
    _run(block)


@pytest.mark.parametrize("block", [pytest.param(b, id=f"{i}-{_name(b)}") for i, b in enumerate(BLOCKS)
                                   if READS_DATA in b])
def test_readme_data_block_without_the_files_says_to_fetch(block, default_precision, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv(data.ENV, str(tmp_path))  # an empty data folder
    with pytest.raises(FileNotFoundError, match=r"IWEC\.epw: no such file in .*; run `jbc data fetch`"):
        _run(block)
