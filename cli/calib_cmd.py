"""`calib`: camera calibration (intrinsics with mrcal, then f, h and the mount on the robot)."""

from __future__ import annotations

import click


@click.group(help="Calibrate an upward camera: intrinsics from board images, then f, h, the "
                  "principal point, the mount on the robot and the mirroring from known crosses.")
@click.version_option(package_name="ceilnav")
def main():
    pass


if __name__ == "__main__":
    main()
