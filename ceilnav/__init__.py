"""ceilnav: localization and surveying for robots that look up at identical ceiling crosses.

The core that the robot runs and both tools (``calib``, ``survey``) share, in subpackages:

- ``ceilnav.model``: the one measurement model (``camera``), SE(2), angles modulo pi/2, odometry
  and its noise, planar observations and factors, the seed's closed forms, calibration parameters.
- ``ceilnav.localize``: pose from crosses, global localization (the pair index), the runtime
  ``Localizer`` (an iterated EKF over hypotheses) and ``localize_drive``.
- ``ceilnav.estimation``: the least-squares core shared by calib and survey.
- ``ceilnav.detect``: the cross detector and its compiled kernels.
- ``ceilnav.formats``: every file format, validated on read, written atomically.
- ``ceilnav.interop``: other tools' formats (ROS camera_info, TUM, CSV, GeoJSON, COLMAP).
- ``ceilnav.sim``: the simulator (worlds, drives, rendered images, boards, calibration bays).
- ``ceilnav.infra``: process pools and HTML reports.
- ``ceilnav.errors``: the one-line user-facing errors.

The names most programs need are re-exported here, imported on first use (``import ceilnav``
loads none of the heavy modules):

    >>> import ceilnav
    >>> ceilnav.Camera.__module__
    'ceilnav.model.camera'
"""

from ceilnav._lazy import lazy_exports

__getattr__, __dir__ = lazy_exports(__name__, {
    "Camera": "ceilnav.model.camera",
    "Mount": "ceilnav.model.camera",
    "Localizer": "ceilnav.localize.localizer",
    "LocalizerConfig": "ceilnav.localize.localizer",
    "make_localizer": "ceilnav.localize.drive",
    "localize_drive": "ceilnav.localize.drive",
    "GlobalLocalizer": "ceilnav.localize.global_localization",
    "detect_crosses": "ceilnav.detect",
    "DetectorConfig": "ceilnav.detect",
    "read_calib": "ceilnav.formats",
    "read_map": "ceilnav.formats",
    "read_drive": "ceilnav.formats",
    "read_detections": "ceilnav.formats",
    "CeilnavError": "ceilnav.errors",
    "FormatError": "ceilnav.errors",
})
