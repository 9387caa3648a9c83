"""Calibration boards: what ``KIND:COLSxROWS`` means, where each point sits on the board.

Three kinds, all planar (board z = 0), spacing ``s`` in metres:

- ``chessboard:COLSxROWS`` counts *inner corners*, COLS per row. Corner (row i, column j) sits at
  ``(j s, i s, 0)``; ``s`` is the square size.
- ``charuco:COLSxROWS`` counts *squares* (OpenCV's ``CharucoBoard((COLS, ROWS), ...)``). Its
  (COLS-1) x (ROWS-1) inner corners carry ids ``i (COLS-1) + j`` and sit at ``(j s, i s, 0)``.
- ``acircles:COLSxROWS`` is OpenCV's asymmetric circle grid with COLS circles per row and ROWS rows
  (``cv2.findCirclesGrid(..., (COLS, ROWS), CALIB_CB_ASYMMETRIC_GRID)``); circle (row i, column j)
  sits at ``((2 j + i mod 2) s, i s, 0)``, so same-row neighbours are 2 s apart.

mrcal wants board observations on a regular grid of one spacing (shape ``(H, W)``). Every kind
embeds in one: chessboard and charuco are grids already; an asymmetric grid of COLS x ROWS is the
"black squares" of a ``(2 COLS) x ROWS`` grid of spacing ``s``: circle (i, j) is grid node
``(i, 2 j + i mod 2)`` and the empty nodes are passed to mrcal as missing (weight -1).

Example:
    >>> b = parse_board("acircles:4x11", 0.02)
    >>> board_object_points(b)[:3].tolist()
    [[0.0, 0.0, 0.0], [0.04, 0.0, 0.0], [0.08, 0.0, 0.0]]
    >>> board_grid_shape(b), board_grid_nodes(b)[4].tolist()
    ((11, 8), [1, 1])
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from ceilnav.errors import CeilnavError

KINDS = ("chessboard", "charuco", "acircles")


@dataclass(frozen=True)
class BoardSpec:
    """A calibration board.

    kind:           one of ``chessboard``, ``charuco``, ``acircles``.
    cols, rows:     as in ``KIND:COLSxROWS`` (see the module docstring for each kind).
    spacing_m:      square size (chessboard, charuco) or circle spacing ``s`` (acircles), metres.
    dictionary:     ArUco dictionary name for charuco, e.g. ``DICT_4X4_50``.
    marker_ratio:   charuco marker side as a fraction of the square side.
    """

    kind: str
    cols: int
    rows: int
    spacing_m: float
    dictionary: str = "DICT_4X4_50"
    marker_ratio: float = 0.75

    def __post_init__(self):
        if self.kind not in KINDS:
            raise CeilnavError(f"board kind {self.kind!r}: expected one of {', '.join(KINDS)}")
        least = 3 if self.kind == "charuco" else 2
        if self.cols < least or self.rows < least:
            raise CeilnavError(f"board {self.kind}:{self.cols}x{self.rows}: needs at least "
                               f"{least}x{least}")
        if not (self.spacing_m > 0 and np.isfinite(self.spacing_m)):
            raise CeilnavError(f"board spacing {self.spacing_m}: expected a positive number of metres")
        if not 0 < self.marker_ratio < 1:
            raise CeilnavError(f"charuco marker ratio {self.marker_ratio}: expected a number in (0, 1)")

    @property
    def n_points(self) -> int:
        """Number of board points (corners or circles) ``board_object_points`` returns."""
        if self.kind == "charuco":
            return (self.cols - 1) * (self.rows - 1)
        return self.cols * self.rows

    def __str__(self) -> str:
        return f"{self.kind}:{self.cols}x{self.rows}"


def parse_board(text: str, spacing_m: float, **options) -> BoardSpec:
    """``"chessboard:9x6"`` and a spacing in metres -> BoardSpec (options: dictionary, marker_ratio)."""
    m = re.fullmatch(r"\s*([a-z]+)\s*:\s*(\d+)\s*[xX]\s*(\d+)\s*", text or "")
    if not m:
        raise CeilnavError(f"board {text!r}: expected KIND:COLSxROWS with KIND one of "
                           f"{', '.join(KINDS)}, e.g. chessboard:9x6")
    return BoardSpec(m.group(1), int(m.group(2)), int(m.group(3)), float(spacing_m), **options)


def board_grid_shape(board: BoardSpec) -> tuple[int, int]:
    """(H, W) of the regular grid of spacing ``s`` the board's points lie on (mrcal's board shape)."""
    if board.kind == "chessboard":
        return board.rows, board.cols
    if board.kind == "charuco":
        return board.rows - 1, board.cols - 1
    return board.rows, 2 * board.cols


def board_grid_nodes(board: BoardSpec) -> np.ndarray:
    """(N, 2) int (grid row, grid column) of each board point, in detection order."""
    if board.kind == "charuco":
        r, c = np.divmod(np.arange(board.n_points), board.cols - 1)
        return np.stack([r, c], -1)
    i, j = np.divmod(np.arange(board.n_points), board.cols)
    if board.kind == "acircles":
        j = 2 * j + i % 2
    return np.stack([i, j], -1)


def board_object_points(board: BoardSpec) -> np.ndarray:
    """(N, 3) board-frame positions (metres, z = 0) of the points ``detect_board`` returns."""
    nodes = board_grid_nodes(board).astype(float)
    return np.stack([nodes[:, 1], nodes[:, 0], np.zeros(len(nodes))], -1) * board.spacing_m


def grid_observations(board: BoardSpec, corners_px: np.ndarray) -> np.ndarray:
    """Board points (N, 2) (NaN rows = not seen) -> mrcal observation (H, W, 3) of (u, v, weight).

    Grid nodes with no board point, or with an unseen one, get weight -1 (mrcal ignores them).
    """
    corners_px = np.asarray(corners_px, float).reshape(board.n_points, 2)
    H, W = board_grid_shape(board)
    obs = np.zeros((H, W, 3))
    obs[..., 2] = -1.0
    nodes = board_grid_nodes(board)
    seen = np.all(np.isfinite(corners_px), axis=1)
    obs[nodes[seen, 0], nodes[seen, 1], :2] = corners_px[seen]
    obs[nodes[seen, 0], nodes[seen, 1], 2] = 1.0
    return obs
