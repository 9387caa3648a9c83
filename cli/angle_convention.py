"""``--angle-convention``: which image angle a detections CSV holds (docs/formats.md)."""

from __future__ import annotations

import click

from ceilnav.formats.detections import ANGLE_CONVENTIONS

angle_convention_option = click.option(
    "--angle-convention", type=click.Choice(ANGLE_CONVENTIONS), default=None,
    help="The angle convention of --detections: symmetric (ceilnav's, the mean of both arms) or "
         "one-arm (one arm's atan2(dv, du), other detectors'), converted with the camera model; "
         "default: the file's '# angle:' line, else symmetric.")
