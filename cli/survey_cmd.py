"""`survey`: survey the crosses of a building; `survey demo` runs the main job on a simulation."""

from __future__ import annotations

from pathlib import Path

import click
from tqdm import tqdm

from ceilnav.errors import CeilnavError
from ceilnav.formats.atomic import atomic_write_text
from cli.common import (Group, calib_option, detector_config_option, drive_option, force_option,
                        jobs_option, output_option, user_errors)
from cli.config import settings_file
from cli.survey_solve_cmd import CONFIG, solve


DEMO_MARKER = ".ceilnav-demo"


@click.group("survey", cls=Group,
             help="Survey a building's identical ceiling crosses (x, y, theta) by bundle "
                  "adjustment over a robot drive, and check the result.")
@click.version_option(package_name="ceilnav")
def main():
    pass


@main.command(help="The commissioning workflow on a built-in simulated building: calib ceiling "
                   "on a bay, survey solve of the building with that calibration, localize of a "
                   "fresh drive with a kidnapping; prints the accuracy against the truth.")
@click.option("--out", type=click.Path(path_type=Path), default=Path("demo-out"),
              show_default=True, help="Folder for the files the demo writes.")
@click.option("--seed", type=int, default=0, show_default=True)
@force_option
@user_errors
@settings_file(CONFIG, ["seed"], section="demo")
def demo(out, seed, force):
    from cli.demo import run_demo

    marker = out / DEMO_MARKER
    if out.exists() and any(out.iterdir()) and not force:
        if not marker.exists():
            raise CeilnavError(f"{out}: exists and is not a demo folder; pick another --out or "
                               "pass --force to write the demo's files into it")
        click.echo(f"{out}: rewriting the demo's own folder", err=True)
        force = True
    res = run_demo(out, seed=seed, force=force)
    atomic_write_text(marker, "written by `survey demo`; it may rewrite this folder\n", force=True)
    click.echo(res.table())
    click.echo(f"files: {out}/ (calib.yaml, map.yaml, poses.csv, survey-drive/, run-drive/, "
               "survey-report/report.html)")


@main.command(help="Write a simulated drive folder (rendered images, odometry) and its truth, "
                   "for trying the tools before a robot is ready. SCENARIO: bay, building, "
                   "multi-height, relocalization or board.")
@click.argument("scenario", required=False)
@click.argument("outdir", type=click.Path(path_type=Path), required=False)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--fps", type=click.FloatRange(min=0, min_open=True), default=5.0,
              show_default=True, help="Frames per second.")
@click.option("--mirrored", is_flag=True, help="A flipped image (the driver's flip option).")
@jobs_option(help="Rendering processes")
@force_option
@user_errors
@settings_file(CONFIG, ["seed", "fps", "mirrored", "jobs"], section="simulate",
               required=["scenario", "outdir"])
def simulate(scenario, outdir, seed, fps, mirrored, jobs, force):
    from ceilnav.sim.scenarios import build_scenario, write_scenario

    scn = build_scenario(scenario, seed=seed, fps=fps, mirrored=mirrored)
    total = len(scn.t) if scenario != "board" else 24
    with tqdm(total=total, desc=f"render {scenario}", unit="frame", disable=None) as bar:
        write_scenario(scn, outdir, force=force, jobs=jobs, progress=bar.update, seed=seed)
    click.echo(f"{scenario}: {total} frames -> {outdir}/ (truth in {outdir}/truth/)")


main.add_command(solve)
main.add_command(__import__("cli.survey_report_cmd", fromlist=["report"]).report)


@main.command(help="Detect the crosses in every frame of a drive (in parallel, with progress) "
                   "and write detections.csv (t, u, v, theta, sigma_px, score).")
@drive_option()
@calib_option(help="calib.yaml: with it, centres are fitted in the undistorted ceiling plane.")
@detector_config_option(help="Detector settings file (sample_configs/detector.yaml, format "
                             "ceilnav.detector-config); without it the crosses' sizes and "
                             "polarity are measured on a sample of the frames.")
@click.option("--print-detector-config", is_flag=True,
              help="Print the detector settings a run would use (the --detector-config file's, "
                   "in pixels, sizes in metres need --calib; else measured on --drive's frames) "
                   "as a detector settings file, and exit.")
@output_option(help="detections.csv to write.")
@click.option("--debug-dir", type=click.Path(path_type=Path),
              help="Write every frame with its detections drawn here.")
@jobs_option(help="Detection processes")
@force_option
@user_errors
@settings_file(CONFIG, ["detector_config", "jobs"], section="detect")
def detect(drive_dir, calib_path, detector_config, print_detector_config, output, debug_dir,
           jobs, force, image_topic=None, odom_topic=None):
    from ceilnav.formats import read_calib, read_drive, write_detections
    from ceilnav.formats.atomic import check_writable
    from cli.common import detect_with_progress

    if print_detector_config:
        from ceilnav.detect.config import DetectorConfig
        from ceilnav.detect.settings import dump_detector_config, read_detector_config

        calib = read_calib(calib_path) if calib_path else None
        if detector_config:
            cfg = read_detector_config(detector_config, None if calib is None else calib.camera)
        elif drive_dir:  # what a run without settings would use: sizes measured on the drive
            from ceilnav.detect.drive import config_for_drive

            cfg, _ = config_for_drive(read_drive(drive_dir, image_topic, odom_topic), calib)
        else:
            cfg = DetectorConfig()
        click.echo(dump_detector_config(cfg), nl=False)
        return
    missing = [n for n, v in (("--drive", drive_dir), ("--output", output)) if v is None]
    if missing:
        raise click.UsageError(f"missing {', '.join(missing)}")
    check_writable(output, force)
    drive = read_drive(drive_dir, image_topic, odom_topic)
    calib = read_calib(calib_path) if calib_path else None
    det = detect_with_progress(drive, calib, detector_config, jobs, debug_dir,
                               or_detections=False)
    write_detections(output, det, force=force)
    per = len(det) / max(len(drive), 1)
    click.echo(f"{len(drive)} frames: {len(det)} crosses ({per:.1f} per frame) -> {output}"
               + (f"; drawn frames in {debug_dir}/" if debug_dir else ""))


if __name__ == "__main__":
    main()
