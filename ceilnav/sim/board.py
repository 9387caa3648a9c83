"""Render calibration-board images seen by a known camera: truth for intrinsics calibration tests.

For each output pixel q (pixel centres at integers, u right, v down) and each of ``ss x ss``
sub-pixel samples, the lens's inverse (``mrcal.unproject`` with the camera's lens model and
intrinsics, at the pixel corners, interpolated inside each pixel) gives a ray ``d`` in the camera
frame. The board plane at pose ``(R, t)`` (board to
camera: ``p_cam = R p_board + t``) is hit at

    lambda = (n . t) / (n . d),   n = R e_z,        p_board = R^T (lambda d - t)

and the board's reflectance there (analytic: chessboard squares or circles) is averaged over the
samples (box-filter anti-aliasing). Then a Gaussian blur (optics) and Gaussian sensor noise, in
grey levels, from a seeded generator. Rays that miss the board see a uniform background.

Boards (same conventions as ``calib.intrinsics.board``, written here independently):
- chessboard COLS x ROWS inner corners, square s: corner (i, j) at ``(j s, i s)``;
- asymmetric circle grid COLS x ROWS: circle (i, j) at ``((2 j + i mod 2) s, i s)``.

Example:
    >>> import numpy as np
    >>> from ceilnav.model.camera import Camera
    >>> cam = Camera.pinhole(f=300.0, cx=79.5, cy=59.5, image_size=(160, 120))
    >>> board = SimBoard("chessboard", 5, 4, 0.02)
    >>> img = render_board(cam, board, np.eye(3), np.array([-0.04, -0.03, 0.5]), rng=0)
    >>> img.shape, img.dtype.name
    ((120, 160), 'uint8')
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import mrcal
import numpy as np

from ceilnav.model.camera import Camera, rot_x, rot_y, rot_z

BLACK, WHITE, BACKGROUND = 0.08, 0.92, 0.35  # reflectances (x 255 grey levels)


@dataclass(frozen=True)
class SimBoard:
    """A planar board to render: ``kind`` chessboard or acircles, COLS x ROWS points, spacing (m).

    radius:  circle radius as a fraction of the spacing (acircles).
    margin:  white border around the pattern, in spacings (beyond the outermost squares or circles).
    """

    kind: str
    cols: int
    rows: int
    spacing_m: float
    radius: float = 0.35
    margin: float = 1.0

    def __post_init__(self):
        if self.kind not in ("chessboard", "acircles"):
            raise ValueError(f"SimBoard kind {self.kind!r}: expected chessboard or acircles")

    def points(self) -> np.ndarray:
        """(N, 3) board-frame truth positions of the corners / circle centres, row by row."""
        i, j = np.divmod(np.arange(self.cols * self.rows), self.cols)
        x = (2 * j + i % 2) if self.kind == "acircles" else j
        return np.stack([x, i, np.zeros_like(i)], -1).astype(float) * self.spacing_m

    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the whole (white) board, metres."""
        s = self.spacing_m
        if self.kind == "chessboard":
            pad = (1.0 + self.margin) * s  # one square beyond the outer corners, then the border
            return -pad, (self.cols - 1) * s + pad, -pad, (self.rows - 1) * s + pad
        pad = (self.radius + self.margin) * s
        return -pad, (2 * self.cols - 1) * s + pad, -pad, (self.rows - 1) * s + pad

    def reflectance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Reflectance (same shape as x, y) at board points (x, y), metres."""
        s = self.spacing_m
        x0, x1, y0, y1 = self.extent()
        on_board = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
        out = np.where(on_board, WHITE, BACKGROUND)
        if self.kind == "chessboard":
            fx, fy = np.floor(x / s), np.floor(y / s)
            in_squares = (fx >= -1) & (fx <= self.cols - 1) & (fy >= -1) & (fy <= self.rows - 1)
            black = in_squares & ((fx + fy) % 2 == 0)
        else:
            black = np.zeros(x.shape, bool)
            i0 = np.rint(y / s)
            r2 = (self.radius * s) ** 2
            for di in (-1, 0, 1):
                i = i0 + di
                valid = (i >= 0) & (i <= self.rows - 1)
                xi = x - (i % 2) * s
                j = np.clip(np.rint(xi / (2 * s)), 0, self.cols - 1)
                black |= valid & ((xi - 2 * j * s) ** 2 + (y - i * s) ** 2 < r2)
        return np.where(black, BLACK, out)


@functools.lru_cache(maxsize=4)
def _pixel_rays(lensmodel: str, intrinsics: bytes, width: int, height: int, ss: int) -> np.ndarray:
    """(H, W, ss*ss, 3) rays (not unit) of the sub-pixel samples, NaN where the lens cannot unproject.

    ``mrcal.unproject`` runs on the (H+1, W+1) pixel corners only; the samples inside a pixel
    interpolate its four corner rays bilinearly. The ray map is smooth, so over one pixel this
    differs from the exact ray by ~ (1 px)^2 |d2q/dray2| / 8, well under 1e-3 px for real lenses.
    """
    intr = np.frombuffer(intrinsics, float)
    cu, cv = np.meshgrid(np.arange(width + 1) - 0.5, np.arange(height + 1) - 0.5)
    corners = mrcal.unproject(np.ascontiguousarray(np.stack([cu, cv], -1).reshape(-1, 2)),
                              lensmodel, intr, normalize=True).reshape(height + 1, width + 1, 3)
    a = (np.arange(ss) + 0.5) / ss  # sample position inside the pixel, 0..1 from its corner
    au, av = (g.ravel()[None, None, :, None] for g in np.meshgrid(a, a))
    r00, r10 = corners[:-1, :-1, None], corners[:-1, 1:, None]
    r01, r11 = corners[1:, :-1, None], corners[1:, 1:, None]
    return ((1 - au) * (1 - av) * r00 + au * (1 - av) * r10
            + (1 - au) * av * r01 + au * av * r11)


def _board_bbox_px(camera: Camera, board: SimBoard, R, t, pad_px: int = 3):
    """(u0, u1, v0, v1) pixel box holding the board's image (its densely sampled outline
    projected), or the whole image when part of the outline is behind the camera."""
    w, h = camera.image_size
    x0, x1, y0, y1 = board.extent()
    a = np.linspace(0.0, 1.0, 65)
    edge = np.concatenate([np.stack([x0 + (x1 - x0) * a, np.full_like(a, y), 0 * a], -1)
                           for y in (y0, y1)] +
                          [np.stack([np.full_like(a, x), y0 + (y1 - y0) * a, 0 * a], -1)
                           for x in (x0, x1)])
    p_cam = edge @ R.T + t
    if np.any(p_cam[:, 2] <= 1e-6):
        return 0, w, 0, h
    q = mrcal.project(p_cam, camera.lensmodel, camera.intrinsics)
    if not np.all(np.isfinite(q)):
        return 0, w, 0, h
    u0, v0 = np.floor(q.min(0)).astype(int) - pad_px
    u1, v1 = np.ceil(q.max(0)).astype(int) + pad_px + 1
    return max(0, u0), min(w, u1), max(0, v0), min(h, v1)


def render_board(camera: Camera, board: SimBoard, R_cam_board: np.ndarray, t_cam_board: np.ndarray,
                 *, supersample: int = 3, blur_sigma_px: float = 0.6, noise_grey: float = 2.0,
                 rng=None) -> np.ndarray:
    """(H, W) uint8 image of ``board`` at pose ``p_cam = R_cam_board p_board + t_cam_board``.

    supersample: ss, samples per pixel side; blur_sigma_px: Gaussian blur (0 = none);
    noise_grey: sensor noise sigma in grey levels; rng: seed or numpy Generator.
    """
    import cv2

    rng = np.random.default_rng(rng)
    w, h = camera.image_size
    rays = _pixel_rays(camera.lensmodel, camera.intrinsics.tobytes(), int(w), int(h), supersample)
    R = np.asarray(R_cam_board, float)
    t = np.asarray(t_cam_board, float).reshape(3)
    n = R[:, 2]
    image = np.full((h, w), BACKGROUND)
    u0, u1, v0, v1 = _board_bbox_px(camera, board, R, t)  # only these pixels can see the board
    block = max(1, 200_000 // (max(1, u1 - u0) * supersample**2))
    for r0 in range(v0, v1, block):
        r1 = min(r0 + block, v1)
        d = rays[r0:r1, u0:u1]  # (b, w', S, 3)
        nd = d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = np.where(np.abs(nd) > 1e-12, (n @ t) / nd, -1.0)
        hit = np.isfinite(lam) & (lam > 0)
        p_board = (lam[..., None] * d - t) @ R  # rows of R^T (lambda d - t)
        refl = np.where(hit, board.reflectance(p_board[..., 0], p_board[..., 1]), BACKGROUND)
        image[r0:r1, u0:u1] = refl.mean(axis=-1)
    image *= 255.0
    if blur_sigma_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), blur_sigma_px)
    image += rng.normal(0.0, noise_grey, image.shape)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def project_board(camera: Camera, board: SimBoard, R_cam_board, t_cam_board) -> np.ndarray:
    """(N, 2) truth pixels of the board's points (``board.points()`` order)."""
    p_cam = board.points() @ np.asarray(R_cam_board, float).T + np.asarray(t_cam_board, float)
    return mrcal.project(p_cam, camera.lensmodel, camera.intrinsics)


