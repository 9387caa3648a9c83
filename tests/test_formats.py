"""ceilnav.formats: round trips, every validation rule, atomic writes, and fuzzed readers."""

from __future__ import annotations

import os
import random
import textwrap
from pathlib import Path

import cv2
import mrcal
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ceilnav.model.angles import QUARTER, wrap_pi
from ceilnav.model.camera import Camera, Mount
from ceilnav.errors import CeilnavError, FormatError, OutputExistsError
from ceilnav.formats import (Calibration, Detections, Map, Poses, atomic_write_bytes,
                             atomic_write_text, read_calib, read_detections, read_drive, read_map,
                             read_poses, write_calib, write_detections, write_drive, write_map,
                             write_poses)
from ceilnav.model.seed import image_from_world

FUZZ_EXAMPLES = 2000  # per fuzz test (issue #6: several thousand per reader); raise for a soak

RNG_SEED = 20261214


def rng():
    return np.random.default_rng(RNG_SEED)


def same_bits(a, b) -> bool:
    """Bitwise equality of float arrays (NaN == NaN, -0.0 != 0.0)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return a.shape == b.shape and np.array_equal(a.view(np.uint64), b.view(np.uint64))


def expect_error(fn, *parts, cls=FormatError):
    """Call fn, expect cls, and check the message contains every part."""
    with pytest.raises(cls) as info:
        fn()
    msg = str(info.value)
    for part in parts:
        assert part in msg, f"{part!r} not in {msg!r}"
    return msg


def put(path: Path, text: str) -> Path:
    path.write_text(textwrap.dedent(text))
    return path


# ============================================================================== atomic writing
def test_atomic_write_leaves_no_temp_and_refuses_overwrite(tmp_path):
    p = tmp_path / "sub" / "out.txt"
    atomic_write_text(p, "one\n")
    assert p.read_text() == "one\n"
    assert sorted(os.listdir(p.parent)) == ["out.txt"]
    expect_error(lambda: atomic_write_text(p, "two\n"), "out.txt", "--force",
                 cls=OutputExistsError)
    assert p.read_text() == "one\n"
    atomic_write_bytes(p, b"three\n", force=True)
    assert p.read_bytes() == b"three\n"
    assert sorted(os.listdir(p.parent)) == ["out.txt"]


def test_atomic_write_gives_the_mode_open_would(tmp_path):
    import os
    import stat

    mask = os.umask(0o027)
    try:
        atomic_write_text(tmp_path / "a.txt", "x\n")
    finally:
        os.umask(mask)
    assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == 0o640  # not mkstemp's 0600


def test_atomic_write_failure_keeps_old_file_and_no_temp(tmp_path, monkeypatch):
    p = tmp_path / "out.txt"
    p.write_text("old")

    def boom(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", boom)
    expect_error(lambda: atomic_write_text(p, "new", force=True), "out.txt", "No space",
                 cls=CeilnavError)
    assert p.read_text() == "old"
    assert os.listdir(tmp_path) == ["out.txt"]


def test_atomic_write_onto_a_directory_is_an_error(tmp_path):
    expect_error(lambda: atomic_write_text(tmp_path, "x", force=True), str(tmp_path),
                 "directory", cls=CeilnavError)


def test_every_writer_refuses_to_overwrite(tmp_path):
    m = Map.from_arrays(np.zeros((1, 3)))
    write_map(tmp_path / "m.yaml", m)
    expect_error(lambda: write_map(tmp_path / "m.yaml", m), "m.yaml", cls=OutputExistsError)
    write_map(tmp_path / "m.yaml", m, force=True)
    det = Detections(t=[0.0], uv=[[1.0, 2.0]], theta=[0.5])
    write_detections(tmp_path / "d.csv", det)
    expect_error(lambda: write_detections(tmp_path / "d.csv", det), "d.csv",
                 cls=OutputExistsError)
    poses = Poses.lost_like([0.0])
    write_poses(tmp_path / "p.csv", poses)
    expect_error(lambda: write_poses(tmp_path / "p.csv", poses), "p.csv", cls=OutputExistsError)
    cam = Camera.pinhole(500.0, 320.0, 240.0, (640, 480), h_m=2.0)
    write_calib(tmp_path / "c.yaml", cam)
    expect_error(lambda: write_calib(tmp_path / "c.yaml", cam), "c.yaml", cls=OutputExistsError)
    (tmp_path / "a.png").write_bytes(b"")
    write_drive(tmp_path, [0.0], ["a.png"])
    expect_error(lambda: write_drive(tmp_path, [0.0], ["a.png"]), "frames.csv",
                 cls=OutputExistsError)
    assert not [n for n in os.listdir(tmp_path) if n.endswith(".tmp")]


# ============================================================================== drive folder
def make_drive(folder: Path, n=6, odometry=True):
    """A drive whose robot moves at constant velocity; returns (times, names, truth function)."""
    r = rng()
    folder.mkdir(parents=True, exist_ok=True)
    t = np.cumsum(r.uniform(0.05, 0.15, n))
    names = []
    for i in range(n):
        name = f"img/{i:04d}.{'png' if i % 2 else 'jpg'}"
        (folder / "img").mkdir(exist_ok=True)
        img = r.integers(0, 256, (24, 32, 3 if i % 3 else 1), dtype=np.uint8)
        assert cv2.imwrite(str(folder / name), img)
        names.append(name)
    v, w, p0 = np.array([0.3, -0.1]), 2.0, np.array([1.0, 2.0, 2.9])

    def truth(tt):
        tt = np.asarray(tt, float)
        xy = p0[:2] + v * tt[:, None]
        return np.column_stack([xy, wrap_pi(p0[2] + w * tt)])

    odo = None
    if odometry:
        to = np.arange(0.0, t[-1] + 0.02, 0.02)  # 50 Hz, covering every frame
        odo = np.column_stack([to, truth(to)])
    return t, names, odo, truth


def test_drive_round_trip_and_odometry_interpolation(tmp_path):
    t, names, odo, truth = make_drive(tmp_path)
    write_drive(tmp_path, t, names, odometry=odo)
    d = read_drive(tmp_path)
    assert same_bits(d.frame_times, t) and same_bits(d.odometry, odo)
    assert d.image_paths == [tmp_path / n for n in names] and len(d) == len(t)
    # constant velocity: linear interpolation is exact; the heading crosses +-pi on the way
    got = d.odometry_at(t)
    want = truth(t)
    assert got.shape == (len(t), 3)
    np.testing.assert_allclose(got[:, :2], want[:, :2], atol=1e-12)
    assert np.all(np.abs(wrap_pi(got[:, 2] - want[:, 2])) < 1e-9)
    assert np.all((got[:, 2] >= -np.pi) & (got[:, 2] < np.pi))
    # a heading sample pair straddling pi interpolates through pi, not through 0
    i = int(np.flatnonzero(np.abs(np.diff(odo[:, 3])) > np.pi)[0])
    tm = 0.5 * (odo[i, 0] + odo[i + 1, 0])
    assert abs(wrap_pi(d.odometry_at(tm)[0, 2] - truth([tm])[0, 2])) < 1e-9
    expect_error(lambda: d.odometry_at([odo[-1, 0] + 0.5]), "odometry.csv", "t:", "span")
    d.odometry_at([odo[-1, 0] + 1e-4])  # within the tolerance


def test_drive_images_load_grey(tmp_path):
    t, names, _, _ = make_drive(tmp_path, odometry=False)
    write_drive(tmp_path, t, names)
    d = read_drive(tmp_path)
    assert d.odometry is None
    expect_error(lambda: d.odometry_at([0.1]), "odometry.csv", cls=CeilnavError)
    colour = np.zeros((10, 12, 3), np.uint8)
    colour[:] = (255, 255, 255)
    cv2.imwrite(str(tmp_path / names[1]), colour)
    img = d.load_image(1)
    assert img.dtype == np.uint8 and img.shape == (10, 12) and np.all(img == 255)
    (tmp_path / names[2]).write_bytes(b"not an image")
    expect_error(lambda: d.load_image(2), names[2], "decode")


def test_write_drive_with_force_drops_stale_odometry(tmp_path):
    t, names, odo, _ = make_drive(tmp_path)
    write_drive(tmp_path, t, names, odometry=odo)
    write_drive(tmp_path, t, names, force=True)
    assert read_drive(tmp_path).odometry is None


@pytest.mark.parametrize("frames, parts", [
    ("", ["frames.csv", "empty file"]),
    ("t,img\n0.0,a.png\n", ["frames.csv", "header", "missing: image"]),
    ("t,image\n", ["frames.csv", "at least 1"]),
    ("t,image\n0.0,a.png\nabc,b.png\n", ["frames.csv", "line 3, t", "'abc'"]),
    ("t,image\n0.0,a.png\nnan,b.png\n", ["frames.csv", "line 3, t", "finite", "'nan'"]),
    ("t,image\n0.0,a.png\ninf,b.png\n", ["frames.csv", "line 3, t", "finite"]),
    ("t,image\n0.5,a.png\n0.5,b.png\n", ["frames.csv", "line 3, t", "duplicate", "line 2"]),
    ("t,image\n0.5,a.png\n0.25,b.png\n", ["frames.csv", "line 3, t", "strictly increasing"]),
    ("t,image\n0.0,a.png\n0.1,missing.png\n", ["frames.csv", "line 3, image", "missing.png"]),
    ("t,image\n0.0,a.png\n0.1,\n", ["frames.csv", "line 3, image", "empty"]),
    ("t,image\n0.0,/etc/passwd\n", ["frames.csv", "line 2, image", "relative"]),
    ("t,image\n0.0,a.png,3\n", ["frames.csv", "line 2", "2 fields"]),
    ("t,t,image\n0.0,0.0,a.png\n", ["frames.csv", "header", "unique"]),
    ("t,image\n0.0,sub\n", ["frames.csv", "line 2, image", "directory"]),
])
def test_drive_frames_validation(tmp_path, frames, parts):
    (tmp_path / "a.png").write_bytes(b"")
    (tmp_path / "b.png").write_bytes(b"")
    (tmp_path / "sub").mkdir()
    (tmp_path / "frames.csv").write_text(frames)
    expect_error(lambda: read_drive(tmp_path), *parts)


@pytest.mark.parametrize("odometry, parts", [
    ("", ["odometry.csv", "empty file"]),
    ("t,x,y\n0,0,0\n", ["odometry.csv", "header", "missing: theta"]),
    ("t,x,y,theta\n", ["odometry.csv", "at least 1"]),
    ("t,x,y,theta\n0,0,0,0\n1,0,x,0\n", ["odometry.csv", "line 3, y", "'x'"]),
    ("t,x,y,theta\n0,0,0,0\n0,1,0,0\n", ["odometry.csv", "line 3, t", "duplicate"]),
])
def test_drive_odometry_validation(tmp_path, odometry, parts):
    (tmp_path / "a.png").write_bytes(b"")
    (tmp_path / "frames.csv").write_text("t,image\n0.0,a.png\n")
    (tmp_path / "odometry.csv").write_text(odometry)
    expect_error(lambda: read_drive(tmp_path), *parts)


def test_drive_folder_missing_or_file(tmp_path):
    expect_error(lambda: read_drive(tmp_path / "nope"), "nope", "no such folder")
    expect_error(lambda: read_drive(tmp_path), "frames.csv", "no such file")
    (tmp_path / "f").write_text("")
    expect_error(lambda: read_drive(tmp_path / "f"), "drive folder")


def test_drive_accepts_extra_columns_crlf_and_bom(tmp_path):
    (tmp_path / "a b.png").write_bytes(b"")
    (tmp_path / "frames.csv").write_bytes(
        "\ufefft,image,exposure\r\n0.0,a b.png,3\r\n\r\n1e-1,a b.png,4\r\n".encode())
    d = read_drive(tmp_path)
    assert d.frame_times.tolist() == [0.0, 0.1]


# ============================================================================== map
def random_map(n=7):
    r = rng()
    xyt = np.column_stack([r.normal(0, 10, (n, 2)), r.uniform(0, QUARTER, n)])
    z = np.where(r.random(n) < 0.5, r.uniform(2.5, 3.5, n), np.nan)
    a = r.normal(0, 0.01, (n, 3, 3))
    cov = a @ np.swapaxes(a, 1, 2)
    cov[::3] = np.nan
    return Map.from_arrays(xyt, z=z, cov=cov, ids=[f"cross-{i}" for i in range(n)])


def test_map_round_trip_bitwise(tmp_path):
    m = random_map()
    write_map(tmp_path / "map.yaml", m, extra={"survey": {"drives": ["a", "b"], "rms_px": 0.4}})
    got = read_map(tmp_path / "map.yaml")
    assert got.ids == m.ids and len(got) == len(m)
    assert same_bits(got.xyt, m.xyt) and same_bits(got.z, m.z) and same_bits(got.cov, m.cov)
    assert got.extra == {"survey": {"drives": ["a", "b"], "rms_px": 0.4}}
    write_map(tmp_path / "map2.yaml", got)  # extra travels with the map
    assert read_map(tmp_path / "map2.yaml").extra == got.extra


def test_map_defaults_and_theta_wrap(tmp_path):
    m = Map.from_arrays([[0, 0, -0.1], [1, 1, 7.0], [2, 2, -1e-20]])
    assert m.ids == ["L0000", "L0001", "L0002"]
    assert np.all((m.xyt[:, 2] >= 0) & (m.xyt[:, 2] < QUARTER))
    np.testing.assert_allclose(m.xyt[:2, 2], [QUARTER - 0.1, 7.0 - 4 * QUARTER], atol=1e-15)
    assert np.isnan(m.z).all() and np.isnan(m.cov).all()
    p = put(tmp_path / "map.yaml", """\
        format: ceilnav.map
        version: 1
        landmarks:
          - {id: 7, x: 1, y: 2e-3, theta: -0.1, colour: red}
          - {id: b, x: 1.5, y: 2, theta: 3.2, z: null, cov: null}
        """)
    got = read_map(p)
    assert got.ids == ["7", "b"]
    assert got.xyt[0, 1] == 2e-3  # YAML 1.2 float without a dot
    np.testing.assert_allclose(got.xyt[:, 2], [QUARTER - 0.1, 3.2 - 2 * QUARTER], atol=1e-15)
    assert read_map(put(tmp_path / "e.yaml", "format: ceilnav.map\nversion: 1\nlandmarks: []\n")
                    ).xyt.shape == (0, 3)


MAP_HEAD = "format: ceilnav.map\nversion: 1\n"
GOOD_LM = "  - {id: a, x: 0, y: 0, theta: 0}\n  - {id: b, x: 1, y: 0, theta: 0}\n"


@pytest.mark.parametrize("text, parts", [
    ("", ["empty file"]),
    ("- 1\n- 2\n", ["a YAML mapping at the top level", "a list"]),
    ("format: [unclosed\n", ["valid YAML", "line"]),
    ("format: foo\nversion: 1\nlandmarks: []\n", ["format: expected 'ceilnav.map', got 'foo'"]),
    ("version: 1\nlandmarks: []\n", ["format: expected 'ceilnav.map', got nothing"]),
    ("format: ceilnav.map\nversion: 7\nlandmarks: []\n", ["version: expected version 1, got 7"]),
    (MAP_HEAD, ["landmarks: expected a list", "missing"]),
    (MAP_HEAD + "landmarks: {a: 1}\n", ["landmarks: expected a list"]),
    (MAP_HEAD + "landmarks:\n  - 5\n", ["landmarks[0]: expected a mapping, got 5"]),
    (MAP_HEAD + "landmarks:\n" + GOOD_LM * 1 + "  - {id: c, x: 0, y: 0, theta: 0}\n"
     "  - {id: d, x: 0, y: 0, theta: abc}\n",
     ["landmarks[3].theta: expected a number, got 'abc'"]),
    (MAP_HEAD + "landmarks:\n  - {id: a, x: .nan, y: 0, theta: 0}\n",
     ["landmarks[0].x: expected a finite number, got nan"]),
    (MAP_HEAD + "landmarks:\n  - {id: a, x: 0, y: .inf, theta: 0}\n",
     ["landmarks[0].y: expected a finite number, got inf"]),
    (MAP_HEAD + "landmarks:\n  - {id: a, x: 0, theta: 0}\n", ["landmarks[0].y", "missing"]),
    (MAP_HEAD + "landmarks:\n  - {id: a, x: true, y: 0, theta: 0}\n",
     ["landmarks[0].x: expected a number, got true"]),
    (MAP_HEAD + "landmarks:\n  - {x: 0, y: 0, theta: 0}\n", ["landmarks[0].id", "missing"]),
    (MAP_HEAD + "landmarks:\n  - {id: [1], x: 0, y: 0, theta: 0}\n", ["landmarks[0].id"]),
    (MAP_HEAD + "landmarks:\n" + GOOD_LM + "  - {id: a, x: 2, y: 0, theta: 0}\n",
     ["landmarks[2].id: expected a unique id", "landmarks[0]"]),
    (MAP_HEAD + "landmarks:\n  - {id: a, x: 0, y: 0, theta: 0, z: high}\n",
     ["landmarks[0].z: expected a number or null, got 'high'"]),
    (MAP_HEAD + "landmarks:\n  - {id: a, x: 0, y: 0, theta: 0, cov: [[1, 0], [0, 1]]}\n",
     ["landmarks[0].cov: expected a list of 3 items"]),
    (MAP_HEAD + "landmarks:\n  - {id: a, x: 0, y: 0, theta: 0, cov: [[1,0,0],[0,1],[0,0,1]]}\n",
     ["landmarks[0].cov[1]: expected a list of 3 items"]),
    (MAP_HEAD + "landmarks:\n  - {id: a, x: 0, y: 0, theta: 0, cov: [[1,0,0],[0,1,x],[0,0,1]]}\n",
     ["landmarks[0].cov[1][2]: expected a number, got 'x'"]),
    (MAP_HEAD + "landmarks:\n  - {id: a, x: 0, y: 0, theta: 0, cov: [[1,0.1,0],[0,1,0],[0,0,1]]}\n",
     ["landmarks[0].cov: expected a symmetric matrix"]),
    (MAP_HEAD + "landmarks:\n  - {id: a, x: 0, y: 0, theta: 0, cov: [[1,2,0],[2,1,0],[0,0,1]]}\n",
     ["landmarks[0].cov: expected a positive semi-definite matrix"]),
])
def test_map_validation(tmp_path, text, parts):
    p = tmp_path / "map.yaml"
    p.write_text(text)
    expect_error(lambda: read_map(p), "map.yaml", *parts)


def test_unreadable_files_are_format_errors(tmp_path):
    expect_error(lambda: read_map(tmp_path / "none.yaml"), "none.yaml", "no such file")
    (tmp_path / "dir.yaml").mkdir()
    expect_error(lambda: read_map(tmp_path / "dir.yaml"), "dir.yaml", "a directory")
    (tmp_path / "bin.yaml").write_bytes(b"\xff\xfe\x00garbage")
    expect_error(lambda: read_map(tmp_path / "bin.yaml"), "bin.yaml", "UTF-8")
    (tmp_path / "d.csv").mkdir()
    expect_error(lambda: read_detections(tmp_path / "d.csv"), "d.csv", "a directory")
    if os.geteuid() != 0:  # root reads anything
        p = tmp_path / "locked.yaml"
        p.write_text(MAP_HEAD + "landmarks: []\n")
        p.chmod(0)
        expect_error(lambda: read_map(p), "locked.yaml", "permission")


# ============================================================================== calibration
CALIB_TEXT = """\
    format: ceilnav.calib
    version: 1
    image_size: [640, 480]
    intrinsics:
      model: opencv
      fx: 500.0
      fy: 502.0
      cx: 319.5
      cy: 241.25
      distortion: [-0.12, 0.03, 0.001, -0.0005, 0.002]
    mirrored: true
    mount: {x: 0.12, y: -0.03, theta: 1.5707963267948966, z: 0.35}
    tilt: {roll: 0.004, pitch: -0.002}
    h_m: 2.5
    f_px: 501.0
    k_px_per_m: 200.4
    sigmas: {fx: 0.5, h_m: null}
    notes: measured in the lab
    operator: someone
