"""Poses as a TUM trajectory, the text format evo and most SLAM benchmarks read.

    # timestamp tx ty tz qx qy qz qw
    0.0 1.5 2.25 0.0 0.0 0.0 0.14943813247359922 0.9887710779360422
    0.1 1.52 2.25 0.0 0.0 0.0 0.15438688734... 0.98801...

One line per pose, single spaces, no trailing delimiter (evo's reader splits on one space).
``t`` seconds, ``(tx, ty, tz)`` metres, ``(qx, qy, qz, qw)`` the unit quaternion of the robot's
orientation, Hamilton convention, w last. A ceilnav pose ``(x, y, theta)`` on the floor becomes
``tz = 0`` and the rotation ``Rz(theta)``: ``q = (0, 0, sin(theta/2), cos(theta/2))``.
Lost frames are skipped (TUM has no "no pose"); ambiguous ones are written unless asked not to.
Covariances and statuses are not carried.

Reading takes any TUM file (comment lines start with ``#``, fields separated by whitespace) as
planar poses: ``theta`` is the heading of the rotated x axis, ``atan2(R[1,0], R[0,0])``, in
[-pi, pi); ``tz`` and any roll or pitch are dropped. The quaternion must be unit within 1e-3
(text with a few decimals) and is normalised; times must be strictly increasing.

Example:
    >>> import numpy as np
    >>> from ceilnav.formats import Poses
    >>> p = Poses([0.0, 0.1], [[1.0, 2.0, 0.5], [np.nan] * 3], ["ok", "lost"],
    ...           np.full((2, 3, 3), np.nan))
    >>> print(tum_text(p), end="")
    # timestamp tx ty tz qx qy qz qw
    0.0 1.0 2.0 0.0 0.0 0.0 0.24740395925452294 0.9689124217106447
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ceilnav.model.angles import wrap_pi
from ceilnav.errors import FormatError
from ceilnav.formats.atomic import atomic_write_text
from ceilnav.formats.csvtable import CsvTable, check_increasing, format_float
from ceilnav.formats.poses import Poses
from ceilnav.formats.validate import read_text

TUM_COLUMNS = ["timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw"]
TUM_HEADER = "# " + " ".join(TUM_COLUMNS) + "\n"
QUAT_NORM_TOL = 1e-3


def quat_xyzw_of_yaw(theta) -> np.ndarray:
    """(N, 4) unit quaternions ``(qx, qy, qz, qw)`` of rotations by theta (N,) about +z."""
    theta = np.asarray(theta, float).reshape(-1)
    if theta.size == 0:
        return np.empty((0, 4))
    return Rotation.from_euler("z", theta[:, None]).as_quat().reshape(-1, 4)


def yaw_of_quat_xyzw(q) -> np.ndarray:
    """(N,) heading in [-pi, pi) of the rotated x axis of unit quaternions q (N, 4), w last."""
    q = np.asarray(q, float).reshape(-1, 4)
    if len(q) == 0:
        return np.empty(0)
    R = Rotation.from_quat(q).as_matrix()  # (N, 3, 3)
    return wrap_pi(np.arctan2(R[:, 1, 0], R[:, 0, 0]))


def tum_text(poses: Poses, include_ambiguous: bool = True) -> str:
    """The TUM text of the poses that have one (``ok``, and ``ambiguous`` unless told not to).

    Floats are written with ``repr`` (full precision): reading gives the same t, x, y.
    """
    keep = {"ok", "ambiguous"} if include_ambiguous else {"ok"}
    rows = [i for i, s in enumerate(poses.status) if s in keep]
    xyt = poses.xyt[rows]
    if not np.all(np.isfinite(xyt)) or not np.all(np.isfinite(poses.t[rows])):
        raise ValueError("poses with status ok/ambiguous need a finite t, x, y, theta")
    q = quat_xyzw_of_yaw(xyt[:, 2])
    lines = [TUM_HEADER]
    for i, r in enumerate(rows):
        vals = [poses.t[r], xyt[i, 0], xyt[i, 1], 0.0, *q[i]]
        lines.append(" ".join(format_float(v) for v in vals) + "\n")
    return "".join(lines)


def write_tum(path, poses: Poses, force: bool = False, include_ambiguous: bool = True) -> None:
    """Write the poses as a TUM trajectory, atomically (lost frames skipped)."""
    atomic_write_text(path, tum_text(poses, include_ambiguous), force=force)


def read_tum(path) -> Poses:
    """Read a TUM trajectory as planar poses (status ``ok``, covariance unknown).

    Errors name the line (counted from 1, comments included) and the column, e.g.
    ``poses.tum: line 3, qw: expected a number, got 'abc'``.
    """
    path = Path(path)
    text = read_text(path)
    rows, lines = [], []
    for n, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        fields = s.split()
        if len(fields) != len(TUM_COLUMNS):
            raise FormatError(path, f"line {n}",
                              f"{len(TUM_COLUMNS)} fields '{' '.join(TUM_COLUMNS)}'",
                              f"{len(fields)}")
        rows.append(fields)
        lines.append(n)
    table = CsvTable(path, list(TUM_COLUMNS), rows, lines)
    cols = {c: table.numbers(c) for c in TUM_COLUMNS}
    t = cols["timestamp"]
    check_increasing(table, t, "timestamp")
    q = np.stack([cols[c] for c in ("qx", "qy", "qz", "qw")], -1).reshape(-1, 4)  # (N, 4)
    norm = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > QUAT_NORM_TOL)
    if bad.size:
        i = int(bad[0])
        raise FormatError(path, f"line {lines[i]}, qx qy qz qw",
                          f"a unit quaternion (norm within {QUAT_NORM_TOL:g} of 1)",
                          f"norm {norm[i]!r}")
    n = len(t)
    theta = yaw_of_quat_xyzw(q)
    xyt = np.stack([cols["tx"], cols["ty"], theta], -1).reshape(n, 3)
    return Poses(t=t, xyt=xyt, status=["ok"] * n, cov=np.full((n, 3, 3), np.nan))
