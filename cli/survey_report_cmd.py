"""`survey report`: check a map against a drive with the runtime localizer (docs/survey.md)."""

from __future__ import annotations

from pathlib import Path

import click
from tqdm import tqdm

from cli.common import (Command, angle_convention_option, calib_option, detect_with_progress,
                        detections_option, drive_option, force_option, user_errors)


@click.command("report", cls=Command,
               help="Check a map against a drive: relocalize every frame with the runtime "
                    "localizer, plot the map, the residuals per cross, the observation counts "
                    "and the flagged crosses; writes OUTDIR/report.html (self-contained) and "
                    "its PNGs.")
@click.argument("map_path", metavar="MAP.yaml", type=click.Path(path_type=Path))
@drive_option(required=True)
@calib_option(required=True)
@detections_option()
@angle_convention_option
@click.option("--truth", "truth_path", type=click.Path(path_type=Path),
              help="True poses (poses.csv) for the error statistics; default: a simulated "
                   "drive's truth/poses.csv when there is one.")
@click.option("-o", "--output", "outdir", type=click.Path(path_type=Path), required=True,
              help="Folder for report.html and the PNGs.")
@force_option
@user_errors
def report(map_path, drive_dir, calib_path, det_path, angle_convention, truth_path, outdir, force,
           image_topic=None, odom_topic=None):
    from ceilnav.formats import (read_calib, read_detections, read_drive, read_map, read_poses,
                                 to_symmetric)
    from survey.report import build_report, check_report_writable, find_truth

    check_report_writable(outdir, force)  # fail before the work, not after
    lmap = read_map(map_path)
    drive, calib = read_drive(drive_dir, image_topic, odom_topic), read_calib(calib_path)
    truth_path = truth_path or find_truth(drive_dir)
    truth = read_poses(truth_path) if truth_path else None
    if det_path:
        detections = to_symmetric(read_detections(det_path, angle_convention), calib.camera)
    else:
        detections = detect_with_progress(drive, calib)
    inputs = {"map": map_path, "drive": f"{drive_dir} ({len(drive)} frames)",
              "calibration": calib_path,
              "detections": det_path or "the detector (ceilnav.detect) on the drive's images",
              "truth": truth_path or "none"}
    with tqdm(total=len(drive), desc="localize", unit="frame", disable=None) as bar:
        summary = build_report(lmap, drive, calib, detections, outdir, truth=truth, force=force,
                               progress=lambda step, n: bar.update(n), inputs=inputs)
    click.echo(summary.text())
    click.echo(f"report: {summary.html} (+ {len(summary.files) - 1} PNGs in {outdir}/)")
