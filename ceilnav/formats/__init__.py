"""ceilnav's file formats: drive folders, maps, calibrations, detections and poses.

Each reader validates what it reads and raises ``ceilnav.errors.FormatError`` naming the file,
the key and what was expected; each writer writes atomically and refuses to replace an existing
file unless ``force=True`` (``OutputExistsError``). The formats are described in docs/formats.md.

Example:
    >>> import tempfile, pathlib, numpy as np
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "map.yaml"
    >>> write_map(p, Map.from_arrays(np.array([[1.0, 2.0, 0.5]])))
    >>> read_map(p).xyt.tolist()
    [[1.0, 2.0, 0.5]]
"""

from ceilnav.formats.atomic import atomic_write_bytes, atomic_write_text
from ceilnav.formats.calib import CALIB_FORMAT, Calibration, read_calib, write_calib
from ceilnav.formats.detections import (Detections, read_detections, to_symmetric,
                                         write_detections)
from ceilnav.formats.drive import Drive, read_drive, write_drive
from ceilnav.formats.landmark_map import MAP_FORMAT, Map, read_map, write_map
from ceilnav.formats.poses import STATUSES, Poses, read_poses, write_poses

__all__ = [
    "atomic_write_bytes", "atomic_write_text",
    "CALIB_FORMAT", "Calibration", "read_calib", "write_calib",
    "Detections", "read_detections", "to_symmetric", "write_detections",
    "Drive", "read_drive", "write_drive",
    "MAP_FORMAT", "Map", "read_map", "write_map",
    "STATUSES", "Poses", "read_poses", "write_poses",
]