def board_poses(camera: Camera, board: SimBoard, n: int, rng=None, *,
                distance_m: tuple[float, float] = (0.3, 0.6), max_tilt_deg: float = 40.0,
                max_roll_deg: float = 25.0, margin_px: float = 8.0,
                max_tries: int = 5000) -> list[tuple[np.ndarray, np.ndarray]]:
    """n board poses ``(R_cam_board, t_cam_board)`` whose whole board is inside the image.

    The board centre is aimed in turn at the cells of a 3 x 3 grid over the image (jittered), at a
    random distance, tilted about its x and y axes by up to max_tilt_deg and rolled by up to
    max_roll_deg, so the views cover the image and constrain the focal length.
    """
    rng = np.random.default_rng(rng)
    w, h = camera.image_size
    x0, x1, y0, y1 = board.extent()
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    outline = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0],
                        [(x0 + x1) / 2, y0, 0], [(x0 + x1) / 2, y1, 0],
                        [x0, (y0 + y1) / 2, 0], [x1, (y0 + y1) / 2, 0]], float)
    check = np.concatenate([outline, board.points()])
    cells = [((a + 0.5) / 3, (b + 0.5) / 3) for b in range(3) for a in range(3)]
    poses, tries, in_cell = [], 0, 0
    while len(poses) < n:
        tries += 1
        in_cell += 1
        if tries > max_tries:
            raise ValueError(f"could not place {n} boards inside the image; got {len(poses)}")
        if in_cell <= 200:  # aim at this pose's cell; a cell too tight for the board: anywhere
            cu, cv = cells[len(poses) % len(cells)]
            cu, cv = cu + rng.uniform(-0.12, 0.12), cv + rng.uniform(-0.12, 0.12)
        else:
            cu, cv = rng.uniform(0.2, 0.8, 2)
        target = np.array([cu * (w - 1), cv * (h - 1)])
        ray = mrcal.unproject(target, camera.lensmodel, camera.intrinsics, normalize=True)
        tilt = np.radians(max_tilt_deg)
        R = rot_z(np.radians(rng.uniform(-max_roll_deg, max_roll_deg))) @ \
            rot_x(rng.uniform(-tilt, tilt)) @ rot_y(rng.uniform(-tilt, tilt))
        t = rng.uniform(*distance_m) * ray - R @ centre
        p_cam = check @ R.T + t
        if np.any(p_cam[:, 2] <= 0.05):
            continue
        q = mrcal.project(p_cam, camera.lensmodel, camera.intrinsics)
        if np.all(np.isfinite(q)) and np.all((q >= margin_px) & (q <= np.array([w, h]) - 1 - margin_px)):
            poses.append((R, t))
            in_cell = 0
    return poses


def render_board_set(camera: Camera, board: SimBoard, n: int, seed: int = 0, **render_options):
    """n images of ``board`` from poses covering the image, deterministic from ``seed``.

    Returns (images list of (H, W) uint8, poses list of (R, t), truth_px list of (N, 2)).
    """
    rng = np.random.default_rng(seed)
    pose_kw = {k: render_options.pop(k) for k in ("distance_m", "max_tilt_deg", "max_roll_deg",
                                                  "margin_px") if k in render_options}
    poses = board_poses(camera, board, n, rng, **pose_kw)
    images = [render_board(camera, board, R, t, rng=rng, **render_options) for R, t in poses]
    truth = [project_board(camera, board, R, t) for R, t in poses]
    return images, poses, truth
