"""Table printer and the KPI table's legend (every column with its unit, the admissible sets)."""

import jax.numpy as jnp
import pytest

from jbc.constraints import AdmissibleSet
from jbc.eval.kpi import control_kpis_from_arrays, format_kpi_table
from jbc.eval.tables import (ADMISSIBLE_COLUMN, admissible_label, format_legend, format_table, kpi_legend, table_header,
                             with_kpi_legend)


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


def small_kpis():
    t = jnp.full((4, 8), 21.0).at[0, 0].set(18.0)
    z = jnp.zeros(4)
    return control_kpis_from_arrays(t, z + 5.0, z + 1.0, z + 4.0)


def test_kpi_table_legend_explains_every_column_and_the_admissible_sets():
    sets = {"RB 20": AdmissibleSet(tank_hp_margin_k=None), "MPC": AdmissibleSet()}
    extra = {n: {"projected": 0 if n == "RB 20" else 7, ADMISSIBLE_COLUMN: admissible_label(s)}
             for n, s in sets.items()}
    table = format_kpi_table({n: small_kpis() for n in sets}, extra=extra, title="T")
    text = with_kpi_legend(table, admissible=sets)
    assert text.startswith(table)
    legend = text[len(table):]
    columns = table_header(table)
    assert "projected" in columns and ADMISSIBLE_COLUMN in columns
    for c in columns:
        assert f"\n- {c}: " in legend, c
    for c, unit in [("P (kW)", "kW"), ("P_th (kW)", "kW"), ("C (K)", "K"), ("Delta (K)", "K"), ("out (%)", "%"),
                    ("discomfort (Kh)", "K h"), ("E_el (kWh)", "kWh"), ("PV self-cons. (%)", "%")]:
        note = legend.split(f"\n- {c}: ")[1].split("\n")[0]
        assert f", {unit}" in note, (c, note)
    assert "grid exchange" in legend and "comfort violation" in legend and "[19, 24] degC" in legend
    assert "admissible set changed" in legend
    assert "\n- ranges: each setpoint clipped to its range (zones [19, 25], tanks [35, 50], supply [40, 55] degC)" \
        in legend
    assert "\n- ranges + tank rule (5 K): " in legend and "sp_hp - 5 K" in legend
    rows = {line.split("|")[1].strip(): line for line in table.splitlines()[4:]}
    assert " ranges | " in rows["RB 20"] and " ranges + tank rule (5 K) | " in rows["MPC"]


def test_kpi_legend_default_and_one_set_for_all_rows():
    columns = table_header(format_kpi_table({"RB 20": small_kpis()}, extra={"RB 20": {"projected": 3}}))
    assert 'Every row ran under the admissible set "ranges + tank rule (5 K)"' in kpi_legend(columns)
    one = kpi_legend(columns, admissible=AdmissibleSet(tank_hp_margin_k=None))
    assert 'admissible set "ranges":' in one and "\n- ranges: " in one
    assert "[18, 26] degC" in kpi_legend(columns, comfort_c=(18.0, 26.0))


def test_legend_refuses_an_unexplained_column():
    with pytest.raises(ValueError, match=r"no note for column\(s\) \['mystery'\]"):
        kpi_legend(["controller", "mystery"])
    assert format_legend(["a"], {"a": "alpha, -"}, footer=["end"]) == "Columns:\n- a: alpha, -\nend"
    with pytest.raises(ValueError, match="expected a Markdown pipe table"):
        table_header("no table here")
    with pytest.raises(ValueError, match="AdmissibleSet or a label"):
        admissible_label(5.0)


def test_the_ranges_note_is_a_whole_sentence():
    from jbc.eval.tables import admissible_note

    note = admissible_note("ranges")
    assert note.endswith("degC), without the tank rule; the paper applied its rule-based controls this way")


def comparison_row(slope):
    return {"zone_mae_k": [0.1] * 8, "p_th_kw": 2.0, "p_th_ep_kw": 2.1, "p_th_rel": -0.05, "grid_kw": 3.0,
            "grid_ep_kw": 3.1, "grid_rel": -0.03, "supply_mae_k": 0.4, "p_th_slope_kw_per_k": slope}


def test_the_comparison_table_says_why_a_slope_is_missing():
    from jbc.eval.plant_comparison import format_comparison_table

    text = format_comparison_table({"rb20": comparison_row(float("nan")), "random": comparison_row(0.012)})
    rows = {line.split("|")[1].strip(): line.split("|") for line in text.splitlines()[2:] if line.startswith("|")}
    slope = table_header(text).index("slope (kW/K)") + 1
    assert rows["rb20"][slope].strip() == "n/a" and rows["random"][slope].strip() == "0.012"
    assert "nan" not in text
    assert text.endswith("slope n/a: too few days for a slope (it is fitted to daily means and needs at least 3 "
                         "whole days), or no spread in the daily outdoor temperature")
    assert "slope n/a" not in format_comparison_table({"random": comparison_row(0.012)})


def test_a_number_of_days_in_words():
    from jbc.calendar import days_text

    assert [days_text(d) for d in (1, 1.0, 0.5, 2, 59)] == ["1 day", "1 day", "0.5 days", "2 days", "59 days"]
