"""The `localize` and `survey demo` commands, driven as a user would, through their files."""

import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

from ceilnav.formats import read_poses
from cli.localize_cmd import main as localize_main
from cli.demo import run_demo


@pytest.fixture(scope="module")
def demo(demo_run):
    return demo_run


@pytest.mark.slow
def test_demo_calibrates_surveys_and_localizes_to_millimetres(demo):
    out, res = demo
    assert abs(float(res.value("k = f/h error").split()[0])) < 0.05  # percent
    assert float(res.value("mount offset error").split()[0]) < 2.0  # mm
    assert res.value("crosses found").startswith("96 of 96 (0 extra)")
    assert float(res.value("position RMS (no alignment)").split()[0]) < 3.0  # mm
    assert float(res.value("orientation RMS").split()[0]) < 0.1  # deg
    assert float(res.value("position RMS").split()[0]) < 3.0  # mm, localization
    assert float(res.value("heading RMS").split()[0]) < 0.05  # deg
    # the reported covariance carries the map's and the calibration's own errors
    assert 1.5 < float(res.value("NEES mean (3 = honest)")) < 5.0


@pytest.mark.slow
def test_localize_command_writes_poses_that_match_the_demo(demo, tmp_path):
    out, _ = demo
    args = ["--drive", str(out / "run-drive"), "--calib", str(out / "calib.yaml"), "--map",
            str(out / "map.yaml"), "--detections", str(out / "run-drive" / "detections.csv"),
            "--sigma-px", "0.15", "-o", str(tmp_path / "p.csv")]
    r = CliRunner().invoke(localize_main, args)
    assert r.exit_code == 0, r.output
    assert "ok" in r.output
    mine, theirs = read_poses(tmp_path / "p.csv"), read_poses(out / "poses.csv")
    ok = np.array(theirs.status) == "ok"
    assert np.mean(np.array(mine.status)[ok] == "ok") > 0.99
    # refusing to overwrite without --force, with a one-line error
    r = CliRunner().invoke(localize_main, args)
    assert r.exit_code == 2 and "--force" in r.output and "Traceback" not in r.output


@pytest.mark.slow
def test_localize_bad_map_is_one_line_error(demo, tmp_path):
    out, _ = demo
    bad = tmp_path / "map.yaml"
    bad.write_text("format: ceilnav.map\nversion: 7\nlandmarks: []\n")
    r = CliRunner().invoke(localize_main, ["--drive", str(out / "run-drive"), "--calib",
                                           str(out / "calib.yaml"), "--map", str(bad),
                                           "--detections",
                                           str(out / "run-drive" / "detections.csv"),
                                           "-o", str(tmp_path / "p.csv")])
    assert r.exit_code == 2
    line = r.output.strip()
    assert "\n" not in line and "map.yaml" in line and "version" in line
    assert not (tmp_path / "p.csv").exists()


@pytest.mark.slow
def test_console_scripts_show_help():
    for mod in ("cli.localize_cmd", "cli.survey_cmd", "cli.calib_cmd"):
        r = subprocess.run([sys.executable, "-m", mod, "--help"], capture_output=True, text=True)
        assert r.returncode == 0 and "Usage" in r.stdout


def test_print_config_round_trips_through_a_settings_file(tmp_path):
    r = CliRunner().invoke(localize_main, ["--print-config", "--sigma-px", "0.7"])
    assert r.exit_code == 0 and "sigma_px: 0.7" in r.output
    cfg = tmp_path / "loc.yaml"
    cfg.write_text(r.output)
    r2 = CliRunner().invoke(localize_main, ["--print-config", "--config", str(cfg)])
    assert r2.output == r.output
    cfg.write_text(r.output + "sigma_pz: 3\n")
    r3 = CliRunner().invoke(localize_main, ["--print-config", "--config", str(cfg)])
    assert r3.exit_code == 2 and "sigma_pz" in r3.output


def test_the_sample_config_loads():
    from pathlib import Path
    sample = Path(__file__).parent.parent / "sample_configs" / "localizer.yaml"
    r = CliRunner().invoke(localize_main, ["--print-config", "--config", str(sample)])
    assert r.exit_code == 0 and "odometry_alpha" in r.output


def test_demo_refuses_a_folder_that_is_not_its_own(tmp_path, monkeypatch):
    from cli import demo as demo_module
    from cli.survey_cmd import DEMO_MARKER
    from cli.survey_cmd import main as survey_main

    (tmp_path / "map.yaml").write_text("mine\n")
    r = CliRunner().invoke(survey_main, ["demo", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "not a demo folder" in r.output and "Traceback" not in r.output
    assert (tmp_path / "map.yaml").read_text() == "mine\n"
    # its own folder (the marker a finished demo leaves) is rewritten without --force
    (tmp_path / DEMO_MARKER).write_text("")
    seen = {}

    class Done:
        def table(self):
            return "table"

    def fake_run_demo(out, seed, force):
        seen["force"] = force
        return Done()

    monkeypatch.setattr(demo_module, "run_demo", fake_run_demo)
    r = CliRunner().invoke(survey_main, ["demo", "--out", str(tmp_path)])
    assert r.exit_code == 0 and seen["force"] is True, r.output


def test_sigma_px_flag_is_checked_and_wins_over_the_file(tmp_path):
    for bad in ("-1", "0", "abc"):
        r = CliRunner().invoke(localize_main, ["--print-config", "--sigma-px", bad])
        line = r.output.strip()
        assert r.exit_code == 2 and "\n" not in line and line.startswith("error: "), r.output
        assert "--sigma-px" in line and "Traceback" not in r.output
    cfg = tmp_path / "loc.yaml"
    cfg.write_text("format: ceilnav.localizer-config\nversion: 1\nsigma_px: 0.4\n"
                   "kidnap_frames: 5\n")
    r = CliRunner().invoke(localize_main, ["--print-config", "--config", str(cfg),
                                           "--sigma-px", "0.2"])
    assert r.exit_code == 0 and "sigma_px: 0.2\n" in r.output and "kidnap_frames: 5\n" in r.output
