"""The README's examples run as written, in order."""

from __future__ import annotations

import os
import re

import pytest

from tests.conftest import ENERGYM, REPO


def test_readme_example(monkeypatch):
    if not (ENERGYM / "ESP_Barcelona.081810_IWEC.epw").exists():
        pytest.skip("the README example reads ../shared/energym; absent here")
    text = (REPO / "README.md").read_text()
    code = "\n".join(re.findall(r"```python\n(.*?)```", text, re.S))
    monkeypatch.chdir(REPO)
    if os.environ.get("JBC_SHARED"):
        code = code.replace("../shared", os.environ["JBC_SHARED"])
    exec(compile(code, "README.md", "exec"), {})
