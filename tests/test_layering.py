"""The package's layers: imports run downward only (DESIGN.md), and the CLI computes nothing itself."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "jbc"
# what each layer may not import (anything above it)
ABOVE = {
    "sims": ("jbc.control", "jbc.eval", "jbc.experiments", "jbc.cli", "jbc.solvers"),
    "models": ("jbc.sims", "jbc.control", "jbc.eval", "jbc.experiments", "jbc.cli", "jbc.solvers"),
    "solvers": ("jbc.control", "jbc.eval", "jbc.experiments", "jbc.cli"),
    "control": ("jbc.eval", "jbc.experiments", "jbc.cli"),
    "eval": ("jbc.experiments", "jbc.cli"),
    "experiments": ("jbc.cli",),
}


def imported_modules(path: Path) -> set[str]:
    """Every module ``path`` imports, at the top or inside functions."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names |= {f"{node.module}.{a.name}" for a in node.names}
    return names


@pytest.mark.parametrize("layer", sorted(ABOVE))
def test_imports_run_downward(layer):
    offenders = {}
    for path in sorted((PACKAGE / layer).rglob("*.py")):
        bad = sorted(m for m in imported_modules(path) if m.startswith(ABOVE[layer]))
        if bad:
            offenders[str(path.relative_to(PACKAGE))] = bad
    assert not offenders, offenders


def test_cli_holds_no_numerical_code():
    mods = imported_modules(PACKAGE / "cli.py")
    assert not {m for m in mods if m.split(".")[0] in ("numpy", "scipy", "h5py") or m.startswith("jax.")}, mods
