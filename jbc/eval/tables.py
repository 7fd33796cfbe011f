"""Plain-text tables (Markdown pipe tables) for the terminal and reports, and their legends.

`format_table` prints a table; `format_legend` explains each column of one
(``ValueError`` for a column it has no note for, so a new column cannot go
out unexplained). `kpi_legend` is the legend of the closed-loop KPI table
(`jbc.eval.kpi.format_kpi_table`): every column with its unit, the comfort
band, and the admissible set each row's actions were projected onto
(`admissible_label` names a `jbc.constraints.AdmissibleSet` in one cell).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from itertools import pairwise

from jbc import signals
from jbc.constraints import COMFORT_BAND_C, AdmissibleSet

#: The column of the KPI table that names each row's admissible set.
ADMISSIBLE_COLUMN = "admissible set"

# What each column of `jbc.eval.kpi.format_kpi_table` holds, with its unit
# (paper section 5 and Table 2); ``{low}``/``{high}`` are the comfort band.
KPI_COLUMN_NOTES: dict[str, str] = {
    "P (kW)": "mean grid exchange, mean |p_el - p_pv| over the run (paper P), kW; lower is better",
    "P_th (kW)": "mean electric power of the thermal systems: heat pump, tank heaters, pumps, fans (paper P_th), kW",
    "C (K)": ("mean comfort violation: kelvin outside [{low:g}, {high:g}] degC summed over the 8 zones, "
              "averaged over the 15-minute samples (paper C), K"),
    "Delta (K)": ("mean deviation per violating (zone, sample) point, N C / N_out (paper Delta), K; "
                  "0 when nothing leaves the band"),
    "out (%)": "violation rate: share of (zone, sample) points outside [{low:g}, {high:g}] degC, %",
    "discomfort (Kh)": "degree-hours outside the comfort band, summed over the 8 zones, K h",
    "E_el (kWh)": "building electric energy over the run, p_el = p_th + p_other, kWh",
    "PV self-cons. (%)": "PV self-consumption: share of the PV energy used in the building, 1 - export / PV, %",
    "projected": ("recorded 15-minute blocks whose action the runner's admissible set changed "
                  "(a setpoint clipped to its range or lowered by the tank rule), count; "
                  "0: the controller's actions were applied unchanged"),
    ADMISSIBLE_COLUMN: "the set the runner projected every action onto (labels below)",
    "fallback": ("recorded blocks where the controller fell back to a safe action (its solver failed, "
                 "jbc.status.Status.FALLBACK) or raised (Status.ERROR), count"),
    "controller": "the run's controller (RB x: rule-based, zone setpoints x degC; MPC m: the MPC with model m)",
    "median step (s)": "median wall time of the controller's step (an optimising controller's solve), s",
    "solver statuses": "the recorded blocks' solver outcomes, count by jbc.status.Status name",
}


def format_table(header: Sequence[str], rows: Sequence[Sequence[object]], *, digits: int | Sequence[int] = 2,
                 title: str | None = None) -> str:
    """A Markdown pipe table; floats to ``digits`` decimals (one int, or one per column)."""
    ncol = len(header)
    digs = [digits] * ncol if isinstance(digits, int) else list(digits)
    if len(digs) != ncol:
        raise ValueError(f"format_table: digits has {len(digs)} entries for {ncol} columns")

    def cell(v, d):
        if isinstance(v, float):
            return f"{v:.{d}f}"
        return str(v)

    body = [[cell(v, d) for v, d in zip(r, digs)] for r in rows]
    for r in body:
        if len(r) != ncol:
            raise ValueError(f"format_table: a row has {len(r)} cells for {ncol} columns: {r}")
    widths = [max([len(h)] + [len(r[j]) for r in body]) for j, h in enumerate(header)]

    def line(cells):
        return "| " + " | ".join(c.rjust(w) if j else c.ljust(w) for j, (c, w) in enumerate(zip(cells, widths))) + " |"

    out = [line(header), "|" + "|".join("-" * (w + 2) for w in widths) + "|"] + [line(r) for r in body]
    return (f"{title}\n\n" if title else "") + "\n".join(out)


def table_header(table: str) -> list[str]:
    """The column names of a `format_table` table (the pipe line above the ``|---|`` rule)."""
    lines = table.splitlines()
    for above, rule in pairwise(lines):
        if above.startswith("|") and rule.startswith("|-"):
            return [c.strip() for c in above.strip().strip("|").split("|")]
    raise ValueError("table_header: expected a Markdown pipe table (a header line, then a |---| rule)")


def format_legend(columns: Sequence[str], notes: Mapping[str, str], *, footer: Sequence[str] = ()) -> str:
    """A legend: one ``- column: note`` line per column, then the ``footer`` lines.

    Raises:
      ValueError: a column has no entry in ``notes`` (named).
    """
    missing = [c for c in columns if c not in notes]
    if missing:
        raise ValueError(f"format_legend: no note for column(s) {missing}; known: {sorted(notes)}")
    return "\n".join(["Columns:"] + [f"- {c}: {notes[c]}" for c in columns] + list(footer))


def admissible_label(admissible: AdmissibleSet | str) -> str:
    """A short name of an admissible set for a table cell (a string passes through).

    ``"ranges"`` for ranges only (`AdmissibleSet(tank_hp_margin_k=None)`),
    ``"ranges + tank rule (5 K)"`` with ``sp_tank_i <= sp_hp - 5``.
    """
    if isinstance(admissible, str):
        return admissible
    if not isinstance(admissible, AdmissibleSet):
        raise ValueError(f"admissible_label: expected a jbc.constraints.AdmissibleSet or a label, got {admissible!r}")
    m = admissible.tank_hp_margin_k
    return "ranges" if m is None else f"ranges + tank rule ({m:g} K)"


def _ranges_text() -> str:
    c = signals.CHANNELS
    return (f"zones [{c['sp_zone_1'].low:g}, {c['sp_zone_1'].high:g}], tanks [{c['sp_tank_1'].low:g}, "
            f"{c['sp_tank_1'].high:g}], supply [{c['sp_hp'].low:g}, {c['sp_hp'].high:g}] degC")


def admissible_note(label: str) -> str:
    """What the set named by `admissible_label`'s ``label`` does (one legend line)."""
    ranges = f"each setpoint clipped to its range ({_ranges_text()})"
    if label == "ranges":
        return f"- {label}: {ranges}, without the tank rule; the paper applied its rule-based controls this way"
    if label.startswith("ranges + tank rule ("):
        m = label[len("ranges + tank rule ("):].split(" ")[0]
        return f"- {label}: {ranges}, and each sp_tank_i lowered to sp_hp - {m} K where above it"
    return f"- {label}: as given by the caller"


