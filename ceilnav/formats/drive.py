"""A drive folder: the frames a robot recorded, their times, and optionally its wheel odometry.

    drive/
      frames.csv      t,image           one row per frame; t seconds, strictly increasing;
                                        image a path relative to the folder (PNG or JPEG)
      odometry.csv    t,x,y,theta       optional; integrated wheel-odometry pose of the robot
                                        (metres, metres, radians) at any rate
      img/000000.png ...

Reading checks the headers, the numbers, that times strictly increase (naming the line) and that
every listed image exists (naming it); images are only decoded by ``Drive.load_image``. The
odometry must not jump: between two samples the robot moves at most ``MAX_SPEED_M_S`` and turns
at most ``MAX_TURN_RAD_S`` (steps under 5 cm and 0.1 rad always pass), else the error names the
line (a reset or a corrupt row).

``Drive.odometry_at(t)`` interpolates the odometry linearly at times t, the heading unwrapped
first (``np.unwrap``) and the result wrapped to [-pi, pi). Times outside the odometry's span by
more than ``tol`` seconds are an error; within it the end pose is held. A time inside a gap of
the odometry (no sample for more than ``max(ODOMETRY_MAX_GAP_S, 10 x the median interval)``) is
an error too: interpolating across it would invent the motion (``Drive.odometry_gaps``).

Example:
    >>> import tempfile, pathlib, numpy as np
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> for n in ("a.png", "b.png"): _ = (d / n).write_bytes(b"")
    >>> write_drive(d, [0.0, 0.5], ["a.png", "b.png"], odometry=[[0, 0, 0, 3.0], [1, 1, 0, -3.0]])
    >>> drive = read_drive(d)
    >>> np.round(drive.odometry_at([0.5]), 4).tolist()   # heading goes through pi, not 0
    [[0.5, 0.0, -3.1416]]
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path, PurePosixPath, PureWindowsPath

import numpy as np

from ceilnav.model.angles import wrap_pi
from ceilnav.errors import CeilnavError, FormatError
from ceilnav.formats.atomic import atomic_write_text, check_writable
from ceilnav.formats.csvtable import check_increasing, format_csv, read_csv
from ceilnav.formats.validate import describe

FRAMES_CSV = "frames.csv"
ODOMETRY_CSV = "odometry.csv"
FRAMES_COLUMNS = ["t", "image"]
ODOMETRY_COLUMNS = ["t", "x", "y", "theta"]
ODOMETRY_TIME_TOL = 1e-3  # s: how far outside the odometry's span odometry_at may be asked
ODOMETRY_MAX_GAP_S = 1.0  # s: a longer interval without odometry is a gap (or 10 x the median)
MAX_SPEED_M_S = 5.0  # faster between two odometry samples is a jump
MAX_TURN_RAD_S = 10.0


@dataclass(eq=False)
class Drive:
    """A drive folder, read.

    folder:      the drive folder.
    frame_times: (N,) seconds, strictly increasing.
    image_paths: N paths (folder / image name), each an existing file.
    odometry:    (M, 4) rows (t, x, y, theta), t strictly increasing; None without odometry.csv.
    """

    folder: Path
    frame_times: np.ndarray
    image_paths: list[Path]
    odometry: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.frame_times)

    def odometry_at(self, t, tol: float = ODOMETRY_TIME_TOL) -> np.ndarray:
        """(K, 3) odometry poses (x, y, theta) at times t (K,), theta in [-pi, pi).

        Linear interpolation between the bracketing samples; theta unwrapped before and wrapped
        after. A time more than ``tol`` seconds outside [t_first, t_last] is a FormatError.
        """
        path, key = self.odometry_source()
        if self.odometry is None:
            raise CeilnavError(f"{path}: no odometry in this drive (the file is absent)")
        t = np.atleast_1d(np.asarray(t, float))  # (K,)
        odo = self.odometry
        lo, hi = float(odo[0, 0]), float(odo[-1, 0])
        outside = ~((t >= lo - tol) & (t <= hi + tol))  # also catches NaN
        if np.any(outside):
            bad = float(t[np.flatnonzero(outside)[0]])
            raise FormatError(path, key, f"odometry covering the time {round(bad, 6)!r} (it spans "
                              f"[{lo!r}, {hi!r}] s, tolerance {tol:g} s)", None)
        for t0, t1 in self.odometry_gaps():
            inside = (t > t0 + tol) & (t < t1 - tol)
            if np.any(inside):
                k = int(inside.sum())
                raise FormatError(path, key, f"odometry without gaps where frames were recorded",
                                  f"no sample from {t0:g} to {t1:g} s ({t1 - t0:.3g} s) while "
                                  f"{k} frame{'s' if k > 1 else ''} (t {t[inside].min():g} to "
                                  f"{t[inside].max():g} s) need it")
        theta = np.unwrap(odo[:, 3])
        out = np.stack([np.interp(t, odo[:, 0], odo[:, 1]),
                        np.interp(t, odo[:, 0], odo[:, 2]),
                        wrap_pi(np.interp(t, odo[:, 0], theta))], -1)
        return out

    def odometry_gaps(self, max_gap: float | None = None) -> list[tuple[float, float]]:
        """The (t0, t1) intervals between odometry samples longer than ``max_gap`` seconds
        (default: ``max(ODOMETRY_MAX_GAP_S, 10 x the median interval)``); [] without odometry."""
        if self.odometry is None or len(self.odometry) < 2:
            return []
        dt = np.diff(self.odometry[:, 0])  # (M-1,)
        if max_gap is None:
            max_gap = max(ODOMETRY_MAX_GAP_S, 10.0 * float(np.median(dt)))
        return [(float(self.odometry[i, 0]), float(self.odometry[i + 1, 0]))
                for i in np.flatnonzero(dt > max_gap)]

    def frames_between_gaps(self) -> list[tuple[int, int]]:
        """The drive's pieces that share odometry: (first, last) frame index of each run of
        frames between odometry gaps (frames inside a gap belong to none); one piece without
        gaps."""
        t = self.frame_times  # (N,)
        gaps = self.odometry_gaps()
        inside = np.zeros(len(t), bool)
        for t0, t1 in gaps:
            inside |= (t > t0) & (t < t1)
        piece = np.searchsorted(np.array([g[1] for g in gaps]), t, side="right")  # (N,)
        out = []
        for p in np.unique(piece[~inside]):
            idx = np.flatnonzero((piece == p) & ~inside)
            out.append((int(idx[0]), int(idx[-1])))
        return out

    def odometry_source(self) -> tuple[Path, str]:
        """(file, key) that errors about the odometry name: odometry.csv and its column t."""
        return self.folder / ODOMETRY_CSV, "t"

    def frame_name(self, i: int) -> str:
        """A name for frame i in messages and debug images: its image file's name."""
        return self.image_paths[i].name

    def debug_name(self, i: int) -> str:
        """The file stem of frame i's debug image: its image file's stem."""
        return Path(self.image_paths[i]).stem

    def load_images(self, indices):
        """(i, image) for each frame index in ``indices`` (ascending), images as from
        ``load_image``; a recording reads them in one pass."""
        for i in indices:
            yield i, self.load_image(i)

    def load_image(self, i: int) -> np.ndarray:
        """Frame i as a (H, W) grey uint8 array (cv2.imread, colour converted to grey)."""
        import cv2

        path = self.image_paths[i]
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise FormatError(path, None, "an image OpenCV can decode (PNG or JPEG)",
                              "an unreadable or corrupt file")
        return img


