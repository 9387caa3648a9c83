"""A survey as a COLMAP reconstruction: cameras, posed images, and the crosses as 3-D points.

``survey_to_colmap`` builds a ``pycolmap.Reconstruction`` that COLMAP's GUI and tools open
(``colmap gui --import_path DIR``, ``pycolmap.Reconstruction(DIR)``):

- one camera from the calibration's lens: ``LENSMODEL_PINHOLE`` -> ``PINHOLE``, ``OPENCV4`` ->
  ``OPENCV``, ``OPENCV5``/``OPENCV8`` -> ``FULL_OPENCV`` (k4..k6 zero for OPENCV5); other mrcal
  models have no COLMAP equivalent and are refused;
- one image per localized frame, posed by ``cam_from_world = (T_world_robot T_robot_cam)^-1``,
  with the robot on the floor (z = 0) and the optical centre at the mount's height (``mount.z``,
  or 0 when the calibration has none);
- one 3-D point per cross at ``(x, y, z)``, its track the detections associated with it (the
  nearest projected cross within ``max_px`` and ``max_deg``), and, with ``arm_length_m``, four
  more points per cross at the arm tips (no track: they are drawn from theta, not measured).

Two conventions differ from ours and are converted here:

- pixels: ours (mrcal's) put pixel centres at integers, COLMAP's at half-integers, so keypoints
  and the principal point move by +0.5;
- mirroring: COLMAP has no reflection in a camera pose. A mirrored image (``R_robot_cam`` with
  det -1) is exported with its v axis flipped back, ``v' = (h - 1) - v``, ``cy' = (h - 1) - cy``,
  ``p1' = -p1``, and ``R_robot_cam' = R_robot_cam diag(1, -1, 1)``, a rotation. Then projection in
  COLMAP gives the flipped pixel of ours (the test checks it to 1e-6 px).

Example:
    >>> import numpy as np
    >>> from ceilnav.model.camera import Camera
    >>> colmap_camera(Camera.pinhole(500, 319.5, 239.5, (640, 480), h_m=2.5)).params.tolist()
    [500.0, 500.0, 320.0, 240.0]
"""

from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap

from ceilnav.model.camera import Camera
from ceilnav.errors import CeilnavError, OutputExistsError
from ceilnav.localize.map_matching import match_projected

_FLIP_V = np.diag([1.0, -1.0, 1.0])


def colmap_camera(camera: Camera, camera_id: int = 1) -> pycolmap.Camera:
    """The COLMAP camera of a ceilnav Camera (its lens and image size; mirroring undone)."""
    w, h = camera.image_size
    fx, fy, cx, cy, *dist = [float(v) for v in camera.intrinsics]
    if camera.mirrored:
        cy = (h - 1) - cy
        if dist:
            dist[2] = -dist[2]  # p1 flips with v (see the module docstring)
    cx, cy = cx + 0.5, cy + 0.5
    lens = camera.lensmodel
    if lens == "LENSMODEL_PINHOLE":
        model, params = "PINHOLE", [fx, fy, cx, cy]
    elif lens == "LENSMODEL_OPENCV4":
        model, params = "OPENCV", [fx, fy, cx, cy, *dist]
    elif lens in ("LENSMODEL_OPENCV5", "LENSMODEL_OPENCV8"):
        model, params = "FULL_OPENCV", [fx, fy, cx, cy, *(dist + [0.0] * (8 - len(dist)))]
    else:
        raise CeilnavError(f"COLMAP has no camera model for {lens}; export needs a pinhole or "
                           "an OpenCV lens (LENSMODEL_OPENCV4, 5 or 8)")
    return pycolmap.Camera(model=model, width=int(w), height=int(h), params=params,
                           camera_id=camera_id)


def colmap_pixels(camera: Camera, q_px) -> np.ndarray:
    """(N, 2) COLMAP keypoints of our raw pixels q_px (N, 2): +0.5, and v flipped if mirrored."""
    q = np.array(q_px, float).reshape(-1, 2)
    if camera.mirrored:
        q[:, 1] = (camera.image_size[1] - 1) - q[:, 1]
    return q + 0.5


