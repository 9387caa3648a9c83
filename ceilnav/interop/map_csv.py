"""The map as a CSV table, for spreadsheets and floor-plan tools.

    id,x,y,theta,z,cov_xx,cov_xy,cov_xt,cov_yy,cov_yt,cov_tt
    L0000,1.25,-0.5,0.3,,,,,,,
    L0001,3.0,0.75,1.2,2.8,0.0001,0.0,0.0,0.0001,0.0,1e-05

One row per cross, the columns of a map landmark (docs/formats.md): ``id`` (a string, unique),
``x``, ``y`` metres and ``theta`` radians in the world (building) frame, ``z`` metres above the
floor, and the upper triangle of the covariance of (x, y, theta) in the same column names as the
poses CSV. The usual ceilnav CSV rules hold (ceilnav.formats.csvtable): a header, columns in any
order, extra columns ignored, full-precision floats, errors naming the line and column.

Missing values: ``z`` and the six ``cov_*`` cells may be empty, and so may be ``nan`` (as numpy
or other tools write it); both mean "absent". The ``z`` column, or all six ``cov_*`` columns, may
be left out of the file. The covariance cells of a row are all given or all absent, and must be
symmetric positive semi-definite. theta is wrapped into [0, pi/2). The writer writes all columns
and empty cells for absent values. The map's metadata (``Map.extra``) is not carried.

Example:
    >>> import numpy as np
    >>> from ceilnav.formats import Map
    >>> print(map_csv_text(Map.from_arrays([[1.0, 2.0, 0.5]], z=[2.8])), end="")
    id,x,y,theta,z,cov_xx,cov_xy,cov_xt,cov_yy,cov_yt,cov_tt
    L0000,1.0,2.0,0.5,2.8,,,,,,
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ceilnav.errors import FormatError
from ceilnav.formats.atomic import atomic_write_text
from ceilnav.formats.csvtable import format_csv, parse_number, read_csv
from ceilnav.formats.landmark_map import Map, wrap_theta
from ceilnav.formats.poses import COV_COLUMNS, COV_INDEX
from ceilnav.formats.validate import check_covariance

REQUIRED_COLUMNS = ["id", "x", "y", "theta"]
MAP_CSV_COLUMNS = REQUIRED_COLUMNS + ["z"] + COV_COLUMNS


def _optional(text: str, path, key: str) -> float:
    """An optional cell: empty or nan (any case) is NaN, anything else a finite number."""
    if text.lower() == "nan":
        return np.nan
    return parse_number(text, path, key, allow_empty=True)


def map_csv_text(m: Map) -> str:
    """The CSV text of a map; floats at full precision, absent z / cov as empty cells."""
    rows = []
    for i, lid in enumerate(m.ids):
        if not np.all(np.isfinite(m.xyt[i])):
            raise ValueError(f"landmark {lid}: x, y, theta must be finite")
        c = m.cov[i]
        if np.any(np.isfinite(c)) and not np.all(np.isfinite(c)):
            raise ValueError(f"landmark {lid}: cov is partly NaN")
        rows.append([lid, float(m.xyt[i, 0]), float(m.xyt[i, 1]),
                     float(wrap_theta(m.xyt[i, 2])), float(m.z[i])]
                    + [float(c[r, k]) for r, k in COV_INDEX])
    return format_csv(MAP_CSV_COLUMNS, rows)


def write_map_csv(path, m: Map, force: bool = False) -> None:
    """Write a map as CSV, atomically."""
    atomic_write_text(path, map_csv_text(m), force=force)


def read_map_csv(path) -> Map:
    """Read and validate a map CSV (see the module docstring); ``Map.extra`` is empty."""
    path = Path(path)
    table = read_csv(path, REQUIRED_COLUMNS)
    header = table.header
    has_cov = [c in header for c in COV_COLUMNS]
    if any(has_cov) and not all(has_cov):
        missing = [c for c, h in zip(COV_COLUMNS, has_cov) if not h]
        raise FormatError(path, "header",
                          f"all six covariance columns or none (missing: {', '.join(missing)})",
                          None)
    n = len(table)
    ids = table.cells("id")
    first = {}
    for i, lid in enumerate(ids):
        if lid == "":
            raise FormatError(path, table.key(i, "id"), "a non-empty id", "an empty cell")
        if lid in first:
            raise FormatError(path, table.key(i, "id"), "a unique id",
                              f"{lid!r} again (first on line {table.lines[first[lid]]})")
        first[lid] = i
    xyt = np.stack([table.numbers(c) for c in ("x", "y", "theta")], -1).reshape(n, 3)
    xyt[:, 2] = wrap_theta(xyt[:, 2])
    z = np.full(n, np.nan)
    cov = np.full((n, 3, 3), np.nan)
    col = {name: j for j, name in enumerate(header)}
    for i, row in enumerate(table.rows):
        if "z" in col:
            z[i] = _optional(row[col["z"]], path, table.key(i, "z"))
        if not all(has_cov):
            continue
        vals = [_optional(row[col[c]], path, table.key(i, c)) for c in COV_COLUMNS]
        given = np.isfinite(vals)
        if not given.any():
            continue
        if not given.all():
            name = COV_COLUMNS[int(np.flatnonzero(~given)[0])]
            raise FormatError(path, table.key(i, name),
                              "a number (the six covariance cells are all given or all absent)",
                              "an empty cell" if row[col[name]] == "" else repr(row[col[name]]))
        for (r, k), v in zip(COV_INDEX, vals):
            cov[i, r, k] = cov[i, k, r] = v
        check_covariance(cov[i], path, f"line {table.lines[i]}, cov")
    return Map(ids=ids, xyt=xyt, z=z, cov=cov)
