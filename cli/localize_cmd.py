"""`localize`: run the runtime localizer over a drive, with a map and a calibration."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np
import yaml
from tqdm import tqdm

from ceilnav.errors import CeilnavError
from ceilnav.formats import read_calib, read_detections, read_drive, read_map, write_poses
from ceilnav.formats.atomic import check_writable
from ceilnav.localize.drive import localize_drive, with_detection_noise
from ceilnav.localize.localizer import LocalizerConfig
from ceilnav.localize.config import config_to_dict, read_localizer_config
from cli.angle_convention import angle_convention_option
from cli.common import detect_with_progress, force_option, user_errors


@click.command(help="Localize every frame of a drive against a map of identical crosses, with "
                    "the same localizer the robot runs. Writes poses.csv (t, x, y, theta, "
                    "status, covariance).")
@click.option("--drive", "drive_dir", type=click.Path(path_type=Path), required=False,
              help="Drive folder (frames.csv, optional odometry.csv, images).")
@click.option("--calib", "calib_path", type=click.Path(path_type=Path), help="calib.yaml")
@click.option("--map", "map_path", type=click.Path(path_type=Path), help="map.yaml")
@click.option("--detections", "det_path", type=click.Path(path_type=Path),
              help="Detections CSV (t,u,v,theta); without it the detector runs on the images.")
@click.option("-o", "--output", type=click.Path(path_type=Path), help="poses.csv to write.")
@click.option("--config", "config_path", type=click.Path(path_type=Path),
              help="Localizer settings (sample_configs/localizer.yaml).")
@click.option("--detector-config", type=click.Path(path_type=Path),
              help="Detector settings (sample_configs/detector.yaml), when detecting.")
@click.option("--sigma-px", type=float, help="Detection centre sigma in pixels (overrides config).")
@angle_convention_option
@click.option("--print-config", is_flag=True, help="Print the effective settings and exit.")
@force_option
@click.version_option(package_name="ceilnav")
@user_errors
def main(drive_dir, calib_path, map_path, det_path, output, config_path, detector_config,
         sigma_px, angle_convention, print_config, force):
    config = read_localizer_config(config_path) if config_path else None
    config = with_detection_noise(config or LocalizerConfig(), sigma_px, None)
    if print_config:
        click.echo(yaml.safe_dump(config_to_dict(config), sort_keys=False), nl=False)
        return
    missing = [n for n, v in (("--drive", drive_dir), ("--calib", calib_path),
                              ("--map", map_path), ("-o", output)) if v is None]
    if missing:
        raise click.UsageError(f"missing {', '.join(missing)}")
    check_writable(output, force)  # fail before the work, not after
    drive, calib, lmap = read_drive(drive_dir), read_calib(calib_path), read_map(map_path)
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
    c = result.counts
    ok = result.poses.status.count("ok")
    sig = np.sqrt(result.poses.cov[:, 0, 0] + result.poses.cov[:, 1, 1])
    med = np.nanmedian(sig) if ok else float("nan")
    click.echo(f"{len(drive)} frames: {c['ok']} ok, {c['ambiguous']} ambiguous, {c['lost']} lost; "
               f"{result.relocalizations} relocalizations; median position sigma "
               f"{1e3 * med:.2f} mm -> {output}")
    if result.warnings:
        click.echo("warning: the input disagrees with the map or the calibration; no frame was "
                   "reported ok while it did (poses.csv, column reason):", err=True)
        for w in result.warnings:
            click.echo(f"  {w}", err=True)


if __name__ == "__main__":
    main()
