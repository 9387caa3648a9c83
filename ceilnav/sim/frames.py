"""Random rendered frames with their truth, and scoring detections against that truth.

Used by the detector's tests and benchmark: a camera (pinhole or with OpenCV distortion, optionally
mirrored, tilted, with a mount offset), a robot pose, a CeilingScene dressed with distractors around
crosses scattered in view, the rendered image and ``frame_truth``.

A detection matches a true cross when its centre is within ``max_px`` of the cross's projection.
The angle error is against Camera.project's symmetric image angle.

Example:
    >>> import numpy as np
    >>> rng = np.random.default_rng(3)
    >>> cam = random_camera(rng, (640, 480), distortion=True)
    >>> f = random_frame(rng, cam, polarity="bright")
    >>> f.image.shape, len(f.ids) == len(f.q_px)
    ((480, 640), True)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ceilnav.model.angles import quarter_diff
from ceilnav.model.camera import Camera, Mount
from ceilnav.sim.render import camera_height, frame_truth, render_frame
from ceilnav.sim.scene import CeilingRegion, CeilingScene


def random_camera(rng, image_size=(1280, 960), *, distortion=True, mirrored=False, tilt_deg=0.0,
                  hfov_deg=(65.0, 80.0), h_m=2.5) -> Camera:
    """A camera with a random focal length in the hfov range and (optionally) barrel distortion."""
    w, h = image_size
    fov = np.deg2rad(rng.uniform(*hfov_deg))
    f = 0.5 * w / np.tan(fov / 2)
    cx, cy = (w - 1) / 2 + rng.uniform(-0.02, 0.02) * w, (h - 1) / 2 + rng.uniform(-0.02, 0.02) * h
    mount = Mount(x=rng.uniform(-0.1, 0.1), y=rng.uniform(-0.1, 0.1), theta=rng.uniform(-np.pi, np.pi),
                  z=0.3)
    tilt = tuple(np.deg2rad(rng.uniform(-tilt_deg, tilt_deg, 2))) if tilt_deg else (0.0, 0.0)
    if distortion:
        dist = [rng.uniform(-0.28, -0.18), rng.uniform(0.04, 0.08), rng.uniform(-1e-3, 1e-3),
                rng.uniform(-1e-3, 1e-3), 0.0]
        return Camera("LENSMODEL_OPENCV5", np.r_[f, f * rng.uniform(0.995, 1.005), cx, cy, dist],
                      tuple(image_size), mirrored=mirrored, mount=mount, tilt=tilt, h_m=h_m)
    return Camera("LENSMODEL_PINHOLE", np.array([f, f, cx, cy]), tuple(image_size), mirrored=mirrored,
                  mount=mount, tilt=tilt, h_m=h_m)


@dataclass
class Frame:
    image: np.ndarray
    camera: Camera
    pose: np.ndarray
    scene: CeilingScene
    ids: np.ndarray
    q_px: np.ndarray
    theta_i: np.ndarray
    fully_visible: np.ndarray


def random_frame(rng, camera: Camera, *, polarity="dark", n_crosses=(3, 8), distractors=True,
                 n_touching=1, step=False, arm_length=0.20, arm_width=0.04, blur_px=0.8,
                 noise_sigma=2.0, vignetting=0.2, jpeg_quality=None, near_border=0) -> Frame:
    """Crosses scattered in the camera's view (at least 2 arm lengths apart), dressed and rendered.

    near_border: number of extra crosses placed across the image border (cut).
    """
    pose = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-np.pi, np.pi)])
    base_z = camera_height(camera, CeilingScene(np.zeros((0, 3)), np.zeros(0))) + camera.h_m
    w, h = camera.image_size
    n = rng.integers(n_crosses[0], n_crosses[1] + 1)
    q = []
    tries = 0
    min_sep = 0.12 * min(w, h)
    while len(q) < n and tries < 500:
        tries += 1
        p = rng.uniform([0.08 * w, 0.08 * h], [0.92 * w, 0.92 * h])
        if all(np.hypot(*(p - o)) > min_sep for o in q):
            q.append(p)
    for _ in range(near_border):
        side = rng.integers(4)
        p = rng.uniform([0, 0], [w, h])
        p[side % 2] = [0, w, 0, h][side] if side < 2 else [0, h][side - 2]
        if side < 2:
            p[0] = [1.0, w - 2.0][side]
        else:
            p[1] = [1.0, h - 2.0][side - 2]
        q.append(p)
    q = np.array(q).reshape(-1, 2)
    rays = camera.unproject(q, np.zeros(len(q)))
    pts_robot = camera.ceiling_points(rays, np.full(len(q), camera.h_m))  # (n, 2)
    c, s = np.cos(pose[2]), np.sin(pose[2])
    xy = pts_robot @ np.array([[c, s], [-s, c]]) + pose[:2]
    xy = xy[np.all(np.isfinite(xy), 1)]
    crosses = np.c_[xy, rng.uniform(0, np.pi / 2, len(xy))]
    regions = []
    if step:
        # a bulkhead 0.3 m lower covering a band on one side of the view
        cxy = pose[:2]
        regions = [CeilingRegion(cxy[0] + 0.6, cxy[1] - 6, cxy[0] + 6, cxy[1] + 6, base_z - 0.3)]
    if distractors:
        scene = CeilingScene.random(rng, crosses, base_z, polarity=polarity, arm_length=arm_length,
                                    arm_width=arm_width, n_touching_lights=n_touching,
                                    n_touching_cables=n_touching, regions=regions,
                                    extent=(pose[0] - 4, pose[1] - 4, pose[0] + 4, pose[1] + 4))
    else:
        scene = CeilingScene(crosses, base_z, arm_length=arm_length, arm_width=arm_width,
                             polarity=polarity, base_z=base_z, regions=regions)
    if regions:
        surf = scene.surface_of(crosses[:, :2])
        scene.z = np.array([scene.surface_z(i) for i in surf])
    img = render_frame(camera, pose, scene, rng, blur_px=blur_px, noise_sigma=noise_sigma,
                       vignetting=vignetting, jpeg_quality=jpeg_quality)
    ids, qt, th, full = frame_truth(camera, pose, scene)
    return Frame(img, camera, pose, scene, ids, qt, th, full)


@dataclass
class Match:
    """Scores of one frame: errors of matched fully visible crosses, misses, false positives."""

    err_px: np.ndarray  # (M, 2) detection - truth, matched fully visible crosses
    err_theta: np.ndarray  # (M,) radians
    n_true: int  # fully visible crosses
    n_found: int
    n_false: int  # detections not near any cross in the frame
    n_partial: int  # detections of crosses that are not fully visible (cut or occluded)
    true_q: np.ndarray  # (M, 2) truth of the matched ones


def match(frame: Frame, det, max_px: float = 3.0) -> Match:
    """Match detections to the frame's truth (nearest, within max_px)."""
    uv = np.asarray(det.uv).reshape(-1, 2)
    used = np.zeros(len(uv), bool)
    errs, eth, tq = [], [], []
    n_found = 0
    n_partial = 0
    for k in range(len(frame.ids)):
        if len(uv) == 0:
            break
        d = np.hypot(*(uv - frame.q_px[k]).T)
        d[used] = np.inf
        j = int(np.argmin(d))
        if d[j] > max_px:
            continue
        used[j] = True
        if frame.fully_visible[k]:
            n_found += 1
            errs.append(uv[j] - frame.q_px[k])
            tq.append(frame.q_px[k])
            eth.append(quarter_diff(det.theta[j], frame.theta_i[k]))
        else:
            n_partial += 1
    return Match(np.array(errs).reshape(-1, 2), np.array(eth), int(frame.fully_visible.sum()),
                 n_found, int((~used).sum()), n_partial, np.array(tq).reshape(-1, 2))
