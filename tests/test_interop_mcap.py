"""MCAP output: read back with the mcap reader and its ROS 2 decoder (not ceilnav's code), every
pose equals poses.csv, every cross is drawn at its map position, every detection at the
simulator's true robot-frame position; the schemas parse with rosbags' independent .msg parser
and have ROS 2 Humble's and Jazzy's wire layout; the CLI paths and --force."""

import numpy as np
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.typesys import Stores, get_typestore, get_types_from_msg

from ceilnav.errors import CeilnavError
from ceilnav.formats import (Detections, Map, Poses, read_map, read_poses, write_calib,
                             write_detections, write_map, write_poses)
from ceilnav.interop.mcap_out import write_results_mcap
from ceilnav.model.angles import wrap_pi
from ceilnav.sim.detections import simulate_detections
from ceilnav.sim.frames import random_camera
from ceilnav.sim.trajectory import loop
from ceilnav.sim.world import map_for_area
from cli.export_cmd import main as export_main

SEP = "=" * 80 + "\n"
TYPES = {"/ceilnav/map": "visualization_msgs/msg/MarkerArray",
         "/ceilnav/pose": "geometry_msgs/msg/PoseWithCovarianceStamped",
         "/tf": "tf2_msgs/msg/TFMessage",
         "/ceilnav/detections": "visualization_msgs/msg/MarkerArray",
         "/ceilnav/status": "diagnostic_msgs/msg/DiagnosticArray"}


def read_back(path):
    """topic -> [(log_time, decoded message)], the channels and schemas, the header profile."""
    out = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        profile = reader.get_header().profile
        for schema, channel, message, decoded in reader.iter_decoded_messages(
                log_time_order=True):
            out.setdefault(channel.topic, []).append((message.log_time, decoded))
        summary = reader.get_summary()
    return out, summary, profile


