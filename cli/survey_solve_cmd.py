"""`survey solve`: survey a building's crosses by bundle adjustment over a drive (docs/survey.md)."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np
from tqdm import tqdm

from ceilnav.errors import CeilnavError
from cli.common import (POSITIVE, Command, angle_convention_option, calib_option,
                        detect_with_progress, detections_option, detector_config_option,
                        drive_option, force_option, jobs_option, output_option, sigma_px_option,
                        user_errors)
from cli.config import settings_file


CONFIG = "ceilnav.survey-config"  # sample_configs/survey.yaml: solve, detect, simulate, demo
_pos = POSITIVE
_prob = click.FloatRange(0, 1, min_open=True, max_open=True)
# the defaults of survey.solve.SurveyOptions (tests/test_cli_config.py checks they agree)
SOLVE_SETTINGS = ["detector_config", "sigma_px", "sigma_theta_deg", "odometry_alpha",
                  "odometry_inflate", "huber_k", "outlier_p", "min_observations", "merge_m",
                  "merge_deg", "max_rounds", "max_iterations", "anchor_sigma_xy",
                  "anchor_sigma_theta_deg", "align_tol_m", "align_tol_deg", "unseen_margin_px",
                  "refine_existing", "pose_covariances", "refine_calib", "jobs"]


@click.command("solve", cls=Command,
               help="Survey the building's crosses (x, y, theta, covariance) from a drive by "
                    "bundle adjustment over every pose and cross; writes a map.")
@drive_option()
@calib_option()
@detections_option()
@angle_convention_option
@detector_config_option()
@jobs_option(help="Detection processes")
@click.option("--anchors", "anchors_path", type=click.Path(path_type=Path),
              help="A ceilnav.map of known crosses in the building's frame (the gauge).")
@click.option("--map", "existing_path", type=click.Path(path_type=Path),
              help="An existing map to extend: its crosses stay fixed, new ones are added.")
@click.option("--refine-existing", is_flag=True,
              help="With --map: let the existing crosses move (priors with their covariance).")
@click.option("--refine-calib", is_flag=True,
              help="Refine the calibration too (k, principal point, mount, tilt), jointly with "
                   "the map; what the drive does not determine is kept and reported.")
@click.option("--calib-out", "calib_out", type=click.Path(path_type=Path),
              help="With --refine-calib: write the refined calib.yaml (sigmas, not_observable).")
@output_option(help="map.yaml to write.")
@click.option("--poses", "poses_path", type=click.Path(path_type=Path),
              help="Also write the solved robot poses (poses.csv).")
@click.option("--pose-covariances", is_flag=True, help="With --poses: fill the covariance columns.")
@click.option("--mcap", "mcap_path", type=click.Path(path_type=Path),
              help="Also write the map, poses, detections and status as an MCAP file (ROS 2 "
                   "messages; Foxglove opens it).")
@click.option("--report", "report_dir", type=click.Path(path_type=Path),
              help="Folder for summary.txt, landmarks.csv and map.png.")
@sigma_px_option(default=0.3, help="Detection centre sigma in pixels (a sigma_px column of the "
                                   "detections wins).")
@click.option("--sigma-theta-deg", type=_pos, default=0.5, show_default=True,
              help="Image-angle sigma of a detection in degrees.")
@click.option("--odometry-alpha", type=click.FloatRange(min=0), nargs=4,
              default=(0.002, 0.0005, 0.0004, 0.0001), show_default=True,
              help="Odometry noise alpha1..alpha4 (Probabilistic Robotics model).")
@click.option("--odometry-inflate", type=_pos, default=1.0, show_default=True,
              help="Scale of the odometry covariance in the bundle adjustment.")
@click.option("--huber-k", type=_pos, default=3.0, show_default=True,
              help="Huber threshold on the whitened detection residual norm.")
@click.option("--outlier-p", type=_prob, default=1e-4, show_default=True,
              help="Verification gate: chi-square tail probability (3 dof).")
@click.option("--min-observations", type=click.IntRange(min=1), default=3, show_default=True,
              help="Detections a cross needs to be kept.")
@click.option("--merge-m", type=_pos, default=0.05, show_default=True,
              help="Crosses closer than this (and --merge-deg) are merged.")
@click.option("--merge-deg", type=_pos, default=2.0, show_default=True)
@click.option("--max-rounds", type=click.IntRange(min=1), default=5, show_default=True,
              help="Solve / verify rounds.")
@click.option("--max-iterations", type=click.IntRange(min=1), default=50, show_default=True,
              help="Levenberg-Marquardt iterations per solve.")
@click.option("--anchor-sigma-xy", type=_pos, default=1e-4, show_default=True,
              help="Prior sigma (m) of anchors without a covariance of their own.")
@click.option("--anchor-sigma-theta-deg", type=_pos, default=0.01, show_default=True)
@click.option("--align-tol-m", type=_pos, default=0.25, show_default=True,
              help="Matching the survey to anchors / an existing map: distance tolerance.")
@click.option("--align-tol-deg", type=_pos, default=3.0, show_default=True)
@click.option("--unseen-margin-px", type=click.FloatRange(min=0), default=40.0,
              show_default=True, help="An existing cross this far inside an image is expected.")
@force_option
@user_errors
@settings_file(CONFIG, SOLVE_SETTINGS, section="solve", required=["drive_dir", "calib_path",
                                                                  "output"])
def solve(drive_dir, calib_path, det_path, angle_convention, detector_config, jobs, anchors_path,
          existing_path, refine_existing, refine_calib, calib_out, output, poses_path, pose_covariances,
          report_dir, mcap_path, sigma_px,
          sigma_theta_deg, odometry_alpha, odometry_inflate, huber_k, outlier_p,
          min_observations, merge_m, merge_deg, max_rounds, max_iterations, anchor_sigma_xy,
          anchor_sigma_theta_deg, align_tol_m, align_tol_deg, unseen_margin_px, force,
          image_topic=None, odom_topic=None):
    from ceilnav.formats import (read_calib, read_detections, read_drive, read_map,
                                 to_symmetric, write_map, write_poses)
    from ceilnav.formats.atomic import check_writable
    from ceilnav.model.odometry import OdometryNoise
    from survey.solve import SurveyOptions, solve_drive
    from survey.solve.report import write_report

    if anchors_path and existing_path:
        raise click.UsageError("give --anchors or --map, not both")
    if calib_out and not refine_calib:
        raise click.UsageError("--calib-out needs --refine-calib")
    check_writable(output, force)  # fail before the work, not after
    if calib_out:
        check_writable(calib_out, force)
    if poses_path:
        check_writable(poses_path, force)
    if mcap_path:
        check_writable(mcap_path, force)
    rad = np.radians
    opts = SurveyOptions(
        sigma_px=sigma_px, sigma_theta=float(rad(sigma_theta_deg)),
        odometry_noise=OdometryNoise(alpha=tuple(odometry_alpha)),
        odometry_inflate=odometry_inflate, huber_k=huber_k, outlier_p=outlier_p,
        min_observations=min_observations, merge_m=merge_m, merge_rad=float(rad(merge_deg)),
        max_rounds=max_rounds, max_iterations=max_iterations, anchor_sigma_xy=anchor_sigma_xy,
        anchor_sigma_theta=float(rad(anchor_sigma_theta_deg)), align_tol_m=align_tol_m,
        align_tol_rad=float(rad(align_tol_deg)), refine_existing=refine_existing,
        pose_covariances=bool(poses_path and pose_covariances),
        unseen_margin_px=unseen_margin_px, refine_calib=refine_calib)
    drive, calib = read_drive(drive_dir, image_topic, odom_topic), read_calib(calib_path)
    if mcap_path:
        from ceilnav.interop.mcap_out import check_mcap_times

        check_mcap_times(drive.frame_times, drive.folder / "frames.csv")
    anchors = read_map(anchors_path) if anchors_path else None
    existing = read_map(existing_path) if existing_path else None
    if det_path:
        detections = to_symmetric(read_detections(det_path, angle_convention), calib.camera)
    else:
        if drive.odometry is None:  # say so before the detector's long run
            raise CeilnavError(f"{drive.folder}: survey solve needs wheel odometry "
                               "(odometry.csv)")
        detections = detect_with_progress(drive, calib, detector_config, jobs)
    check_survey_input(drive, detections, det_path)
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
    if anchors is None and existing is None and len(result.map) < 2:
        raise CeilnavError(
            f"{det_path or drive.folder}: {_found(result)} in the whole drive (a cross needs "
            f"{min_observations} detections): a survey needs at least 2; is it the right "
            "detections file, or did the drive pass under the crosses?")
    write_map(output, result.map, force=force)
    if poses_path:
        write_poses(poses_path, result.poses, force=force)
    if report_dir:
        write_report(report_dir, result, force=force)
    if mcap_path:
        from ceilnav.interop.mcap_out import write_results_mcap

        write_results_mcap(mcap_path, result.map, result.poses, detections, calib.camera,
                           force=force)
    if calib_out:
        from ceilnav.formats import write_calib
        from survey.solve.refine_calib import to_calibration

        write_calib(calib_out, to_calibration(calib, result.calibration), force=force)
    click.echo(result.summary())
    click.echo(f"map: {output}" + (f"; poses: {poses_path}" if poses_path else "")
               + (f"; calibration: {calib_out}" if calib_out else "")
               + (f"; report: {report_dir}/" if report_dir else "")
               + (f"; mcap: {mcap_path}" if mcap_path else ""))


def check_survey_input(drive, detections, det_path=None) -> None:
    """Refuse, before the long run, a survey that cannot be solved: no detection at all, or a
    drive whose odometry has gaps (its pieces would share no odometry; the error says which
    frames)."""
    if len(detections) == 0:
        raise CeilnavError(f"{det_path or drive.folder}: no crosses detected in the drive: "
                           "nothing to survey")
    if drive.odometry is None:
        return
    pieces = drive.frames_between_gaps()
    if len(pieces) > 1:
        t = drive.frame_times
        span = [f"frames {a}-{b} (t {t[a]:g}-{t[b]:g} s)" for a, b in pieces]
        gaps = ", ".join(f"{t0:g}-{t1:g} s" for t0, t1 in drive.odometry_gaps())
        where = "{}: {}".format(*drive.odometry_source()) if hasattr(drive, "image_topic") \
            else drive.folder / "odometry.csv"
        raise CeilnavError(
            f"{where}: the drive falls apart into {len(pieces)} pieces "
            f"that share no odometry: {', '.join(span)} (no odometry at {gaps}); survey each "
            "piece as its own drive, or record the drive again")


def _found(result) -> str:
    if len(result.map) == 0:
        return "no cross was seen often enough"
    n = int(result.landmark_n_obs[0]) if len(result.landmark_n_obs) else 0
    return f"only one cross ({result.map.ids[0]}, {n} detections) was found"
