"""Robot recordings as drives: ROS 1 bags, ROS 2 bags (sqlite3, MCAP) and bare MCAP files, written
with rosbags' own writers from a rendered simulated drive, read by every command as the drive
folder they came from.

The drive: 40 frames of the simulated building at 1 fps, rendered at 320 x 240 (the scenario's
camera at half resolution). What is compared: ``survey detect`` from each recording against the
folder (the same detections, bit for bit), ``survey solve`` and ``localize`` (the same map and
poses to 1e-9), the image conversions against OpenCV's own, and the topic choice. A public
recording nobody on this project made is read end to end when it is present (docs/interop.md).
"""

from __future__ import annotations

import dataclasses
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from ceilnav.errors import FormatError
from ceilnav.formats import read_calib, read_detections, read_drive, read_map, read_poses
from ceilnav.formats.recording import RecordingDrive, is_recording
from ceilnav.formats.ros_image import raw_to_grey
from ceilnav.model.camera import Camera
from ceilnav.sim.recording import write_recording
from ceilnav.sim.scenarios import build_scenario, write_scenario
from cli.localize_cmd import main as localize_main
from cli.survey_cmd import main as survey_main

DETECTOR = "sample_configs/detector.yaml"
N_FRAMES = 40


def _small(scn):
    """The scenario's first N_FRAMES frames, seen by its camera at half resolution."""
    c = scn.camera
    intr = np.array(c.intrinsics, float)
    intr[:4] /= 2
    cam = Camera(c.lensmodel, intr, (320, 240), mirrored=c.mirrored, mount=c.mount, h_m=c.h_m)
    n = N_FRAMES
    return dataclasses.replace(scn, camera=cam, t=scn.t[:n], truth=scn.truth[:n],
                               odometry=scn.odometry[:n])


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """(root, folder drive, calib.yaml, the folder's detections CSV)."""
    root = tmp_path_factory.mktemp("recordings")
    scn = _small(build_scenario("building", seed=3, fps=1.0))
    write_scenario(scn, root / "sim", seed=3, jobs=1)
    folder, calib = root / "sim" / "drive", root / "sim" / "truth" / "calib.yaml"
    det = root / "folder-det.csv"
    _detect(folder, calib, det)
    return root, folder, calib, det


def _run(main, args):
    r = CliRunner().invoke(main, [str(a) for a in args])
    assert r.exit_code == 0, (r.output, r.exc_info)
    return r


def _detect(drive, calib, out, jobs=1, extra=()):
    return _run(survey_main, ["detect", "--drive", drive, "--calib", calib, "--detector-config", DETECTOR,
                              "--jobs", jobs, "-o", out, *extra])


def _same_rows(a, b):
    """Two detections CSVs hold the same rows, bit for bit."""
    assert a.read_text() == b.read_text()


# (storage, images, odometry, what is read: the bag folder or its .mcap/.db3 file)
KINDS = {
    "ros1-compressed": ("ros1", "compressed", "odom", "bag"),
    "ros1-mono8-tf": ("ros1", "mono8", "tf", "bag"),
    "ros2-sqlite3-mono8": ("sqlite3", "mono8", "odom", "folder"),
    "ros2-sqlite3-compressed-file": ("sqlite3", "compressed", "odom", "file"),
    "ros2-mcap-compressed": ("mcap", "compressed", "odom", "folder"),
    "mcap-file-bgr8-tf": ("mcap", "bgr8", "tf", "file"),
}


def _recording(sim, kind, **kw):
    root, folder, _, _ = sim
    storage, images, odometry, what = KINDS[kind]
    out = root / f"rec-{kind}-{len(kw)}"
    if not out.exists() and not out.with_suffix(".bag").exists():
        write_recording(read_drive(folder), out, storage, images, odometry, stamp0_ns=0, **kw)
    if storage == "ros1":
        return out.with_suffix(".bag")
    if what == "file":
        return next(p for p in out.iterdir() if p.suffix in (".mcap", ".db3"))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("kind", list(KINDS))
def test_survey_detect_from_a_recording_equals_the_folder(sim, kind, tmp_path):
    root, folder, calib, det = sim
    rec = _recording(sim, kind)
    assert is_recording(rec)
    out = tmp_path / "det.csv"
    _detect(rec, calib, out)
    _same_rows(out, det)
    assert len(read_detections(out)) > 5 * N_FRAMES  # crosses were found, not an empty match


@pytest.mark.slow
def test_frames_stream_into_spawned_workers(sim, tmp_path):
    """Two worker processes, each reading its own chunks from the MCAP: the same rows."""
    _, _, calib, det = sim
    rec = _recording(sim, "ros2-mcap-compressed")
    out = tmp_path / "det.csv"
    _detect(rec, calib, out, jobs=2, extra=["--debug-dir", tmp_path / "drawn"])
    _same_rows(out, det)
    assert len(list((tmp_path / "drawn").glob("frame_*.png"))) == N_FRAMES


