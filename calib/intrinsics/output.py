"""Write a mrcal ``.cameramodel`` atomically, refusing to replace a file without ``force``.

The model is written to a temporary file in the destination folder, then ``os.replace``d over the
destination: readers see either the old file or the whole new one, and an interrupted run leaves
no partial file.

Example:
    >>> # write_cameramodel(result.model, "camera.cameramodel", force=False)
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import mrcal

from ceilnav.errors import CeilnavError, OutputExistsError


def check_writable(path, force: bool = False) -> Path:
    """Fail early (before any work) if ``path`` exists and force is off, or its folder is missing."""
    path = Path(path)
    if path.exists() and not force:
        raise OutputExistsError(path)
    if not path.parent.resolve().is_dir():
        raise CeilnavError(f"{path}: folder {path.parent} does not exist")
    return path


def write_atomic(path, write_fn, force: bool = False, suffix: str = "") -> Path:
    """Call ``write_fn(temp_path)`` then move the temp file onto ``path``."""
    path = check_writable(path, force)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix + ".tmp", dir=path.parent)
    os.close(fd)
    try:
        write_fn(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_cameramodel(model: mrcal.cameramodel, path, force: bool = False, note: str | None = None) -> Path:
    """Write ``model`` to ``path`` (mrcal's .cameramodel text format), atomically."""
    def write(tmp):
        with open(tmp, "w") as f:  # a file object: mrcal picks no format from the temp name
            model.write(f, note=note)

    return write_atomic(path, write, force)