def stamp_s(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


def yaw(q) -> float:
    assert q.x == 0.0 and q.y == 0.0
    assert abs(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2 - 1) < 1e-15
    return 2 * np.arctan2(q.z, q.w)


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """A seeded simulated localization: camera, true map and poses, noise-free detections, and
    poses.csv / map.yaml / detections.csv / calib.yaml written as a user has them."""
    rng = np.random.default_rng(11)
    cam = random_camera(rng, (640, 480), distortion=True, tilt_deg=0.5)
    xyt = map_for_area(rng, 40, density=0.8)
    side = float(np.max(xyt[:, :2]))
    truth = loop((side / 2, side / 2), side / 3, fps=5.0)  # (N, 3)
    n = len(truth)
    t = 1.7e9 + 0.2 * np.arange(n)  # epoch times: the stamps must keep them to the microsecond
    det = simulate_detections(cam, truth, xyt, rng, sigma_px=0.0, sigma_theta=0.0)
    cov_map = np.array([np.diag([1e-4, 4e-4, 1e-5]) for _ in xyt])
    cov_map[:, 0, 1] = cov_map[:, 1, 0] = 1e-4  # a tilted ellipse
    lmap = Map.from_arrays(xyt, cov=cov_map)
    lmap.cov[3] = np.nan  # a cross without a covariance has no ellipse
    status = ["ok"] * n
    status[5] = status[6] = "lost"
    status[9] = "ambiguous"
    noisy = truth + rng.normal(0, [1e-3, 1e-3, 1e-3], truth.shape)
    noisy[[5, 6]] = np.nan
    cov = np.array([np.diag(rng.uniform(1e-6, 4e-6, 3)) for _ in range(n)])
    cov[:, 0, 2] = cov[:, 2, 0] = 3e-7
    cov[[5, 6, 9]] = np.nan  # lost, and an ambiguous pose without a covariance
    folder = tmp_path_factory.mktemp("mcap")
    write_poses(folder / "poses.csv", Poses(t, noisy, status, cov))
    write_map(folder / "map.yaml", lmap)
    write_detections(folder / "detections.csv", Detections(t[det.frame], det.uv, det.theta))
    write_calib(folder / "calib.yaml", cam)
    return {"folder": folder, "camera": cam, "truth": truth, "xyt": xyt, "det": det, "t": t}


@pytest.fixture(scope="module")
def exported(sim):
    f = sim["folder"]
    out = f / "out.mcap"
    r = CliRunner().invoke(export_main, ["mcap", "--map", str(f / "map.yaml"), "--poses",
                                         str(f / "poses.csv"), "--detections",
                                         str(f / "detections.csv"), "--calib",
                                         str(f / "calib.yaml"), "-o", str(out)])
    assert r.exit_code == 0, r.output
    return read_back(out)


def test_every_pose_equals_poses_csv(sim, exported):
    msgs, _, _ = exported
    poses = read_poses(sim["folder"] / "poses.csv")
    posed = [i for i, s in enumerate(poses.status) if s != "lost"]
    assert len(msgs["/ceilnav/pose"]) == len(posed) == len(poses) - 2
    for (log_time, m), (_, tf), i in zip(msgs["/ceilnav/pose"], msgs["/tf"], posed):
        assert m.header.frame_id == "map"
        assert abs(stamp_s(m.header.stamp) - poses.t[i]) < 1e-6  # epoch t: float64 has 0.24 us
        assert log_time == m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec
        assert abs(log_time - round(poses.t[i] * 1e9)) <= 256  # ns, float64 resolution at 1.7e9
        p = m.pose.pose
        assert (p.position.x, p.position.y, p.position.z) == (poses.xyt[i, 0], poses.xyt[i, 1],
                                                              0.0)
        assert abs(wrap_pi(yaw(p.orientation) - poses.xyt[i, 2])) < 1e-15
        c6 = np.array(m.pose.covariance).reshape(6, 6)
        if np.all(np.isfinite(poses.cov[i])):
            planar = np.ix_([0, 1, 5], [0, 1, 5])
            assert np.array_equal(c6[planar], poses.cov[i])  # bit for bit
            assert c6[2, 2] == c6[3, 3] == c6[4, 4] == 1e6
            rest = c6.copy()
            rest[planar] = 0
            rest[[2, 3, 4], [2, 3, 4]] = 0
            assert not rest.any()
        else:
            assert poses.status[i] == "ambiguous" and not c6.any()  # unknown: all zeros
        # the same pose as the transform map -> base_link
        (x,) = tf.transforms
        assert (x.header.frame_id, x.child_frame_id) == ("map", "base_link")
        # (each schema decodes to classes of its own: compare the fields)
        assert stamp_s(x.header.stamp) == stamp_s(m.header.stamp)
        assert (x.transform.translation.x, x.transform.translation.y) == (p.position.x,
                                                                          p.position.y)
        r, q = x.transform.rotation, p.orientation
        assert (r.x, r.y, r.z, r.w) == (q.x, q.y, q.z, q.w)


def test_status_of_every_frame(sim, exported):
    msgs, _, _ = exported
    poses = read_poses(sim["folder"] / "poses.csv")
    assert len(msgs["/ceilnav/status"]) == len(poses)
    levels = {"ok": 0, "ambiguous": 1, "lost": 2}
    for (_, m), s, t in zip(msgs["/ceilnav/status"], poses.status, poses.t):
        (st,) = m.status
        assert st.level == levels[s] and st.message == s and st.name == "ceilnav/localizer"
        assert abs(stamp_s(m.header.stamp) - t) < 1e-6
        values = {kv.key: kv.value for kv in st.values}
        assert values["status"] == s
        assert ("x" in values) == (s != "lost")


def test_every_cross_is_drawn_at_its_map_position(sim, exported):
    msgs, _, _ = exported
    ((log_time, arr),) = msgs["/ceilnav/map"]
    assert log_time == msgs["/ceilnav/pose"][0][0]  # at the first frame, before everything
    lmap = read_map(sim["folder"] / "map.yaml")
    by = {}
    for mk in arr.markers:
        assert mk.header.frame_id == "map" and mk.action == 0
        by.setdefault(mk.ns, {})[mk.id] = mk
    assert sorted(by["crosses"]) == list(range(len(sim["xyt"])))
    assert sorted(by["ids"]) == list(range(len(sim["xyt"])))
    assert sorted(by["ellipses"]) == [j for j in range(len(sim["xyt"])) if j != 3]
    for j, (x, y, th) in enumerate(sim["xyt"]):  # the simulator's crosses
        mk = by["crosses"][j]
        assert mk.type == 5  # LINE_LIST
        pts = np.array([[p.x, p.y, p.z] for p in mk.points])  # (4, 3): two arms
        assert pts.shape == (4, 3) and not pts[:, 2].any()
        assert np.allclose(pts[0:2].mean(0)[:2], [x, y], atol=1e-12, rtol=0)  # arm 1's middle
        assert np.allclose(pts[2:4].mean(0)[:2], [x, y], atol=1e-12, rtol=0)  # arm 2's
        arms = pts[1::2, :2] - pts[0::2, :2]
        assert np.allclose(np.hypot(*arms.T), 0.2, atol=1e-12)
        ang = np.arctan2(arms[:, 1], arms[:, 0])
        assert np.all(np.abs(wrap_pi(4 * (ang - th)) / 4) < 1e-12)  # the arms, modulo pi/2
        assert abs(np.cos(ang[0] - ang[1])) < 1e-12  # perpendicular
        assert by["ids"][j].text == lmap.ids[j] and by["ids"][j].type == 9
        if j == 3:
            continue
        ring = by["ellipses"][j]
        assert ring.type == 4  # LINE_STRIP
        d = np.array([[p.x - x, p.y - y] for p in ring.points])
        assert np.array_equal(d[0], d[-1])  # closed
        m2 = np.einsum("ki,ij,kj->k", d, np.linalg.inv(lmap.cov[j][:2, :2]), d)
        assert np.allclose(m2, 1.0, atol=1e-9)  # on the 1-sigma ellipse


def test_every_detection_is_drawn_at_the_true_robot_frame_position(sim, exported):
    msgs, _, _ = exported
    det, truth, xyt, t = sim["det"], sim["truth"], sim["xyt"], sim["t"]
    assert len(msgs["/ceilnav/detections"]) == len(truth)
    n_checked = 0
    for i, (log_time, arr) in enumerate(msgs["/ceilnav/detections"]):
        (mk,) = arr.markers
        assert mk.header.frame_id == "base_link" and abs(stamp_s(mk.header.stamp) - t[i]) < 1e-6
        rows = det.rows_of(i)
        if len(rows) == 0:
            assert mk.action == 2  # DELETE the previous frame's
            continue
        assert mk.action == 0 and mk.type == 5
        pts = np.array([[p.x, p.y] for p in mk.points]).reshape(-1, 4, 2)
        assert len(pts) == len(rows)
        x, y, th = truth[i]
        c, s = np.cos(th), np.sin(th)
        for k, j in enumerate(det.landmark[rows]):
            rel = xyt[j, :2] - [x, y]
            want = [c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]]  # R(theta)^T (m - r)
            centre = pts[k].mean(0)
            assert np.hypot(*(centre - want)) < 1e-6, (i, k)
            arm = pts[k, 1] - pts[k, 0]
            ang = np.arctan2(arm[1], arm[0])
            assert abs(wrap_pi(4 * (ang - (xyt[j, 2] - th)))) / 4 < 1e-6  # modulo pi/2
            n_checked += 1
    assert n_checked == len(det.frame) > 100


