"""Find the board's points in images (OpenCV), one image or a whole glob in a process pool.

- chessboard: ``cv2.findChessboardCornersSB`` (subpixel by construction, no cornerSubPix).
- charuco:    ``cv2.aruco.CharucoDetector``; a partial view is fine, unseen corners are NaN.
- acircles:   ``cv2.findCirclesGrid(..., (COLS, ROWS), cv2.CALIB_CB_ASYMMETRIC_GRID)``; its points
  come row by row, COLS per row, matching ``board_object_points``.

Every detector returns ``(N, 2)`` pixels (u right, v down, pixel centres at integers) in the order
of ``board_object_points(board)``, or None when the board is not found.

Example:
    >>> import numpy as np
    >>> from calib.intrinsics.board import parse_board
    >>> detect_board(np.full((120, 160), 255, np.uint8), parse_board("chessboard:9x6", 0.03)) is None
    True
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from tqdm import tqdm

from calib.intrinsics.board import BoardSpec
from ceilnav.errors import CeilnavError
from ceilnav.infra.parallel import process_map

MIN_CHARUCO_CORNERS = 8  # a partial charuco view needs this many corners to be used


def _gray(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.ndim != 2:
        raise ValueError(f"expected a (H, W) or (H, W, 3) image, got shape {image.shape}")
    if image.dtype != np.uint8:
        image = cv2.normalize(image.astype(np.float32), None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return image


def _charuco_detector(board: BoardSpec):
    name = board.dictionary.upper()
    if not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
        raise CeilnavError(f"ArUco dictionary {board.dictionary!r}: expected a name such as DICT_4X4_50")
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    cv_board = cv2.aruco.CharucoBoard((board.cols, board.rows), board.spacing_m,
                                      board.spacing_m * board.marker_ratio, dictionary)
    return cv2.aruco.CharucoDetector(cv_board)


def detect_board(image: np.ndarray, board: BoardSpec) -> np.ndarray | None:
    """(N, 2) pixels of the board's points in ``image`` (NaN rows: charuco corners not seen), or None."""
    gray = _gray(image)
    size = (board.cols, board.rows)
    if board.kind == "chessboard":
        # CALIB_CB_NORMALIZE_IMAGE (histogram equalisation) costs accuracy (0.15 px against 0.05 px
        # on rendered boards): it is only the last resort, for images the others cannot read.
        for flags in (cv2.CALIB_CB_ACCURACY, cv2.CALIB_CB_ACCURACY | cv2.CALIB_CB_EXHAUSTIVE,
                      cv2.CALIB_CB_ACCURACY | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_NORMALIZE_IMAGE):
            ok, q = cv2.findChessboardCornersSB(gray, size, flags=flags)
            if ok:
                return q.reshape(-1, 2).astype(float)
        return None
    if board.kind == "acircles":
        ok, q = cv2.findCirclesGrid(gray, size, flags=cv2.CALIB_CB_ASYMMETRIC_GRID)
        return q.reshape(-1, 2).astype(float) if ok else None
    corners, ids, _, _ = _charuco_detector(board).detectBoard(gray)
    if ids is None or len(ids) < MIN_CHARUCO_CORNERS:
        return None
    q = np.full((board.n_points, 2), np.nan)
    q[np.asarray(ids).reshape(-1)] = np.asarray(corners, float).reshape(-1, 2)
    return q


@dataclass
class Detections:
    """Detections over a set of images.

    paths:       image paths in which the board was found, in input order.
    corners_px:  list of (N, 2) arrays, one per entry of ``paths``.
    failed:      image paths in which it was not found (or that could not be read).
    image_size:  (width, height), the same for every image.
    """

    paths: list[str] = field(default_factory=list)
    corners_px: list[np.ndarray] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    image_size: tuple[int, int] | None = None


def _detect_path(args):
    path, board = args
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        return path, None, None
    return path, (image.shape[1], image.shape[0]), detect_board(image, board)


def detect_images(paths, board: BoardSpec, jobs: int = 2, progress: bool = True) -> Detections:
    """Detect the board in every image (``jobs`` worker processes); all images must share one size."""
    paths = [str(p) for p in paths]
    work = [(p, board) for p in paths]
    with tqdm(total=len(paths), desc="detecting board", unit="image",
              disable=not progress) as bar:
        results = process_map(_detect_path, work, jobs, bar.update)
    out = Detections()
    for path, size, q in results:
        if size is not None and out.image_size is not None and size != out.image_size:
            raise CeilnavError(f"{path}: image is {size[0]}x{size[1]} but the others are "
                               f"{out.image_size[0]}x{out.image_size[1]}; one camera, one size")
        if q is None:
            out.failed.append(path)
            continue
        out.image_size = out.image_size or size
        out.paths.append(path)
        out.corners_px.append(q)
    return out
