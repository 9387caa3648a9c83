"""`calib`: camera calibration (intrinsics with mrcal, then f, h and the mount on the robot)."""

from __future__ import annotations

from pathlib import Path

import click

from cli.common import (Group, angle_convention_option, calib_option, detections_option,
                        detector_config_option, drive_option, force_option, jobs_option,
                        map_option, output_option, sigma_px_option, user_errors)
from cli.config import settings_file

CONFIG = "ceilnav.calib-config"  # sample_configs/calib.yaml: sections intrinsics, ceiling, check


@click.group("calib", cls=Group,
             help="Calibrate an upward camera: intrinsics from board images, then f, h, the "
                  "principal point, the mount on the robot and the mirroring from known crosses.")
@click.version_option(package_name="ceilnav")
def main():
    pass


@main.command("intrinsics")
@click.option("--images", "images_glob", metavar="GLOB",
              help="Board images, a quoted glob such as 'shots/*.png' (** recurses).")
@click.option("--board", "board_text", metavar="KIND:COLSxROWS",
              help="chessboard:COLSxROWS (inner corners), charuco:COLSxROWS (squares) or "
                   "acircles:COLSxROWS (asymmetric circle grid, COLS circles per row).")
@click.option("--square", "spacing_m", type=click.FloatRange(min=0, min_open=True),
              metavar="METRES",
              help="Square size (chessboard, charuco) or circle spacing s (acircles: circle "
                   "(row i, col j) at ((2j + i mod 2) s, i s)).")
@click.option("--model", default="opencv8", show_default=True,
              help="opencv4, opencv5, opencv8, opencv12, splined (wide lenses) or a mrcal "
                   "LENSMODEL_... name.")
@output_option(help="mrcal .cameramodel to write.")
@click.option("--report", "report_dir", type=click.Path(file_okay=False),
              help="Folder for report.json, residuals.png and uncertainty.png.")
@click.option("--dictionary", default="DICT_4X4_50", show_default=True,
              help="ArUco dictionary of a charuco board.")
@click.option("--marker-ratio", default=0.75, show_default=True,
              type=click.FloatRange(0, 1, min_open=True, max_open=True),
              help="Charuco marker side as a fraction of the square side.")