def odometry_jump(odo: np.ndarray) -> tuple[int, str] | None:
    """(i, what) for the first odometry row i that is a step faster than MAX_SPEED_M_S /
    MAX_TURN_RAD_S from row i - 1 (steps under 5 cm and 0.1 rad always pass); None if smooth.

    odo: (M, 4) rows (t, x, y, theta), t strictly increasing.
    """
    if len(odo) < 2:
        return None
    dt = np.diff(odo[:, 0])  # (M-1,) > 0 (checked before)
    step = np.hypot(np.diff(odo[:, 1]), np.diff(odo[:, 2]))
    turn = np.abs(wrap_pi(np.diff(odo[:, 3])))
    with np.errstate(over="ignore", invalid="ignore"):
        bad = ((step > 0.05) & (step > MAX_SPEED_M_S * dt)) | (
            (turn > 0.1) & (turn > MAX_TURN_RAD_S * dt))
    if not np.any(bad):
        return None
    i = int(np.flatnonzero(bad)[0]) + 1
    return i, f"a jump of {step[i - 1]:.3g} m and {turn[i - 1]:.3g} rad in {dt[i - 1]:.3g} s"


SMOOTH_ODOMETRY = f"smooth odometry (at most {MAX_SPEED_M_S:g} m/s and {MAX_TURN_RAD_S:g} rad/s)"


def _check_jumps(table, odo: np.ndarray) -> None:
    """No step between consecutive odometry rows faster than MAX_SPEED_M_S / MAX_TURN_RAD_S."""
    jump = odometry_jump(odo)
    if jump is not None:
        i, what = jump
        raise FormatError(table.path, f"line {table.lines[i]}", SMOOTH_ODOMETRY,
                          f"{what} since line {table.lines[i - 1]}")


