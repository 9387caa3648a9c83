"""Camera intrinsics from board images: detect (OpenCV), fit (mrcal), report.

    >>> from calib.intrinsics import parse_board, calibrate_intrinsics, write_cameramodel
    >>> board = parse_board("chessboard:9x6", 0.025)
    >>> # result = calibrate_intrinsics(sorted(glob.glob("img/*.png")), board, "opencv8")
    >>> # write_cameramodel(result.model, "camera.cameramodel")
"""

from calib.intrinsics.board import (BoardSpec, board_grid_nodes, board_grid_shape,
                                    board_object_points, parse_board)
from calib.intrinsics.detect import Detections, detect_board, detect_images
from calib.intrinsics.fit import IntrinsicsResult, calibrate_intrinsics, fit_intrinsics
from calib.intrinsics.lensmodels import resolve_lensmodel
from calib.intrinsics.output import write_cameramodel
from calib.intrinsics.report import report_dict, summary_text, write_report
from calib.intrinsics.uncertainty import UncertaintyGrid, uncertainty_grid

__all__ = [
    "BoardSpec", "Detections", "IntrinsicsResult", "UncertaintyGrid", "board_grid_nodes",
    "board_grid_shape", "board_object_points", "calibrate_intrinsics", "detect_board",
    "detect_images", "fit_intrinsics", "parse_board", "report_dict", "resolve_lensmodel",
    "summary_text", "uncertainty_grid", "write_cameramodel", "write_report",
]
