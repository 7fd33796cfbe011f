"""Table printer."""

import pytest

from jbc.eval.tables import format_table


def test_format_table_aligns_and_rounds():
    text = format_table(["name", "x", "n"], [["a", 1.23456, 3], ["long name", 10.0, 12]], digits=[0, 2, 0],
                        title="T")
    lines = text.splitlines()
    assert lines[0] == "T" and lines[2] == "| name      |     x |  n |"
    assert lines[4] == "| a         |  1.23 |  3 |"
    assert lines[5] == "| long name | 10.00 | 12 |"


def test_format_table_checks_shapes():
    with pytest.raises(ValueError, match="a row has 1 cells for 2 columns"):
        format_table(["a", "b"], [["x"]])
