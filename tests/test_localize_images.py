"""End to end on rendered images: simulate a relocalization drive, detect, localize, compare."""

import numpy as np
import pytest
from click.testing import CliRunner

from ceilnav.model.angles import wrap_pi
from ceilnav.formats import read_poses
from ceilnav.sim.scenarios import build_scenario, write_scenario
from cli.localize_cmd import main as localize_main


@pytest.fixture(scope="module")
def relocalization(tmp_path_factory):
    out = tmp_path_factory.mktemp("reloc")
    scn = build_scenario("relocalization", seed=2, fps=2.0)
    write_scenario(scn, out, seed=2)
    return out, scn


@pytest.mark.slow
def test_localize_drive_runs_the_detector_and_meets_the_accuracy_targets(relocalization,
                                                                          tmp_path):
    out, scn = relocalization
    poses = tmp_path / "poses.csv"
    r = CliRunner().invoke(localize_main, [
        "--drive", str(out / "drive"), "--calib", str(out / "truth" / "calib.yaml"),
        "--map", str(out / "truth" / "map.yaml"), "--detector-config",
        "sample_configs/detector.yaml", "-o", str(poses)])
    assert r.exit_code == 0, r.output
    p = read_poses(poses)
    st = np.array(p.status)
    ok = st == "ok"
    assert ok.mean() > 0.95
    e = p.xyt[ok] - scn.truth[ok]
    e[:, 2] = wrap_pi(e[:, 2])
    assert np.sqrt(np.mean(np.sum(e[:, :2] ** 2, 1))) < 0.003  # position RMS under 3 mm
    assert np.degrees(np.sqrt(np.mean(e[:, 2] ** 2))) < 0.05  # heading RMS under 0.05 deg
    # the kidnapping: never a confident wrong pose, back within a few frames
    k = scn.kidnap_frame
    err = np.hypot(*(p.xyt[:, :2] - scn.truth[:, :2]).T)
    assert not np.any(ok[k:k + 5] & ~(err[k:k + 5] < 0.01))
    back = np.flatnonzero(ok[k:] & (err[k:] < 0.003))
    assert len(back) and back[0] <= 3
