"""The calibration parameters of `calib ceiling`: they live in ceilnav.model.calib_params (shared with
`survey solve --refine-calib`); this module keeps calib's names working."""

from ceilnav.model.calib_params import (CAMERA_NAMES, FIX_ORDER, NAMES, RELATIVE, SCALE, STEP,
                                  camera_from_params, params_from_camera, scale_of, step_of,
                                  wrap_mount_theta)

__all__ = ["NAMES", "CAMERA_NAMES", "SCALE", "RELATIVE", "FIX_ORDER", "STEP", "scale_of",
           "step_of", "params_from_camera", "camera_from_params", "wrap_mount_theta"]
