"""--config FILE and --print-config on every command; the sample configs load and round-trip;
--config means this command's settings file everywhere, the detector's file is --detector-config."""

from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from ceilnav.detect.settings import read_detector_config
from ceilnav.localize.config import read_localizer_config
from ceilnav.sim.scenarios import scenario_camera
from cli.calib_cmd import main as calib_main
from cli.export_cmd import main as export_main
from cli.localize_cmd import main as localize_main
from cli.survey_cmd import main as survey_main

SAMPLES = Path(__file__).parents[1] / "sample_configs"

# (command group, subcommand, sample file or None, section of the file)
COMMANDS = [
    (calib_main, ["intrinsics"], "calib.yaml", "intrinsics"),
    (calib_main, ["ceiling"], "calib.yaml", "ceiling"),
    (calib_main, ["check"], "calib.yaml", "check"),
    (survey_main, ["solve"], "survey.yaml", "solve"),
    (survey_main, ["detect"], "survey.yaml", "detect"),
    (survey_main, ["simulate"], "survey.yaml", "simulate"),
    (survey_main, ["demo"], "survey.yaml", "demo"),
    (localize_main, [], "localizer.yaml", None),
    (export_main, ["camera-info"], None, "camera-info"),
    (export_main, ["calib-from-camera-info"], None, "calib-from-camera-info"),
    (export_main, ["tum"], None, "tum"),
]


def run(group, args):
    r = CliRunner().invoke(group, [str(a) for a in args])
    assert "Traceback" not in r.output
    return r


def printed(group, sub, *more):
    r = run(group, [*sub, "--print-config", *more])
    assert r.exit_code == 0, r.output
    return r.output


@pytest.mark.parametrize("group,sub,sample,section", COMMANDS,
                         ids=[" ".join(c[1]) or "localize" for c in COMMANDS])
def test_print_config_reads_back_to_the_same_settings(tmp_path, group, sub, sample, section):
    """Defaults, then the sample file: each print is a config file printing the same again."""
    starts = [None] + ([SAMPLES / sample] if sample else [])
    for start in starts:
        text = printed(group, sub, *(["--config", start] if start else []))
        doc = yaml.safe_load(text)
        assert doc["version"] == 1 and doc["format"].startswith("ceilnav.")
        if start is not None:  # every value the sample sets is the effective one
            given = yaml.safe_load(start.read_text())
            given = given[section] if section and group is not localize_main else given
            body = doc[section] if section and group is not localize_main else doc
            for k, v in given.items():
                if k not in ("format", "version"):
                    assert body[k] == pytest.approx(v), k
        f = tmp_path / "printed.yaml"
        f.write_text(text)
        assert printed(group, sub, "--config", f) == text


def test_the_sample_configs_load_through_their_readers():
    cam = scenario_camera()
    cfg = read_detector_config(SAMPLES / "detector.yaml", cam)
    assert cfg.polarity == "auto" and cfg.arm_length_px[0] < cfg.arm_length_px[1]
    loc = read_localizer_config(SAMPLES / "localizer.yaml")
    assert loc.sigma_px == 0.3 and loc.kidnap_frames == 3
    names = sorted(p.name for p in SAMPLES.glob("*.yaml"))
    assert names == ["calib.yaml", "detector.yaml", "localizer.yaml", "survey.yaml"]


def test_survey_detect_prints_its_detector_config(tmp_path):
    from ceilnav.formats import write_calib

    write_calib(tmp_path / "calib.yaml", scenario_camera())

    def detector_printed(*more):
        r = run(survey_main, ["detect", "--print-detector-config", *more])
        assert r.exit_code == 0, r.output
        return r.output

    text = detector_printed("--detector-config", SAMPLES / "detector.yaml", "--calib",
                            tmp_path / "calib.yaml")
    assert yaml.safe_load(text)["format"] == "ceilnav.detector-config"
    (tmp_path / "d.yaml").write_text(text)
    assert detector_printed("--detector-config", tmp_path / "d.yaml") == text
    # the same file named in the command's own settings file
    (tmp_path / "s.yaml").write_text("format: ceilnav.survey-config\nversion: 1\n"
                                     f"detect: {{detector_config: {tmp_path / 'd.yaml'}}}\n")
    assert detector_printed("--config", tmp_path / "s.yaml") == text
    # sizes in metres without a camera: one line saying what is needed
    r = run(survey_main, ["detect", "--print-detector-config", "--detector-config",
                          SAMPLES / "detector.yaml"])
    assert r.exit_code == 2 and "detector.yaml" in r.output and "--calib" in r.output


def test_a_detector_file_given_as_config_says_to_use_detector_config():
    """--config is the command's settings file everywhere; a detector settings file given to it
    (what survey detect --config took before) is one line saying which option takes it."""
    for group, sub in ((survey_main, ["detect"]), (survey_main, ["solve"]),
                       (calib_main, ["ceiling"]), (localize_main, [])):
        r = run(group, [*sub, "--print-config", "--config", SAMPLES / "detector.yaml"])
        line = r.output.strip()
        assert r.exit_code == 2 and "\n" not in line, r.output
        assert "detector.yaml" in line and "--detector-config" in line, line


