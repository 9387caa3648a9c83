"""calib intrinsics: board conventions, detection, the mrcal fit, the report and the CLI.

Truth comes from outside the fitting code: simulated board images (ceilnav.sim.board renders a
known OPENCV8 camera) and real images (tests/data/circlegrid-right, an asymmetric circle grid
nobody on this project made) compared with an independent OpenCV calibration of the same corners
and with the corners its author's OpenCV run stored.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import mrcal
import numpy as np
import pytest
from click.testing import CliRunner

from calib.intrinsics import (board_object_points, calibrate_intrinsics, detect_board,
                              detect_images, fit_intrinsics, parse_board, write_cameramodel,
                              write_report)
from calib.intrinsics.board import board_grid_shape, grid_observations
from ceilnav.model.camera import Camera
from ceilnav.errors import CeilnavError, OutputExistsError
from ceilnav.sim.board import SimBoard, render_board_set
from cli.calib_cmd import main as calib_main

DATA = Path(__file__).parent / "data" / "circlegrid-right"
REAL_IMAGES = sorted(str(p) for p in DATA.glob("right*.jpg"))
REAL_BOARD = parse_board("acircles:4x11", 0.020)  # README: 4 x 11 circles, 20 mm

# An OPENCV8 lens (fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6): barrel distortion, mild rational
TRUTH_INTRINSICS = np.array([505.0, 507.5, 322.4, 236.8,
                             -0.28, 0.10, 4e-4, -6e-4, -0.015, 0.02, -0.01, 0.005])
TRUTH_CAMERA = Camera("LENSMODEL_OPENCV8", TRUTH_INTRINSICS, (640, 480))


# ----------------------------------------------------------------------------------- conventions
def test_board_object_points_follow_each_kinds_convention():
    ac = board_object_points(parse_board("acircles:4x11", 0.02))
    assert ac.shape == (44, 3)
    # row 0: x = 2 j s; row 1 shifted by s: x = (2 j + 1) s, y = s
    np.testing.assert_allclose(ac[:4, 0], [0.0, 0.04, 0.08, 0.12])
    np.testing.assert_allclose(ac[4:8, :2], [[0.02, 0.02], [0.06, 0.02], [0.10, 0.02], [0.14, 0.02]])
    cb = board_object_points(parse_board("chessboard:9x6", 0.025))
    assert cb.shape == (54, 3)
    np.testing.assert_allclose(cb[9], [0.0, 0.025, 0.0])
    ch = board_object_points(parse_board("charuco:7x5", 0.04))
    assert ch.shape == (24, 3)  # (7-1) x (5-1) inner corners
    # mrcal grid embedding: every acircles point sits on its own node of the (11, 8) grid
    b = parse_board("acircles:4x11", 0.02)
    obs = grid_observations(b, ac[:, :2] * 1000)
    assert board_grid_shape(b) == (11, 8) and np.count_nonzero(obs[..., 2] > 0) == 44
    i, j = np.nonzero(obs[..., 2] > 0)
    np.testing.assert_allclose(obs[i, j, :2] / 1000, np.stack([j, i], -1) * 0.02)


@pytest.mark.parametrize("text", ["chessboard", "chess:9x6", "acircles:4x", "chessboard:1x5"])
def test_bad_board_text_is_a_clear_error(text):
    with pytest.raises(CeilnavError, match="board"):
        parse_board(text, 0.02)


# ------------------------------------------------------------------------------------- real data
@pytest.fixture(scope="module")
def real_detections():
    assert len(REAL_IMAGES) == 25, "tests/data/circlegrid-right must hold right01..right25.jpg"
    return detect_images(REAL_IMAGES, REAL_BOARD, jobs=2, progress=False)


@pytest.mark.slow
def test_real_circle_grid_found_in_all_25_images_where_its_author_found_it(real_detections):
    assert real_detections.failed == [] and len(real_detections.paths) == 25
    assert real_detections.image_size == (640, 512)
    # the author's own OpenCV run stored its image points: same order, same points
    fs = cv2.FileStorage(str(DATA / "opencv_reference_result.xml"), cv2.FILE_STORAGE_READ)
    ref = fs.getNode("image_points_right").mat().reshape(25, 44, 2)
    ours = np.stack(real_detections.corners_px)
    assert np.max(np.abs(ours - ref)) < 0.1


@pytest.mark.slow
def test_real_opencv5_fit_agrees_with_an_independent_opencv_calibration(real_detections):
    """mrcal LENSMODEL_OPENCV5 == OpenCV's default 5-coefficient model (k1 k2 p1 p2 k3, free
    fx, fy, cx, cy): same model, same corners, two solvers."""
    result = fit_intrinsics(real_detections.corners_px, REAL_BOARD, real_detections.image_size,
                            "opencv5", uncertainty_distance_m=None)
    obj = board_object_points(REAL_BOARD).astype(np.float32)
    rms_cv, K, dist, _, _ = cv2.calibrateCamera(
        [obj] * 25, [c.astype(np.float32) for c in real_detections.corners_px],
        real_detections.image_size, None, None)
    fx, fy, cx, cy = result.intrinsics[:4]
    assert abs(fx / K[0, 0] - 1) < 0.002 and abs(fy / K[1, 1] - 1) < 0.002
    assert abs(cx - K[0, 2]) < 2.0 and abs(cy - K[1, 2]) < 2.0
    assert result.rms_px == pytest.approx(rms_cv, rel=0.05)  # same cost, same optimum
    assert result.rms_px < 0.1 and result.n_points == 1100


@pytest.mark.slow
def test_real_splined_model_fits_at_least_as_well(real_detections):
    result = fit_intrinsics(real_detections.corners_px, REAL_BOARD, real_detections.image_size,
                            "splined", uncertainty_distance_m=3.0, uncertainty_grid_n=(8, 7))
    assert result.lensmodel.startswith("LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=12_Ny=10_")
    assert result.rms_px < 0.07
    assert result.uncertainty.stdev_px.shape == (7, 8)
    assert np.all(np.isfinite(result.uncertainty.stdev_px))


@pytest.mark.slow
def test_real_fit_rejects_gross_outliers_and_takes_partial_views(real_detections):
    """Corrupted points are flagged as outliers; unseen points (NaN, as charuco gives) are skipped."""
    rng = np.random.default_rng(7)
    corners = [c.copy() for c in real_detections.corners_px]
    bad = [(k, int(rng.integers(44))) for k in rng.choice(25, 6, replace=False)]
    for k, i in bad:
        corners[k][i] += rng.choice([-1, 1], 2) * 3.0  # 3 px off in u and v
    for k in (0, 5, 10):
        corners[k][rng.choice(44, 15, replace=False)] = np.nan
    result = fit_intrinsics(corners, REAL_BOARD, (640, 512), "opencv5", uncertainty_distance_m=None)
    assert all(not result.inliers[k][i] for k, i in bad)
    assert len(bad) <= result.n_outliers <= len(bad) + 10 and result.n_points == 1100 - 45
    assert np.all(np.isnan(result.residuals_px[0][np.isnan(corners[0][:, 0])]))
    clean = fit_intrinsics(real_detections.corners_px, REAL_BOARD, (640, 512), "opencv5",
                           uncertainty_distance_m=None)
    assert np.all(np.abs(result.intrinsics[:2] / clean.intrinsics[:2] - 1) < 1e-3)
    assert result.rms_px < 0.1


# --------------------------------------------------------------------------------- simulated data
def _fit_sim(board_kind, cols, rows, spacing, n, seed, **pose):
    sim = SimBoard(board_kind, cols, rows, spacing, margin=0.5)
    images, _, truth_px = render_board_set(TRUTH_CAMERA, sim, n, seed=seed, **pose)
    board = parse_board(f"{board_kind}:{cols}x{rows}", spacing)
    found = [(detect_board(im, board), q) for im, q in zip(images, truth_px)]
    found = [(d, q) for d, q in found if d is not None]
    result = fit_intrinsics([d for d, _ in found], board, TRUTH_CAMERA.image_size, "opencv8",
                            uncertainty_distance_m=None)
    return result, found


@pytest.mark.slow
def test_simulated_circle_grid_recovers_the_opencv8_truth():
    result, found = _fit_sim("acircles", 4, 11, 0.02, 20, seed=1, distance_m=(0.4, 0.6),
                             max_tilt_deg=30)
    assert len(found) >= 16  # strongly foreshortened grids may be missed, and are skipped
    err = np.concatenate([d - q for d, q in found])
    assert np.sqrt(np.mean(np.sum(err**2, 1))) < 0.1  # detection against the renderer's truth
    f_rel = result.intrinsics[:2] / TRUTH_INTRINSICS[:2] - 1
    assert np.all(np.abs(f_rel) < 1e-3), f_rel
    assert np.all(np.abs(result.intrinsics[2:4] - TRUTH_INTRINSICS[2:4]) < 1.0)
    assert result.rms_px < 0.05


@pytest.mark.slow
def test_simulated_chessboard_corners_and_fit():
    """findChessboardCornersSB is about 0.03-0.1 px off the truth on these renders (worse when
    squares are foreshortened), so the fit is checked more loosely than the circle grid."""
    result, found = _fit_sim("chessboard", 7, 5, 0.04, 14, seed=2, distance_m=(0.45, 0.65),
                             max_tilt_deg=25)
    assert len(found) == 14
    per_image = []
    for d, q in found:  # SB may start at either end of a symmetric board: both are rigid views
        e = min((d - q, d[::-1] - q), key=lambda e: np.sum(e**2))
        per_image.append(np.sqrt(np.mean(np.sum(e**2, 1))))
    assert np.median(per_image) < 0.1
    f_rel = result.intrinsics[:2] / TRUTH_INTRINSICS[:2] - 1
    assert np.all(np.abs(f_rel) < 3e-3), f_rel
    assert np.all(np.abs(result.intrinsics[2:4] - TRUTH_INTRINSICS[2:4]) < 1.5)


def test_charuco_detection_gives_corner_ids_and_nan_for_hidden_corners():
    board = parse_board("charuco:7x5", 0.04)
    sq, m = 60, 30
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    cv_board = cv2.aruco.CharucoBoard((7, 5), 0.04, 0.03, d)
    img = cv_board.generateImage((7 * sq + 2 * m, 5 * sq + 2 * m), marginSize=m)
    img = cv2.GaussianBlur(img, (0, 0), 0.8)
    q = detect_board(img, board)
    i, j = np.divmod(np.arange(24), 6)
    expected = np.stack([m + (j + 1) * sq - 0.5, m + (i + 1) * sq - 0.5], -1)
    # the ids put every corner at its place (60 px apart); the pixel-aligned synthetic edges leave
    # OpenCV's subpixel refinement within 0.3 px of the exact corners
    assert np.max(np.abs(q - expected)) < 0.5
    hidden = img.copy()
    hidden[:, m + 4 * sq:] = 255  # the right three columns of squares gone
    qh = detect_board(hidden, board)
    assert qh is not None and np.isnan(qh[:, 0]).sum() >= 6
    seen = ~np.isnan(qh[:, 0])
    assert np.max(np.abs(qh[seen] - expected[seen])) < 0.5


# --------------------------------------------------------------------------- errors and outputs
def test_too_few_usable_images_is_a_clear_error(tmp_path):
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((512, 640), 200, np.uint8))
    with pytest.raises(CeilnavError, match="found in 2 of 3 image"):
        calibrate_intrinsics(REAL_IMAGES[:2] + [str(blank)], REAL_BOARD, jobs=1, progress=False)


@pytest.mark.slow
def test_write_is_atomic_and_refuses_to_overwrite(tmp_path, real_detections):
    result = fit_intrinsics(real_detections.corners_px[:5], REAL_BOARD, (640, 512), "opencv4",
                            uncertainty_distance_m=None)
    out = tmp_path / "cam.cameramodel"
    write_cameramodel(result.model, out)
    with pytest.raises(OutputExistsError):
        write_cameramodel(result.model, out)
    write_cameramodel(result.model, out, force=True)
    assert [p.name for p in tmp_path.iterdir()] == ["cam.cameramodel"]  # no temp file left
    back = mrcal.cameramodel(str(out))
    np.testing.assert_allclose(back.intrinsics()[1], result.intrinsics)


@pytest.mark.slow
def test_report_files(tmp_path, real_detections):
    result = fit_intrinsics(real_detections.corners_px, REAL_BOARD, (640, 512), "opencv5",
                            uncertainty_distance_m=np.inf, uncertainty_grid_n=(8, 7),
                            image_paths=real_detections.paths)
    written = write_report(result, tmp_path / "rep")
    assert sorted(p.name for p in written) == ["report.html", "report.json", "residuals.png",
                                               "uncertainty.png"]
    rep = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert rep["n_images"] == 25 and rep["n_points"] == 1100
    assert rep["rms_px"] == pytest.approx(result.rms_px)
    assert len(rep["per_image"]) == 25 and rep["uncertainty"]["distance_m"] == "inf"
    per = np.array([p["rms_px"] for p in rep["per_image"]])
    assert rep["worst_images"][0]["rms_px"] == pytest.approx(per.max())
    # centre of the image, where the boards were, is better known than its corners
    u = rep["uncertainty"]
    assert u["center_px"] < u["max_px"]
    for name in ("residuals.png", "uncertainty.png"):
        assert (tmp_path / "rep" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(OutputExistsError):
        write_report(result, tmp_path / "rep")


# ------------------------------------------------------------------------------------------ CLI
@pytest.mark.slow
def test_cli_calibrates_real_images_lists_failures_and_guards_outputs(tmp_path):
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    for p in REAL_IMAGES[:8]:
        shutil.copy(p, imgs)
    cv2.imwrite(str(imgs / "right99_blank.png"), np.full((512, 640), 128, np.uint8))
    out = tmp_path / "camera.cameramodel"
    args = ["intrinsics", "--images", str(imgs / "right*"), "--board", "acircles:4x11",
            "--square", "0.02", "--model", "opencv5", "-o", str(out), "--report",
            str(tmp_path / "rep")]
    runner = CliRunner()
    res = runner.invoke(calib_main, args)
    assert res.exit_code == 0, res.output
    assert "board not found in 1: right99_blank.png" in res.output
    assert "RMS reprojection error" in res.output and out.exists()
    assert (tmp_path / "rep" / "report.json").exists()
    again = runner.invoke(calib_main, args)
    assert again.exit_code == 2 and "already exists; pass --force" in again.output
    assert len(again.output.strip().splitlines()) == 1
    assert runner.invoke(calib_main, args + ["--force"]).exit_code == 0


@pytest.mark.slow
@pytest.mark.parametrize("extra, message", [
    (["--images", "/nonexistent/*.png"], "no file matches"),
    (["--images", str(DATA / "right0[1-2].jpg")], "need at least 3"),
    (["--images", str(DATA / "*.jpg"), "--model", "fisheye"], "lens model 'fisheye'"),
])
def test_cli_errors_are_one_line(tmp_path, extra, message):
    args = ["intrinsics", "--board", "acircles:4x11", "--square", "0.02",
            "-o", str(tmp_path / "c.cameramodel"), *extra]
    res = CliRunner().invoke(calib_main, args)
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and message in lines[0], res.output
