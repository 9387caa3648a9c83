"""CSV tables for the readers and writers: header check, numeric cells, full-precision output.

Rules shared by every ceilnav CSV (frames.csv, odometry.csv, detections, poses):

- UTF-8, comma separated, first line a header naming the columns; the required columns must be
  there (in any order), other columns are allowed. Names and cells are stripped of spaces.
- Lines are counted from 1 with the header as line 1; errors name the line and the column, e.g.
  ``frames.csv: line 4, t: expected a finite number, got 'abc'``. Blank lines are skipped.
- Numbers are decimal (``1``, ``-0.5``, ``2.5e-3``); ``nan`` and ``inf`` are errors wherever a
  number is expected, an empty cell means "no value" where the format allows one.
- Written floats use ``repr`` (the shortest text that reads back to the same double), so a write
  followed by a read gives bit-identical values.

Example:
    >>> format_csv(["t", "x"], [[0.1, 2], [0.30000000000000004, float("nan")]])
    't,x\\n0.1,2\\n0.30000000000000004,\\n'
"""

from __future__ import annotations

import csv
import io
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ceilnav.errors import FormatError
from ceilnav.formats.validate import describe, read_text

NUMBER_RE = re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?$")


def parse_number(text: str, path, key: str, *, allow_empty: bool = False) -> float:
    """One cell as a finite float; an empty cell is NaN when ``allow_empty``."""
    if text == "" and allow_empty:
        return math.nan
    if not NUMBER_RE.match(text):
        raise FormatError(path, key, "a finite number" if text else "a number", describe(text))
    x = float(text)
    if not math.isfinite(x):
        raise FormatError(path, key, "a finite number", describe(text))
    return x


@dataclass
class CsvTable:
    """A parsed CSV: header names, rows of stripped cells, the file line of each row."""

    path: Path
    header: list[str]
    rows: list[list[str]]
    lines: list[int]
    comments: list[str] = field(default_factory=list)  # '#' lines before the header, after '#'

    def __len__(self) -> int:
        return len(self.rows)

    def cells(self, name: str) -> list[str]:
        j = self.header.index(name)
        return [r[j] for r in self.rows]

    def numbers(self, name: str, *, allow_empty: bool = False) -> np.ndarray:
        """(N,) floats of a column, errors naming the line; empty cells NaN if allowed."""
        j = self.header.index(name)
        return np.array([parse_number(r[j], self.path, f"line {n}, {name}", allow_empty=allow_empty)
                         for r, n in zip(self.rows, self.lines)], float).reshape(-1)

    def key(self, i: int, name: str) -> str:
        """The error key of row i, column name: ``'line 5, t'``."""
        return f"line {self.lines[i]}, {name}"


def read_csv(path, required: list[str], *, min_rows: int = 0, comments: bool = False) -> CsvTable:
    """Read ``path`` as a CSV whose header holds the ``required`` columns.

    With ``comments``, lines starting with ``#`` before the header are comments (kept in
    ``CsvTable.comments``, without the ``#`` and stripped)."""
    path = Path(path)
    text = read_text(path)
    want = ",".join(required)
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)
    rows, lines, notes = [], [], []
    try:
        for row in reader:
            if not row:
                continue
            if comments and not rows and row[0].lstrip().startswith("#"):
                notes.append(",".join(row).lstrip()[1:].strip())
                continue
            rows.append([c.strip() for c in row])
            lines.append(reader.line_num)
    except csv.Error as e:
        raise FormatError(path, f"line {reader.line_num}", "valid CSV", str(e)) from None
    if not rows:
        raise FormatError(path, None, f"a CSV file with the header '{want}'", "an empty file")
    header = rows[0]
    missing = [c for c in required if c not in header]
    if missing:
        raise FormatError(path, "header",
                          f"the columns '{want}' (missing: {', '.join(missing)})",
                          describe(",".join(header)))
    for j, name in enumerate(header):
        if not name:
            raise FormatError(path, "header", "a name for every column",
                              f"an empty name in column {j + 1}")
        if name in header[:j]:
            raise FormatError(path, "header", "unique column names",
                              f"{name!r} twice")
    for row, n in zip(rows[1:], lines[1:]):
        if len(row) != len(header):
            raise FormatError(path, f"line {n}", f"{len(header)} fields like the header",
                              f"{len(row)}")
    if len(rows) - 1 < min_rows:
        raise FormatError(path, None, f"at least {min_rows} data row{'s' * (min_rows > 1)} "
                          f"after the header", f"{len(rows) - 1}")
    return CsvTable(path, header, rows[1:], lines[1:], notes)


def check_increasing(table: CsvTable, t: np.ndarray, name: str = "t") -> None:
    """Times must be strictly increasing; the error names the offending line and the one before."""
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        a, b = float(t[i - 1]), float(t[i])
        prev = f"{a!r} on line {table.lines[i - 1]}"
        got = f"{b!r} (a duplicate)" if a == b else f"{b!r}"
        raise FormatError(table.path, table.key(i, name),
                          f"times strictly increasing, later than {prev}", got)


def format_float(x) -> str:
    """Full-precision text of a float (``repr``), empty for NaN."""
    x = float(x)
    if math.isnan(x):
        return ""
    if not math.isfinite(x):
        raise ValueError(f"cannot write {x!r} to a ceilnav CSV")
    return repr(x)


def format_csv(header: list[str], rows) -> str:
    """The CSV text of ``rows``; floats at full precision, NaN as an empty cell."""
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(header)
    for row in rows:
        w.writerow([format_float(c) if isinstance(c, (float, np.floating)) else
                    ("" if c is None else str(c)) for c in row])
    return out.getvalue()
