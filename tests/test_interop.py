"""Exports to other tools' formats (ROS camera_info, TUM, map CSV, GeoJSON) and back.

Every export is written, read back and compared with what went in (bit for bit where the format
carries full precision); the ROS layout is checked key by key against camera_calibration_parsers'
writer; errors are one line naming the file.
"""

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from ceilnav.model.angles import wrap_pi
from ceilnav.model.camera import Camera, Mount
from ceilnav.errors import CeilnavError, FormatError
from ceilnav.formats import Map, Poses, read_calib, read_map, write_calib, write_map, write_poses
from ceilnav.interop import (calib_to_camera_info, camera_info_text, camera_info_to_camera,
                             map_csv_text, map_to_geojson, read_camera_info, read_map_csv,
                             read_tum, tum_text, write_camera_info, write_geojson, write_map_csv,
                             write_tum)
from ceilnav.sim.trajectory import loop
from ceilnav.sim.world import map_for_area
from cli.export_cmd import main as export_main


def same_bits(a, b) -> bool:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return a.shape == b.shape and bool(np.all((a == b) | (np.isnan(a) & np.isnan(b))))


def one_line_error(fn, *parts, cls=FormatError):
    with pytest.raises(cls) as info:
        fn()
    msg = str(info.value)
    assert "\n" not in msg, msg
    for p in parts:
        assert p in msg, (p, msg)
    return msg


def put(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def invoke(*args):
    return CliRunner().invoke(export_main, [str(a) for a in args])


# ------------------------------------------------------------------------------ ROS camera_info
DIST = {"LENSMODEL_PINHOLE": [], "LENSMODEL_OPENCV4": [-0.21, 0.043, 0.0012, -0.0007],
        "LENSMODEL_OPENCV5": [-0.21, 0.043, 0.0012, -0.0007, -0.0031],
        "LENSMODEL_OPENCV8": [0.31, -0.052, 0.0012, -0.0007, 0.0021, 0.61, -0.044, 0.013]}


def lens_camera(lens, mirrored=False, **kw):
    intr = [601.37, 598.91, 322.05, 237.83] + DIST[lens]
    return Camera(lens, intr, (640, 480), mirrored=mirrored,
                  mount=Mount(0.118, -0.031, 1.4, 0.352), tilt=(0.004, -0.002), h_m=2.47, **kw)


def scene(n=40):
    """Seeded robot poses and crosses, ~1 m around the robot, that land in a 640x480 image."""
    rng = np.random.default_rng(3)
    poses = np.c_[rng.uniform(-1, 1, (n, 2)), rng.uniform(-np.pi, np.pi, n)]
    rel = rng.uniform(-0.9, 0.9, (n, 2))
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    xy = poses[:, :2] + np.c_[c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1]]
    return poses, np.c_[xy, rng.uniform(0, np.pi / 2, n)]


def matrix(doc, key):
    m = doc[key]
    assert set(m) == {"rows", "cols", "data"}
    assert len(m["data"]) == m["rows"] * m["cols"]
    return np.array(m["data"], float).reshape(m["rows"], m["cols"])


@pytest.mark.parametrize("lens, model, n", [("LENSMODEL_PINHOLE", "plumb_bob", 5),
                                            ("LENSMODEL_OPENCV4", "plumb_bob", 5),
                                            ("LENSMODEL_OPENCV5", "plumb_bob", 5),
                                            ("LENSMODEL_OPENCV8", "rational_polynomial", 8)])
