"""The experiments' tables: Markdown for report.md, CSV for report.csv, one way each."""

from __future__ import annotations

import csv
import io
import math

__all__ = ["csv_text", "fmt", "markdown_table"]


def fmt(x, digits: int = 3) -> str:
    """A table cell: ``n/a`` for missing or non-finite numbers, ``digits`` significant digits for floats."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    if isinstance(x, bool):
        return "yes" if x else "no"
    return f"{x:.{digits}g}" if isinstance(x, float) else str(x)


def markdown_table(header, lines) -> list[str]:
    """The lines of a Markdown table; cells that are not text go through :func:`fmt`."""
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + [
        "| " + " | ".join(c if isinstance(c, str) else fmt(c) for c in line) + " |" for line in lines]


def csv_text(rows, columns) -> str:
    """``rows`` (dicts) as CSV text with a header; missing values as empty cells, other keys left out."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: "" if r.get(k) is None else r[k] for k in columns})
    return buf.getvalue()


def written(files, out_dir) -> list[str]:
    """The closing lines of an experiment: what it wrote, and the pictures in ``out_dir`` that an earlier
    run with other settings left there (this report does not describe them; they are left in place)."""
    from monitor.io import leftovers

    lines = [f"wrote {len(files)} files into {out_dir} (see report.md)"]
    stale = leftovers(out_dir, files, r".*\.png")
    if stale:
        lines.append(f"note: {out_dir} also holds {', '.join(stale)}, from an earlier run that this report does "
                     "not describe")
    return lines