def test_schemas_are_embedded_and_parse_with_rosbags(exported):
    msgs, summary, profile = exported
    assert profile == "ros2"
    stores = {s: get_typestore(s) for s in (Stores.ROS2_HUMBLE, Stores.ROS2_JAZZY)}
    topics = {ch.topic: ch for ch in summary.channels.values()}
    assert set(topics) == set(TYPES) == set(msgs)
    for topic, ch in topics.items():
        assert ch.message_encoding == "cdr"
        schema = summary.schemas[ch.schema_id]
        assert schema.name == TYPES[topic] and schema.encoding == "ros2msg"
        sections = schema.data.decode().split(SEP)
        parsed = get_types_from_msg(sections[0], schema.name)
        names = {schema.name}
        for sec in sections[1:]:
            head, body = sec.split("\n", 1)
            assert head.startswith("MSG: ") and head.count("/") == 1  # MSG: pkg/Name
            pkg, name = head[5:].split("/")
            names.add(f"{pkg}/msg/{name}")
            parsed.update(get_types_from_msg(body, f"{pkg}/msg/{name}"))
        # every type the schema uses is defined in it: the message needs nothing else
        used = {d for _, (_, fields) in parsed.items() for _, (kind, d) in fields
                if kind.name == "NAME"}  # a field of a message type
        used |= {d[0][1] for _, (_, fields) in parsed.items() for _, (kind, d) in fields
                 if kind.name in ("SEQUENCE", "ARRAY") and d[0][0].name == "NAME"}
        assert "std_msgs/msg/Header" in used and used <= names == set(parsed), (topic, used)
        # ... with the wire layout of ROS 2 Humble and Jazzy (constants may differ)
        for store in stores.values():
            for name, (_, fields) in parsed.items():
                assert fields == store.fielddefs[name][1], (topic, name)