def cam_from_world(camera: Camera, T_world_robot) -> np.ndarray:
    """(3, 4) [R | t] mapping world points to COLMAP camera coordinates, for a robot pose (3,)."""
    x, y, th = (float(v) for v in T_world_robot)
    c, s = np.cos(th), np.sin(th)
    R_world_robot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    R_robot_cam = camera.R_robot_cam @ (_FLIP_V if camera.mirrored else np.eye(3))
    m = camera.mount
    t_robot_cam = np.array([m.x, m.y, camera_height(camera)])
    R_world_cam = R_world_robot @ R_robot_cam
    t_world_cam = np.array([x, y, 0.0]) + R_world_robot @ t_robot_cam
    return np.c_[R_world_cam.T, -R_world_cam.T @ t_world_cam]


def camera_height(camera: Camera) -> float:
    """Height of the optical centre above the floor: mount.z, or 0 when unknown."""
    return 0.0 if camera.mount.z is None else float(camera.mount.z)


@dataclass
class ColmapExport:
    """What ``survey_to_colmap`` built: the reconstruction and how many observations it holds."""

    reconstruction: pycolmap.Reconstruction
    n_images: int
    n_crosses: int
    n_observations: int
    n_unassociated: int  # detections of posed frames that matched no cross


def survey_to_colmap(camera: Camera, map_xyt, map_z, poses_xyt, frame_ok, frame_det_uv,
                     frame_det_theta, image_names, arm_length_m: float | None = None,
                     max_px: float = 3.0, max_deg: float = 5.0) -> ColmapExport:
    """Build the COLMAP reconstruction of a survey.

    map_xyt (M, 3), map_z (M,) heights above the floor (NaN: the calibration's h_m);
    poses_xyt (N, 3) robot poses, frame_ok (N,) bool (frames without a pose are left out);
    frame_det_uv, frame_det_theta: per frame, (K_i, 2) raw pixels and (K_i,) image angles;
    image_names: N names (the drive's image files).
    """
    xyt = np.asarray(map_xyt, float).reshape(-1, 3)
    z = np.full(len(xyt), np.nan) if map_z is None else np.asarray(map_z, float)
    depth = camera.depth_of(z)  # (M,) above the optical centre
    height = camera_height(camera) + depth  # (M,) above the floor
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(colmap_camera(camera))
    point_ids = [rec.add_point3D(np.r_[xyt[j, :2], height[j]], pycolmap.Track(),
                                 np.array([255, 80, 0], np.uint8)) for j in range(len(xyt))]
    if arm_length_m:
        _add_arm_tips(rec, xyt, height, arm_length_m)
    n_img = n_obs = n_free = 0
    for i, pose in enumerate(np.asarray(poses_xyt, float)):
        if not frame_ok[i]:
            continue
        uv = np.asarray(frame_det_uv[i], float).reshape(-1, 2)
        match = _associate(camera, pose, xyt, depth, uv, np.asarray(frame_det_theta[i], float),
                           max_px, np.radians(max_deg))
        img = pycolmap.Image(name=str(image_names[i]), keypoints=colmap_pixels(camera, uv),
                             camera_id=1, image_id=i + 1)
        rec.add_image_with_trivial_frame(img, pycolmap.Rigid3d(cam_from_world(camera, pose)))
        for k, j in enumerate(match):
            if j >= 0:
                rec.add_observation(point_ids[j], pycolmap.TrackElement(i + 1, k))
                rec.image(i + 1).set_point3D_for_point2D(k, point_ids[j])
                n_obs += 1
            else:
                n_free += 1
        n_img += 1
    rec.update_point_3d_errors()  # COLMAP stores each point's mean reprojection error
    return ColmapExport(rec, n_img, len(xyt), n_obs, n_free)


