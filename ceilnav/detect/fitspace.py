"""Where the cross outline is fitted: raw pixels, or the ceiling as the camera's rays see it.

With a camera, a raw pixel q goes to the ceiling point per metre of depth in the robot frame,

    v_cam = mrcal.unproject(q),   v_robot = R_robot_cam v_cam,   a = v_robot[:2] / v_robot[2],

scaled by the focal length so that units stay close to pixels: ``p = f a``. A horizontal ceiling
plane maps to this space by a similarity (rotation, scale, no reflection, no perspective), so the
cross's sides are exactly straight, parallel in pairs and perpendicular across: lines fitted here
have no lens or tilt bias, and their intersection maps back to the exact image of the centre.
Without a camera the fit space is the raw image (lens distortion then biases the result).

Example:
    >>> import numpy as np
    >>> from ceilnav.model.camera import Camera
    >>> cam = Camera("LENSMODEL_OPENCV4", np.array([500, 500, 320, 240, -0.2, 0.05, 0, 0]), (640, 480))
    >>> fs = FitSpace(cam)
    >>> q = np.array([[600.0, 50.0]])
    >>> bool(np.allclose(fs.to_raw(fs.to_fit_exact(q)), q, atol=1e-6))  # to_fit: table, < 3e-3 px
    True
"""

from __future__ import annotations

import mrcal
import numpy as np

from ceilnav.detect import _kernels as _k


_LUT_CACHE: dict = {}
_LAST: dict = {}  # FitSpace.of's last FitSpace
LUT_STEP = 4  # pixels between exact mrcal unprojections; bilinear in between (error < 1e-3 px)
_IDENTITY = np.array([[[0.0, 0.0], [LUT_STEP, 0.0]], [[0.0, LUT_STEP], [LUT_STEP, LUT_STEP]]])


class FitSpace:
    """Maps between raw pixels and the fit space (identity without a camera).

    Raw -> fit uses a table of exact mrcal unprojections every LUT_STEP pixels (built once per
    lens, cached) with bilinear interpolation (``ceilnav.detect._kernels.table_bilinear``); the lens mapping is smooth enough that this is
    exact to well under a thousandth of a pixel. Fit -> raw is mrcal.project (closed form).
    ``table`` and ``table_step`` are what the compiled refinement passes interpolate; without a
    camera the table is one cell of the identity, extrapolated linearly (bilinear reproduces it
    exactly).
    """

    def __init__(self, camera=None):
        self.camera = camera
        if camera is not None:
            self.f = camera.focal_px
            self.R = camera.R_robot_cam
            # to_raw's ray (p / f, 1) R as one affine map: p A + b, A = R[:2] / f, b = R[2]
            self._A, self._b = self.R[:2] / self.f, self.R[2].copy()  # (2, 3), (3,)
            self._lut = _lut(camera)
        else:  # identity: one cell, extrapolated linearly everywhere (bilinear is exact on it)
            self._lut = _IDENTITY
        self.table, self.table_step = self._lut, float(LUT_STEP)  # for the compiled passes

    @classmethod
    def of(cls, camera=None) -> "FitSpace":
        """``FitSpace(camera)``, reusing the last one made for this same Camera object (the frames
        of a drive share one; a Camera is frozen)."""
        last = _LAST.get("space")
        if last is None or last.camera is not camera:
            last = _LAST["space"] = cls(camera)
        return last

    def to_fit_exact(self, q: np.ndarray) -> np.ndarray:
        """(N, 2) raw pixels -> (N, 2) fit space, by mrcal.unproject."""
        q = np.asarray(q, float).reshape(-1, 2)
        if self.camera is None:
            return q.copy()
        return _unproject_fit(self.camera, q)

    def to_fit(self, q: np.ndarray) -> np.ndarray:
        """(N, 2) raw pixels -> (N, 2) fit space."""
        q = np.asarray(q, float).reshape(-1, 2)
        if self.camera is None:
            return q.copy()
        return _k.table_bilinear(self._lut, np.ascontiguousarray(q), float(LUT_STEP))

    def to_raw(self, p: np.ndarray) -> np.ndarray:
        """(N, 2) fit space -> (N, 2) raw pixels."""
        p = np.asarray(p, float).reshape(-1, 2)
        if self.camera is None:
            return p.copy()
        return mrcal.project(p @ self._A + self._b, self.camera.lensmodel,
                             self.camera.intrinsics)


def _unproject_fit(camera, q):
    v = mrcal.unproject(np.ascontiguousarray(q, dtype=float), camera.lensmodel, camera.intrinsics)
    vr = v @ camera.R_robot_cam.T
    return camera.focal_px * vr[:, :2] / vr[:, 2:3]


def _lut(camera) -> np.ndarray:
    key = (camera.lensmodel, camera.intrinsics.tobytes(), tuple(camera.image_size),
           camera.R_robot_cam.tobytes())
    if key not in _LUT_CACHE:
        w, h = camera.image_size
        us = np.arange(0, w - 1 + 2 * LUT_STEP, LUT_STEP, dtype=float)
        vs = np.arange(0, h - 1 + 2 * LUT_STEP, LUT_STEP, dtype=float)
        uu, vv = np.meshgrid(us, vs)
        g = _unproject_fit(camera, np.stack([uu.ravel(), vv.ravel()], -1))
        if len(_LUT_CACHE) > 16:
            _LUT_CACHE.clear()
        _LUT_CACHE[key] = g.reshape(len(vs), len(us), 2)
    return _LUT_CACHE[key]