def test_map_only_and_detections_without_poses(sim, tmp_path):
    f = sim["folder"]
    lmap = read_map(f / "map.yaml")
    s = write_results_mcap(tmp_path / "map.mcap", lmap)
    assert s.counts == {"/ceilnav/map": 1}
    msgs, summary, _ = read_back(tmp_path / "map.mcap")
    assert set(msgs) == {"/ceilnav/map"} and len(summary.schemas) == 1
    det = Detections(t=[0.5, 0.5, 2.0], uv=[[300, 200], [100, 120], [320, 240]],
                     theta=[0.1, 0.2, 0.3])
    s = write_results_mcap(tmp_path / "det.mcap", None, None, det, sim["camera"])
    assert s.counts == {"/ceilnav/detections": 2}  # the detections' own frames
    msgs, _, _ = read_back(tmp_path / "det.mcap")
    assert [len(a.markers[0].points) for _, a in msgs["/ceilnav/detections"]] == [8, 4]
    with pytest.raises(CeilnavError, match="calibration"):
        write_results_mcap(tmp_path / "x.mcap", None, None, det, None)


def test_export_refuses_to_overwrite_without_force(sim, tmp_path):
    f = sim["folder"]
    out = tmp_path / "o.mcap"
    out.write_bytes(b"mine")
    args = ["mcap", "--map", str(f / "map.yaml"), "-o", str(out)]
    r = CliRunner().invoke(export_main, args)
    assert r.exit_code == 2 and "--force" in r.output and "Traceback" not in r.output
    assert out.read_bytes() == b"mine"
    r = CliRunner().invoke(export_main, args + ["--force"])
    assert r.exit_code == 0, r.output
    assert len(read_back(out)[0]["/ceilnav/map"]) == 1
    r = CliRunner().invoke(export_main, ["mcap", "--map", str(f / "map.yaml"), "--detections",
                                         str(f / "detections.csv"), "-o", str(tmp_path / "d")])
    assert r.exit_code == 2 and "--calib" in r.output and not (tmp_path / "d").exists()
    write_poses(tmp_path / "neg.csv", Poses([-0.5, 0.0], [[0, 0, 0], [0.1, 0, 0]], ["ok", "ok"],
                                             np.full((2, 3, 3), np.nan)))
    r = CliRunner().invoke(export_main, ["mcap", "--map", str(f / "map.yaml"), "--poses",
                                         str(tmp_path / "neg.csv"), "-o", str(tmp_path / "n")])
    assert r.exit_code == 2 and r.output.count("\n") == 1, r.output
    assert "neg.csv: t: expected times from 0 s on" in r.output and "-0.5" in r.output
    assert not (tmp_path / "n").exists()
    bad = tmp_path / "bad.yaml"
    bad.write_text("format: ceilnav.map\nversion: 7\nlandmarks: []\n")
    r = CliRunner().invoke(export_main, ["mcap", "--map", str(bad), "-o", str(tmp_path / "b")])
    assert r.exit_code == 2 and "bad.yaml" in r.output and r.output.count("\n") == 1
    assert not (tmp_path / "b").exists()


