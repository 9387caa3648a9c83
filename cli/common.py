"""What every command shares: one-line errors, clean interrupts, shared options."""

from __future__ import annotations

import functools
import signal
import sys
from pathlib import Path

import click

from ceilnav.errors import CeilnavError, Interrupted


def user_errors(fn):
    """Run a command body; a CeilnavError becomes one line on stderr and exit code 2.

    SIGINT (Ctrl-C) and SIGTERM end the run with exit code 128 + the signal (130, 143) and one
    line on stderr; outputs are written atomically (temp file, then rename), so an interrupted
    run leaves no partial file, and running the same command again starts it over.
    """

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        handlers = install_interrupt_handlers()
        try:
            return fn(*args, **kwargs)
        except CeilnavError as e:
            click.echo(f"error: {e}", err=True)
            sys.exit(2)
        except (Interrupted, KeyboardInterrupt) as e:
            signum = e.signum if isinstance(e, Interrupted) else signal.SIGINT
            name = signal.Signals(signum).name
            click.echo(f"interrupted ({name}): no output file was left half-written; run the "
                       "same command again to start over", err=True)
            sys.exit(128 + signum)
        finally:
            for sig, old in handlers.items():
                signal.signal(sig, old)

    return wrapper


def install_interrupt_handlers() -> dict:
    """SIGINT and SIGTERM raise ``Interrupted`` in the main thread; returns the old handlers
    (empty when not in the main thread, where signals cannot be handled)."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        return {}
    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        old[sig] = signal.signal(sig, _raise_interrupt)
    return old


def _raise_interrupt(signum, frame):
    raise Interrupted(signum)


class OneLineUsageError(click.UsageError):
    """A usage error (a bad flag value, a missing input) shown as one line, like every other
    error: ``error: Invalid value for '--sigma-px': -1.0 is not in the range x>0. (see localize
    --help)``; exit code 2."""

    def show(self, file=None):
        where = f" (see {self.ctx.command_path} --help)" if self.ctx is not None else ""
        click.echo(f"error: {self.format_message()}{where}", file=file, err=file is None)


def _one_line(e: click.UsageError) -> click.UsageError:
    plain = type(e) is click.UsageError or isinstance(e, (
        click.BadParameter, click.NoSuchOption, click.BadOptionUsage, click.BadArgumentUsage))
    if isinstance(e, OneLineUsageError) or not plain:  # e.g. no arguments: click shows help
        return e
    return OneLineUsageError(e.format_message(), e.ctx)


class _OneLineErrors:
    """Usage errors of the command and of every subcommand beneath it as one line."""

    def parse_args(self, ctx, args):
        try:
            return super().parse_args(ctx, args)
        except click.UsageError as e:
            raise _one_line(e) from None

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except click.UsageError as e:
            raise _one_line(e) from None


class Command(_OneLineErrors, click.Command):
    """A click command whose usage errors are one line (``@click.command(cls=Command)``)."""


class Group(_OneLineErrors, click.Group):
    """A click group whose usage errors, and its subcommands', are one line
    (``@click.group(cls=Group)``)."""

    command_class = Command


# ----------------------------------------------------------------------- the shared options
POSITIVE = click.FloatRange(min=0, min_open=True)


def _path_option(*decls, help: str, required: bool = False):
    return click.option(*decls, type=click.Path(path_type=Path), required=required, help=help)


def drive_option(help: str = "Drive folder (frames.csv, odometry.csv, images).",
                 required: bool = False):
    """``--drive PATH`` as ``drive_dir``, with ``--image-topic`` and ``--odom-topic``.

    ``--drive`` takes a drive folder or a robot recording (a ROS 2 bag folder, an .mcap or .db3
    file, a ROS 1 .bag; ``ceilnav.formats.recording``); the command gets ``image_topic`` and
    ``odom_topic`` and passes them to ``read_drive``.
    """
    drive = _path_option("--drive", "drive_dir", help=help + " Or a recording: a ROS 2 bag "
                         "folder, an .mcap or .db3 file, a ROS 1 .bag.", required=required)
    image_topic = click.option(
        "--image-topic", metavar="TOPIC",
        help="When --drive is a recording: the sensor_msgs/Image or CompressedImage topic; "
             "default: the only one.")
    odom_topic = click.option(
        "--odom-topic", metavar="TOPIC",
        help="When --drive is a recording: the nav_msgs/Odometry topic (or a tf2_msgs/TFMessage "
             "topic with odom -> base_link); default: the only Odometry topic, else /tf.")

    def deco(fn):
        return drive(image_topic(odom_topic(fn)))

    return deco


def calib_option(help: str = "calib.yaml", required: bool = False):
    """``--calib FILE`` as ``calib_path``."""
    return _path_option("--calib", "calib_path", help=help, required=required)


def map_option(help: str = "map.yaml", required: bool = False):
    """``--map FILE`` as ``map_path``."""
    return _path_option("--map", "map_path", help=help, required=required)


def detections_option(help: str = "Detections CSV (t,u,v,theta[,sigma_px]); without it the "
                                  "detector runs on the images.", required: bool = False):
    """``--detections FILE`` as ``det_path``."""
    return _path_option("--detections", "det_path", help=help, required=required)


def detector_config_option(help: str = "Detector settings file (sample_configs/detector.yaml, "
                                       "format ceilnav.detector-config), when detecting."):
    """``--detector-config FILE`` as ``detector_config``."""
    return _path_option("--detector-config", "detector_config", help=help)


def angle_convention_option(fn):
    """``--angle-convention symmetric|one-arm`` as ``angle_convention``: the image angle of
    ``--detections`` (docs/formats.md), converted with the camera model on read."""
    from ceilnav.formats.detections import ANGLE_CONVENTIONS

    return click.option(
        "--angle-convention", type=click.Choice(ANGLE_CONVENTIONS), default=None,
        help="The angle convention of --detections: symmetric (ceilnav's, the mean of both arms) "
             "or one-arm (one arm's atan2(dv, du), other detectors'), converted with the camera "
             "model; default: the file's '# angle:' line, else symmetric.")(fn)


def jobs_option(help: str = "Worker processes", default: int | None = None):
    """``--jobs N`` (N >= 1) as ``jobs``; the default None is one process per core."""
    return click.option("--jobs", type=click.IntRange(min=1), default=default,
                        show_default=default is not None,
                        help=help + (" (default: one per core)." if default is None else "."))


def sigma_px_option(help: str = "Detection centre sigma in pixels.", default: float | None = None):
    """``--sigma-px X`` (X > 0) as ``sigma_px``."""
    return click.option("--sigma-px", type=POSITIVE, default=default,
                        show_default=default is not None, help=help)


def output_option(help: str = "File to write.", required: bool = False):
    """``-o/--output PATH`` as ``output``."""
    return _path_option("-o", "--output", help=help, required=required)


force_option = click.option("--force", is_flag=True, help="Overwrite existing outputs.")


def detect_with_progress(drive, calib=None, detector_config=None, jobs=None, debug_dir=None,
                         or_detections: bool = True):
    """Run the cross detector over a drive with a progress bar (survey detect, localize, ...).

    Before the long run every image's header is checked (``check_images``); without settings
    (detector_config, a settings file) the crosses' sizes and polarity are measured on a sample
    of frames first (``config_for_drive``) and said in one line. A drive where no cross is found
    at all is an error that says whether the images are blank.
    """
    from tqdm import tqdm

    from ceilnav.detect.drive import config_for_drive, describe_config, detect_drive
    from ceilnav.detect.settings import read_detector_config

    config = None
    if detector_config is not None:  # a bad settings file is said before the images are read
        config = read_detector_config(detector_config, None if calib is None else calib.camera)
    check_images(drive, calib)
    if config is None:
        config, n = config_for_drive(drive, calib)
        if n:  # on stdout: stderr is for the one-line errors
            click.echo(f"detector: {describe_config(config)}, measured on {n} crosses in a "
                       f"sample of frames (a detector settings file sets them)")
    with tqdm(total=len(drive), desc="detect", unit="frame", disable=None) as bar:
        det = detect_drive(drive, calib, config, jobs=jobs, progress=bar.update,
                           debug_dir=debug_dir)
    if len(det) == 0:
        raise CeilnavError(f"{drive.folder}: no cross detected in any of the {len(drive)} "
                           f"frames{_blank_hint(drive)}"
                           + ("; or give them with --detections" if or_detections else ""))
    return det


def check_images(drive, calib=None) -> None:
    """Every image of the drive opens (PIL reads the header and checks the file's structure
    without decoding the pixels, so a corrupt or truncated file is named here rather than by a
    libpng warning in a worker) and has the camera's size (or, without a calibration, the first
    frame's); a FormatError naming the first image that does not."""
    from PIL import Image

    from ceilnav.errors import FormatError

    want, ref = (calib.camera.image_size, "the camera's") if calib is not None else (None, None)
    if hasattr(drive, "check_image_sizes"):  # a recording: sizes from the messages' headers
        return drive.check_image_sizes(want, ref)
    for path in drive.image_paths:
        try:
            with Image.open(path) as im:
                size = tuple(int(x) for x in im.size)
                im.verify()  # the chunks and their checksums (a truncated PNG), no decoding
        except Exception:  # PIL raises several kinds for a file that is no image
            raise FormatError(path, None, "an image OpenCV can decode (PNG or JPEG)",
                              "an unreadable or corrupt file") from None
        if want is None:
            want, ref = size, f"the first frame's, {path.name}"
        elif size != tuple(want):
            raise FormatError(path, None, f"an image of {want[0]}x{want[1]} pixels ({ref})",
                              f"{size[0]}x{size[1]}")


def _blank_hint(drive, n: int = 5) -> str:
    """', and the images are blank (...)' when a few frames spread over the drive are uniform."""
    import numpy as np

    idx = np.unique(np.linspace(0, len(drive) - 1, min(n, len(drive))).astype(int))
    levels = set()
    for i in idx:
        img = drive.load_image(int(i))
        if img.min() != img.max():
            return ": is it the right drive, and the detector's settings (--detector-config)?"
        levels.add(int(img.flat[0]))
    what = "all black" if levels == {0} else f"uniform, grey level {min(levels)}"
    return (f": the images are blank ({what}, e.g. {drive.frame_name(int(idx[0]))}); "
            "check the camera's exposure and lens cap")
