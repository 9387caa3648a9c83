"""Detections on the ceiling, in the robot frame: what the planar pose solvers consume.

A detection (pixel q, image angle theta_i, pixel sigma) becomes, through the camera model, a ray
``a`` per metre of depth and an arm angle ``phi`` in the robot frame (ceilnav.model.camera.CeilingRays).
At a ceiling depth ``h`` the cross centre is at ``p = mount_xy + h a`` in the robot frame, with
covariance ``h^2 (da/dq) diag(sigma_px^2) (da/dq)^T``. This is the seed's ``(h/f) (x_i, y_i)``
for a real camera: the seed's formulas hold for ``(p, phi)`` with ``k = 1``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ceilnav.model.camera import Camera, CeilingRays


@dataclass(frozen=True)
class PlanarObs:
    """Crosses seen from the robot, in its frame.

    p:         (N, 2) cross centres in the robot frame, metres.
    phi:       (N,) arm angles in the robot frame, in [0, pi/2).
    cov_p:     (N, 2, 2) covariance of p, m^2.
    sigma_phi: (N,) standard deviation of phi, radians.
    """

    p: np.ndarray
    phi: np.ndarray
    cov_p: np.ndarray
    sigma_phi: np.ndarray

    def __len__(self) -> int:
        return len(self.phi)

    def subset(self, idx) -> "PlanarObs":
        return PlanarObs(self.p[idx], self.phi[idx], self.cov_p[idx], self.sigma_phi[idx])

    @property
    def xyt(self) -> np.ndarray:
        """(N, 3) the observations as seed-style (x, y, theta) rows."""
        return np.c_[self.p, self.phi]


def planar_obs(camera: Camera, rays: CeilingRays, sigma_px, sigma_theta, depth=None) -> PlanarObs:
    """PlanarObs of rays at ceiling depth ``depth`` (scalar or (N,); default camera.h_m).

    sigma_px: pixel standard deviation of the centres (scalar or (N,)); sigma_theta: of the
    image angles, radians (scalar or (N,)).
    """
    n = len(rays)
    depth = np.broadcast_to(camera.h_m if depth is None else np.asarray(depth, float), (n,))
    p = camera.ceiling_points(rays, depth)
    s2 = np.broadcast_to(np.asarray(sigma_px, float) ** 2, (n,))
    J = rays.da_dq * depth[:, None, None]
    cov = np.einsum("nij,nkj->nik", J, J) * s2[:, None, None]
    return PlanarObs(p, rays.phi, cov, np.broadcast_to(np.asarray(sigma_theta, float), (n,)).copy())