def test_every_sample_config_runs_through_its_commands(tmp_path):
    """Each sample file is read by every command it is for, as they read it for a run."""
    from ceilnav.formats import write_calib

    write_calib(tmp_path / "calib.yaml", scenario_camera())
    for group, sub, sample, _ in COMMANDS:
        if sample:
            printed(group, sub, "--config", SAMPLES / sample)
    r = run(survey_main, ["detect", "--print-detector-config", "--detector-config",
                          SAMPLES / "detector.yaml", "--calib", tmp_path / "calib.yaml"])
    assert r.exit_code == 0, r.output


def test_flags_win_over_the_file_and_the_file_over_defaults(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text("format: ceilnav.survey-config\nversion: 1\n"
                 "solve: {huber_k: 2.5, sigma_px: 0.4, refine_existing: true}\n")
    doc = yaml.safe_load(printed(survey_main, ["solve"], "--config", f, "--sigma-px", "0.2"))
    s = doc["solve"]
    assert s["sigma_px"] == 0.2 and s["huber_k"] == 2.5 and s["refine_existing"] is True
    assert s["sigma_theta_deg"] == 0.5  # the default


def test_solve_defaults_are_survey_options_defaults():
    from survey.solve import SurveyOptions

    s = yaml.safe_load(printed(survey_main, ["solve"]))["solve"]
    o = SurveyOptions()
    assert s["sigma_px"] == o.sigma_px
    assert np.radians(s["sigma_theta_deg"]) == pytest.approx(o.sigma_theta)
    assert tuple(s["odometry_alpha"]) == tuple(o.odometry_noise.alpha)
    for k in ("odometry_inflate", "huber_k", "outlier_p", "min_observations", "merge_m",
              "max_rounds", "max_iterations", "anchor_sigma_xy", "align_tol_m",
              "unseen_margin_px", "refine_existing", "pose_covariances"):
        assert s[k] == getattr(o, k), k
    for k, rad in (("merge_deg", o.merge_rad), ("anchor_sigma_theta_deg", o.anchor_sigma_theta),
                   ("align_tol_deg", o.align_tol_rad)):
        assert np.radians(s[k]) == pytest.approx(rad), k


@pytest.mark.parametrize("body,parts", [
    ("solve: {huber_kk: 3}", ["solve.huber_kk", "huber_k"]),
    ("simulate: {sed: 1}", ["simulate.sed"]),  # a typo in another command's section too
    ("solve: {huber_k: -1}", ["solve.huber_k", "-1"]),
    ("solve: {huber_k: abc}", ["solve.huber_k", "a number", "'abc'"]),
    ("solve: {huber_k: .nan}", ["solve.huber_k", "finite"]),
    ("solve: {outlier_p: 1.5}", ["solve.outlier_p", "1.5"]),
    ("solve: {min_observations: 2.5}", ["solve.min_observations", "2.5"]),
    ("solve: {refine_existing: 1}", ["solve.refine_existing", "true or false"]),
    ("solve: {odometry_alpha: [1, 2]}", ["solve.odometry_alpha", "a list of 4"]),
    ("solve: {odometry_alpha: [1, 2, 3, -4]}", ["solve.odometry_alpha[3]"]),
    ("solve: [1]", ["solve", "a mapping"]),
    ("solver: {}", ["solver", "one of"]),
])
def test_bad_settings_are_one_line_errors(tmp_path, body, parts):
    f = tmp_path / "survey.yaml"
    f.write_text(f"format: ceilnav.survey-config\nversion: 1\n{body}\n")
    r = run(survey_main, ["solve", "--print-config", "--config", f])
    assert r.exit_code == 2, r.output
    line = r.output.strip()
    assert "\n" not in line and line.startswith("error: ") and "survey.yaml" in line
    for p in parts:
        assert p in line, (p, line)


@pytest.mark.parametrize("head,part", [
    ("format: ceilnav.calib-config\nversion: 1\n", "format"),  # another tool's file
    ("format: ceilnav.survey-config\nversion: 2\n", "version"),
    ("", "format"),
])
def test_wrong_format_or_version(tmp_path, head, part):
    f = tmp_path / "c.yaml"
    f.write_text(head + "demo: {seed: 1}\n")
    r = run(survey_main, ["demo", "--print-config", "--config", f])
    assert r.exit_code == 2 and part in r.output and "c.yaml" in r.output


def test_missing_config_file_and_missing_inputs(tmp_path):
    r = run(calib_main, ["ceiling", "--config", tmp_path / "nope.yaml"])
    assert r.exit_code == 2 and "nope.yaml" in r.output and "no such file" in r.output
    r = run(calib_main, ["intrinsics", "--images", "x/*.png", "-o", tmp_path / "m"])
    assert r.exit_code == 2 and "--board" in r.output and "--square" in r.output


def test_export_settings_accept_lists_and_strings(tmp_path):
    f = tmp_path / "e.yaml"
    f.write_text("format: ceilnav.export-config\nversion: 1\n"
                 "calib-from-camera-info: {mount: [0.1, 0, 1.5], h: 2.5, tilt: '0.01,0'}\n")
    s = yaml.safe_load(printed(export_main, ["calib-from-camera-info"], "--config", f))
    body = s["calib-from-camera-info"]
    assert body["mount"] == [0.1, 0.0, 1.5] and body["tilt"] == [0.01, 0.0] and body["h"] == 2.5
    f.write_text("format: ceilnav.export-config\nversion: 1\n"
                 "calib-from-camera-info: {mount: [0.1, .nan, 1.5]}\n")
    r = run(export_main, ["calib-from-camera-info", "--print-config", "--config", f])
    assert r.exit_code == 2 and "calib-from-camera-info.mount" in r.output
