"""`calib ceiling` and `calib check` on simulated calibration drives, against the simulator's truth.

Detection-level simulation (ceilnav.sim.detections) through the one camera model, 16 known
crosses about 1.2 m apart around the bay, the commissioning drive ``calibration_bay`` (rotations
in place and straight legs), odometry drawn from the core noise model with a 1 % scale error.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import mrcal
import numpy as np
import pytest
from click.testing import CliRunner

from calib.ceiling import calibrate_ceiling, write_calibration
from calib.ceiling.output import to_calibration
from ceilnav.sim.bay import SIGMA_PX, errors, simulate_bay
from calib.check import check_calibration
from ceilnav.model.angles import wrap_pi
from ceilnav.model.camera import Mount
from ceilnav.formats import read_calib, write_detections, write_drive, write_map
from ceilnav.formats.atomic import atomic_write_bytes
from cli.calib_cmd import main as calib_main


@pytest.fixture(scope="module")
def with_intrinsics():
    runs = []
    for seed in range(6):  # odd seeds: a mirrored (flipped) image
        sim = simulate_bay(seed, mirrored=seed % 2 == 1)
        runs.append((sim, calibrate_ceiling(sim.drive, sim.known_map, sim.detections,
                                            intrinsics=sim.lens)))
    return runs


@pytest.mark.slow
def test_accuracy_with_intrinsics_over_seeds(with_intrinsics):
    for sim, cal in with_intrinsics:
        cam = sim.camera
        e = errors(cal, sim)
        assert cal.mirrored == cam.mirrored
        assert cal.mirror_cost_ratio > 5
        assert abs(e["k_px_per_m"][0]) / cam.k_px_per_m < 5e-4
        assert abs(e["h_m"][0]) / cam.h_m < 2e-3
        assert np.hypot(e["mount.x"][0], e["mount.y"][0]) < 0.002
        assert abs(np.degrees(e["mount.theta"][0])) < 0.05
        assert abs(e["odometry_scale"][0]) < 0.01
        assert not cal.not_observable
        assert abs(cal.sigma_px / SIGMA_PX - 1) < 0.15  # the noise, estimated from residuals


@pytest.mark.slow
def test_sigmas_match_the_actual_errors(with_intrinsics):
    z = np.array([err / sig for sim, cal in with_intrinsics
                  for err, sig in errors(cal, sim).values()])
    rms = float(np.sqrt(np.mean(z ** 2)))
    assert len(z) >= 40
    assert 0.55 < rms < 1.6, rms  # normalised errors: RMS 1 when the sigmas are honest
    assert np.max(np.abs(z)) < 4.5


@pytest.mark.slow
def test_without_intrinsics_only_k_and_the_effective_mount():
    for seed, mirrored in ((10, False), (11, True)):
        sim = simulate_bay(seed, mirrored, lens="pinhole")
        cam = sim.camera
        cal = calibrate_ceiling(sim.drive, sim.known_map, sim.detections, image_size=(640, 480))
        assert cal.mirrored == mirrored
        assert abs(cal.k_px_per_m / cam.k_px_per_m - 1) < 5e-4
        assert cal.f_px is None and cal.h_m is None
        for name in ("f_px", "h_m", "cx", "cy"):
            assert name in cal.not_observable and cal.sigmas[name] is None
        assert "--intrinsics" in cal.not_observable["f_px"]
        # the true principal point is the image centre here, so the mount is the true one
        assert np.hypot(cal.camera.mount.x - cam.mount.x, cal.camera.mount.y - cam.mount.y) < 0.002
        calib = to_calibration(cal)
        assert calib.h_m is None and calib.f_px is None


@pytest.mark.slow
def test_calib_yaml_says_null_and_why(tmp_path):
    sim = simulate_bay(12, lens="pinhole")
    cam, known = sim.camera, sim.known_map
    cal = calibrate_ceiling(sim.drive, known, sim.detections, image_size=(640, 480))
    write_calibration(tmp_path / "calib.yaml", cal)
    back = read_calib(tmp_path / "calib.yaml")
    assert back.h_m is None and back.f_px is None
    assert back.k_px_per_m == pytest.approx(cal.k_px_per_m, rel=1e-12)
    assert back.sigmas["f_px"] is None and back.sigmas["h_m"] is None
    assert "heights" in back.extra["not_observable"]["f_px"]
    # every pixel of the written calibration is right although f and h are nominal
    q1, _ = back.camera.project(np.zeros(3), known.xyt)
    q0, _ = cam.project(np.zeros(3), known.xyt)
    assert np.max(np.abs(q1 - q0)) < 0.5


@pytest.mark.slow
def test_no_rotation_in_place_leaves_the_mount_offset_undetermined():
    sim = simulate_bay(13, path="line")
    cam = sim.camera
    cal = calibrate_ceiling(sim.drive, sim.known_map, sim.detections, intrinsics=sim.lens)
    for name in ("mount.x", "mount.y"):
        assert name in cal.not_observable and cal.sigmas[name] is None
        assert "rotat" in cal.not_observable[name]
    assert "mount.theta" not in cal.not_observable  # straight driving gives the yaw
    assert cal.sigmas["mount.theta"] is not None
    assert abs(np.degrees(wrap_pi(cal.camera.mount.theta - cam.mount.theta))) < 0.05
    assert abs(cal.k_px_per_m / cam.k_px_per_m - 1) < 5e-4


@pytest.mark.slow
def test_two_ceiling_heights_separate_f_h_and_the_principal_point():
    sim = simulate_bay(15, two_heights=True)
    cal = calibrate_ceiling(sim.drive, sim.known_map, sim.detections, image_size=(640, 480))
    assert not cal.not_observable
    e = errors(cal, sim)
    assert abs(e["f_px"][0]) / sim.camera.focal_px < 2e-3
    assert abs(e["cx"][0]) < 1.0 and abs(e["cy"][0]) < 1.0
    assert abs(e["mount.z"][0]) < 0.005
    assert np.hypot(e["mount.x"][0], e["mount.y"][0]) < 0.002
    assert all(abs(err / sig) < 4.5 for err, sig in e.values())


@pytest.mark.slow
def test_check_tells_a_good_calibration_from_a_bad_one():
    sim = simulate_bay(14)
    drive, known, det = sim.drive, sim.known_map, sim.detections
    cal = calibrate_ceiling(drive, known, det, intrinsics=sim.lens)
    good = to_calibration(cal)
    res = check_calibration(drive, good, known, det)
    assert res.share_ok > 0.97 and res.jumps == 0
    assert res.rms_px < 2.0 * SIGMA_PX
    assert res.nees_mean < 3.5
    bad = to_calibration(cal)
    m = bad.camera.mount
    bad.camera = dataclasses.replace(bad.camera, mount=Mount(m.x + 0.01, m.y, m.theta + 0.005, m.z))
    worse = check_calibration(drive, bad, known, det)
    assert worse.nees_mean > 10 * res.nees_mean


# ------------------------------------------------------------------------------------- the CLI
def write_files(folder: Path, seed: int = 20):
    sim = simulate_bay(seed)
    cam, known, drive, det = sim.camera, sim.known_map, sim.drive, sim.detections
    folder.mkdir(parents=True, exist_ok=True)
    drive_dir = folder / "drive"
    drive_dir.mkdir()
    _, png = cv2.imencode(".png", np.full((4, 4), 255, np.uint8))
    names = [f"img/{i:05d}.png" for i in range(len(drive.frame_times))]
    (drive_dir / "img").mkdir()
    for n in names:
        atomic_write_bytes(drive_dir / n, png.tobytes())
    write_drive(drive_dir, drive.frame_times, names, drive.odometry)
    write_map(folder / "bay.yaml", known)
    write_detections(folder / "det.csv", det)
    mrcal.cameramodel(intrinsics=(cam.lensmodel, cam.intrinsics),
                      imagersize=cam.image_size).write(str(folder / "camera.cameramodel"))
    return cam


@pytest.mark.slow
def test_cli_ceiling_then_check(tmp_path):
    cam = write_files(tmp_path)
    d = str(tmp_path)
    args = ["ceiling", "--drive", f"{d}/drive", "--map", f"{d}/bay.yaml", "--intrinsics",
            f"{d}/camera.cameramodel", "--detections", f"{d}/det.csv", "-o", f"{d}/calib.yaml",
            "--report", f"{d}/report"]
    r = CliRunner().invoke(calib_main, args)
    assert r.exit_code == 0, r.output
    assert "mount.theta" in r.output and "reprojection RMS" in r.output
    back = read_calib(tmp_path / "calib.yaml")
    assert back.camera.mirrored == cam.mirrored
    assert abs(back.k_px_per_m / cam.k_px_per_m - 1) < 5e-4
    assert back.sigmas["mount.x"] > 0
    for name in ("report.md", "report.json", "residuals.png", "trajectory.png"):
        assert (tmp_path / "report" / name).stat().st_size > 100
    # an existing output is refused without --force, with one line, before any work
    r = CliRunner().invoke(calib_main, args)
    assert r.exit_code == 2 and "--force" in r.output and r.output.count("\n") == 1
    r = CliRunner().invoke(calib_main, args + ["--force"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(calib_main, ["check", "--drive", f"{d}/drive", "--calib",
                                        f"{d}/calib.yaml", "--map", f"{d}/bay.yaml",
                                        "--detections", f"{d}/det.csv"])
    assert r.exit_code == 0, r.output
    assert "reprojection RMS" in r.output and "NEES" in r.output


@pytest.mark.slow
@pytest.mark.parametrize("change, expect", [
    (lambda d: ["--image-size", "640by480"], "--image-size"),
    (lambda d: ["--map", f"{d}/missing.yaml"], "missing.yaml"),
    (lambda d: ["--intrinsics", f"{d}/det.csv"], "cameramodel"),
    (lambda d: ["--detections", f"{d}/bay.yaml"], "bay.yaml"),
])
def test_cli_bad_input_is_one_line(tmp_path, change, expect):
    write_files(tmp_path, seed=21)
    d = str(tmp_path)
    base = {"--drive": f"{d}/drive", "--map": f"{d}/bay.yaml", "--detections": f"{d}/det.csv",
            "-o": f"{d}/calib.yaml"}
    extra = change(d)
    base.update(dict(zip(extra[::2], extra[1::2])))
    args = ["ceiling"] + [x for kv in base.items() for x in kv]
    r = CliRunner().invoke(calib_main, args)
    assert r.exit_code == 2, r.output
    assert r.output.startswith("error:") and r.output.count("\n") == 1 and expect in r.output
    assert "Traceback" not in r.output and not (tmp_path / "calib.yaml").exists()


def test_cli_drive_without_odometry_is_one_line(tmp_path):
    write_files(tmp_path, seed=22)
    (tmp_path / "drive" / "odometry.csv").unlink()
    d = str(tmp_path)
    r = CliRunner().invoke(calib_main, ["ceiling", "--drive", f"{d}/drive", "--map",
                                        f"{d}/bay.yaml", "--detections", f"{d}/det.csv",
                                        "--image-size", "640x480", "-o", f"{d}/calib.yaml"])
    assert r.exit_code == 2 and "odometry" in r.output and r.output.count("\n") == 1


@pytest.mark.slow
def test_cli_without_detections_runs_the_detector_or_asks_for_them(tmp_path):
    # the placeholder images hold no crosses: the detector (when it exists) finds none
    write_files(tmp_path, seed=23)
    d = str(tmp_path)
    r = CliRunner().invoke(calib_main, ["ceiling", "--drive", f"{d}/drive", "--map",
                                        f"{d}/bay.yaml", "-o", f"{d}/calib.yaml"])
    assert r.exit_code == 2 and "--detections" in r.output and r.output.count("\n") == 1