@click.option("--focal", "focal_px", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Seed focal length in pixels (default: try 0.5, 1 and 2 image widths).")
@click.option("--uncertainty-distance", default=float("inf"), show_default=True,
              type=click.FloatRange(min=0, min_open=True),
              help="Distance in metres of the points for the uncertainty map (inf: at infinity).")
@click.option("--board-warp", is_flag=True, help="Also fit the board's deviation from flat.")
@jobs_option(help="Detection worker processes", default=2)
@force_option
@user_errors
@settings_file(CONFIG, ["board_text", "spacing_m", "model", "dictionary", "marker_ratio",
                        "focal_px", "uncertainty_distance", "board_warp", "jobs"],
               section="intrinsics", required=["images_glob", "board_text", "spacing_m", "output"])
def intrinsics_cmd(images_glob, board_text, spacing_m, model, output, report_dir, dictionary,
                   marker_ratio, focal_px, uncertainty_distance, board_warp, jobs, force):
    """Calibrate the lens (intrinsics) from images of a calibration board, with mrcal."""
    import glob

    from calib.intrinsics import (calibrate_intrinsics, parse_board, summary_text,
                                  write_cameramodel, write_report)
    from calib.intrinsics.output import check_writable
    from calib.intrinsics.report import check_report_writable
    from ceilnav.errors import CeilnavError

    board = parse_board(board_text, spacing_m, dictionary=dictionary, marker_ratio=marker_ratio)
    check_writable(output, force)
    if report_dir:
        check_report_writable(report_dir, force)
    paths = sorted(glob.glob(images_glob, recursive=True))
    if not paths:
        raise CeilnavError(f"--images {images_glob!r}: no file matches")
    result = calibrate_intrinsics(paths, board, model, jobs=jobs, focal_estimate_px=focal_px,
                                  board_warp=board_warp, uncertainty_distance_m=uncertainty_distance)
    click.echo(summary_text(result))
    write_cameramodel(result.model, output, force,
                      note=f"calib intrinsics --board {board} --square {spacing_m:g} --model {model}")
    click.echo(f"wrote {output}")
    if report_dir:
        for path in write_report(result, report_dir, force):
            click.echo(f"wrote {path}")



def _image_size(text):
    if text is None:
        return None
    from ceilnav.errors import CeilnavError

    try:
        w, h = (int(x) for x in text.lower().split("x"))
        if w < 1 or h < 1:
            raise ValueError
    except ValueError:
        raise CeilnavError(f"--image-size: expected WIDTHxHEIGHT in pixels such as 640x480, "
                           f"got {text!r}") from None
    return w, h


def _read_intrinsics(path, drive=None):
    """A Camera with the lens of an mrcal .cameramodel (or of a calib.yaml), or, when the drive
    is a recording, of its sensor_msgs/CameraInfo topic (``camera_info``: the only one; or the
    topic's name)."""
    from pathlib import Path

    from ceilnav.model.camera import Camera
    from ceilnav.errors import CeilnavError

    p = Path(path)
    topic_like = path == "camera_info" or (not p.exists() and not p.suffix)  # /camera/info
    if hasattr(drive, "image_topic") and topic_like:
        from ceilnav.interop.ros_camera_info_topic import read_camera_info_topic

        info = read_camera_info_topic(drive.folder, None if path == "camera_info" else path)
        return Camera(info.lensmodel, info.intrinsics, info.image_size)
    if p.suffix in (".yaml", ".yml"):
        from ceilnav.formats import read_calib

        cam = read_calib(p).camera
        return Camera(cam.lensmodel, cam.intrinsics, cam.image_size)
    if not p.is_file():
        raise CeilnavError(f"{p}: expected an mrcal .cameramodel file, got no such file")
    import mrcal

    try:
        m = mrcal.cameramodel(str(p))
        lens, intr = m.intrinsics()
        return Camera(lens, intr, tuple(int(s) for s in m.imagersize()))
    except Exception as e:  # mrcal raises several kinds for a bad file
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CeilnavError(f"{p}: expected an mrcal .cameramodel file, got {msg}") from None


def _detections(drive, path, detector_config=None, angle_convention=None, lens=None):
    """The detections CSV when given, else the cross detector over the drive's images.

    One-arm angles are converted with the lens (``lens``: a Camera); without one (calib ceiling
    fitting a pinhole) the image is conformal and the two conventions agree."""
    from ceilnav.formats import read_detections, to_symmetric
    from cli.common import detect_with_progress

    if path:
        det = read_detections(path, angle_convention)
        if lens is None:
            det.angle_convention = "symmetric"
            return det
        return to_symmetric(det, lens)
    return detect_with_progress(drive, detector_config=detector_config)


@main.command("ceiling")
@drive_option(help="Drive folder (frames.csv, odometry.csv) under known crosses, with "
                   "rotations in place and some straight driving.")
@map_option(help="Map of the known crosses (ceilnav.map YAML).")
@click.option("--intrinsics", "intrinsics_path", type=click.Path(),
              help="The lens: an mrcal .cameramodel (calib intrinsics) or a calib.yaml; for a "
                   "recording also camera_info (its sensor_msgs/CameraInfo topic) or that "
                   "topic's name. Without it a pinhole is fitted (f/h and the principal point).")
@detections_option(help="Detections CSV (t,u,v,theta[,sigma_px]); default: run the detector.")
@angle_convention_option
@click.option("--image-size", "image_size", metavar="WxH",
              help="Image size in pixels, needed without --intrinsics when the drive's images "
                   "are not the camera's (e.g. placeholders).")
@detector_config_option()
@sigma_px_option(default=0.2, help="Detection centre noise assumed at the start (re-estimated "
                                   "from the residuals).")
@click.option("--sigma-theta-deg", default=0.3, show_default=True,
              type=click.FloatRange(min=0, min_open=True),
              help="Detection angle noise assumed at the start (re-estimated).")
@click.option("--allow-unobservable", is_flag=True,
              help="Write the calibration even when the mount offset (mount.x, y) could not be "
                   "determined (no rotation in place): it is then fixed at 0.")
@output_option(help="calib.yaml to write.")
@click.option("--report", "report_dir", type=click.Path(file_okay=False),
              help="Folder for report.md, report.json, residuals.png, trajectory.png (and the "
                   "check).")
@force_option
@user_errors
@settings_file(CONFIG, ["intrinsics_path", "image_size", "detector_config", "sigma_px",
                        "sigma_theta_deg", "allow_unobservable"], section="ceiling",
               required=["drive_dir", "map_path", "output"])
def ceiling_cmd(drive_dir, map_path, intrinsics_path, det_path, angle_convention, image_size,
                detector_config, sigma_px, sigma_theta_deg, allow_unobservable, output,
                report_dir, force,
                image_topic=None, odom_topic=None):
    """Calibrate k = f/h (and f, h), principal point, mirroring, mount and tilt from known crosses."""
    import numpy as np

    from calib.ceiling import calibrate_ceiling, write_calibration
    from calib.ceiling.output import to_calibration
    from calib.ceiling.report import check_report_writable, write_report
    from ceilnav.errors import CeilnavError
    from ceilnav.formats import read_drive, read_map
    from ceilnav.formats.atomic import check_writable

    check_writable(output, force)
    if report_dir:
        check_report_writable(report_dir, force)
    size = _image_size(image_size)
    drive = read_drive(drive_dir, image_topic, odom_topic)
    known = read_map(map_path)
    intr = _read_intrinsics(intrinsics_path, drive) if intrinsics_path else None
    det = _detections(drive, det_path, detector_config, angle_convention, intr)
    if len(det) == 0:
        raise CeilnavError(f"{det_path}: no crosses detected in the drive: nothing to "
                           "calibrate from")
    per_frame = max(len(r) for r in det.group_by_frame(drive.frame_times))
    if per_frame < 2:
        raise CeilnavError(f"{det_path or drive_dir}: no frame sees two crosses at once "
                           "(at most one per frame): calib ceiling matches pairs of crosses to "
                           "the map; drive where two or more known crosses are in view")
    try:
        cal = calibrate_ceiling(drive, known, det, intrinsics=intr, image_size=size,
                                sigma_px=sigma_px, sigma_theta=np.radians(sigma_theta_deg),
                                verbose=True)
    except CeilnavError as e:  # the library's messages name no file: say which inputs
        if any(str(p) in str(e) for p in (drive_dir, map_path, det_path) if p):
            raise
        raise CeilnavError(f"{map_path} with {det_path or drive_dir}: {e}") from None
    unknown = [n for n in ("mount.x", "mount.y") if n in cal.not_observable]
    if unknown and not allow_unobservable:  # fixed at 0 they would be confidently wrong
        raise CeilnavError(f"{drive_dir}: {' and '.join(unknown)} "
                           f"{cal.not_observable[unknown[0]]}; or pass --allow-unobservable to "
                           "write the calibration with them fixed at 0")
    note = f"calib ceiling --drive {drive_dir} --map {map_path}" + (
        f" --intrinsics {intrinsics_path}" if intrinsics_path else "")
    write_calibration(output, cal, force=force, notes=note)
    click.echo(cal.summary_table())
    click.echo(f"wrote {output}")
    if report_dir:
        from calib.check import check_calibration

        click.echo("checking with the runtime localizer ...")
        chk = check_calibration(drive, to_calibration(cal), known, det)
        click.echo(chk.table())
        for path in write_report(cal, report_dir, force, check=chk, known_map=known):
            click.echo(f"wrote {path}")


@main.command("check")
@drive_option(help="Drive folder.")
@calib_option(help="calib.yaml.")
@map_option(help="Map of the crosses.")
@detections_option(help="Detections CSV; default: run the detector.")
@angle_convention_option
@click.option("--json", "json_path", type=click.Path(dir_okay=False),
              help="Also write the numbers to this JSON file.")
@detector_config_option()
@click.option("--localizer-config", type=click.Path(path_type=Path),
              help="Localizer settings (sample_configs/localizer.yaml); default: the "
                   "localizer's defaults with the detection noise calib ceiling estimated.")
@click.option("--gate-px", default=5.0, show_default=True,
              type=click.FloatRange(min=0, min_open=True),
              help="Residuals beyond this many pixels are counted as outliers.")
@force_option
@user_errors
@settings_file(CONFIG, ["detector_config", "localizer_config", "gate_px"], section="check",
               required=["drive_dir", "calib_path", "map_path"])
def check_cmd(drive_dir, calib_path, map_path, det_path, angle_convention, json_path,
              detector_config,
              localizer_config, gate_px, force, image_topic=None, odom_topic=None):
    """Localize a drive with the runtime localizer and report residuals and pose consistency."""
    import json

    from calib.check import check_calibration
    from ceilnav.formats import read_calib, read_drive, read_map
    from ceilnav.formats.atomic import atomic_write_text, check_writable

    if json_path:
        check_writable(json_path, force)
    drive = read_drive(drive_dir, image_topic, odom_topic)
    calib = read_calib(calib_path)
    known = read_map(map_path)
    config = None
    if localizer_config:
        from ceilnav.localize.config import read_localizer_config

        config = read_localizer_config(localizer_config)
    det = _detections(drive, det_path, detector_config, angle_convention, calib.camera)
    res = check_calibration(drive, calib, known, det, config=config, gate_px=gate_px)
    click.echo(res.table())
    if json_path:
        atomic_write_text(json_path, json.dumps(res.to_dict(), indent=2) + "\n", force=force)
        click.echo(f"wrote {json_path}")

if __name__ == "__main__":
    main()
