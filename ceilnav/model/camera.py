"""The measurement model: how a ceiling cross seen from a robot pose lands in the image.

This is the one place the model is written; every residual, localizer and the simulator's truth
call it. Frames and symbols follow docs/conventions.md.

Model, for a robot pose ``(x_r, y_r, theta_r)`` and a cross ``(x_m, y_m, theta_m)`` on a ceiling
at ``depth`` metres above the camera's optical centre:

    p_robot = [R(theta_r)^T (m_xy - r_xy) - mount_xy, depth]    (3,) relative to the optical centre
    p_cam   = R_robot_cam^T p_robot
    q       = lens(p_cam)                                         (2,) raw pixels (u right, v down)
    theta_i = symmetric image angle of the two arms (four-fold circular mean), in [0, pi/2)

with ``R_robot_cam = Rz(mount.theta) Rx(roll) Ry(pitch) M`` and ``M = diag(1, -1, 1)`` when the
image is mirrored (a reflection), the identity otherwise. The lens is any mrcal lens model: OpenCV's
distortion models are mrcal's ``LENSMODEL_OPENCV4/5/8/12``, evaluated by mrcal exactly as OpenCV's
``projectPoints`` does.

With a pinhole lens ``fx = fy = f``, no mount offset, no tilt, ``mount.theta = 0``, not mirrored, this
is the seed's 1.2 with ``k = f / depth``: ``(u - cx, v - cy, theta_i) = image_from_world(...)``.

Example:
    >>> import numpy as np
    >>> cam = Camera.pinhole(f=500.0, cx=320.0, cy=240.0, image_size=(640, 480), h_m=2.5)
    >>> q, th = cam.project(np.array([[0.0, 0.0, 0.0]]), np.array([[0.5, 0.2, 0.3]]))
    >>> np.round(q, 3).tolist(), round(float(th[0]), 6)
    ([[420.0, 280.0]], 0.3)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mrcal
import numpy as np

from ceilnav.model.angles import QUARTER, quarter_diff, wrap_quarter


@dataclass(frozen=True)
class Mount:
    """The camera's optical centre in the robot frame and the direction of the image +u axis.

    x, y: metres, robot frame (x forward, y left). theta: radians, direction of image +u in the
    robot frame. z: height of the optical centre above the floor, or None when unknown.
    """

    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0
    z: float | None = None


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rows_times(X: np.ndarray, M: np.ndarray) -> np.ndarray:
    """X @ M for rows X (..., 3) and M (3, m), as one 2-D product (numpy's stacked matmul of
    (N, 2, 3) by (3, 3) loops over N tiny products: 12.7 ms against 3.8 ms at 420,000 rows)."""
    return (X.reshape(-1, 3) @ M).reshape(X.shape[:-1] + (M.shape[1],))


def symmetric_arm_angle(d1, d2):
    """Image angle of a cross from the image directions d1, d2 (N, 2) of its two arms.

    Lens distortion, unequal fx and fy, and tilt make the image of a cross non-conformal: the two
    arms are not exactly perpendicular in the image, so "one arm's angle modulo pi/2" depends on
    which arm. ceilnav uses the symmetric definition, the four-fold circular mean of both arms:
    ``theta_i = arg(exp(4i alpha_1) + exp(4i alpha_2)) / 4`` in [0, pi/2). For a conformal image
    it is exactly either arm's angle modulo pi/2.
    """
    return _symmetric_angle(d1[..., 0], d1[..., 1], d2[..., 0], d2[..., 1])


def _symmetric_angle(d1x, d1y, d2x, d2y):
    z1 = (d1x + 1j * d1y) ** 2
    z2 = (d2x + 1j * d2y) ** 2
    w = z1 * z1 / (z1 * z1.conj()) + z2 * z2 / (z2 * z2.conj())  # exp(4i alpha_1) + exp(4i alpha_2)
    return wrap_quarter(np.angle(w) / 4)


def one_arm_angle(d1, d2):
    """The other detectors' convention: the image angle of one arm, from both arms' directions.

    d1, d2 (N, 2) the arms' image directions. The arm reported is the one whose direction
    ``atan2(dv, du)`` modulo pi lies in [0, pi/2) (where both or neither does, within the arms'
    non-perpendicularity of 0 or pi/2, d1's), and its angle is that direction, in [0, pi/2).
    It differs from ``symmetric_arm_angle`` by half the arms' deviation from a right angle in
    the image (several degrees at the edge of a wide lens).
    """
    a1 = np.arctan2(d1[..., 1], d1[..., 0]) % np.pi
    a2 = np.arctan2(d2[..., 1], d2[..., 0]) % np.pi
    return wrap_quarter(np.where((a1 >= QUARTER) & (a2 < QUARTER), a2, a1))


def symmetric_from_one_arm(theta_one, dq_da):
    """Convert one-arm image angles (``one_arm_angle``) to the symmetric ones ceilnav uses.

    theta_one (N,); dq_da (N, 2, 2) the local map A from robot-plane directions to image
    directions at each cross (``Camera.dq_da``). Returns the symmetric angles (N,) and (N,) True
    where the arm is identified. The reported arm's image direction is ``d = (cos theta,
    sin theta)``; on the ceiling the other arm is perpendicular to ``A^-1 d``, so its image
    direction is ``d' = A J A^-1 d`` with J the quarter turn; the answer is
    ``symmetric_arm_angle(d, d')``. The angle is known only modulo pi/2, so the arm could also
    be at theta + pi/2: that reading agrees with the convention only where neither arm lies in
    [0, pi/2), within the arms' non-perpendicularity of 0 and pi/2; there the arm is not
    identified (the two readings differ by about the non-perpendicularity).

    Example: a conformal image leaves the angle as it is.
        >>> import numpy as np
        >>> th, known = symmetric_from_one_arm(np.array([0.3]), 2.0 * np.eye(2)[None])
        >>> round(float(th[0]), 12), bool(known[0])
        (0.3, True)
    """
    a00, a01, a10, a11 = dq_da[:, 0, 0], dq_da[:, 0, 1], dq_da[:, 1, 0], dq_da[:, 1, 1]

    def other_arm(a):
        c, s = np.cos(a), np.sin(a)
        ux, uy = a11 * c - a01 * s, a00 * s - a10 * c  # det(A) A^-1 d (the scale does not matter)
        return c, s, -a00 * uy + a01 * ux, -a10 * uy + a11 * ux  # A (-uy, ux): signs do not matter

    c, s, d2x, d2y = other_arm(theta_one)
    _, _, e2x, e2y = other_arm(theta_one + QUARTER)  # the other reading
    known = np.arctan2(e2y, e2x) % np.pi < QUARTER
    return _symmetric_angle(c, s, d2x, d2y), known


def arm_angle_from_image(theta_i, dq_da, iterations: int = 2):
    """Invert ``symmetric_arm_angle``: the robot-frame arm angle phi (N,) in [0, pi/2).

    theta_i: (N,) image angles; dq_da: (N, 2, 2) local linear map A from robot-plane directions
    to image directions. Start: the symmetric mean of the two directions that arms at theta_i
    and theta_i + pi/2 map back to (exact for a conformal image, within 1e-2 rad at the edge of a
    wide lens). Then Newton's method on phi -> theta_i(phi): with d1 = A u(phi),
    d2 = A u(phi + pi/2) the arms' image angles move at d alpha_1/d phi = (d1 x d2)/|d1|^2 and
    d alpha_2/d phi = (d1 x d2)/|d2|^2, and their mean is the slope. Two steps reach 1e-13 rad.

    A handful of detections (a tracking frame) is solved by a compiled loop,
    ``ceilnav.localize._kernels.arm_angles``: the same steps as the array form, which is its specification
    (tests/test_model.py checks they agree to 1e-12 rad, and re-projected to 1e-9 px). Below about
    ``_SCALAR_MAX`` rows the array form's per-call overhead costs more than the loop; numba is
    imported on the first such call.
    """
    if len(theta_i) <= _SCALAR_MAX:
        from ceilnav.localize._kernels import arm_angles  # numba, on first use only

        return arm_angles(np.ascontiguousarray(theta_i, float), np.ascontiguousarray(dq_da, float),
                          int(iterations))
    return _arm_angle_arrays(theta_i, dq_da, iterations)


_ADJUGATE_SIGNS = np.array([[1.0, -1.0], [-1.0, 1.0]])
_SCALAR_MAX = 12  # rows up to which arm_angle_from_image uses the compiled loop


def _arm_angle_arrays(theta_i, dq_da, iterations: int = 2):
    """arm_angle_from_image on arrays (N,): the general form."""
    a00, a01, a10, a11 = dq_da[:, 0, 0], dq_da[:, 0, 1], dq_da[:, 1, 0], dq_da[:, 1, 1]
    c, s = np.cos(theta_i), np.sin(theta_i)
    # B = det(A) A^-1 = [[a11, -a01], [-a10, a00]]: the back-mapped arm directions (up to scale)
    phi = _symmetric_angle(a11 * c - a01 * s, a00 * s - a10 * c,
                           -a11 * s - a01 * c, a10 * s + a00 * c)
    for _ in range(iterations):
        c, s = np.cos(phi), np.sin(phi)
        d1x, d1y = a00 * c + a01 * s, a10 * c + a11 * s
        d2x, d2y = a01 * c - a00 * s, a11 * c - a10 * s
        r = quarter_diff(_symmetric_angle(d1x, d1y, d2x, d2y), theta_i)
        cross = d1x * d2y - d1y * d2x
        slope = 0.5 * cross * (1 / (d1x * d1x + d1y * d1y) + 1 / (d2x * d2x + d2y * d2y))
        phi = phi - r / slope
    return wrap_quarter(phi)


@dataclass(frozen=True)
class CeilingRays:
    """Detections turned into rays in the robot frame, ready for planar geometry.

    a:     (N, 2) ceiling point per metre of depth, relative to the optical centre, robot frame:
           the cross centre is at ``mount_xy + depth * a``.
    phi:   (N,) direction of one arm in the robot frame, modulo pi/2, in [0, pi/2).
    da_dq: (N, 2, 2) Jacobian of ``a`` with respect to the pixel (u, v): maps pixel noise to the
           ceiling.
    """

    a: np.ndarray
    phi: np.ndarray
    da_dq: np.ndarray

    def __len__(self) -> int:
        return len(self.phi)


@dataclass(frozen=True)
class Camera:
    """An upward camera on a robot: lens, image size, mirroring, mount, tilt and ceiling depth.

    lensmodel:  mrcal lens model name, e.g. ``LENSMODEL_OPENCV5`` or ``LENSMODEL_PINHOLE``.
    intrinsics: (Nintrinsics,) mrcal order ``fx, fy, cx, cy, distortion...``.
    image_size: (width, height) in pixels.
    h_m:        optical centre to ceiling distance for crosses without a height of their own.
    """

    lensmodel: str
    intrinsics: np.ndarray
    image_size: tuple[int, int]
    mirrored: bool = False
    mount: Mount = field(default_factory=Mount)
    tilt: tuple[float, float] = (0.0, 0.0)  # (roll, pitch), radians
    h_m: float | None = None

    def __post_init__(self):
        n = mrcal.lensmodel_num_params(self.lensmodel)
        intr = np.asarray(self.intrinsics, float).reshape(-1)
        if intr.size != n:
            raise ValueError(f"{self.lensmodel} takes {n} intrinsics, got {intr.size}")
        object.__setattr__(self, "intrinsics", intr)
        R = rot_z(self.mount.theta) @ rot_x(self.tilt[0]) @ rot_y(self.tilt[1])
        if self.mirrored:
            R = R @ np.diag([1.0, -1.0, 1.0])
        object.__setattr__(self, "_R_robot_cam", R)
        # (3, 2) the columns of R^T that ceiling points (per metre of depth) enter by
        object.__setattr__(self, "_R_cam_robot_xy", np.ascontiguousarray(R.T[:, :2]))

    @classmethod
    def pinhole(cls, f, cx, cy, image_size, **kw) -> "Camera":
        """A distortion-free camera with square pixels of focal length f."""
        return cls("LENSMODEL_PINHOLE", np.array([f, f, cx, cy], float), tuple(image_size), **kw)

    @property
    def R_robot_cam(self) -> np.ndarray:
        """(3, 3) maps camera-frame vectors to the robot frame (a reflection when mirrored)."""
        return self._R_robot_cam

    @property
    def focal_px(self) -> float:
        """Mean focal length in pixels."""
        return float(0.5 * (self.intrinsics[0] + self.intrinsics[1]))

    @property
    def k_px_per_m(self) -> float | None:
        """f / h: pixels per metre on the reference ceiling."""
        return None if self.h_m is None else self.focal_px / self.h_m

    def depth_of(self, z) -> np.ndarray:
        """Depth above the optical centre of crosses at heights z (N,), NaN meaning 'reference'.

        A cross with a height of its own needs the camera's height (mount.z); one without uses h_m.
        """
        z = np.asarray(z, float)
        out = np.full(z.shape, np.nan if self.h_m is None else self.h_m)
        has = np.isfinite(z)
        if np.any(has):
            if self.mount.z is None:
                raise ValueError("crosses have heights but the camera's mount.z is unknown")
            out[has] = z[has] - self.mount.z
        if not np.all(np.isfinite(out)):
            raise ValueError("no ceiling depth: the calibration has no h_m and the crosses no z")
        return out

    # ----------------------------------------------------------------------------- world to image
    def project(self, poses, landmarks, depth=None, get_gradients=False,
                get_depth_gradient=False, get_angle_gradient=False):
        """Pixel position and image angle of crosses seen from robot poses.

        poses:     (N, 3) robot poses (x, y, theta), broadcast against landmarks.
        landmarks: (N, 3) crosses (x, y, theta).
        depth:     (N,) ceiling depth above the optical centre; default h_m.
        Returns q (N, 2) raw pixels and theta_i (N,) in [0, pi/2). With ``get_gradients`` also
        dq_dpose (N, 2, 3) and dq_dlandmark (N, 2, 2) (with respect to the cross's x, y); with
        ``get_depth_gradient`` as well, dq_ddepth (N, 2) last (``dq/dp_robot`` along z). With
        ``get_angle_gradient`` (and get_gradients) finally dtheta_dpsi (N,): the image angle's
        derivative with respect to the cross's orientation relative to the robot,
        ``psi = theta_m - theta_r``, at a fixed point. Turning the arms by d psi turns their image
        directions ``d1, d2`` by ``d d1 = d2 d psi``, ``d d2 = -d1 d psi``, so each arm's image
        angle moves by ``(d1 x d2) / |d_a|^2`` and the four-fold mean by the average of the two
        (exactly: the argument of a sum of two unit phasors is the mean of their arguments).
        It is +-1 for a conformal image (-1 when mirrored). The angle's dependence on the
        point's position needs the lens's second derivatives, which mrcal does not give.
        """
        q, A, d1, d2, c, s, px, py = self._arms_in_image(poses, landmarks, depth)
        A0, A1 = A[:, :, 0], A[:, :, 1]  # (N, 2) each
        theta_i = symmetric_arm_angle(d1, d2)
        if not get_gradients:
            return q, theta_i
        n = len(q)
        # dq/dm_xy = (dq/dp_xy) R(theta_r)^T, R^T = [[c, s], [-s, c]]
        cc, ss = c[:, None], s[:, None]
        dq_dlandmark = np.stack([A0 * cc - A1 * ss, A0 * ss + A1 * cc], -1)  # (N, 2, 2)
        dq_dpose = np.empty((n, 2, 3))
        dq_dpose[:, :, :2] = -dq_dlandmark
        dq_dpose[:, :, 2] = A0 * py[:, None] - A1 * px[:, None]  # dp/dtheta_r = (p_y, -p_x)
        out = (q, theta_i, dq_dpose, dq_dlandmark)
        if get_depth_gradient:
            out += (A[:, :, 2].copy(),)
        if get_angle_gradient:
            cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
            out += (0.5 * cross * (1.0 / np.sum(d1 * d1, 1) + 1.0 / np.sum(d2 * d2, 1)),)
        return out

    def project_one_arm(self, poses, landmarks, depth=None):
        """Like ``project`` (q (N, 2), angle (N,)), with the angle in the one-arm convention
        (``one_arm_angle``) of other detectors: what such a detector would report."""
        q, _, d1, d2, *_ = self._arms_in_image(poses, landmarks, depth)
        return q, one_arm_angle(d1, d2)

    def _arms_in_image(self, poses, landmarks, depth):
        """Pixels q (N, 2), dq/dp_robot A (N, 2, 3), the arms' image directions d1, d2 (N, 2),
        the poses' cos and sin and the crosses' robot-frame offsets px, py (N,)."""
        poses = np.atleast_2d(np.asarray(poses, float))
        landmarks = np.atleast_2d(np.asarray(landmarks, float))
        poses, landmarks = np.broadcast_arrays(poses, landmarks)
        n = len(poses)
        depth = np.broadcast_to(self.h_m if depth is None else np.asarray(depth, float), (n,))
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        dx, dy = landmarks[:, 0] - poses[:, 0], landmarks[:, 1] - poses[:, 1]
        px, py = c * dx + s * dy, -s * dx + c * dy  # R(theta_r)^T (m - r)
        p_robot = np.stack([px - self.mount.x, py - self.mount.y, depth], -1)
        R = self.R_robot_cam
        p_cam = _rows_times(p_robot, R)  # row form of R^T p
        q, dq_dpcam, _ = mrcal.project(p_cam, self.lensmodel, self.intrinsics, get_gradients=True)
        A = _rows_times(dq_dpcam, R.T)  # (N, 2, 3) dq / dp_robot
        A0, A1 = A[:, :, 0], A[:, :, 1]  # (N, 2) each
        # the two arms' robot-frame directions u1 = (cos psi, sin psi, 0), u2 = (-sin psi,
        # cos psi, 0) and their image directions d = (dq/dp_robot) u
        psi = landmarks[:, 2] - poses[:, 2]
        cp, sp_ = np.cos(psi)[:, None], np.sin(psi)[:, None]
        d1 = A0 * cp + A1 * sp_  # (N, 2)
        d2 = A1 * cp - A0 * sp_  # (N, 2)
        return q, A, d1, d2, c, s, px, py

    # ----------------------------------------------------------------------------- image to world
    def unproject(self, q, theta_i) -> CeilingRays:
        """Turn detections (pixel q (N, 2), image angle theta_i (N,)) into rays in the robot frame.

        mrcal unprojects each pixel to a ray; the map a -> q from ceiling points (per metre of
        depth) to pixels is ``q = lens(R_robot_cam^T [a, 1])``, whose Jacobian ``dq/da`` comes
        from mrcal's projection gradients; ``da/dq`` is its inverse. The arm angle inverts
        ``symmetric_arm_angle`` through ``dq/da``.
        """
        theta_i = np.asarray(theta_i, float).reshape(-1)
        a, dq_da = self._rays(q)
        det = dq_da[:, 0, 0] * dq_da[:, 1, 1] - dq_da[:, 0, 1] * dq_da[:, 1, 0]
        # the 2x2 inverse, written out: [[d, -b], [-c, a]] / det
        da_dq = (dq_da[:, ::-1, ::-1].transpose(0, 2, 1) * _ADJUGATE_SIGNS) / det[:, None, None]
        phi = arm_angle_from_image(theta_i, dq_da)
        return CeilingRays(a=a, phi=phi, da_dq=da_dq)

    def dq_da(self, q) -> np.ndarray:
        """(N, 2, 2) the local map from robot-plane directions (per metre of depth) to image
        directions at pixels q (N, 2)."""
        return self._rays(q)[1]

    def _rays(self, q):
        """Ceiling points per metre of depth a (N, 2) at pixels q (N, 2) and dq/da (N, 2, 2)."""
        q = np.asarray(q, float).reshape(-1, 2)
        v_cam = mrcal.unproject(q, self.lensmodel, self.intrinsics)  # (N, 3)
        v_robot = _rows_times(v_cam, self._R_robot_cam.T)
        z = v_robot[:, 2:3]
        a = v_robot[:, :2] / z  # (N, 2) ceiling point per metre of depth
        p_cam = v_cam / z  # R^T [a, 1], R being orthonormal
        _, dq_dpcam, _ = mrcal.project(p_cam, self.lensmodel, self.intrinsics, get_gradients=True)
        return a, _rows_times(dq_dpcam, self._R_cam_robot_xy)  # (N, 2, 2)

    def ceiling_points(self, rays: CeilingRays, depth=None) -> np.ndarray:
        """(N, 2) robot-frame points of the cross centres at the given depth (default h_m)."""
        depth = self.h_m if depth is None else np.asarray(depth, float)
        return np.array([self.mount.x, self.mount.y]) + np.asarray(depth)[..., None] * rays.a

    def in_image(self, q, margin: float = 0.0) -> np.ndarray:
        """(N,) True where pixels q (N, 2) are inside the image by at least ``margin`` pixels."""
        w, h = self.image_size
        q = np.asarray(q, float)
        return ((q[:, 0] >= margin) & (q[:, 0] <= w - 1 - margin)
                & (q[:, 1] >= margin) & (q[:, 1] <= h - 1 - margin))
