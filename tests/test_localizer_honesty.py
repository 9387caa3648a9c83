"""Never confidently wrong when the input is off (issue 14, part 3), against the simulator's truth.

Each case is the relocalization scenario's drive (ceilnav.sim.faults) with one fault the
localizer is not told about; the localizer may say 'ambiguous' or 'lost', but no frame it calls
'ok' may be more than 0.5 m from the truth, and it must say why. The clean drive stays as it
was: every frame ok, sub-millimetre.
"""

from pathlib import Path

import numpy as np
import pytest

from ceilnav.formats import Detections, read_detections, to_symmetric, write_detections
from ceilnav.localize.localizer import LocalizerConfig
from ceilnav.model.angles import quarter_diff
from ceilnav.sim.faults import SIGMA_PX, SIGMA_THETA, faulty_drive
from ceilnav.sim.scenarios import scenario_camera


def _run(fault, seed=0):
    case = faulty_drive(fault, seed)
    outs, loc = case.localize()
    st = np.array([o.status for o in outs])
    err = np.array([np.hypot(*(o.pose[:2] - case.truth[i, :2])) if o.pose is not None
                    else np.nan for i, o in enumerate(outs)])
    return outs, st, err, loc


def test_clean_drive_every_frame_ok_sub_millimetre():
    outs, st, err, loc = _run("clean")
    assert np.all(st == "ok")
    assert 1e3 * np.sqrt(np.mean(err ** 2)) < 0.8
    assert all(o.reason == "" for o in outs)
    assert loc.monitor.summary() == []


@pytest.mark.slow
@pytest.mark.parametrize("fault, cause", [
    ("one-arm", "angles"), ("angle-bias", None), ("scale", None), ("mount-yaw", "positions"),
    ("mirrored", None), ("other-building", None)])
def test_never_ok_and_far_off(fault, cause):
    outs, st, err, loc = _run(fault)
    ok = st == "ok"
    assert not np.any(ok & (err > 0.5)), np.flatnonzero(ok & (err > 0.5))
    assert np.mean(ok) < 0.02  # the input is off: (almost) nothing is vouched for
    assert all(o.reason for o in outs if o.status != "ok")
    if cause:  # it says what disagrees
        assert any(w.startswith(cause) for w in loc.monitor.summary())


def test_one_arm_angles_differ_by_degrees_and_convert_back_exactly():
    """The one-arm convention through the camera model and back (symmetric_from_one_arm)."""
    for mirrored in (False, True):
        cam = scenario_camera(mirrored)
        rng = np.random.default_rng(3)
        n = 4000
        poses = np.c_[rng.uniform(-1, 1, (n, 2)), rng.uniform(-np.pi, np.pi, n)]
        crosses = np.c_[rng.uniform(-1.5, 1.5, (n, 2)), rng.uniform(0, np.pi / 2, n)]
        q, sym = cam.project(poses, crosses)
        q1, one = cam.project_one_arm(poses, crosses)
        inside = cam.in_image(q, 5.0)
        assert np.allclose(q, q1)
        d_one = np.degrees(np.abs(quarter_diff(one, sym)))[inside]
        assert d_one.max() > 5.0  # several degrees near the edge of this lens
        det = Detections(np.arange(n) * 0.1, q1, one, angle_convention="one-arm")
        back = to_symmetric(det, cam)
        kept = np.flatnonzero(np.isin(det.t, back.t))
        seen = np.flatnonzero(inside)
        assert np.mean(np.isin(seen, kept)) > 0.9  # the arm is identified for most crosses
        d = np.degrees(np.abs(quarter_diff(back.theta, sym[kept])))
        assert d[inside[kept]].max() < 1e-7  # and converted exactly
        dropped = np.degrees(one[np.setdiff1d(seen, kept)])
        assert np.all((dropped < 20.0) | (dropped > 70.0))  # near 0 and pi/2 only


def test_declared_convention_round_trips(tmp_path):
    det = Detections([0.0, 0.1], [[10.0, 20.0], [30.0, 40.5]], [0.25, 1.5],
                     extra={"sigma_px": np.array([0.2, 0.3])}, angle_convention="one-arm")
    p = tmp_path / "det.csv"
    write_detections(p, det)
    assert p.read_text().startswith("# angle: one-arm\n")
    back = read_detections(p)
    assert back.angle_convention == "one-arm"
    assert np.array_equal(back.theta, det.theta) and np.array_equal(back.uv, det.uv)
    assert np.array_equal(back.extra["sigma_px"], det.extra["sigma_px"])
    assert back.lines.tolist() == [3, 4]  # lines counted in the file, the comment included
    assert read_detections(p, "one-arm").angle_convention == "one-arm"
    # a symmetric file has no comment line (as survey detect writes them)
    write_detections(p, Detections([0.0], [[1.0, 2.0]], [0.5]), force=True)
    assert p.read_text().startswith("t,u,v,theta\n")
    assert read_detections(p).angle_convention == "symmetric"
    assert read_detections(p, "one-arm").angle_convention == "one-arm"


def test_declared_convention_errors_name_the_file(tmp_path):
    from ceilnav.errors import FormatError

    p = tmp_path / "det.csv"
    p.write_text("# angle: one arm\nt,u,v,theta\n0,1,2,0.3\n")
    with pytest.raises(FormatError, match=r"det.csv: '# angle:' line: expected symmetric or "
                                          r"one-arm, got 'one arm'"):
        read_detections(p)
    p.write_text("# angle: one-arm\nt,u,v,theta\n0,1,2,0.3\n")
    with pytest.raises(FormatError, match=r"det.csv: .*expected 'symmetric'.*got 'one-arm'"):
        read_detections(p, "symmetric")