@pytest.mark.slow
def test_recording_drive_matches_the_folder(sim):
    """Times, odometry (from Odometry or tf) and every decoded frame, against the folder."""
    _, folder, _, _ = sim
    ref = read_drive(folder)
    for kind in ("ros1-mono8-tf", "ros2-sqlite3-compressed-file", "mcap-file-bgr8-tf"):
        drive = read_drive(_recording(sim, kind))
        assert isinstance(drive, RecordingDrive)
        np.testing.assert_array_equal(drive.frame_times, ref.frame_times)
        np.testing.assert_allclose(drive.odometry, ref.odometry, rtol=0, atol=1e-12)
        for i, img in drive.load_images([0, 7, 8, 39]):
            np.testing.assert_array_equal(img, ref.load_image(i))
        assert drive.image_sizes.tolist() == [[320, 240]] * N_FRAMES


@pytest.mark.slow
def test_survey_and_localization_from_a_recording_equal_the_folder(sim, tmp_path):
    """survey solve and localize (on the detections, which the tests above show to be the
    folder's) with the recording's odometry give the folder's map to 1e-9 m and its poses to
    1e-9."""
    root, folder, calib, det = sim
    rec = _recording(sim, "ros2-mcap-compressed")
    maps = {}
    for name, drive in (("folder", folder), ("rec", rec)):
        m = tmp_path / f"{name}-map.yaml"
        _run(survey_main, ["solve", "--drive", drive, "--calib", calib, "--detections", det,
                           "-o", m])
        maps[name] = read_map(m)
    a, b = maps["folder"], maps["rec"]
    assert len(a) == len(b) >= 8
    np.testing.assert_allclose(b.xyt[:, :2], a.xyt[:, :2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.xyt[:, 2], a.xyt[:, 2], rtol=0, atol=1e-9)
    truth_map = root / "sim" / "truth" / "map.yaml"
    poses = {}
    for name, drive in (("folder", folder), ("rec", rec)):
        p = tmp_path / f"{name}-poses.csv"
        _run(localize_main, ["--drive", drive, "--calib", calib, "--map", truth_map,
                             "--detections", det, "-o", p])
        poses[name] = read_poses(p)
    pa, pb = poses["folder"], poses["rec"]
    assert list(pa.status) == list(pb.status) and list(pa.status).count("ok") > N_FRAMES // 2
    np.testing.assert_array_equal(pa.t, pb.t)
    np.testing.assert_allclose(pb.xyt, pa.xyt, rtol=0, atol=1e-9)


@pytest.mark.slow
def test_epoch_stamps_keep_microseconds_in_the_csv(sim, tmp_path):
    """Epoch header stamps (1.7e9 s) with 123456789 ns in them: the detections CSV has each
    frame's stamp to better than a microsecond."""
    root, folder, calib, det = sim
    stamp0 = 1_700_000_000_123_456_789
    rec = write_recording(read_drive(folder), tmp_path / "epoch", "mcap", "compressed",
                          stamp0_ns=stamp0, frames=range(6))
    out = tmp_path / "det.csv"
    _detect(rec, calib, out)
    t = np.unique(read_detections(out).t)
    want = (stamp0 + np.arange(6) * 10**9) / 1e9
    assert len(t) == 6
    assert np.max(np.abs(t - want)) < 1e-6


@pytest.mark.slow
def test_the_image_topic_is_chosen_or_the_choice_is_listed(sim, tmp_path):
    """With a second camera and an IMU in the bag, reading without --image-topic lists the
    image topics with their types and counts; --image-topic picks one."""
    root, folder, calib, det = sim
    rec = write_recording(read_drive(folder), tmp_path / "busy", "mcap", "compressed",
                          stamp0_ns=0, extra_topics=True)
    with pytest.raises(FormatError) as e:
        read_drive(rec)
    msg = str(e.value)
    assert "/camera/image_raw/compressed (sensor_msgs/msg/CompressedImage, 40)" in msg
    assert "/rear_camera/image_raw/compressed (sensor_msgs/msg/CompressedImage, 5)" in msg
    assert "--image-topic" in msg and "\n" not in msg
    out = tmp_path / "det.csv"
    _detect(rec, calib, out, extra=["--image-topic", "/camera/image_raw/compressed"])
    _same_rows(out, det)
    with pytest.raises(FormatError, match="/imu: expected a topic of type sensor_msgs/Image or "
                                          "sensor_msgs/CompressedImage"):
        read_drive(rec, image_topic="/imu")


@pytest.mark.slow
def test_camera_info_topic_gives_the_lens(sim, tmp_path):
    """calib ceiling --intrinsics camera_info (or the topic's name): the lens of the
    recording's CameraInfo, bit for bit the calibration's (ROS 1 and ROS 2 field names)."""
    from cli.calib_cmd import _read_intrinsics

    _, folder, calib, _ = sim
    cam = read_calib(calib).camera
    for storage in ("ros1", "mcap"):
        rec = write_recording(read_drive(folder), tmp_path / f"info-{storage}", storage,
                              "compressed", frames=range(3), camera_info=cam)
        drive = read_drive(rec)
        for name in ("camera_info", "/camera/camera_info"):
            lens = _read_intrinsics(name, drive)
            n = len(lens.intrinsics)  # the smallest OpenCV lens of the same projection
            assert lens.lensmodel == {8: "LENSMODEL_OPENCV4", 9: "LENSMODEL_OPENCV5"}[n]
            np.testing.assert_array_equal(lens.intrinsics, cam.intrinsics[:n])
            assert not np.any(cam.intrinsics[n:])
            assert tuple(lens.image_size) == (320, 240)


# --------------------------------------------------------------------- image conversions
def test_raw_encodings_convert_as_opencv_does():
    rng = np.random.default_rng(0)
    bgr = rng.integers(0, 256, (6, 5, 3), dtype=np.uint8)
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    pad = 3  # rows padded beyond width * channels

    def rows(a, ch):
        a = a.reshape(a.shape[0], -1)
        return np.pad(a, ((0, 0), (0, pad))).reshape(-1), a.shape[1] + pad

    data, step = rows(bgr, 3)
    np.testing.assert_array_equal(raw_to_grey("bgr8", 6, 5, step, False, data), grey)
    data, step = rows(bgr[:, :, ::-1].copy(), 3)
    np.testing.assert_array_equal(raw_to_grey("rgb8", 6, 5, step, False, data), grey)
    # mono16: what cv2.imread gives for the same 16-bit PNG
    v16 = rng.integers(0, 65536, (6, 5), dtype=np.uint16)
    want = cv2.imdecode(cv2.imencode(".png", v16)[1], cv2.IMREAD_GRAYSCALE)
    np.testing.assert_array_equal(raw_to_grey("mono16", 6, 5, 10, False,
                                              v16.astype("<u2").tobytes()), want)
    np.testing.assert_array_equal(raw_to_grey("mono16", 6, 5, 10, True,
                                              v16.astype(">u2").tobytes()), want)


@pytest.mark.parametrize("pattern", ["rggb", "bggr", "gbrg", "grbg"])
def test_bayer_patterns_are_named_as_ros_names_them(pattern):
    """A mosaic of a flat colour (R, G, B) = (200, 100, 30) in ROS's pattern ``pattern`` (the
    colours of the 2 x 2 cell, row by row) comes back as that colour's grey."""
    value = {"r": 200, "g": 100, "b": 30}
    cell = np.array([[value[pattern[0]], value[pattern[1]]],
                     [value[pattern[2]], value[pattern[3]]]], np.uint8)
    mosaic = np.tile(cell, (8, 8))  # (16, 16)
    grey = raw_to_grey(f"bayer_{pattern}8", 16, 16, 16, False, mosaic.tobytes())
    want = cv2.cvtColor(np.array([[[30, 100, 200]]], np.uint8), cv2.COLOR_BGR2GRAY)[0, 0]
    assert np.all(np.abs(grey[2:-2, 2:-2].astype(int) - int(want)) <= 1), grey[4, 4]


# --------------------------------------------------------------------- a public recording
# A recording nobody on this project made (docs/interop.md says which and what it showed):
# given by CEILNAV_PUBLIC_BAG, or at tests/data/public-recording/ when fetched there.
PUBLIC = Path(os.environ.get("CEILNAV_PUBLIC_BAG",
                             Path(__file__).parent / "data" / "public-recording" / "sample.bag"))


@pytest.mark.skipif(not PUBLIC.exists(), reason=f"no public recording at {PUBLIC}")
def test_a_public_recording_reads_end_to_end(tmp_path):
    from ceilnav.detect.config import DetectorConfig
    from ceilnav.detect.drive import detect_drive

    drive = read_drive(PUBLIC)
    assert len(drive) > 0 and np.all(np.diff(drive.frame_times) > 0)
    odo = drive.odometry_at(np.clip(drive.frame_times, drive.odometry[0, 0],
                                    drive.odometry[-1, 0]))
    assert np.all(np.isfinite(odo))
    img = drive.load_image(len(drive) - 1)
    assert img.dtype == np.uint8 and img.shape == tuple(drive.image_sizes[-1][::-1])
    det = detect_drive(drive, None, DetectorConfig(), jobs=1)
    assert np.all(np.isin(det.t, drive.frame_times))
