"""Plain-text tables (Markdown pipe tables) for the terminal and reports."""

from __future__ import annotations

from typing import Sequence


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
