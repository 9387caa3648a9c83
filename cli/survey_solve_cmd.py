"""`survey solve`: survey a building's crosses by bundle adjustment over a drive (docs/survey.md)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import click
import numpy as np
from tqdm import tqdm

from cli.common import force_option, user_errors


@click.command("solve", help="Survey the building's crosses (x, y, theta, covariance) from a drive "
                             "by bundle adjustment over every pose and cross; writes a map.")
@click.option("--drive", "drive_dir", type=click.Path(path_type=Path), required=True,
              help="Drive folder (frames.csv, odometry.csv, images).")
@click.option("--calib", "calib_path", type=click.Path(path_type=Path), required=True,
              help="calib.yaml")
@click.option("--detections", "det_path", type=click.Path(path_type=Path),
              help="Detections CSV (t,u,v,theta[,sigma_px]); without it the detector runs.")
@click.option("--anchors", "anchors_path", type=click.Path(path_type=Path),
              help="A ceilnav.map of known crosses in the building's frame (the gauge).")
@click.option("--map", "existing_path", type=click.Path(path_type=Path),
              help="An existing map to extend: its crosses stay fixed, new ones are added.")
@click.option("--refine-existing", is_flag=True,
              help="With --map: let the existing crosses move (priors with their covariance).")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True,
              help="map.yaml to write.")
@click.option("--poses", "poses_path", type=click.Path(path_type=Path),
              help="Also write the solved robot poses (poses.csv).")
@click.option("--pose-covariances", is_flag=True, help="With --poses: fill the covariance columns.")
@click.option("--report", "report_dir", type=click.Path(path_type=Path),
              help="Folder for summary.txt, landmarks.csv and map.png.")
@click.option("--sigma-px", type=float, default=None,
              help="Detection centre sigma in pixels (default 0.3, or the sigma_px column).")
@click.option("--sigma-theta-deg", type=float, default=None,
              help="Image-angle sigma of a detection in degrees (default 0.5).")
@click.option("--odometry-alpha", type=float, nargs=4, default=None,
              help="Odometry noise alpha1..alpha4 (Probabilistic Robotics model).")
@force_option
@user_errors
def solve(drive_dir, calib_path, det_path, anchors_path, existing_path, refine_existing, output,
          poses_path, pose_covariances, report_dir, sigma_px, sigma_theta_deg, odometry_alpha,
          force):
    from ceilnav.errors import CeilnavError
    from ceilnav.formats import (read_calib, read_detections, read_drive, read_map, write_map,
                                 write_poses)
    from ceilnav.formats.atomic import check_writable
    from ceilnav.odometry import OdometryNoise
    from survey.solve import SurveyOptions, solve_drive
    from survey.solve.report import write_report

    if anchors_path and existing_path:
        raise click.UsageError("give --anchors or --map, not both")
    check_writable(output, force)  # fail before the work, not after
    if poses_path:
        check_writable(poses_path, force)
    opts = SurveyOptions(refine_existing=refine_existing,
                         pose_covariances=bool(poses_path and pose_covariances))
    if sigma_px is not None:
        if sigma_px <= 0:
            raise CeilnavError(f"--sigma-px: expected a positive number, got {sigma_px}")
        opts = replace(opts, sigma_px=sigma_px)
    if sigma_theta_deg is not None:
        if sigma_theta_deg <= 0:
            raise CeilnavError(f"--sigma-theta-deg: expected a positive number, got "
                               f"{sigma_theta_deg}")
        opts = replace(opts, sigma_theta=float(np.radians(sigma_theta_deg)))
    if odometry_alpha is not None:
        opts = replace(opts, odometry_noise=OdometryNoise(alpha=tuple(odometry_alpha)))
    drive, calib = read_drive(drive_dir), read_calib(calib_path)
    detections = read_detections(det_path) if det_path else None
    anchors = read_map(anchors_path) if anchors_path else None
    existing = read_map(existing_path) if existing_path else None
    bars = {}

    def progress(step, n):
        if step not in bars:
            total = len(drive.frame_times) if step == "associate" else None
            bars[step] = tqdm(total=total, desc=step, unit="frame" if total else "it",
                              disable=None, leave=False)
        bars[step].update(n)

    try:
        result = solve_drive(drive, calib, detections, anchors, existing, opts, progress)
    finally:
        for b in bars.values():
            b.close()
    write_map(output, result.map, force=force)
    if poses_path:
        write_poses(poses_path, result.poses, force=force)
    if report_dir:
        write_report(report_dir, result, force=force)
    click.echo(result.summary())
    click.echo(f"map: {output}" + (f"; poses: {poses_path}" if poses_path else "")
               + (f"; report: {report_dir}/" if report_dir else ""))
