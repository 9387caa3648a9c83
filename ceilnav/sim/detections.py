"""Detections straight from the measurement model, without rendering images.

For tests and benchmarks of everything downstream of the detector: the truth is
``Camera.project`` of the map from the true poses; crosses whose whole extent is inside the image
are kept; Gaussian pixel and angle noise, dropped detections and false detections are added.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ceilnav.model.angles import QUARTER, wrap_quarter
from ceilnav.model.camera import Camera


@dataclass
class SimulatedDetections:
    """Per frame detections with truth. All arrays are concatenated over frames.

    frame (K,) frame index; uv (K, 2) pixels; theta (K,) image angle; landmark (K,) true map
    index, -1 for false detections.
    """

    frame: np.ndarray
    uv: np.ndarray
    theta: np.ndarray
    landmark: np.ndarray

    def rows_of(self, i: int) -> np.ndarray:
        return np.flatnonzero(self.frame == i)


def simulate_detections(camera: Camera, true_poses, map_xyt, rng, map_z=None,
                        sigma_px: float = 0.1, sigma_theta: float = np.radians(0.2),
                        margin_px: float = 30.0, p_miss: float = 0.0,
                        false_rate: float = 0.0) -> SimulatedDetections:
    """Detections of map crosses from each true pose.

    margin_px: a cross is detected when its centre is at least this far inside the image (its
    arms must fit). p_miss: probability of missing a visible cross. false_rate: mean number of
    false detections per frame (uniform in the image, random angle).
    """
    true_poses = np.asarray(true_poses, float)
    map_xyt = np.asarray(map_xyt, float)
    depth_all = camera.depth_of(np.full(len(map_xyt), np.nan) if map_z is None else map_z)
    reach = _reach(camera, depth_all.max())
    frames, uvs, thetas, marks = [], [], [], []
    w, h = camera.image_size
    for i, pose in enumerate(true_poses):
        near = np.flatnonzero(np.hypot(*(map_xyt[:, :2] - pose[:2]).T) < reach)
        if len(near):
            q, th = camera.project(pose[None], map_xyt[near], depth_all[near])
            vis = camera.in_image(q, margin_px) & (rng.random(len(near)) >= p_miss)
            k = int(vis.sum())
            frames.append(np.full(k, i))
            uvs.append(q[vis] + sigma_px * rng.standard_normal((k, 2)))
            thetas.append(wrap_quarter(th[vis] + sigma_theta * rng.standard_normal(k)))
            marks.append(near[vis])
        n_false = rng.poisson(false_rate) if false_rate > 0 else 0
        if n_false:
            frames.append(np.full(n_false, i))
            uvs.append(rng.uniform([margin_px, margin_px], [w - margin_px, h - margin_px],
                                   (n_false, 2)))
            thetas.append(rng.uniform(0, QUARTER, n_false))
            marks.append(np.full(n_false, -1))
    cat = lambda xs, shape: np.concatenate(xs) if xs else np.zeros(shape)
    return SimulatedDetections(cat(frames, (0,)).astype(int), cat(uvs, (0, 2)),
                               cat(thetas, (0,)), cat(marks, (0,)).astype(int))


def _reach(camera: Camera, depth: float) -> float:
    """Radius around the robot beyond which no cross can be in view (m)."""
    w, h = camera.image_size
    corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], float)
    rays = camera.unproject(corners, np.zeros(4))
    p = camera.ceiling_points(rays, depth)
    return float(np.linalg.norm(p, axis=1).max() * 1.1 + 0.1)
