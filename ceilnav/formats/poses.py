"""Poses CSV: the localizer's output, one row per frame.

    t,x,y,theta,status,cov_xx,cov_xy,cov_xt,cov_yy,cov_yt,cov_tt,reason
    0.0,1.5,2.25,0.3,ok,1e-06,0.0,0.0,1e-06,0.0,4e-06,
    0.1,1.52,2.25,0.31,ambiguous,,,,,,,"relocalized, not yet confirmed by a later frame"
    0.2,,,,lost,,,,,,,no crosses in view

t seconds (strictly increasing); x, y metres and theta radians of the robot in the world; status
``ok``, ``ambiguous`` (a pose, but other explanations fit too) or ``lost`` (no pose: x, y, theta
and the covariance cells are empty). The six ``cov_*`` columns are the upper triangle of the
covariance of (x, y, theta) (m^2, m*rad, rad^2); they may be absent from the file or empty on a
row (unknown), and must be symmetric positive semi-definite when given. ``reason`` (optional,
text, written when a frame has one): why the status is not ``ok``, as the localizer said
(``LocalizerOutput.reason``). Other columns are ignored.

Example:
    >>> import numpy as np
    >>> p = Poses.lost_like([0.0, 0.1])
    >>> p.status, bool(np.isnan(p.xyt).all())
    (['lost', 'lost'], True)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ceilnav.errors import FormatError
from ceilnav.formats.atomic import atomic_write_text
from ceilnav.formats.csvtable import check_increasing, format_csv, parse_number, read_csv
from ceilnav.formats.validate import check_covariance, describe

POSE_COLUMNS = ["t", "x", "y", "theta", "status"]
COV_COLUMNS = ["cov_xx", "cov_xy", "cov_xt", "cov_yy", "cov_yt", "cov_tt"]
COV_INDEX = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]  # (row, col) of each cov column
STATUSES = ("ok", "ambiguous", "lost")


@dataclass(eq=False)
class Poses:
    """Robot poses per frame.

    t:      (N,) seconds.
    xyt:    (N, 3) x, y (m), theta (rad); NaN when lost.
    status: N of 'ok', 'ambiguous', 'lost'.
    cov:    (N, 3, 3) covariance of (x, y, theta); NaN when lost or unknown.
    reason: N texts, why the status is not 'ok' ('' when it is or unknown).
    """

    t: np.ndarray
    xyt: np.ndarray
    status: list[str]
    cov: np.ndarray
    reason: list[str] | None = None

    def __post_init__(self):
        self.t = np.asarray(self.t, float).reshape(-1)
        n = len(self.t)
        self.xyt = np.asarray(self.xyt, float).reshape(n, 3)
        self.cov = np.asarray(self.cov, float).reshape(n, 3, 3)
        self.status = [str(s) for s in self.status]
        if len(self.status) != n:
            raise ValueError(f"{len(self.status)} statuses for {n} poses")
        self.reason = [""] * n if self.reason is None else [str(r) for r in self.reason]
        if len(self.reason) != n:
            raise ValueError(f"{len(self.reason)} reasons for {n} poses")

    def __len__(self) -> int:
        return len(self.t)

    @classmethod
    def lost_like(cls, t) -> "Poses":
        """All frames lost: a starting point for a localizer's output."""
        t = np.asarray(t, float).reshape(-1)
        n = len(t)
        return cls(t, np.full((n, 3), np.nan), ["lost"] * n, np.full((n, 3, 3), np.nan))


def read_poses(path) -> Poses:
    """Read and validate a poses CSV (see the module docstring for the rules)."""
    path = Path(path)
    table = read_csv(path, POSE_COLUMNS)
    n = len(table)
    t = table.numbers("t")
    check_increasing(table, t)
    has_cov = [c in table.header for c in COV_COLUMNS]
    if any(has_cov) and not all(has_cov):
        missing = [c for c, h in zip(COV_COLUMNS, has_cov) if not h]
        raise FormatError(path, "header",
                          f"all six covariance columns or none (missing: {', '.join(missing)})",
                          None)
    col = {name: j for j, name in enumerate(table.header)}
    reason = table.cells("reason") if "reason" in col else None
    xyt = np.full((n, 3), np.nan)
    cov = np.full((n, 3, 3), np.nan)
    status = []
    for i, row in enumerate(table.rows):
        s = row[col["status"]]
        if s not in STATUSES:
            raise FormatError(path, table.key(i, "status"), "one of ok, ambiguous, lost",
                              describe(s))
        status.append(s)
        lost = s == "lost"
        cells = [row[col[c]] for c in ("x", "y", "theta")]
        ccells = [row[col[c]] for c in COV_COLUMNS] if all(has_cov) else [""] * 6
        if lost:
            for name, c in zip(["x", "y", "theta"] + COV_COLUMNS, cells + ccells):
                if c != "":
                    raise FormatError(path, table.key(i, name), "an empty cell (status lost)",
                                      describe(c))
            continue
        for j, (name, c) in enumerate(zip(("x", "y", "theta"), cells)):
            xyt[i, j] = parse_number(c, path, table.key(i, name))
        if all(c == "" for c in ccells):
            continue
        for (r, k), name, c in zip(COV_INDEX, COV_COLUMNS, ccells):
            if c == "":
                raise FormatError(path, table.key(i, name),
                                  "a number (the six covariance cells are all given or all empty)",
                                  "an empty cell")
            cov[i, r, k] = cov[i, k, r] = parse_number(c, path, table.key(i, name))
        check_covariance(cov[i], path, f"line {table.lines[i]}, cov")
    return Poses(t=t, xyt=xyt, status=status, cov=cov, reason=reason)


def write_poses(path, poses: Poses, force: bool = False) -> None:
    """Write poses atomically at full precision; the covariance's upper triangle is written,
    and the ``reason`` column when a frame has one."""
    t = poses.t
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("pose times must be finite and strictly increasing")
    rows = []
    for i in range(len(t)):
        s = poses.status[i]
        if s not in STATUSES:
            raise ValueError(f"pose {i}: status must be one of {STATUSES}, got {s!r}")
        why = poses.reason[i]
        if s == "lost":
            rows.append([float(t[i]), None, None, None, s] + [None] * 6 + [why])
            continue
        if not np.all(np.isfinite(poses.xyt[i])):
            raise ValueError(f"pose {i}: status {s} needs a finite x, y, theta")
        c = poses.cov[i]
        cov = [float(c[r, k]) for r, k in COV_INDEX]
        if np.any(np.isfinite(c)) and not np.all(np.isfinite(c)):
            raise ValueError(f"pose {i}: covariance partly NaN")
        rows.append([float(t[i])] + [float(x) for x in poses.xyt[i]] + [s] + cov + [why])
    header = POSE_COLUMNS + COV_COLUMNS
    if any(poses.reason):
        header = header + ["reason"]
    else:  # every frame ok (or no reason known): the eleven columns alone
        rows = [r[:-1] for r in rows]
    atomic_write_text(path, format_csv(header, rows), force=force)
