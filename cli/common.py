"""What every command shares: one-line errors, clean interrupts, shared options."""

from __future__ import annotations

import functools
import signal
import sys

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
