"""COLMAP export: COLMAP's own projection of the exported survey reproduces ceilnav's pixels."""

import numpy as np
import pycolmap
import pytest

from ceilnav.model.camera import Camera
from ceilnav.errors import CeilnavError
from ceilnav.interop.colmap import colmap_camera, survey_to_colmap
from ceilnav.sim.frames import random_camera


def _reprojection_errors(rec) -> np.ndarray:
    """(K,) px: COLMAP's projection of each observed point against its keypoint."""
    out = []
    for image in rec.images.values():
        for p2 in image.points2D:
            if p2.has_point3D():
                q = image.project_point(rec.point3D(p2.point3D_id).xyz)
                out.append(float(np.linalg.norm(q - p2.xy)))
    return np.array(out)


def _survey(camera, rng, n_frames=12):
    xyt = np.c_[rng.uniform(-1.5, 1.5, (30, 2)), rng.uniform(0, np.pi / 2, 30)]
    z = np.where(rng.random(30) < 0.3, np.nan, camera.mount.z + camera.h_m + 0.4)
    poses = np.c_[rng.uniform(-0.5, 0.5, (n_frames, 2)), rng.uniform(-np.pi, np.pi, n_frames)]
    depth = camera.depth_of(z)
    uv, th = [], []
    w, h = camera.image_size
    for p in poses:
        q, t = camera.project(np.broadcast_to(p, xyt.shape), xyt, depth)
        inside = (q[:, 0] > 5) & (q[:, 0] < w - 5) & (q[:, 1] > 5) & (q[:, 1] < h - 5)
        uv.append(q[inside])
        th.append(t[inside])
    return xyt, z, poses, uv, th


@pytest.mark.parametrize("mirrored", [False, True])
@pytest.mark.parametrize("distortion", [False, True])
def test_colmap_projection_reproduces_ceilnav_pixels(mirrored, distortion, tmp_path):
    rng = np.random.default_rng(7 + 2 * mirrored + distortion)
    cam = random_camera(rng, (640, 480), distortion=distortion, mirrored=mirrored, tilt_deg=1.0)
    xyt, z, poses, uv, th = _survey(cam, rng)
    ok = np.ones(len(poses), bool)
    ok[3] = False  # a lost frame is left out
    ex = survey_to_colmap(cam, xyt, z, poses, ok, uv, th, [f"f{i}.png" for i in range(len(poses))],
                          arm_length_m=0.2)
    rec = ex.reconstruction
    assert ex.n_images == len(poses) - 1 and ex.n_unassociated == 0
    assert ex.n_observations == sum(len(u) for i, u in enumerate(uv) if ok[i]) > 50
    assert np.max(_reprojection_errors(rec)) < 1e-6
    rec.write_text(str(tmp_path))
    back = pycolmap.Reconstruction(str(tmp_path))
    assert back.num_reg_images() == ex.n_images
    assert back.num_points3D() == 5 * len(xyt)  # centres and arm tips
    assert back.compute_num_observations() == ex.n_observations
    assert back.compute_mean_reprojection_error() < 1e-6


def test_noisy_detections_associate_and_keep_their_residual():
    rng = np.random.default_rng(1)
    cam = random_camera(rng, (640, 480), distortion=True)
    xyt, z, poses, uv, th = _survey(cam, rng)
    noisy = [u + rng.normal(0, 0.3, u.shape) for u in uv]
    noisy[0] = np.r_[noisy[0], [[12.0, 14.0]]]  # a false detection far from every cross
    th[0] = np.r_[th[0], 0.1]
    ex = survey_to_colmap(cam, xyt, z, poses, np.ones(len(poses), bool), noisy, th,
                          [f"f{i}" for i in range(len(poses))])
    assert ex.n_unassociated == 1
    # the mean of a 2-D Gaussian residual norm with sigma 0.3 px is 0.3 sqrt(pi/2) = 0.376
    assert 0.3 < np.mean(_reprojection_errors(ex.reconstruction)) < 0.45


def test_a_lens_colmap_lacks_is_refused():
    cam = Camera("LENSMODEL_STEREOGRAPHIC", np.array([300.0, 300, 320, 240]), (640, 480), h_m=2.5)
    with pytest.raises(CeilnavError, match="no camera model"):
        colmap_camera(cam)


@pytest.mark.slow
def test_export_command_on_the_demo_survey(demo_run, tmp_path):
    from click.testing import CliRunner

    from ceilnav.formats import read_poses
    from cli.export_cmd import main as export_main

    out, _ = demo_run
    run = out / "run-drive"
    args = ["colmap", "--drive", str(run), "--calib", str(out / "calib.yaml"), "--map",
            str(out / "map.yaml"), "--poses", str(out / "poses.csv"), "--detections",
            str(run / "detections.csv"), "-o", str(tmp_path / "model")]
    r = CliRunner().invoke(export_main, args)
    assert r.exit_code == 0, r.output
    rec = pycolmap.Reconstruction(str(tmp_path / "model"))
    poses = read_poses(out / "poses.csv")
    assert rec.num_reg_images() == sum(s != "lost" for s in poses.status)
    # the demo's detections have 0.15 px noise (mean norm 0.19 px) and 5 % false ones, which
    # stay unassociated; the localized poses add a little
    err = _reprojection_errors(rec)
    assert len(err) > 0.8 * rec.num_reg_images() and 0.12 < np.mean(err) < 0.35
    r = CliRunner().invoke(export_main, args)
    assert r.exit_code == 2 and "--force" in r.output and "Traceback" not in r.output
    r = CliRunner().invoke(export_main, args + ["--force", "--binary"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "model" / "points3D.bin").exists()
    assert not (tmp_path / "model" / "points3D.txt").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp folders left