# ---------------------------------------------------------------- localize / survey solve --mcap
@pytest.mark.slow
def test_localize_writes_the_mcap_of_its_poses(demo_run, tmp_path):
    from cli.localize_cmd import main as localize_main

    out, _ = demo_run
    args = ["--drive", str(out / "run-drive"), "--calib", str(out / "calib.yaml"), "--map",
            str(out / "map.yaml"), "--detections", str(out / "run-drive" / "detections.csv"),
            "-o", str(tmp_path / "p.csv"), "--mcap", str(tmp_path / "run.mcap")]
    r = CliRunner().invoke(localize_main, args)
    assert r.exit_code == 0, r.output
    poses = read_poses(tmp_path / "p.csv")
    msgs, _, _ = read_back(tmp_path / "run.mcap")
    posed = [i for i, s in enumerate(poses.status) if s != "lost"]
    assert len(msgs["/ceilnav/pose"]) == len(posed) > 0.9 * len(poses)
    for (_, m), i in zip(msgs["/ceilnav/pose"], posed):
        assert abs(stamp_s(m.header.stamp) - poses.t[i]) < 1e-9
        assert (m.pose.pose.position.x, m.pose.pose.position.y) == tuple(poses.xyt[i, :2])
        assert abs(wrap_pi(yaw(m.pose.pose.orientation) - poses.xyt[i, 2])) < 1e-15
    assert len(msgs["/ceilnav/status"]) == len(msgs["/ceilnav/detections"]) == len(poses)
    assert len([m for m in msgs["/ceilnav/map"][0][1].markers if m.ns == "crosses"]) == len(
        read_map(out / "map.yaml"))
    # an existing MCAP is refused before the work, and nothing is written
    (tmp_path / "p2.csv").unlink(missing_ok=True)
    before = (tmp_path / "run.mcap").read_bytes()
    args[args.index("-o") + 1] = str(tmp_path / "p2.csv")
    r = CliRunner().invoke(localize_main, args)
    assert r.exit_code == 2 and "run.mcap" in r.output and "--force" in r.output
    assert not (tmp_path / "p2.csv").exists() and (tmp_path / "run.mcap").read_bytes() == before
    r = CliRunner().invoke(localize_main, args + ["--force"])
    assert r.exit_code == 0, r.output


@pytest.mark.slow
def test_survey_solve_writes_the_mcap_of_its_map(demo_run, tmp_path):
    from cli.survey_cmd import main as survey_main

    out, _ = demo_run
    drive = out / "survey-drive"
    args = ["solve", "--drive", str(drive), "--calib", str(out / "calib.yaml"), "--detections",
            str(drive / "detections.csv"), "-o", str(tmp_path / "map.yaml"), "--poses",
            str(tmp_path / "poses.csv"), "--pose-covariances", "--mcap", str(tmp_path / "s.mcap")]
    (tmp_path / "s.mcap").write_bytes(b"mine")
    r = CliRunner().invoke(survey_main, args)  # refused before the work: nothing is written
    assert r.exit_code == 2 and "s.mcap" in r.output and "--force" in r.output
    assert not (tmp_path / "map.yaml").exists() and (tmp_path / "s.mcap").read_bytes() == b"mine"
    r = CliRunner().invoke(survey_main, args + ["--force"])
    assert r.exit_code == 0, r.output
    lmap, poses = read_map(tmp_path / "map.yaml"), read_poses(tmp_path / "poses.csv")
    msgs, _, _ = read_back(tmp_path / "s.mcap")
    crosses = {m.id: m for m in msgs["/ceilnav/map"][0][1].markers if m.ns == "crosses"}
    assert len(crosses) == len(lmap) > 10
    for j, (x, y, _) in enumerate(lmap.xyt):
        pts = np.array([[p.x, p.y] for p in crosses[j].points])
        assert np.allclose(pts.mean(0), [x, y], atol=1e-12, rtol=0)
    ellipses = [m for m in msgs["/ceilnav/map"][0][1].markers if m.ns == "ellipses"]
    assert len(ellipses) == len(lmap)  # a survey gives every cross a covariance
    assert len(msgs["/ceilnav/pose"]) == sum(s != "lost" for s in poses.status)
    for (_, m), i in zip(msgs["/ceilnav/pose"],
                         [i for i, s in enumerate(poses.status) if s != "lost"]):
        assert (m.pose.pose.position.x, m.pose.pose.position.y) == tuple(poses.xyt[i, :2])
        c6 = np.array(m.pose.covariance).reshape(6, 6)
        assert np.array_equal(c6[np.ix_([0, 1, 5], [0, 1, 5])], poses.cov[i])