def test_camera_info_has_the_ros_layout(tmp_path, lens, model, n):
    cam = lens_camera(lens)
    write_camera_info(tmp_path / "ci.yaml", cam)
    doc = yaml.safe_load((tmp_path / "ci.yaml").read_text())  # plain PyYAML, as a ROS tool would
    assert list(doc) == ["image_width", "image_height", "camera_name", "camera_matrix",
                         "distortion_model", "distortion_coefficients", "rectification_matrix",
                         "projection_matrix"]
    assert (doc["image_width"], doc["image_height"]) == (640, 480)
    assert doc["distortion_model"] == model
    fx, fy, cx, cy = 601.37, 598.91, 322.05, 237.83
    assert matrix(doc, "camera_matrix").tolist() == [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
    D = matrix(doc, "distortion_coefficients")
    assert D.shape == (1, n)
    assert D[0].tolist() == (DIST[lens] + [0.0] * n)[:n]
    assert matrix(doc, "rectification_matrix").tolist() == np.eye(3).tolist()
    assert matrix(doc, "projection_matrix").tolist() == [[fx, 0, cx, 0], [0, fy, cy, 0],
                                                         [0, 0, 1, 0]]
    # what is not carried is said so, in a comment
    text = (tmp_path / "ci.yaml").read_text()
    assert "not carried over" in text and "mount" in text and "mirrored" in text


@pytest.mark.parametrize("lens", list(DIST))
@pytest.mark.parametrize("mirrored", [False, True])
def test_camera_info_round_trip_gives_the_same_camera(tmp_path, lens, mirrored):
    cam = lens_camera(lens, mirrored=mirrored)
    write_calib(tmp_path / "calib.yaml", cam)
    write_camera_info(tmp_path / "ci.yaml", read_calib(tmp_path / "calib.yaml"))
    back = camera_info_to_camera(tmp_path / "ci.yaml", mount=cam.mount, h_m=cam.h_m,
                                 mirrored=mirrored, tilt=cam.tilt)
    assert back.lensmodel == lens and back.image_size == (640, 480)
    assert same_bits(back.intrinsics, cam.intrinsics)
    poses, crosses = scene()
    q0, th0 = cam.project(poses, crosses)
    q1, th1 = back.project(poses, crosses)
    assert np.all(cam.in_image(q0))
    assert same_bits(q0, q1) and same_bits(th0, th1)
    # the text form reads the same
    text_back = camera_info_to_camera(camera_info_text(cam), mount=cam.mount, h_m=cam.h_m)
    assert same_bits(text_back.intrinsics, cam.intrinsics)


def test_camera_info_picks_the_smallest_lens_with_the_same_projection(tmp_path):
    # an OPENCV5 with k3 = 0 is an OPENCV4, an OPENCV8 with k4..k6 = 0 an OPENCV5
    cam5 = Camera("LENSMODEL_OPENCV5", [600, 600, 320, 240, -0.2, 0.04, 0.001, 0.0, 0.0],
                  (640, 480), h_m=2.5)
    cam8 = Camera("LENSMODEL_OPENCV8", [600, 600, 320, 240, -0.2, 0.04, 0.001, 0.0, 0.003,
                                        0.0, 0.0, 0.0], (640, 480), h_m=2.5)
    for cam, want in ((cam5, "LENSMODEL_OPENCV4"), (cam8, "LENSMODEL_OPENCV5")):
        back = camera_info_to_camera(camera_info_text(cam), mount=Mount(), h_m=2.5)
        assert back.lensmodel == want
        poses, crosses = scene()
        assert same_bits(cam.project(poses, crosses)[0], back.project(poses, crosses)[0])


def test_camera_info_reads_a_file_written_by_ros(tmp_path):
    # the layout of camera_calibration_parsers' writer; integers where ROS writes them
    ros = put(tmp_path / "head_camera.yaml", """\
image_width: 800
image_height: 600
camera_name: 00b09d0100990bb6
camera_matrix:
  rows: 3
  cols: 3
  data: [538.63, 0, 457.698, 0, 539.723, 297.003, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.30678, 0.0825017, 0.0028784, -0.00015829, 0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [538.63, 0, 457.698, 0, 0, 539.723, 297.003, 0, 0, 0, 1, 0]
""")
    info = read_camera_info(ros)
    assert info.camera_name == "00b09d0100990bb6" and info.image_size == (800, 600)
    assert info.lensmodel == "LENSMODEL_OPENCV4"  # k3 = 0
    assert info.intrinsics.tolist() == [538.63, 539.723, 457.698, 297.003, -0.30678, 0.0825017,
                                        0.0028784, -0.00015829]
    # without distortion_model ROS assumes plumb_bob; so do we
    text = ros.read_text().replace("distortion_model: plumb_bob\n", "")
    assert read_camera_info(put(tmp_path / "old.yaml", text)).distortion_model == "plumb_bob"


GOOD_CI = camera_info_text(lens_camera("LENSMODEL_OPENCV5"))


@pytest.mark.parametrize("old, new, parts", [
    ("image_width: 640", "image_width: 0", ["image_width", "an integer >= 1"]),
    ("image_height: 480\n", "", ["image_height", "missing"]),
    ("rows: 3\n  cols: 3\n  data: [601.37", "rows: 2\n  cols: 3\n  data: [601.37",
     ["camera_matrix.rows", "expected 3"]),
    ("[601.37, 0.0, 322.05", "[601.37, 0.5, 322.05", ["camera_matrix.data[1]", "skew"]),
    ("[601.37, 0.0, 322.05", "[-601.37, 0.0, 322.05", ["camera_matrix.data[0]", "positive"]),
    ("[601.37, 0.0, 322.05, 0.0,", "[601.37, 0.0, 322.05,", ["camera_matrix.data", "9 items"]),
    ("[601.37, 0.0, 322.05, 0.0,", "[601.37, abc, 322.05, 0.0,",
     ["camera_matrix.data[1]", "a number", "'abc'"]),
    ("distortion_model: plumb_bob", "distortion_model: equidistant",
     ["distortion_model", "'equidistant'"]),
    ("distortion_model: plumb_bob", "distortion_model: [plumb_bob]",
     ["distortion_model", "a list of 1 items"]),
    ("distortion_model: plumb_bob", "distortion_model: rational_polynomial",
     ["distortion_coefficients", "1 x 8", "1 x 5"]),
    ("rectification_matrix:\n", "rectification:\n", ["rectification_matrix", "missing"]),
    ("  rows: 3\n  cols: 4\n", "  rows: 3\n  cols: 3\n", ["projection_matrix.cols", "expected 4"]),
    ("image_width: 640", "image_width: [640", ["valid YAML"]),
])
def test_camera_info_errors_are_one_line_naming_the_file_and_key(tmp_path, old, new, parts):
    assert old in GOOD_CI
    bad = put(tmp_path / "bad_ci.yaml", GOOD_CI.replace(old, new, 1))
    one_line_error(lambda: read_camera_info(bad), "bad_ci.yaml", *parts)


def test_camera_info_unreadable_and_unsupported(tmp_path):
    one_line_error(lambda: read_camera_info(tmp_path / "nope.yaml"), "nope.yaml", "no such file")
    empty = put(tmp_path / "empty.yaml", "")
    one_line_error(lambda: read_camera_info(empty), "empty.yaml", "empty")
    cam12 = Camera("LENSMODEL_OPENCV12", [600, 600, 320, 240] + [0.01] * 12, (640, 480), h_m=2.5)
    one_line_error(lambda: calib_to_camera_info(cam12, source="c12.yaml"), "c12.yaml",
                   "LENSMODEL_OPENCV12", "camera_info", cls=CeilnavError)
    with pytest.raises(CeilnavError, match="h_m"):
        camera_info_to_camera(GOOD_CI, mount=Mount(), h_m=-1.0)


def test_cli_camera_info_round_trip(tmp_path):
    cam = lens_camera("LENSMODEL_OPENCV8", mirrored=True)
    write_calib(tmp_path / "calib.yaml", cam)
    r = invoke("camera-info", tmp_path / "calib.yaml", "-o", tmp_path / "ci.yaml")
    assert r.exit_code == 0, r.output
    m = cam.mount
    r = invoke("calib-from-camera-info", tmp_path / "ci.yaml", "--mount",
               f"{m.x!r},{m.y!r},{m.theta!r}", "--mount-z", repr(m.z), "--h", repr(cam.h_m),
               "--mirrored", "--tilt", f"{cam.tilt[0]!r},{cam.tilt[1]!r}",
               "-o", tmp_path / "calib2.yaml")
    assert r.exit_code == 0, r.output
    back = read_calib(tmp_path / "calib2.yaml").camera
    assert back.lensmodel == cam.lensmodel and same_bits(back.intrinsics, cam.intrinsics)
    assert back.mount == cam.mount and back.mirrored and back.h_m == cam.h_m
    assert back.tilt == cam.tilt
    poses, crosses = scene()
    assert same_bits(back.project(poses, crosses)[0], cam.project(poses, crosses)[0])
    # an OPENCV12 lens is refused in one line naming the calibration
    write_calib(tmp_path / "c12.yaml", Camera("LENSMODEL_OPENCV12", [600, 600, 320, 240]
                                              + [0.001] * 12, (640, 480), h_m=2.5))
    r = invoke("camera-info", tmp_path / "c12.yaml", "-o", tmp_path / "ci12.yaml")
    assert r.exit_code == 2 and "c12.yaml" in r.output and len(r.output.strip().splitlines()) == 1
    assert not (tmp_path / "ci12.yaml").exists()
    r = invoke("calib-from-camera-info", tmp_path / "ci.yaml", "--mount", "1,2", "--h", "2",
               "-o", tmp_path / "c3.yaml")
    assert r.exit_code == 2 and "X,Y,THETA" in r.output


# ------------------------------------------------------------------------------------------ TUM
def sim_poses():
    """A simulated loop drive with some frames ambiguous and some lost."""
    xyt = loop((2.0, 1.0), 1.5, fps=5.0)[:60]
    n = len(xyt)
    status = ["ok"] * n
    for i in range(3, n, 7):
        status[i] = "lost"
    for i in range(5, n, 11):
        status[i] = "ambiguous"
    xyt = xyt.copy()
    xyt[np.array(status) == "lost"] = np.nan
    cov = np.full((n, 3, 3), np.nan)
    ok = np.array(status) != "lost"
    cov[ok] = np.diag([1e-6, 2e-6, 4e-6])
    return Poses(np.arange(n) * 0.2 + 1.7e9, xyt, status, cov)


def test_tum_round_trip_and_yaw_quaternion(tmp_path):
    poses = sim_poses()
    write_poses(tmp_path / "poses.csv", poses)
    r = invoke("tum", tmp_path / "poses.csv", "-o", tmp_path / "p.tum")
    assert r.exit_code == 0, r.output
    has = np.array(poses.status) != "lost"
    rows = [ln.split(" ") for ln in (tmp_path / "p.tum").read_text().splitlines()
            if not ln.startswith("#")]
    assert len(rows) == has.sum() and all(len(r_) == 8 for r_ in rows)
    mat = np.array(rows, float)
    theta = poses.xyt[has, 2]
    assert same_bits(mat[:, 0], poses.t[has]) and same_bits(mat[:, 1:3], poses.xyt[has, :2])
    assert np.all(mat[:, 3] == 0.0) and np.all(mat[:, 4:6] == 0.0)
    # a rotation by theta about z: (qz, qw) = +-(sin(theta/2), cos(theta/2))
    sign = np.sign(mat[:, 7])
    assert np.max(np.abs(sign * mat[:, 6] - np.sin(theta / 2))) < 1e-15
    assert np.max(np.abs(sign * mat[:, 7] - np.cos(theta / 2))) < 1e-15
    back = read_tum(tmp_path / "p.tum")
    assert same_bits(back.t, poses.t[has]) and same_bits(back.xyt[:, :2], poses.xyt[has, :2])
    assert np.max(np.abs(wrap_pi(back.xyt[:, 2] - theta))) < 1e-12
    assert set(back.status) == {"ok"} and np.all(np.isnan(back.cov))
    # only ok frames
    text = tum_text(poses, include_ambiguous=False)
    assert len(text.splitlines()) - 1 == poses.status.count("ok")


def test_tum_loads_in_evo(tmp_path):
    fi = pytest.importorskip("evo.tools.file_interface")
    poses = sim_poses()
    write_tum(tmp_path / "p.tum", poses)
    traj = fi.read_tum_trajectory_file(str(tmp_path / "p.tum"))
    has = np.array(poses.status) != "lost"
    assert same_bits(traj.timestamps, poses.t[has])
    assert same_bits(traj.positions_xyz[:, :2], poses.xyt[has, :2])
    assert np.all(traj.positions_xyz[:, 2] == 0.0)
    wxyz = traj.orientations_quat_wxyz
    yaw = np.arctan2(2 * wxyz[:, 0] * wxyz[:, 3], 1 - 2 * wxyz[:, 3] ** 2)
    assert np.max(np.abs(wrap_pi(yaw - poses.xyt[has, 2]))) < 1e-12


def test_tum_reads_other_tools_files_and_rejects_bad_ones(tmp_path):
    # tabs, several spaces, comments, and a pose tilted by 0.1 rad of roll: heading kept
    c, s = float(np.cos(0.35)), float(np.sin(0.35))
    roll = (float(np.sin(0.05)), 0.0, 0.0, float(np.cos(0.05)))  # (x, y, z, w), about x
    # q = Rz(0.7) * Rx(0.1), the Hamilton product written out
    qw, qx, qy, qz = c * roll[3], c * roll[0], s * roll[0], s * roll[3]
    text = (f"# from some SLAM system\n1.0\t0.5  0.25 1.2 0 0 {s!r} {c!r}\n\n"
            f"2.0 0.6 0.3 1.2 {qx!r} {qy!r} {qz!r} {qw!r}\n")
    p = read_tum(put(tmp_path / "other.tum", text))
    assert p.t.tolist() == [1.0, 2.0] and p.xyt[:, :2].tolist() == [[0.5, 0.25], [0.6, 0.3]]
    assert np.max(np.abs(p.xyt[:, 2] - 0.7)) < 1e-12
    good = "1.0 0 0 0 0 0 0 1\n"
    for text, parts in [("1.0 0 0 0 0 0 1\n", ["line 1", "8 fields", "got 7"]),
                        ("# c\n1.0 0 0 0 0 0 abc 1\n", ["line 2, qz", "'abc'"]),
                        (good + "2.0 0 0 0 0 0 0 0.5\n", ["line 2", "unit quaternion"]),
                        (good + good, ["line 2, timestamp", "strictly increasing"]),
                        (good + "0.5 0 0 0 0 0 0 1\n", ["line 2, timestamp"])]:
        bad = put(tmp_path / "bad.tum", text)
        one_line_error(lambda: read_tum(bad), "bad.tum", *parts)
    assert len(read_tum(put(tmp_path / "empty.tum", "# nothing\n"))) == 0


# ------------------------------------------------------------------------------------ map CSV
def sim_map():
    """A simulated building's crosses; some with heights, some with covariances."""
    rng = np.random.default_rng(7)
    xyt = map_for_area(rng, 25)
    n = len(xyt)
    z = np.where(np.arange(n) % 3 == 0, 2.8 + rng.normal(0, 0.02, n), np.nan)
    cov = np.full((n, 3, 3), np.nan)
    for i in range(0, n, 2):
        a = rng.normal(size=(3, 3)) * [0.003, 0.003, 0.001]
        cov[i] = a @ a.T
    ids = [f"C{i:03d}" for i in range(n)]
    ids[4] = "corridor, east"  # a comma: needs CSV quoting
    return Map.from_arrays(xyt, z=z, cov=cov, ids=ids, extra={"survey": {"drives": ["d1"]}})


def assert_same_map(a: Map, b: Map):
    assert a.ids == b.ids
    assert same_bits(a.xyt, b.xyt) and same_bits(a.z, b.z) and same_bits(a.cov, b.cov)


def test_map_csv_round_trip_bitwise(tmp_path):
    m = sim_map()
    write_map(tmp_path / "map.yaml", m)
    r = invoke("map-csv", tmp_path / "map.yaml", "-o", tmp_path / "map.csv")
    assert r.exit_code == 0, r.output
    header = (tmp_path / "map.csv").read_text().splitlines()[0]
    assert header == "id,x,y,theta,z,cov_xx,cov_xy,cov_xt,cov_yy,cov_yt,cov_tt"
    assert_same_map(read_map_csv(tmp_path / "map.csv"), m)
    r = invoke("map-from-csv", tmp_path / "map.csv", "-o", tmp_path / "map2.yaml")
    assert r.exit_code == 0, r.output
    back = read_map(tmp_path / "map2.yaml")
    assert_same_map(back, m)
    assert back.extra == {}  # metadata is not carried by the CSV


def test_map_csv_accepts_nan_missing_columns_and_extras(tmp_path):
    p = put(tmp_path / "m.csv", "name,theta,y,x,id\nfoo,1.7,2.0,1.0,7\nbar,-0.1,3.0,2.0,a\n")
    m = read_map_csv(p)
    assert m.ids == ["7", "a"] and m.xyt[:, :2].tolist() == [[1.0, 2.0], [2.0, 3.0]]
    assert np.all((m.xyt[:, 2] >= 0) & (m.xyt[:, 2] < np.pi / 2))
    assert np.isnan(m.z).all() and np.isnan(m.cov).all()
    cov = ",cov_xx,cov_xy,cov_xt,cov_yy,cov_yt,cov_tt"
    p = put(tmp_path / "n.csv", f"id,x,y,theta,z{cov}\na,1,2,0.5,NaN,nan,nan,nan,nan,nan,nan\n"
                                f"b,1,2,0.5,2.9,1e-4,0,0,1e-4,0,1e-6\n")
    m = read_map_csv(p)
    assert np.isnan(m.z[0]) and m.z[1] == 2.9 and np.isnan(m.cov[0]).all()
    assert m.cov[1].tolist() == np.diag([1e-4, 1e-4, 1e-6]).tolist()
    assert map_csv_text(m).splitlines()[1] == "a,1.0,2.0,0.5,,,,,,,"


@pytest.mark.parametrize("text, parts", [
    ("id,x,y\na,1,2\n", ["header", "missing: theta"]),
    ("id,x,y,theta\na,1,2,0.1\na,3,4,0.2\n", ["line 3, id", "unique", "line 2"]),
    ("id,x,y,theta\n,1,2,0.1\n", ["line 2, id", "non-empty"]),
    ("id,x,y,theta\na,1,abc,0.1\n", ["line 2, y", "'abc'"]),
    ("id,x,y,theta\na,1,nan,0.1\n", ["line 2, y", "finite"]),
    ("id,x,y,theta,z\na,1,2,0.1,high\n", ["line 2, z", "'high'"]),
    ("id,x,y,theta,cov_xx\na,1,2,0.1,1\n", ["header", "covariance columns"]),
    ("id,x,y,theta,cov_xx,cov_xy,cov_xt,cov_yy,cov_yt,cov_tt\na,1,2,0.1,1,0,0,,0,1\n",
     ["line 2, cov_yy", "all given or all absent"]),
    ("id,x,y,theta,cov_xx,cov_xy,cov_xt,cov_yy,cov_yt,cov_tt\na,1,2,0.1,1,2,0,1,0,1\n",
     ["line 2, cov", "positive semi-definite"]),
    ("id,x,y,theta\na,1,2\n", ["line 2", "4 fields"]),
])
def test_map_csv_errors_are_one_line(tmp_path, text, parts):
    bad = put(tmp_path / "bad.csv", text)
    one_line_error(lambda: read_map_csv(bad), "bad.csv", *parts)


# ------------------------------------------------------------------------------------ GeoJSON
def test_geojson_carries_the_crosses_in_the_building_frame(tmp_path):
    m = sim_map()
    # one covariance with a known error ellipse: semi-axes 3 mm and 1 mm, turned by 30 degrees
    c, s = np.cos(np.pi / 6), np.sin(np.pi / 6)
    R = np.array([[c, -s], [s, c]])
    m.cov[0] = np.diag([0.0, 0.0, 1e-6])
    m.cov[0][:2, :2] = R @ np.diag([0.003 ** 2, 0.001 ** 2]) @ R.T
    write_map(tmp_path / "map.yaml", m)
    r = invoke("geojson", tmp_path / "map.yaml", "-o", tmp_path / "map.geojson")
    assert r.exit_code == 0, r.output
    doc = json.loads((tmp_path / "map.geojson").read_text())
    assert doc["type"] == "FeatureCollection" and "crs" not in doc
    feats = doc["features"]
    assert [f["properties"]["id"] for f in feats] == m.ids == [f["id"] for f in feats]
    xy = np.array([f["geometry"]["coordinates"] for f in feats])
    assert all(f["type"] == "Feature" and f["geometry"]["type"] == "Point" for f in feats)
    assert same_bits(xy, m.xyt[:, :2])
    assert same_bits([f["properties"]["theta"] for f in feats], m.xyt[:, 2])
    z = [np.nan if f["properties"]["z"] is None else f["properties"]["z"] for f in feats]
    assert same_bits(z, m.z)
    assert all(f["properties"]["frame"] == "building" for f in feats)
    sig = [f["properties"]["sigma_xy"] for f in feats]
    assert abs(sig[0] - 0.003) < 1e-12
    assert [s_ is None for s_ in sig] == list(np.isnan(m.cov[:, 0, 0]))
    assert map_to_geojson(m) == doc


# --------------------------------------------------------------------------- CLI: shared rules
def test_every_export_refuses_to_overwrite_and_reports_bad_inputs_in_one_line(tmp_path):
    m = sim_map()
    write_map(tmp_path / "map.yaml", m)
    write_map_csv(tmp_path / "map.csv", m)
    write_poses(tmp_path / "poses.csv", sim_poses())
    cam = lens_camera("LENSMODEL_OPENCV5")
    write_calib(tmp_path / "calib.yaml", cam)
    write_camera_info(tmp_path / "ci.yaml", cam)
    write_geojson(tmp_path / "g.geojson", m)
    runs = [("camera-info", "calib.yaml", []), ("tum", "poses.csv", []),
            ("map-csv", "map.yaml", []), ("map-from-csv", "map.csv", []),
            ("geojson", "map.yaml", []),
            ("calib-from-camera-info", "ci.yaml", ["--mount", "0.1,0,-1.5", "--h", "2.5"])]
    bad = put(tmp_path / "broken.txt", "format: ceilnav.map\nversion: 7\n: : :\n")
    for cmd, src, extra in runs:
        out = tmp_path / f"out-{cmd}"
        assert invoke(cmd, tmp_path / src, *extra, "-o", out).exit_code == 0
        before = out.read_bytes()
        r = invoke(cmd, tmp_path / src, *extra, "-o", out)
        assert r.exit_code == 2 and "--force" in r.output, (cmd, r.output)
        assert len(r.output.strip().splitlines()) == 1
        r = invoke(cmd, tmp_path / src, *extra, "-o", out, "--force")
        assert r.exit_code == 0 and out.read_bytes() == before, (cmd, r.output)
        r = invoke(cmd, bad, *extra, "-o", tmp_path / f"never-{cmd}")
        assert r.exit_code == 2, (cmd, r.output)
        assert len(r.output.strip().splitlines()) == 1 and "broken.txt" in r.output, r.output
        assert "Traceback" not in r.output and not (tmp_path / f"never-{cmd}").exists()
    assert not list(tmp_path.glob(".*.tmp"))