def _associate(camera, pose, xyt, depth, uv, theta, max_px, max_rad) -> np.ndarray:
    """(K,) map index of each detection (nearest projected cross that fits), -1 if none."""
    if len(uv) == 0 or len(xyt) == 0:
        return np.full(len(uv), -1)
    q, th = camera.project(np.broadcast_to(pose, xyt.shape), xyt, depth)
    w, h = camera.image_size
    near = np.flatnonzero(np.all(np.isfinite(q), 1) & (q[:, 0] > -50) & (q[:, 0] < w + 50)
                          & (q[:, 1] > -50) & (q[:, 1] < h + 50))
    k = match_projected(q[near], th[near], uv, theta, max_px, max_rad)
    return np.where(k >= 0, near[np.maximum(k, 0)], -1)


def _add_arm_tips(rec, xyt, height, arm_length_m) -> None:
    half = 0.5 * arm_length_m
    for (x, y, th), zc in zip(xyt, height):
        for a in th + np.arange(4) * np.pi / 2:
            rec.add_point3D(np.array([x + half * np.cos(a), y + half * np.sin(a), zc]),
                            pycolmap.Track(), np.array([40, 40, 40], np.uint8))


def write_colmap(outdir, export: ColmapExport, binary: bool = False, force: bool = False) -> Path:
    """Write the reconstruction as a COLMAP model folder (text, or binary), atomically.

    The model is written into a temporary folder beside ``outdir`` and renamed into place, so an
    interrupted export leaves no half model; an existing ``outdir`` is replaced only with ``force``.
    """
    outdir = Path(outdir)
    if outdir.exists() and not force:
        raise OutputExistsError(outdir)
    if outdir.exists() and not outdir.is_dir():
        raise CeilnavError(f"{outdir}: exists and is not a folder; cannot write a COLMAP model")
    try:
        outdir.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=outdir.parent, prefix=f".{outdir.name}.", suffix=".tmp"))
    except OSError as e:
        raise CeilnavError(f"{outdir}: cannot write: {e.strerror or e}") from e
    old = None
    try:
        if binary:
            export.reconstruction.write_binary(str(tmp))
        else:
            export.reconstruction.write_text(str(tmp))
        if outdir.exists():
            old = outdir.with_name(f".{outdir.name}.old-{os.getpid()}")
            os.replace(outdir, old)
        os.replace(tmp, outdir)
    except BaseException as e:
        shutil.rmtree(tmp, ignore_errors=True)
        if old is not None and not outdir.exists():
            os.replace(old, outdir)
        if isinstance(e, OSError):
            raise CeilnavError(f"{outdir}: cannot write: {e.strerror or e}") from e
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return outdir


def export_survey_colmap(outdir, drive, calib, lmap, poses, detections, *,
                         arm_length_m: float | None = 0.2, binary: bool = False,
                         force: bool = False) -> ColmapExport:
    """The ``ceilnav-export colmap`` job: ceilnav files (Drive, Calibration, Map, Poses,
    Detections) in, a COLMAP model folder out. Frames are matched to poses by time."""
    if len(poses.t) != len(drive.frame_times) or not np.allclose(poses.t, drive.frame_times,
                                                                 atol=1e-6):
        raise CeilnavError(f"{drive.folder}: the poses' times ({len(poses.t)} rows) are not the "
                           f"drive's {len(drive.frame_times)} frame times: use the poses that "
                           "survey solve --poses or localize wrote for this drive")
    if outdir is not None and Path(outdir).exists() and not force:
        raise OutputExistsError(Path(outdir))
    rows = detections.group_by_frame(drive.frame_times)
    ok = np.array([s != "lost" for s in poses.status]) & np.all(np.isfinite(poses.xyt), 1)
    ex = survey_to_colmap(calib.camera, lmap.xyt, lmap.z, poses.xyt, ok,
                          [detections.uv[r] for r in rows], [detections.theta[r] for r in rows],
                          [os.path.relpath(p, drive.folder) for p in drive.image_paths], arm_length_m=arm_length_m)
    write_colmap(outdir, ex, binary=binary, force=force)
    return ex
