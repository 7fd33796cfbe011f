"""The README's examples run as written, in order."""

from __future__ import annotations

import re

import pytest

from jbc.sims.energyplus import energyplus_available
from tests.conftest import ENERGYM, REPO, SHARED


def test_readme_example(monkeypatch, tmp_path):
    if not (ENERGYM / "ESP_Barcelona.081810_IWEC.epw").exists():
        pytest.skip("the README example reads ../shared/energym; absent here")
    text = (REPO / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    if not energyplus_available():  # the EnergyPlus example needs the optional extra
        blocks = [b for b in blocks if "EnergyPlusPlant" not in b]
    code = "\n".join(blocks)
    monkeypatch.chdir(tmp_path)  # files the examples write land here
    code = code.replace("../shared", str(SHARED))
    exec(compile(code, "README.md", "exec"), {})