"""


def hand_camera(**kw):
    args = dict(mirrored=True, mount=Mount(0.12, -0.03, 1.5707963267948966, 0.35),
                tilt=(0.004, -0.002), h_m=2.5)
    args.update(kw)
    return Camera("LENSMODEL_OPENCV5",
                  np.array([500.0, 502.0, 319.5, 241.25, -0.12, 0.03, 0.001, -0.0005, 0.002]),
                  (640, 480), **args)


def random_scene(n=50):
    r = rng()
    poses = np.column_stack([r.uniform(-1, 1, (n, 2)), r.uniform(-np.pi, np.pi, n)])
    marks = np.column_stack([poses[:, :2] + r.uniform(-0.8, 0.8, (n, 2)),
                             r.uniform(0, QUARTER, n)])
    return poses, marks


def test_calib_builds_the_camera_one_builds_by_hand(tmp_path):
    c = read_calib(put(tmp_path / "calib.yaml", CALIB_TEXT))
    ref = hand_camera()
    assert c.camera.lensmodel == "LENSMODEL_OPENCV5" and c.camera.image_size == (640, 480)
    assert c.f_px == 501.0 and c.h_m == 2.5 and c.k_px_per_m == 200.4
    assert c.sigmas == {"fx": 0.5, "h_m": None} and c.notes == "measured in the lab"
    assert c.extra["operator"] == "someone" and c.cameramodel_path is None
    poses, marks = random_scene()
    q, th = c.camera.project(poses, marks)
    q_ref, th_ref = ref.project(poses, marks)
    assert np.all(np.isfinite(q))
    np.testing.assert_array_equal(q, q_ref)
    np.testing.assert_array_equal(th, th_ref)


def test_calib_round_trip_bitwise(tmp_path):
    c = read_calib(put(tmp_path / "calib.yaml", CALIB_TEXT))
    write_calib(tmp_path / "out.yaml", c)
    d = read_calib(tmp_path / "out.yaml")
    assert same_bits(d.camera.intrinsics, c.camera.intrinsics)
    assert d.camera.mount == c.camera.mount and d.camera.tilt == c.camera.tilt
    assert d.camera.mirrored and d.camera.h_m == c.camera.h_m
    assert (d.f_px, d.h_m, d.k_px_per_m) == (c.f_px, c.h_m, c.k_px_per_m)
    assert d.sigmas == c.sigmas and d.extra == c.extra
    # from a bare Camera, with awkward floats and overridden fields
    r = rng()
    cam = Camera("LENSMODEL_OPENCV8", np.r_[500 + r.random(2), 320 + r.random(2),
                                            r.normal(0, 0.01, 8)], (800, 600),
                 mount=Mount(r.normal(), r.normal(), r.normal(), None), h_m=2.0 + r.random())
    write_calib(tmp_path / "cam.yaml", cam, h_m=None, sigmas={"cx": 0.25}, notes="k only")
    e = read_calib(tmp_path / "cam.yaml")
    assert same_bits(e.camera.intrinsics, cam.intrinsics) and e.camera.mount == cam.mount
    assert e.h_m is None and e.k_px_per_m == cam.k_px_per_m and e.notes == "k only"
    assert e.f_px == cam.focal_px and e.sigmas == {"cx": 0.25}


def test_calib_k_only_gives_the_pixels_of_f_over_h(tmp_path):
    # pinhole, no mount offset: pixels relative to the principal point are the seed's 1.2 with k
    k = 180.0
    p = put(tmp_path / "k.yaml", """\
        format: ceilnav.calib
        version: 1
        image_size: [640, 480]
        intrinsics: {model: opencv, fx: 450.0, fy: 450.0, cx: 320.0, cy: 240.0, distortion: []}
        mirrored: false
        mount: {x: 0, y: 0, theta: 0}
        h_m: null
        f_px: null
        k_px_per_m: 180.0
        """)
    c = read_calib(p)
    assert c.h_m is None and c.k_px_per_m == k and c.camera.mount.z is None
    assert c.camera.lensmodel == "LENSMODEL_PINHOLE" and c.camera.h_m == 450.0 / k
    poses, marks = random_scene()
    q, th = c.camera.project(poses, marks)
    obs = image_from_world(poses, marks, k)
    np.testing.assert_allclose(q - [320.0, 240.0], obs[:, :2], atol=1e-9)
    assert np.all(np.abs(((th - obs[:, 2] + QUARTER / 2) % QUARTER) - QUARTER / 2) < 1e-9)


def calib_with(**changes) -> str:
    doc = yaml.safe_load(textwrap.dedent(CALIB_TEXT))
    for key, value in changes.items():
        node, parts = doc, key.split("__")
        for part in parts[:-1]:
            node = node[part]
        if value is DELETE:
            del node[parts[-1]]
        else:
            node[parts[-1]] = value
    return yaml.safe_dump(doc)


DELETE = object()


@pytest.mark.parametrize("changes, parts", [
    (dict(format="foo"), ["format: expected 'ceilnav.calib', got 'foo'"]),
    (dict(version=7), ["version: expected version 1, got 7"]),
    (dict(intrinsics=DELETE), ["intrinsics: expected a mapping", "missing"]),
    (dict(intrinsics__model="kb4"), ["intrinsics.model: expected 'opencv', got 'kb4'"]),
    (dict(intrinsics__fx=-3.0), ["intrinsics.fx: expected a positive number, got -3.0"]),
    (dict(intrinsics__cy="abc"), ["intrinsics.cy: expected a number, got 'abc'"]),
    (dict(intrinsics__distortion=[0.1, 0.2, 0.3]),
     ["intrinsics.distortion: expected a list of 0, 4, 5, 8 or 12 items, got a list of 3"]),
    (dict(intrinsics__distortion=[0.1, 0.2, 0.3, float("nan")]),
     ["intrinsics.distortion[3]: expected a finite number, got nan"]),
    (dict(intrinsics__cameramodel="x.cameramodel"), ["intrinsics: expected either", "both"]),
    (dict(image_size=[640]), ["image_size: expected a list of 2 items"]),
    (dict(image_size=[640, 0]), ["image_size[1]: expected an integer >= 1, got 0"]),
    (dict(image_size=[640.5, 480]), ["image_size[0]: expected an integer"]),
    (dict(mirrored="yes"), ["mirrored: expected true or false, got 'yes'"]),
    (dict(mirrored=DELETE), ["mirrored: expected true or false, got nothing"]),
    (dict(mount=DELETE), ["mount: expected a mapping"]),
    (dict(mount__x=DELETE), ["mount.x: expected a number, got nothing (the key is missing)"]),
    (dict(mount__z="up"), ["mount.z: expected a number or null, got 'up'"]),
    (dict(tilt__roll=float("inf")), ["tilt.roll: expected a finite number, got inf"]),
    (dict(tilt=[1, 2]), ["tilt: expected a mapping"]),
    (dict(h_m=None, k_px_per_m=None), ["needs h_m or k_px_per_m"]),
    (dict(h_m=-2.5), ["h_m: expected a positive number"]),
    (dict(k_px_per_m=210.0), ["k_px_per_m: expected focal/h_m", "got 210.0"]),
    (dict(f_px=480.0), ["f_px: expected the mean focal length", "got 480.0"]),
    (dict(sigmas__fx=-1.0), ["sigmas.fx: expected a number >= 0"]),
    (dict(sigmas="small"), ["sigmas: expected a mapping"]),
])
def test_calib_validation(tmp_path, changes, parts):
    p = tmp_path / "calib.yaml"
    p.write_text(calib_with(**changes))
    expect_error(lambda: read_calib(p), "calib.yaml", *parts)


def test_calib_agreement_is_to_1e6_relative(tmp_path):
    ok = calib_with(f_px=501.0 * (1 + 5e-7), k_px_per_m=200.4 * (1 - 5e-7))
    read_calib(put(tmp_path / "ok.yaml", ok))
    bad = calib_with(f_px=501.0 * (1 + 2e-6))
    expect_error(lambda: read_calib(put(tmp_path / "bad.yaml", bad)), "bad.yaml", "f_px")


def opencv8_model():
    r = rng()
    intr = np.r_[600.0, 598.0, 321.0, 239.0, r.normal(0, 0.01, 8)]
    return intr, mrcal.cameramodel(intrinsics=("LENSMODEL_OPENCV8", intr), imagersize=(640, 480))


def test_calib_cameramodel_reference_loads(tmp_path):
    intr, model = opencv8_model()
    (tmp_path / "lens").mkdir()
    model.write(str(tmp_path / "lens" / "cam.cameramodel"))
    loaded = mrcal.cameramodel(str(tmp_path / "lens" / "cam.cameramodel")).intrinsics()[1]
    p = put(tmp_path / "calib.yaml", """\
        format: ceilnav.calib
        version: 1
        intrinsics: {cameramodel: lens/cam.cameramodel}
        mirrored: false
        mount: {x: 0.0, y: 0.1, theta: 0.5, z: null}
        h_m: 2.2
        f_px: null
        k_px_per_m: null
        """)
    c = read_calib(p)
    assert c.camera.lensmodel == "LENSMODEL_OPENCV8" and c.camera.image_size == (640, 480)
    assert c.cameramodel_path == tmp_path / "lens" / "cam.cameramodel"
    np.testing.assert_allclose(c.camera.intrinsics, intr, rtol=1e-9)
    ref = Camera("LENSMODEL_OPENCV8", loaded, (640, 480), mount=Mount(0.0, 0.1, 0.5), h_m=2.2)
    poses, marks = random_scene()
    np.testing.assert_array_equal(c.camera.project(poses, marks)[0], ref.project(poses, marks)[0])
    # image_size, when given, must agree with the model
    p.write_text(p.read_text() + "image_size: [320, 240]\n")
    expect_error(lambda: read_calib(p), "calib.yaml", "image_size", "[640, 480]")


def test_calib_cameramodel_errors(tmp_path):
    base = ("format: ceilnav.calib\nversion: 1\nintrinsics: {cameramodel: %s}\nmirrored: false\n"
            "mount: {x: 0, y: 0, theta: 0}\nh_m: 2.0\n")
    p = put(tmp_path / "calib.yaml", base % "gone.cameramodel")
    expect_error(lambda: read_calib(p), "calib.yaml", "intrinsics.cameramodel", "gone.cameramodel",
                 "missing")
    (tmp_path / "bad.cameramodel").write_text("{ 'lensmodel': 'LENSMODEL_NOPE', ")
    p.write_text(base % "bad.cameramodel")
    expect_error(lambda: read_calib(p), "bad.cameramodel", "mrcal")


def test_write_calib_non_opencv_lens_writes_a_cameramodel(tmp_path):
    cam = Camera("LENSMODEL_STEREOGRAPHIC", np.array([400.5, 401.25, 330.0, 250.0]), (640, 480),
                 mount=Mount(0.1, 0.0, 0.2, 0.4), h_m=2.75)
    write_calib(tmp_path / "calib.yaml", cam, sigmas={"h_m": 0.01})
    assert sorted(os.listdir(tmp_path)) == ["calib.cameramodel", "calib.yaml"]
    c = read_calib(tmp_path / "calib.yaml")
    assert c.cameramodel_path == tmp_path / "calib.cameramodel"
    assert c.camera.lensmodel == "LENSMODEL_STEREOGRAPHIC" and c.camera.mount == cam.mount
    np.testing.assert_allclose(c.camera.intrinsics, cam.intrinsics, rtol=1e-9)
    assert c.h_m == 2.75 and c.sigmas == {"h_m": 0.01}
    expect_error(lambda: write_calib(tmp_path / "calib.yaml", cam), "exists",
                 cls=OutputExistsError)
    write_calib(tmp_path / "calib.yaml", c, force=True)
    # the .cameramodel is refused too, before anything is written
    (tmp_path / "other.cameramodel").write_text("keep")
    expect_error(lambda: write_calib(tmp_path / "other.yaml", cam), "other.cameramodel",
                 cls=OutputExistsError)
    assert not (tmp_path / "other.yaml").exists()


def test_write_calib_rejects_what_it_could_not_read(tmp_path):
    cam = Camera.pinhole(500.0, 320.0, 240.0, (640, 480))  # no h_m
    with pytest.raises(ValueError, match="needs h_m or k_px_per_m"):
        write_calib(tmp_path / "c.yaml", cam)
    cam = Camera.pinhole(500.0, 320.0, 240.0, (640, 480), h_m=2.0)
    with pytest.raises(ValueError, match="f_px"):
        write_calib(tmp_path / "c.yaml", cam, f_px=400.0)
    assert not (tmp_path / "c.yaml").exists()
    write_calib(tmp_path / "c.yaml", cam)
    assert isinstance(read_calib(tmp_path / "c.yaml"), Calibration)


# ============================================================================== detections
def random_detections(frame_times, per_frame=3):
    r = rng()
    t = np.repeat(frame_times, per_frame)
    k = len(t)
    return Detections(t=t, uv=r.uniform(0, 640, (k, 2)), theta=r.uniform(0, QUARTER, k),
                      extra={"sigma_px": np.where(r.random(k) < 0.2, np.nan, r.random(k)),
                             "label": np.array([f"c{i % 4}" for i in range(k)], dtype=object)})


def test_detections_round_trip_bitwise(tmp_path):
    ft = np.cumsum(rng().uniform(0.05, 0.1, 5))
    det = random_detections(ft)
    write_detections(tmp_path / "det.csv", det)
    got = read_detections(tmp_path / "det.csv")
    assert same_bits(got.t, det.t) and same_bits(got.uv, det.uv)
    assert same_bits(got.theta, det.theta)
    assert list(got.extra) == ["sigma_px", "label"]
    assert same_bits(got.extra["sigma_px"], det.extra["sigma_px"])
    assert got.extra["label"].tolist() == det.extra["label"].tolist()
    assert (tmp_path / "det.csv").read_text().startswith("t,u,v,theta,sigma_px,label\n")


def test_detections_grouping(tmp_path):
    ft = np.array([0.0, 0.1, 0.2, 0.3])
    # shuffled rows, frame 0.2 without detections, times off by float noise
    t = np.array([0.1, 0.0, 0.3 + 1e-9, 0.1, 0.0, 0.1 - 1e-9])
    det = Detections(t=t, uv=np.zeros((6, 2)), theta=np.zeros(6))
    groups = det.group_by_frame(ft)
    assert [g.tolist() for g in groups] == [[1, 4], [0, 3, 5], [], [2]]
    assert det.for_time(0.1).tolist() == [0, 3, 5]
    assert det.for_time(0.2).tolist() == []
    p = put(tmp_path / "det.csv", "t,u,v,theta\n0.0,1,2,0.1\n0.1,1,2,0.1\n0.15,1,2,0.1\n")
    expect_error(lambda: read_detections(p).group_by_frame(ft), "det.csv", "line 4, t",
                 "the time of a frame", "0.15")
    assert Detections(t=[], uv=np.zeros((0, 2)), theta=[]).group_by_frame(ft)[0].size == 0


def test_detections_theta_wrapped_on_read(tmp_path):
    p = put(tmp_path / "det.csv", "t,u,v,theta\n0.0,1,2,-0.25\n0.0,3,4,3.5\n")
    np.testing.assert_allclose(read_detections(p).theta, [QUARTER - 0.25, 3.5 - 2 * QUARTER],
                               atol=1e-15)
    assert len(read_detections(put(tmp_path / "h.csv", "t,u,v,theta\n"))) == 0


@pytest.mark.parametrize("text, parts", [
    ("", ["empty file", "t,u,v,theta"]),
    ("t,u,theta\n0,1,0\n", ["header", "missing: v"]),
    ("t,u,v,theta\n0,1,2,3\n0,abc,2,3\n", ["line 3, u", "'abc'"]),
    ("t,u,v,theta\n0,1,2,inf\n", ["line 2, theta", "finite"]),
    ("t,u,v,theta\n0,1,,0.5\n", ["line 2, v", "expected a number"]),
    ("t,u,v,theta\n0,1,2\n", ["line 2", "4 fields"]),
    ('t,u,v,theta\n0,1,2,"3\n', ["line", "CSV"]),
])
def test_detections_validation(tmp_path, text, parts):
    p = tmp_path / "det.csv"
    p.write_text(text)
    expect_error(lambda: read_detections(p), "det.csv", *parts)


# ============================================================================== poses
def random_poses(n=9):
    r = rng()
    t = np.cumsum(r.uniform(0.05, 0.1, n))
    xyt = np.column_stack([r.normal(0, 5, (n, 2)), r.uniform(-np.pi, np.pi, n)])
    a = r.normal(0, 0.01, (n, 3, 3))
    cov = a @ np.swapaxes(a, 1, 2)
    status = ["ok", "ambiguous", "lost"] * (n // 3)
    lost = np.array(status) == "lost"
    xyt[lost] = np.nan
    cov[lost] = np.nan
    cov[1] = np.nan  # an ambiguous pose without covariance
    return Poses(t=t, xyt=xyt, status=status, cov=cov)


def test_poses_round_trip_bitwise(tmp_path):
    poses = random_poses()
    write_poses(tmp_path / "poses.csv", poses)
    got = read_poses(tmp_path / "poses.csv")
    assert got.status == poses.status and len(got) == len(poses)
    assert same_bits(got.t, poses.t) and same_bits(got.xyt, poses.xyt)
    assert same_bits(got.cov, poses.cov)
    line = (tmp_path / "poses.csv").read_text().splitlines()
    assert line[0] == "t,x,y,theta,status,cov_xx,cov_xy,cov_xt,cov_yy,cov_yt,cov_tt"
    assert line[3].endswith(",,,,lost,,,,,,")


def test_poses_without_cov_columns_and_extra_columns(tmp_path):
    p = put(tmp_path / "p.csv", "t,x,y,theta,status,n_crosses\n0,1,2,0.5,ok,3\n1,,,,lost,0\n")
    got = read_poses(p)
    assert got.status == ["ok", "lost"] and np.isnan(got.cov).all()
    assert got.xyt[0].tolist() == [1.0, 2.0, 0.5]


POSE_HEAD = "t,x,y,theta,status,cov_xx,cov_xy,cov_xt,cov_yy,cov_yt,cov_tt\n"


@pytest.mark.parametrize("text, parts", [
    ("", ["empty file"]),
    ("t,x,y,theta\n0,0,0,0\n", ["header", "missing: status"]),
    (POSE_HEAD + "0,1,2,3,maybe,,,,,,\n", ["line 2, status", "one of ok, ambiguous, lost",
                                            "'maybe'"]),
    (POSE_HEAD + "0,1,2,,ok,,,,,,\n", ["line 2, theta", "expected a number"]),
    (POSE_HEAD + "0,1,2,nan,ambiguous,,,,,,\n", ["line 2, theta", "finite"]),
    (POSE_HEAD + "0,1,,,lost,,,,,,\n", ["line 2, x", "empty cell (status lost)"]),
    (POSE_HEAD + "0,,,,lost,,,,,,1\n", ["line 2, cov_tt", "empty cell (status lost)"]),
    (POSE_HEAD + "0,1,2,3,ok,1,0,0,1,0,\n", ["line 2, cov_tt", "all given or all empty"]),
    (POSE_HEAD + "0,1,2,3,ok,1,0,0,1,0,x\n", ["line 2, cov_tt", "'x'"]),
    (POSE_HEAD + "0,1,2,3,ok,1,2,0,1,0,1\n", ["line 2, cov", "positive semi-definite"]),
    (POSE_HEAD + "0,1,2,3,ok,,,,,,\n0,1,2,3,ok,,,,,,\n", ["line 3, t", "duplicate"]),
    ("t,x,y,theta,status,cov_xx\n0,1,2,3,ok,1\n", ["header", "all six covariance columns",
                                                   "cov_xy"]),
])
def test_poses_validation(tmp_path, text, parts):
    p = tmp_path / "poses.csv"
    p.write_text(text)
    expect_error(lambda: read_poses(p), "poses.csv", *parts)


def test_writers_refuse_invalid_data(tmp_path):
    with pytest.raises(ValueError):
        write_poses(tmp_path / "p.csv", Poses([0.0], [[np.nan, 0, 0]], ["ok"],
                                              np.full((1, 3, 3), np.nan)))
    with pytest.raises(ValueError):
        write_detections(tmp_path / "d.csv", Detections([0.0], [[np.inf, 0]], [0.0]))
    with pytest.raises(ValueError):
        write_drive(tmp_path, [0.0, 0.0], ["a.png", "b.png"])
    with pytest.raises(ValueError):
        write_map(tmp_path / "m.yaml", Map.from_arrays(np.zeros((1, 3))), extra={"format": 1})
    assert os.listdir(tmp_path) == []


# ============================================================================== fuzzing
FUZZ = settings(max_examples=FUZZ_EXAMPLES, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                       HealthCheck.function_scoped_fixture])

CSV_TOKENS = ["t", "u", "v", "theta", "x", "y", "status", "image", "ok", "lost", "ambiguous",
              "cov_xx", "cov_xy", "cov_xt", "cov_yy", "cov_yt", "cov_tt", "a.png", "/x", "..",
              "0", "1", "-1", "0.5", "1e-3", "1e400", "nan", "inf", "-0.0", "", " ", ",", ",",
              ",", "\n", "\n", "\r\n", '"', "\x00", "\ufeff", "abc", "9" * 400]
YAML_TOKENS = ["format", "version", "ceilnav.map", "ceilnav.calib", "landmarks", "id", "x", "y",
               "theta", "z", "cov", "intrinsics", "model", "opencv", "fx", "fy", "cx", "cy",
               "distortion", "cameramodel", "image_size", "mirrored", "mount", "tilt", "h_m",
               "f_px", "k_px_per_m", "sigmas", ": ", ":", "- ", "[", "]", "{", "}", ",", "\n",
               "  ", "1", "-2.5", "1e9", "10e400", ".nan", ".inf", "null", "true", "&a", "*a",
               "!!python/object:os.system", "2001-13-45", "'", '"', "#", "\t", "?", "|", ">"]


# Documents are built from a hypothesis-drawn seed by plain Python (random.Random): drawing
# thousands of nested documents through hypothesis's own recursive strategies costs ~15 ms each,
# this ~0.1 ms, and the runs stay derandomized (the seeds are hypothesis's, fixed).
_TEXTS = ["", "a", "x y", "1e-3", "nan", ".inf", "ceilnav.map", "ceilnav.calib", "opencv",
          "cameramodel", "\u00e9", "\x00", "-", "9" * 40]
_FLOATS = [0.0, -0.0, 1.0, -2.5, 0.5, 1e-310, 1e300, 1.7e308, float("nan"), float("inf"),
           -float("inf"), 3.0, 2.8, 640.0, 1e9]
_KEYS = YAML_TOKENS[:28]


def _scalar(r: random.Random):
    k = r.randrange(7)
    if k == 0:
        return None
    if k == 1:
        return r.random() < 0.5
    if k == 2:
        return r.choice([0, 1, -1, 2, 3, 480, 640, 10 ** 30, -(10 ** 30), 2 ** 63])
    if k == 3:
        return r.choice(_FLOATS)
    if k == 4:
        return r.uniform(-1e3, 1e3)
    return r.choice(_TEXTS)


def _value(r: random.Random, depth: int = 0):
    k = r.randrange(5) if depth < 3 else 0
    if k <= 2:
        return _scalar(r)
    if k == 3:
        return [_value(r, depth + 1) for _ in range(r.randrange(5))]
    return {r.choice(_KEYS): _value(r, depth + 1) for _ in range(r.randrange(6))}


def _random_doc(r: random.Random, fmt: str) -> dict:
    doc = {"format": fmt if r.random() < 0.8 else _scalar(r),
           "version": 1 if r.random() < 0.8 else _scalar(r)}
    for key in YAML_TOKENS[4:28]:
        if r.random() < 0.3:
            doc[key] = _value(r)
    return doc


seeds = st.integers(0, 2 ** 32 - 1).map(random.Random)


def _tokens(tokens):
    """Text of up to 60 tokens, picked by a seeded random.Random."""
    return seeds.map(lambda r: "".join(r.choices(tokens, k=r.randrange(61))))


csv_text = _tokens(CSV_TOKENS)
yaml_text = _tokens(YAML_TOKENS)


def _frames_csv(r: random.Random) -> str:
    rows = [(r.choice(["0", "1", "0.5", "2", "nan", "x", ""]),
             r.choice(["a.png", "b.png", "", "/a.png", "..", "x"])) for _ in range(r.randrange(6))]
    return "t,image\n" + "".join(f"{a},{b}\n" for a, b in rows)


@st.composite
def landmark_docs(draw):
    r = draw(seeds)
    doc = _random_doc(r, "ceilnav.map")
    keys = ("id", "x", "y", "theta", "z", "cov")
    lm = lambda: {k: (_value(r) if r.random() < 0.5 else r.uniform(-10, 10))
                  for k in keys if r.random() < 0.8}
    doc["landmarks"] = [lm() for _ in range(r.randrange(5))] if r.random() < 0.8 else _value(r)
    return doc


def calib_docs():
    return seeds.map(lambda r: _random_doc(r, "ceilnav.calib"))


VALID_MAP = {"format": "ceilnav.map", "version": 1, "landmarks": [
    {"id": "a", "x": 1.0, "y": 2.0, "theta": 0.5, "z": 2.8,
     "cov": [[1e-4, 0.0, 0.0], [0.0, 1e-4, 0.0], [0.0, 0.0, 1e-5]]},
    {"id": "b", "x": 3.0, "y": 2.0, "theta": 0.1}]}


def leaf_paths(node, prefix=()):
    """Every key path into a nested dict/list document."""
    items = node.items() if isinstance(node, dict) else enumerate(node)
    for k, v in items:
        yield prefix + (k,)
        if isinstance(v, (dict, list)):
            yield from leaf_paths(v, prefix + (k,))


def mutated(doc):
    """A valid document with one or two keys replaced by random values or deleted."""
    import copy

    def build(r: random.Random):
        d = copy.deepcopy(doc)
        for _ in range(r.randint(1, 2)):
            paths = list(leaf_paths(d))
            if not paths:
                break
            path = r.choice(paths)
            node = d
            for k in path[:-1]:
                node = node[k]
            if r.random() < 0.5 and isinstance(node, dict):
                del node[path[-1]]
            else:
                node[path[-1]] = _value(r)
        return d

    return seeds.map(build)


def dump(doc) -> str:
    """YAML text of a document (libyaml's emitter when there, as the readers use its parser)."""
    return yaml.dump(doc, Dumper=getattr(yaml, "CSafeDumper", yaml.SafeDumper))


def only_ceilnav_errors(fn):
    try:
        fn()
    except CeilnavError:
        pass


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz")
    intr = np.array([500.0, 500, 320, 240, 0, 0, 0, 0])
    mrcal.cameramodel(intrinsics=("LENSMODEL_OPENCV4", intr), imagersize=(640, 480)).write(
        str(d / "x"))
    (d / "a.png").write_bytes(b"")
    return d


@pytest.mark.slow
@pytest.mark.parametrize("reader", [read_map, read_calib, read_detections, read_poses])
@FUZZ
@given(data=st.one_of(st.binary(max_size=300), csv_text.map(str.encode),
                      yaml_text.map(str.encode)))
def test_fuzz_readers_raise_only_ceilnav_errors(fuzz_dir, reader, data):
    p = fuzz_dir / "fuzz.file"
    p.write_bytes(data)
    only_ceilnav_errors(lambda: reader(p))


@pytest.mark.slow
@FUZZ
@given(doc=landmark_docs())
def test_fuzz_map_documents(fuzz_dir, doc):
    p = fuzz_dir / "map.yaml"
    p.write_text(dump(doc))
    only_ceilnav_errors(lambda: read_map(p))


@pytest.mark.slow
@FUZZ
@given(doc=mutated(VALID_MAP))
def test_fuzz_map_mutations(fuzz_dir, doc):
    p = fuzz_dir / "map.yaml"
    p.write_text(dump(doc))
    only_ceilnav_errors(lambda: read_map(p))


@pytest.mark.slow
@FUZZ
@given(doc=mutated(yaml.safe_load(textwrap.dedent(CALIB_TEXT))))
def test_fuzz_calib_mutations(fuzz_dir, doc):
    p = fuzz_dir / "calib.yaml"
    p.write_text(dump(doc))
    only_ceilnav_errors(lambda: read_calib(p))


@pytest.mark.slow
@FUZZ
@given(doc=calib_docs())
def test_fuzz_calib_documents(fuzz_dir, doc):
    p = fuzz_dir / "calib.yaml"
    p.write_text(dump(doc))
    only_ceilnav_errors(lambda: read_calib(p))


@pytest.mark.slow
@FUZZ
@given(frames=st.one_of(csv_text, seeds.map(_frames_csv)),
    odometry=st.one_of(st.none(), csv_text, st.just("t,x,y,theta\n0,0,0,0\n1,1,1,1\n")),
    query=st.floats(allow_nan=True, allow_infinity=True))
def test_fuzz_drive(fuzz_dir, frames, odometry, query):
    d = fuzz_dir / "drive"
    d.mkdir(exist_ok=True)
    (d / "a.png").write_bytes(b"")
    (d / "frames.csv").write_text(frames)
    if odometry is None:
        (d / "odometry.csv").unlink(missing_ok=True)
    else:
        (d / "odometry.csv").write_text(odometry)

    def run():
        drive = read_drive(d)
        drive.odometry_at([query])
        drive.load_image(0)

    only_ceilnav_errors(run)


# ============================================================================== the docs
def doc_examples():
    """The indented example blocks of docs/formats.md."""
    text = (Path(__file__).parents[1] / "docs" / "formats.md").read_text()
    blocks, cur = [], []
    for line in text.splitlines() + [""]:
        if line.startswith("    ") or (cur and not line.strip()):
            cur.append(line[4:])
        elif cur:
            blocks.append("\n".join(cur).strip() + "\n")
            cur = []
    return blocks


def test_docs_examples_read(tmp_path):
    readers = {"format: ceilnav.map": read_map, "format: ceilnav.calib": read_calib,
               "t,u,v,theta": read_detections, "t,x,y,theta,status": read_poses}
    n = 0
    for i, block in enumerate(doc_examples()):
        for head, reader in readers.items():
            if block.startswith(head) and "cameramodel:" not in block:
                reader(put(tmp_path / f"example{i}", block))
                n += 1
    assert n == 4