def kpi_legend(columns: Sequence[str], *, admissible: Mapping[str, AdmissibleSet | str] | AdmissibleSet | str
               | None = None, comfort_c: tuple[float, float] | None = None, describe_sets: bool = True) -> str:
    """The legend under the KPI table: every column with its unit, the comfort band, the admissible sets.

    Args:
      columns: the table's columns (`table_header` of `jbc.eval.kpi.format_kpi_table`'s text).
      admissible: the set each row ran under, ``{row: set or label}`` or one
        for all rows; default: `AdmissibleSet()` (the closed-loop runner's
        default: ranges and ``sp_tank_i <= sp_hp - 5``).
      comfort_c: the comfort band (degC); default `jbc.constraints.COMFORT_BAND_C`.
      describe_sets: name the admissible sets (False where they are not known, as for trajectory files).
    """
    if comfort_c is None:
        comfort_c = COMFORT_BAND_C
    low, high = comfort_c
    if admissible is None:
        admissible = AdmissibleSet()
    sets = admissible.values() if isinstance(admissible, Mapping) else [admissible]
    labels = list(dict.fromkeys(admissible_label(s) for s in sets))
    notes = {k: v.format(low=low, high=high) for k, v in KPI_COLUMN_NOTES.items()}
    if len(labels) == 1 and ADMISSIBLE_COLUMN not in columns:
        head = f"Every row ran under the admissible set \"{labels[0]}\":"
    else:
        head = "Admissible sets:"
    footer = [f"Comfort band: [{low:g}, {high:g}] degC in every zone. Samples: 15-minute blocks."]
    if describe_sets:
        footer += [head] + [admissible_note(lab) for lab in labels]
    return format_legend(columns, notes, footer=footer)


def with_kpi_legend(table: str, **kwargs) -> str:
    """``table`` (`jbc.eval.kpi.format_kpi_table`'s text) followed by its `kpi_legend` (same keywords)."""
    return f"{table}\n\n{kpi_legend(table_header(table), **kwargs)}"
