"""`calib ceiling`: the camera on the robot (f/h, f and h, principal point, mirroring, mount,
tilt, odometry scale) from a drive under known crosses. See docs/calibration.md, section 2.

    from calib.ceiling import calibrate_ceiling, write_calibration
    cal = calibrate_ceiling(drive, known_map, detections, intrinsics=None, image_size=(640, 480))
    write_calibration("calib.yaml", cal, force=False)
"""

from calib.ceiling.calibrate import CeilingCalibration, calibrate_ceiling
from calib.ceiling.output import write_calibration

__all__ = ["CeilingCalibration", "calibrate_ceiling", "write_calibration"]