def _is_relative(name: str) -> bool:
    return not (PurePosixPath(name).is_absolute() or PureWindowsPath(name).is_absolute()
                or PureWindowsPath(name).drive)


def read_drive(folder, image_topic: str | None = None, odom_topic: str | None = None) -> Drive:
    """Read a drive: a drive folder (frames.csv, optional odometry.csv; see the module
    docstring) or a robot recording (a ROS 2 bag folder, an .mcap, .db3 or ROS 1 .bag file;
    ``ceilnav.formats.recording``, where ``image_topic`` and ``odom_topic`` choose the topics)."""
    from ceilnav.formats.recording import is_recording, read_recording

    folder = Path(folder)
    if is_recording(folder):
        return read_recording(folder, image_topic=image_topic, odom_topic=odom_topic)
    if image_topic is not None or odom_topic is not None:
        raise FormatError(folder, None, "a ROS bag or MCAP recording (topics choose what to read "
                          "from one)", "a drive folder" if (folder / FRAMES_CSV).is_file()
                          else describe(str(folder)))
    if not folder.is_dir():
        raise FormatError(folder, None, "a drive folder holding frames.csv",
                          "a file" if folder.exists() else "no such folder")
    fpath = folder / FRAMES_CSV
    table = read_csv(fpath, FRAMES_COLUMNS, min_rows=1)
    t = table.numbers("t")
    check_increasing(table, t)
    paths = []
    for i, name in enumerate(table.cells("image")):
        key = table.key(i, "image")
        if not name:
            raise FormatError(fpath, key, "an image path", "an empty cell")
        if not _is_relative(name):
            raise FormatError(fpath, key, "a path relative to the drive folder", describe(name))
        p = folder / name
        try:
            ok = p.is_file()
        except (OSError, ValueError):
            ok = False
        if not ok:
            raise FormatError(fpath, key, "an existing image file",
                              f"{describe(name)} ({'a directory' if p.is_dir() else 'missing'})")
        paths.append(p)
    odometry = None
    opath = folder / ODOMETRY_CSV
    if opath.exists() or opath.is_symlink():
        otable = read_csv(opath, ODOMETRY_COLUMNS, min_rows=1)
        odometry = np.stack([otable.numbers(c) for c in ODOMETRY_COLUMNS], -1)  # (M, 4)
        check_increasing(otable, odometry[:, 0])
        _check_jumps(otable, odometry)
    return Drive(folder=folder, frame_times=t, image_paths=paths, odometry=odometry)


def write_drive(folder, frame_times, image_names, odometry=None, force: bool = False) -> None:
    """Write frames.csv (and odometry.csv if given) into ``folder``; the images are the caller's.

    frame_times: (N,) seconds, finite, strictly increasing.
    image_names: N paths relative to ``folder``.
    odometry:    (M, 4) rows (t, x, y, theta), t strictly increasing, or None. With ``force`` and
                 no odometry, a stale odometry.csv in the folder is removed.
    Existing files are only replaced with ``force``; both are checked before either is written.
    """
    folder = Path(folder)
    t = np.asarray(frame_times, float).reshape(-1)
    names = [str(n) for n in image_names]
    if len(names) != len(t) or len(t) == 0:
        raise ValueError(f"need as many image names as frame times (>0), got {len(names)} and "
                         f"{len(t)}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("frame_times must be finite and strictly increasing")
    bad = [n for n in names if not n or not _is_relative(n)]
    if bad:
        raise ValueError(f"image names must be non-empty relative paths, got {bad[0]!r}")
    odo = None
    if odometry is not None:
        odo = np.asarray(odometry, float)
        if odo.ndim != 2 or odo.shape[1] != 4 or len(odo) == 0:
            raise ValueError(f"odometry must be (M, 4) with M > 0, got shape {odo.shape}")
        if not np.all(np.isfinite(odo)) or np.any(np.diff(odo[:, 0]) <= 0):
            raise ValueError("odometry must be finite with strictly increasing t")
    fpath, opath = folder / FRAMES_CSV, folder / ODOMETRY_CSV
    check_writable(fpath, force)
    if odo is not None:
        check_writable(opath, force)
    if odo is not None:
        atomic_write_text(opath, format_csv(ODOMETRY_COLUMNS, odo.tolist()), force=force)
    elif force and opath.is_file():
        opath.unlink()
    atomic_write_text(fpath, format_csv(FRAMES_COLUMNS, zip(t.tolist(), names)), force=force)
