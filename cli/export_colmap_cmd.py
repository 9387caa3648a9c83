"""`ceilnav-export colmap`: a survey (or any localized drive) as a COLMAP model folder."""

from __future__ import annotations

from pathlib import Path

import click

from cli.common import (Command, calib_option, detections_option, drive_option, force_option,
                        map_option, user_errors)

_in = click.Path(path_type=Path)


@click.command("colmap", cls=Command,
               help="Write a drive's poses, the map's crosses and the detections as a COLMAP "
                    "model (cameras, images, 3-D points of the cross centres and arm tips) "
                    "that COLMAP's GUI and pycolmap open.")
@drive_option(help="Drive folder.", required=True)
@calib_option(required=True)
@map_option(help="map.yaml (survey solve).", required=True)
@click.option("--poses", "poses_path", type=_in, required=True,
              help="poses.csv of this drive (survey solve --poses, or localize).")
@detections_option(help="Detections CSV of this drive (survey detect).", required=True)
@click.option("--arm-length", type=click.FloatRange(min=0), default=0.2, show_default=True,
              help="Cross tip-to-tip length (m) for the arm-tip points; 0 leaves them out.")
@click.option("--binary", is_flag=True, help="COLMAP's binary model instead of text.")
@click.option("-o", "--output", type=_in, required=True, help="Model folder to write.")
@force_option
@user_errors
def colmap_cmd(drive_dir, calib_path, map_path, poses_path, det_path, arm_length, binary,
               output, force,
               image_topic=None, odom_topic=None):
    from ceilnav.formats import read_calib, read_detections, read_drive, read_map, read_poses
    from ceilnav.interop.colmap import export_survey_colmap

    drive = read_drive(drive_dir, image_topic, odom_topic)
    if hasattr(drive, "image_topic"):
        from ceilnav.errors import CeilnavError

        raise CeilnavError(f"{drive_dir}: COLMAP models name image files: give the drive as a "
                           "drive folder (frames.csv and its images), not a recording")
    ex = export_survey_colmap(output, drive, read_calib(calib_path),
                              read_map(map_path), read_poses(poses_path),
                              read_detections(det_path), arm_length_m=arm_length or None,
                              binary=binary, force=force)
    click.echo(f"{ex.n_images} images, {ex.n_crosses} crosses, {ex.n_observations} observations "
               f"({ex.n_unassociated} detections matched no cross) -> {output}")
