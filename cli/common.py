"""What every command shares: one-line errors, clean interrupts, shared options."""

from __future__ import annotations

import functools
import signal
import sys

import click

from ceilnav.errors import CeilnavError


def user_errors(fn):
    """Run a command body; a CeilnavError becomes one line on stderr and exit code 2.

    SIGINT and SIGTERM end the run with exit code 130; outputs are written atomically, so an
    interrupted run leaves no partial file, and running the same command again resumes.
    """

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        signal.signal(signal.SIGTERM, _raise_interrupt)
        try:
            return fn(*args, **kwargs)
        except CeilnavError as e:
            click.echo(f"error: {e}", err=True)
            sys.exit(2)
        except KeyboardInterrupt:
            click.echo("interrupted: no output was written; run the same command again to resume",
                       err=True)
            sys.exit(130)

    return wrapper


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


force_option = click.option("--force", is_flag=True, help="Overwrite existing outputs.")


def detect_with_progress(drive, calib=None, detector_config=None, jobs=None, debug_dir=None):
    """Run the cross detector over a drive with a progress bar (survey detect, localize, ...)."""
    from tqdm import tqdm

    from ceilnav.detect.drive import detect_drive
    from ceilnav.detect.settings import read_detector_config

    config = None
    if detector_config is not None:
        config = read_detector_config(detector_config, None if calib is None else calib.camera)
    with tqdm(total=len(drive), desc="detect", unit="frame", disable=None) as bar:
        return detect_drive(drive, calib, config, jobs=jobs, progress=bar.update,
                            debug_dir=debug_dir)
