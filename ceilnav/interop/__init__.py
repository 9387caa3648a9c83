"""Interoperability: ceilnav's files to and from other tools' formats (docs/interop.md).

- ``ros_camera_info``: the lens as a ROS ``camera_info`` YAML (camera_calibration_parsers layout).
- ``tum``: poses as a TUM trajectory (``timestamp tx ty tz qx qy qz qw``), for evo.
- ``map_csv``: the map as a CSV table (``id,x,y,theta,z,cov_xx,...``), for spreadsheets.
- ``geojson``: the map as a GeoJSON FeatureCollection of Points, for floor-plan tools.
- ``mcap_out`` (with ``ros_messages``): map, poses, detections and status as an MCAP file of
  ROS 2 messages, for Foxglove and ``ros2 bag``.

Each reader validates like ``ceilnav.formats`` (a one-line ``FormatError`` naming the file and the
key or line); each writer is atomic and refuses to overwrite without ``force=True``.

Example:
    >>> import tempfile, pathlib, numpy as np
    >>> from ceilnav.formats import Map
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "map.csv"
    >>> write_map_csv(p, Map.from_arrays(np.array([[1.0, 2.0, 0.5]])))
    >>> read_map_csv(p).xyt.tolist()
    [[1.0, 2.0, 0.5]]
"""

from ceilnav.interop.geojson import map_to_geojson, write_geojson
from ceilnav.interop.map_csv import map_csv_text, read_map_csv, write_map_csv
from ceilnav.interop.mcap_out import write_results_mcap
from ceilnav.interop.ros_camera_info import (calib_to_camera_info, camera_info_text,
                                             camera_info_to_camera, read_camera_info,
                                             write_camera_info)
from ceilnav.interop.tum import read_tum, tum_text, write_tum

__all__ = [
    "map_to_geojson", "write_geojson",
    "map_csv_text", "read_map_csv", "write_map_csv",
    "calib_to_camera_info", "camera_info_text", "camera_info_to_camera", "read_camera_info",
    "write_camera_info",
    "read_tum", "tum_text", "write_tum",
    "write_results_mcap",
]
