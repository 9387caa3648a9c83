"""`localize`: run the runtime localizer over a drive, with a map and a calibration."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np
from tqdm import tqdm

from ceilnav.errors import CeilnavError
from ceilnav.formats import read_calib, read_detections, read_drive, read_map, write_poses
from ceilnav.formats.atomic import check_writable
from ceilnav.localize.config import SETTINGS, config_from_settings
from ceilnav.localize.drive import localize_drive
from cli.common import (Command, angle_convention_option, calib_option, detect_with_progress,
                        detections_option, detector_config_option, drive_option, force_option,
                        map_option, output_option, sigma_px_option, user_errors)
from cli.config import settings_file


@click.command("localize", cls=Command,
               help="Localize every frame of a drive against a map of identical crosses, with "
                    "the same localizer the robot runs. Writes poses.csv (t, x, y, theta, "
                    "status, covariance).")
@drive_option(help="Drive folder (frames.csv, optional odometry.csv, images).")
@calib_option()
@map_option()
@detections_option(help="Detections CSV (t,u,v,theta); without it the detector runs on the "
                        "images.")
@angle_convention_option
@output_option(help="poses.csv to write.")
@detector_config_option()
@sigma_px_option(help="Detection centre sigma in pixels (a sigma_px column of the detections "
                      "wins; default: the settings file's, else 0.3).")
@click.option("--mcap", "mcap_path", type=click.Path(path_type=Path),
              help="Also write the poses, map, detections and status as an MCAP file "
                   "(ROS 2 messages; Foxglove opens it).")
@force_option
@click.version_option(package_name="ceilnav")
@user_errors
@settings_file(SETTINGS, required=["drive_dir", "calib_path", "map_path", "output"])
def main(drive_dir, calib_path, map_path, det_path, angle_convention, output, detector_config,
         sigma_px, mcap_path, force, settings, image_topic=None, odom_topic=None):
    config = config_from_settings(settings)
    check_writable(output, force)  # fail before the work, not after
    if mcap_path:
        check_writable(mcap_path, force)
    drive = read_drive(drive_dir, image_topic, odom_topic)
    calib, lmap = read_calib(calib_path), read_map(map_path)
    if mcap_path:
        from ceilnav.interop.mcap_out import check_mcap_times

        check_mcap_times(drive.frame_times, drive.folder / "frames.csv")
    if det_path is None:
        detections = detect_with_progress(drive, calib, detector_config)
    else:
        detections = read_detections(det_path, angle_convention)
        if len(detections) == 0:
            raise CeilnavError(f"{det_path}: no cross detected in the drive: every frame would "
                               "be lost")
    with tqdm(total=len(drive), desc="localize", unit="frame", disable=None) as bar:
        result = localize_drive(drive, calib, lmap, detections, config, bar.update)
    write_poses(output, result.poses, force=force)
    if mcap_path:
        from ceilnav.interop.mcap_out import write_results_mcap

        write_results_mcap(mcap_path, lmap, result.poses, detections, calib.camera, force=force)
    c = result.counts
    ok = result.poses.status.count("ok")
    sig = np.sqrt(result.poses.cov[:, 0, 0] + result.poses.cov[:, 1, 1])
    med = np.nanmedian(sig) if ok else float("nan")
    click.echo(f"{len(drive)} frames: {c['ok']} ok, {c['ambiguous']} ambiguous, {c['lost']} lost; "
               f"{result.relocalizations} relocalizations; median position sigma "
               f"{1e3 * med:.2f} mm -> {output}" + (f", {mcap_path}" if mcap_path else ""))
    if result.warnings:
        click.echo("warning: the input disagrees with the map or the calibration; no frame was "
                   "reported ok while it did (poses.csv, column reason):", err=True)
        for w in result.warnings:
            click.echo(f"  {w}", err=True)


if __name__ == "__main__":
    main()
