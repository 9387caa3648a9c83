"""`ceilnav-export mcap`: a map, poses and detections that exist already as an MCAP file."""

from __future__ import annotations

from pathlib import Path

import click

from cli.common import force_option, user_errors

_in = click.Path(path_type=Path)


@click.command("mcap", help="Write a map (crosses, 1-sigma ellipses, ids), poses (with their "
                            "covariance and status) and a drive's detections as an MCAP file of "
                            "ROS 2 messages with their schemas, which Foxglove opens "
                            "(docs/interop.md).")
@click.option("--map", "map_path", type=_in, required=True, help="map.yaml")
@click.option("--poses", "poses_path", type=_in, help="poses.csv (localize, survey solve --poses).")
@click.option("--detections", "det_path", type=_in,
              help="Detections CSV of the same drive (needs --calib).")
@click.option("--calib", "calib_path", type=_in,
              help="calib.yaml: draws the detections in the robot frame.")
@click.option("--arm-length", type=click.FloatRange(min=0, min_open=True), default=0.2,
              show_default=True, help="Cross tip-to-tip length (m) to draw.")
@click.option("-o", "--output", type=_in, required=True, help="MCAP file to write.")
@force_option
@user_errors
def mcap_cmd(map_path, poses_path, det_path, calib_path, arm_length, output, force):
    from ceilnav.formats import read_calib, read_detections, read_map, read_poses
    from ceilnav.formats.atomic import check_writable
    from ceilnav.interop.mcap_out import check_mcap_times, write_results_mcap

    if det_path and not calib_path:
        raise click.UsageError("--detections needs --calib (pixels to the robot frame)")
    check_writable(output, force)
    lmap = read_map(map_path)
    poses = read_poses(poses_path) if poses_path else None
    detections = read_detections(det_path) if det_path else None
    camera = read_calib(calib_path).camera if calib_path else None
    for source, table in ((poses_path, poses), (det_path, detections)):
        if table is not None:
            check_mcap_times(table.t, source)
    summary = write_results_mcap(output, lmap, poses, detections, camera, force=force,
                                 arm_length_m=arm_length)
    click.echo(f"{summary.describe()} -> {output}")
