"""``solve_drive``: ``solve_survey`` on ceilnav files (a drive folder, a calibration, detections).

Example:
    from ceilnav.formats import read_calib, read_detections, read_drive
    res = solve_drive(read_drive("drive"), read_calib("calib.yaml"), read_detections("det.csv"))
"""

from __future__ import annotations

import numpy as np

from ceilnav.errors import CeilnavError
from ceilnav.detect.drive import detect_drive
from ceilnav.formats import Calibration, Detections, Drive, Map
from survey.solve.solve import SurveyOptions, SurveyResult, solve_survey


def solve_drive(drive: Drive, calib: Calibration, detections: Detections | None = None,
                anchors: Map | None = None, existing: Map | None = None,
                options: SurveyOptions = SurveyOptions(), progress=None) -> SurveyResult:
    """Survey a drive. Odometry is interpolated at the frame times; a ``sigma_px`` column of the
    detections, when present, gives each detection's centre sigma."""
    if drive.odometry is None:
        raise CeilnavError(f"{drive.folder}: survey solve needs wheel odometry (odometry.csv)")
    if detections is None:
        detections = detect_drive(drive, calib)
    odo = drive.odometry_at(drive.frame_times)
    rows = detections.group_by_frame(drive.frame_times)
    frame = np.empty(len(detections), int)
    for i, r in enumerate(rows):
        frame[r] = i
    sigma = detections.extra.get("sigma_px")
    if sigma is not None:
        sigma = np.asarray(sigma, float)
    return solve_survey(odo, calib.camera, frame, detections.uv, detections.theta, sigma,
                        frame_times=drive.frame_times, anchors=anchors, existing=existing,
                        options=options, progress=progress)
