"""detect_crosses: find the cross markers in a grey image, with sub-pixel centres.

Pipeline (see docs/detector.md): candidates (white top-hat, threshold, opening, blobs, splitting
of blobs merged with cables or fixtures) -> refinement from the arm edges, fitted in the camera's
undistorted ceiling space when a camera is given -> checks -> duplicate suppression.

Example:
    >>> import numpy as np
    >>> from ceilnav.model.camera import Camera, Mount
    >>> from ceilnav.sim.scene import CeilingScene
    >>> from ceilnav.sim.render import render_frame
    >>> cam = Camera.pinhole(500.0, 319.5, 239.5, (640, 480), mount=Mount(z=0.3), h_m=2.5)
    >>> img = render_frame(cam, np.zeros(3), CeilingScene(np.array([[0.3, 0.1, 0.4]]), z=2.8),
    ...                    np.random.default_rng(0))
    >>> det = detect_crosses(img, DetectorConfig.for_camera(cam, 0.20, 0.04), camera=cam)
    >>> len(det), np.round(det.uv, 1).tolist()
    (1, [[379.5, 259.5]])
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ceilnav.detect import _kernels as _k
from ceilnav.detect.candidates import find_candidates
from ceilnav.detect.config import DetectorConfig
from ceilnav.detect.fitspace import FitSpace
from ceilnav.detect.refine import refine


@dataclass(frozen=True)
class Detections:
    """Crosses found in one image.

    uv:       (K, 2) raw pixel centres (u right, v down; pixel centres at integers).
    theta:    (K,) image angle in [0, pi/2): the symmetric angle of both arms,
              ``camera.symmetric_arm_angle`` (docs/formats.md, detections).
    sigma_px: (K,) estimated per-axis standard deviation of the centre, pixels.
    score:    (K,) in [0, 1]: fraction of inlier edge profiles times fraction of tips found.
    width_px, length_px: (K,) measured arm width and tip-to-tip length, pixels.
    polarity: (K,) +1 bright crosses, -1 dark crosses.
    """

    uv: np.ndarray
    theta: np.ndarray
    sigma_px: np.ndarray
    score: np.ndarray
    width_px: np.ndarray
    length_px: np.ndarray
    polarity: np.ndarray

    def __len__(self) -> int:
        return len(self.theta)

    @classmethod
    def empty(cls) -> "Detections":
        z = np.zeros(0)
        return cls(np.zeros((0, 2)), z, z, z, z, z, np.zeros(0, int))


def detect_crosses(image: np.ndarray, config: DetectorConfig = DetectorConfig(),
                   camera=None) -> Detections:
    """Cross markers in a grey uint8 image (h, w).

    With a camera (ceilnav.model.camera.Camera) the outline is fitted in undistorted ceiling space and
    the centre is the exact image of the cross centre; without one the fit is in raw pixels and
    is biased by lens distortion (a few tenths of a pixel at the edges of a typical lens).
    """
    img = np.asarray(image)
    if img.ndim != 2 or img.dtype != np.uint8:
        raise ValueError(f"detect_crosses needs a 2-D uint8 grey image, got {img.dtype} {img.shape}")
    if camera is not None and tuple(camera.image_size) != (img.shape[1], img.shape[0]):
        raise ValueError(f"image is {img.shape[1]}x{img.shape[0]} but the camera is "
                         f"{camera.image_size[0]}x{camera.image_size[1]}")
    space = FitSpace.of(camera)
    signs = {"dark": [-1], "bright": [1], "auto": [-1, 1]}[config.polarity]
    parts = []
    for sg in signs:
        r = refine(img, float(sg), find_candidates(img, config, sg), config, space)
        k = r.ok
        parts.append((r.uv[k], r.theta[k], r.sigma_px[k], r.score[k], r.width[k], r.length[k],
                      np.full(int(k.sum()), sg)))
    cols = parts[0] if len(parts) == 1 else [np.concatenate([p[i] for p in parts])
                                             for i in range(7)]
    if len(cols[1]) == 0:
        return Detections.empty()
    # detections within one arm width of a better one (by score, ties by order) are dropped
    keep = _k.suppress(cols[0], cols[3], cols[4])
    return Detections(*(c[keep] for c in cols))
