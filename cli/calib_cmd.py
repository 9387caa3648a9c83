"""`calib`: camera calibration (intrinsics with mrcal, then f, h and the mount on the robot)."""

from __future__ import annotations

import click

from cli.common import force_option, user_errors


@click.group(help="Calibrate an upward camera: intrinsics from board images, then f, h, the "
                  "principal point, the mount on the robot and the mirroring from known crosses.")
@click.version_option(package_name="ceilnav")
def main():
    pass


@main.command("intrinsics")
@click.option("--images", "images_glob", required=True, metavar="GLOB",
              help="Board images, a quoted glob such as 'shots/*.png' (** recurses).")
@click.option("--board", "board_text", required=True, metavar="KIND:COLSxROWS",
              help="chessboard:COLSxROWS (inner corners), charuco:COLSxROWS (squares) or "
                   "acircles:COLSxROWS (asymmetric circle grid, COLS circles per row).")
@click.option("--square", "spacing_m", required=True, type=float, metavar="METRES",
              help="Square size (chessboard, charuco) or circle spacing s (acircles: circle "
                   "(row i, col j) at ((2j + i mod 2) s, i s)).")
@click.option("--model", default="opencv8", show_default=True,
              help="opencv4, opencv5, opencv8, opencv12, splined (wide lenses) or a mrcal "
                   "LENSMODEL_... name.")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="mrcal .cameramodel to write.")
@click.option("--report", "report_dir", type=click.Path(file_okay=False),
              help="Folder for report.json, residuals.png and uncertainty.png.")
@click.option("--dictionary", default="DICT_4X4_50", show_default=True,
              help="ArUco dictionary of a charuco board.")
@click.option("--marker-ratio", default=0.75, show_default=True, type=float,
              help="Charuco marker side as a fraction of the square side.")
@click.option("--focal", "focal_px", type=float, default=None,
              help="Seed focal length in pixels (default: try 0.5, 1 and 2 image widths).")
@click.option("--uncertainty-distance", default="inf", show_default=True, type=float,
              help="Distance in metres of the points for the uncertainty map (inf: at infinity).")
@click.option("--board-warp", is_flag=True, help="Also fit the board's deviation from flat.")
@click.option("--jobs", default=2, show_default=True, type=click.IntRange(1, 64),
              help="Detection worker processes.")
@force_option
@user_errors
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


if __name__ == "__main__":
    main()