@pytest.mark.slow
def test_one_arm_file_declared_localizes_like_symmetric(tmp_path):
    """The one-arm drive, declared as such: converted on read, the localizer is back to ok."""
    from ceilnav.formats import Drive
    from ceilnav.formats.calib import Calibration
    from ceilnav.formats.landmark_map import Map
    from ceilnav.localize.drive import localize_drive

    case = faulty_drive("one-arm", 0)
    det = case.detections
    p = tmp_path / "det.csv"
    write_detections(p, Detections(case.t[det.frame], det.uv, det.theta,
                                   angle_convention="one-arm"))
    drive = Drive(tmp_path, case.t, [tmp_path / "none"] * len(case.t),
                  np.c_[case.t, case.odometry])
    res = localize_drive(drive, Calibration(case.calib_camera), Map.from_arrays(case.map_xyt,
                         z=case.map_z), read_detections(p),
                         LocalizerConfig(sigma_px=SIGMA_PX, sigma_theta=SIGMA_THETA))
    st = np.array(res.poses.status)
    err = np.hypot(*(res.poses.xyt - case.truth)[:, :2].T)
    assert np.mean(st == "ok") > 0.97
    assert not np.any((st == "ok") & (err > 0.005))


def test_poses_reason_column_round_trips(tmp_path):
    from ceilnav.formats import Poses, read_poses, write_poses

    n = 3
    poses = Poses([0.0, 0.1, 0.2], [[1.0, 2.0, 0.5], [1.1, 2.0, 0.5], [np.nan] * 3],
                  ["ok", "ambiguous", "lost"], np.full((n, 3, 3), np.nan),
                  reason=["", "angles disagree with the map: mean +2.00 deg, spread 0.3 deg",
                          "no crosses in view"])
    p = tmp_path / "poses.csv"
    write_poses(p, poses)
    assert p.read_text().splitlines()[0].endswith(",cov_tt,reason")
    got = read_poses(p)
    assert got.reason == poses.reason and got.status == poses.status


def _write_case(folder, case, convention):
    """A drive folder (placeholder frames), map, calibration and a detections CSV declaring
    ``convention`` (None: no declaration) for a faulty drive."""
    import cv2

    from ceilnav.formats import Map, write_calib, write_drive, write_map
    from ceilnav.formats.atomic import atomic_write_bytes

    drive = folder / "drive"
    (drive / "frames").mkdir(parents=True)
    ok, png = cv2.imencode(".png", np.full((1, 1), 255, np.uint8))
    names = [f"frames/{i:05d}.png" for i in range(len(case.t))]
    for n in names:
        atomic_write_bytes(drive / n, png.tobytes())
    write_drive(drive, case.t, names, np.c_[case.t, case.odometry])
    write_map(folder / "map.yaml", Map.from_arrays(case.map_xyt, z=case.map_z))
    write_calib(folder / "calib.yaml", case.calib_camera)
    det = case.detections
    write_detections(folder / "det.csv", Detections(case.t[det.frame], det.uv, det.theta,
                                                    angle_convention=convention or "symmetric"))
    return folder


@pytest.mark.slow
def test_localize_command_warns_and_reads_the_declared_convention(tmp_path):
    from click.testing import CliRunner

    from ceilnav.formats import read_poses
    from cli.localize_cmd import main

    case = faulty_drive("one-arm", 0)
    truth = case.truth
    for convention, flag in ((None, []), ("one-arm", []), (None, ["--angle-convention",
                                                                   "one-arm"])):
        folder = _write_case(tmp_path / f"{convention}-{len(flag)}", case, convention)
        args = ["--drive", str(folder / "drive"), "--calib", str(folder / "calib.yaml"),
                "--map", str(folder / "map.yaml"), "--detections", str(folder / "det.csv"),
                "--sigma-px", "0.15", "-o", str(folder / "poses.csv")] + flag
        r = CliRunner().invoke(main, args)
        assert r.exit_code == 0, r.output
        poses = read_poses(folder / "poses.csv")
        st = np.array(poses.status)
        err = np.hypot(*(poses.xyt - truth)[:, :2].T)
        if convention is None and not flag:  # one-arm angles taken for symmetric ones
            assert "warning" in r.output and "angles disagree with the map" in r.output
            # (the default angle sigma, 0.5 deg, lets a few frames near the image centre pass:
            # right to the millimetre)
            assert np.mean(st == "ok") < 0.1 and not np.any((st == "ok") & (err > 0.005))
            assert all(poses.reason[i] for i in np.flatnonzero(st != "ok"))
        else:  # declared: converted on read
            assert "warning" not in r.output
            assert np.mean(st == "ok") > 0.97 and not np.any((st == "ok") & (err > 0.005))


@pytest.mark.slow
def test_localize_drive_warns_when_nothing_matches():
    """Another building's crosses: no frame ok, and the warning says nothing matches."""
    from ceilnav.formats import Drive
    from ceilnav.formats.calib import Calibration
    from ceilnav.formats.landmark_map import Map
    from ceilnav.localize.drive import localize_drive

    case = faulty_drive("other-building", 0)
    det = case.detections
    drive = Drive(Path("drive"), case.t, [Path("none")] * len(case.t),
                  np.c_[case.t, case.odometry])
    res = localize_drive(drive, Calibration(case.calib_camera),
                         Map.from_arrays(case.map_xyt, z=case.map_z),
                         Detections(case.t[det.frame], det.uv, det.theta),
                         LocalizerConfig(sigma_px=SIGMA_PX, sigma_theta=SIGMA_THETA))
    assert res.counts["ok"] == 0
    assert any(w.startswith("nothing matches") for w in res.warnings)
