"""Detections CSV: one row per detected cross, ``t,u,v,theta`` plus any extra columns.

    # angle: symmetric
    t,u,v,theta,sigma_px
    0.0,312.25,200.5,0.7853981633974483,0.4
    0.0,101.0,388.75,0.1,0.5
    0.1,318.0,206.5,0.79,0.4

t: the frame's time (seconds, as in frames.csv). u, v: the cross centre in raw pixel coordinates
(u right, v down, of the distorted image). theta: the cross's image angle in [0, pi/2) (any
finite value is read and wrapped), in one of two conventions, declared by an optional comment
line ``# angle: symmetric`` or ``# angle: one-arm`` before the header (none: symmetric):

- ``symmetric`` (ceilnav's, ``ceilnav.model.camera.symmetric_arm_angle``): the four-fold
  circular mean of both arms' image directions, ``arg(exp(4i alpha_1) + exp(4i alpha_2)) / 4``;
- ``one-arm`` (``ceilnav.model.camera.one_arm_angle``): the image direction ``atan2(dv, du)``
  of the arm whose direction modulo pi lies in [0, pi/2).

Under lens distortion the two differ by half the arms' deviation from a right angle in the image
(several degrees at the edge of a wide lens); ``to_symmetric`` converts with the camera model.
Extra columns (``sigma_px``, ``score``...) are kept: numeric ones as float arrays (empty cells
NaN), others as strings. Rows need not be sorted.

Example:
    >>> import numpy as np
    >>> det = Detections(t=[0.0, 0.0, 0.1], uv=[[1, 2], [3, 4], [5, 6]], theta=[0.1, 0.2, 0.3])
    >>> det.for_time(0.0).tolist(), [g.tolist() for g in det.group_by_frame([0.0, 0.1, 0.2])]
    ([0, 1], [[0, 1], [2], []])
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ceilnav.errors import FormatError
from ceilnav.formats.atomic import atomic_write_text
from ceilnav.formats.csvtable import NUMBER_RE, format_csv, read_csv
from ceilnav.formats.landmark_map import wrap_theta

DETECTION_COLUMNS = ["t", "u", "v", "theta"]
ANGLE_CONVENTIONS = ("symmetric", "one-arm")
TIME_TOL = 1e-6  # s: a detection belongs to the frame whose time is within this


@dataclass(eq=False)
class Detections:
    """Detected crosses of a drive.

    t:     (K,) frame time of each detection, seconds.
    uv:    (K, 2) cross centre, raw pixels.
    theta: (K,) image angle in [0, pi/2), in the convention ``angle_convention``.
    extra: column name -> (K,) array (float, or str for non-numeric columns).
    source: the file read (for messages); lines: (K,) its line numbers.
    angle_convention: 'symmetric' (ceilnav's) or 'one-arm' (module docstring).
    """

    t: np.ndarray
    uv: np.ndarray
    theta: np.ndarray
    extra: dict = field(default_factory=dict)
    source: Path | None = field(default=None, repr=False)
    lines: np.ndarray | None = field(default=None, repr=False)
    angle_convention: str = "symmetric"

    def __post_init__(self):
        if self.angle_convention not in ANGLE_CONVENTIONS:
            raise ValueError(f"angle_convention must be one of {ANGLE_CONVENTIONS}, got "
                             f"{self.angle_convention!r}")
        self.t = np.asarray(self.t, float).reshape(-1)
        k = len(self.t)
        self.uv = np.asarray(self.uv, float).reshape(k, 2)
        self.theta = np.asarray(self.theta, float).reshape(k)
        self.extra = {str(n): np.asarray(a).reshape(k) for n, a in self.extra.items()}

    def __len__(self) -> int:
        return len(self.t)

    def for_time(self, t: float, tol: float = TIME_TOL) -> np.ndarray:
        """Row indices (ascending) of the detections of the frame at time t (within tol)."""
        return np.flatnonzero(np.abs(self.t - float(t)) <= tol)

    def group_by_frame(self, frame_times, tol: float = TIME_TOL) -> list[np.ndarray]:
        """Row indices per frame (one array per frame time, possibly empty).

        A row whose t is no frame time within tol is a FormatError naming the first such row.
        frame_times: (N,) strictly increasing.
        """
        ft = np.asarray(frame_times, float).reshape(-1)
        if ft.size and np.any(np.diff(ft) <= 0):
            raise ValueError("frame_times must be strictly increasing")
        if len(self) == 0:
            return [np.zeros(0, int) for _ in ft]
        if ft.size == 0:
            nearest = np.zeros(len(self), int)
            ok = np.zeros(len(self), bool)
        else:
            j = np.clip(np.searchsorted(ft, self.t), 1, max(len(ft) - 1, 1))
            left = np.clip(j - 1, 0, len(ft) - 1)
            right = np.clip(j, 0, len(ft) - 1)
            pick_right = np.abs(ft[right] - self.t) < np.abs(ft[left] - self.t)
            nearest = np.where(pick_right, right, left)
            ok = np.abs(ft[nearest] - self.t) <= tol
        if not np.all(ok):
            i = int(np.flatnonzero(~ok)[0])
            where = f"line {int(self.lines[i])}, t" if self.lines is not None else f"row {i}, t"
            raise FormatError(self.source or "<detections>", where,
                              f"the time of a frame (within {tol:g} s)", repr(float(self.t[i])))
        order = np.argsort(nearest, kind="stable")
        bounds = np.searchsorted(nearest[order], np.arange(len(ft) + 1))
        return [order[bounds[f]:bounds[f + 1]] for f in range(len(ft))]


def _extra_column(cells: list[str]) -> np.ndarray:
    """Floats if every cell is a number or empty (NaN), else the strings as they are."""
    if all(c == "" or NUMBER_RE.match(c) for c in cells):
        return np.array([float(c) if c else np.nan for c in cells], float)
    return np.array(cells, dtype=object)


def read_detections(path, angle_convention: str | None = None) -> Detections:
    """Read and validate a detections CSV (header ``t,u,v,theta``, extra columns kept).

    angle_convention: what the caller was told the angles are (e.g. ``--angle-convention``);
    None: the file's declaration (``# angle: ...``), else symmetric. A file that declares the
    other convention is an error. The angles are returned as read: ``to_symmetric`` converts.
    """
    path = Path(path)
    table = read_csv(path, DETECTION_COLUMNS, comments=True)
    declared = _declared_convention(table.comments, path)
    if angle_convention is not None and angle_convention not in ANGLE_CONVENTIONS:
        raise FormatError(path, "angle convention", " or ".join(ANGLE_CONVENTIONS),
                          repr(angle_convention))
    if declared and angle_convention and declared != angle_convention:
        raise FormatError(path, "'# angle:' line", f"'{angle_convention}' (the convention given)",
                          f"'{declared}'")
    t, u, v, theta = (table.numbers(c) for c in DETECTION_COLUMNS)
    extra = {name: _extra_column(table.cells(name))
             for name in table.header if name not in DETECTION_COLUMNS}
    return Detections(t=t, uv=np.stack([u, v], -1).reshape(-1, 2), theta=wrap_theta(theta),
                      extra=extra, source=path, lines=np.array(table.lines, int),
                      angle_convention=declared or angle_convention or "symmetric")


def _declared_convention(comments, path) -> str | None:
    """The convention of a ``# angle: NAME`` comment line, or None."""
    found = None
    for c in comments:
        key, sep, value = c.partition(":")
        if sep and key.strip().lower() == "angle":
            value = value.strip().lower()
            if value not in ANGLE_CONVENTIONS:
                raise FormatError(path, "'# angle:' line", " or ".join(ANGLE_CONVENTIONS),
                                  repr(value))
            found = value
    return found


def to_symmetric(det: Detections, camera) -> Detections:
    """The detections with symmetric angles: one-arm angles converted with the camera model
    (``ceilnav.model.camera.symmetric_from_one_arm`` at each centre); symmetric ones as they are.

    A one-arm angle within the arms' non-perpendicularity of 0 or pi/2 does not say which arm
    it is (7 % of crosses spread evenly over the simulated 70-degree lens's image): those rows
    are dropped (``extra``, ``lines`` follow the rows kept).

    Example:
        >>> from ceilnav.model.camera import Camera
        >>> cam = Camera.pinhole(500.0, 320.0, 240.0, (640, 480), h_m=2.5)
        >>> det = Detections([0.0], [[400.0, 300.0]], [0.2], angle_convention="one-arm")
        >>> out = to_symmetric(det, cam)
        >>> out.angle_convention, round(float(out.theta[0]), 12)
        ('symmetric', 0.2)
    """
    from ceilnav.model.camera import symmetric_from_one_arm

    if det.angle_convention == "symmetric":
        return det
    if not len(det):
        return Detections(det.t, det.uv, det.theta, det.extra, det.source, det.lines)
    theta, known = symmetric_from_one_arm(det.theta, camera.dq_da(det.uv))
    return Detections(det.t[known], det.uv[known], wrap_theta(theta[known]),
                      {n: a[known] for n, a in det.extra.items()}, det.source,
                      None if det.lines is None else det.lines[known], "symmetric")


def write_detections(path, det: Detections, force: bool = False) -> None:
    """Write detections atomically at full precision (theta wrapped into [0, pi/2))."""
    cols = [det.t, det.uv[:, 0], det.uv[:, 1], wrap_theta(det.theta)]
    if not all(np.all(np.isfinite(c)) for c in cols):
        raise ValueError("detections t, u, v, theta must be finite")
    names = [n for n in det.extra if n not in DETECTION_COLUMNS]
    if len(names) != len(det.extra):
        raise ValueError(f"extra columns may not be named {DETECTION_COLUMNS}")
    for n in names:
        if not n or n != n.strip():
            raise ValueError(f"bad extra column name {n!r}")
    columns = [np.asarray(c, float).tolist() for c in cols]
    for n in names:
        a = np.asarray(det.extra[n])
        columns.append(a.astype(float).tolist() if a.dtype.kind in "fiub" else
                       [str(x) for x in a.tolist()])
    rows = zip(*columns) if columns else []
    text = format_csv(DETECTION_COLUMNS + names, rows)
    if det.angle_convention != "symmetric":
        text = f"# angle: {det.angle_convention}\n" + text
    atomic_write_text(path, text, force=force)
