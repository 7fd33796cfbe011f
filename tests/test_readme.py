"""The README's example runs as written."""

from __future__ import annotations

import os
import re

import pytest

from tests.conftest import ENERGYM, REPO


def test_readme_example(monkeypatch):
    if not (ENERGYM / "ESP_Barcelona.081810_IWEC.epw").exists():
        pytest.skip("the README example reads ../shared/energym; absent here")
    text = (REPO / "README.md").read_text()
    code = re.search(r"## Example\n\n```python\n(.*?)```", text, re.S).group(1)
    monkeypatch.chdir(REPO)
    if os.environ.get("JBC_SHARED"):
        code = code.replace("../shared", os.environ["JBC_SHARED"])
    exec(compile(code, "README.md", "exec"), {})
