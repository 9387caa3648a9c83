"""Atomic file output: a reader never sees a half-written file, and outputs are not clobbered.

The text goes to a temporary file in the destination folder (same file system), is flushed and
fsync'ed, then ``os.replace``'d over the destination, and the folder is fsync'ed so the rename
itself survives a crash. If anything fails (or the run is interrupted) the temporary file is
removed and the destination is untouched.

An existing destination is only replaced with ``force=True``; otherwise ``OutputExistsError``.

Example:
    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "out.txt"
    >>> atomic_write_text(p, "hello\\n")
    >>> p.read_text()
    'hello\\n'
    >>> try:
    ...     atomic_write_text(p, "again\\n")
    ... except OutputExistsError as e:
    ...     print("refused")
    refused
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from ceilnav.errors import CeilnavError, OutputExistsError


def check_writable(path, force: bool = False) -> Path:
    """Raise OutputExistsError if ``path`` exists and ``force`` is false; return it as a Path.

    Writers that produce several files call this for all of them before writing any, so a refusal
    leaves nothing half done.
    """
    path = Path(path)
    if path.is_dir():
        raise CeilnavError(f"{path}: is a directory; cannot write a file there")
    if not force and (path.exists() or path.is_symlink()):
        raise OutputExistsError(path)
    return path


def atomic_write_bytes(path, data: bytes, force: bool = False) -> None:
    """Write ``data`` to ``path`` atomically (temp file in the same folder, fsync, os.replace).

    Creates missing parent folders. Raises OutputExistsError if the file exists and not ``force``;
    any OS failure becomes a CeilnavError naming the file.
    """
    path = check_writable(path, force)
    folder = path.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as e:
        raise CeilnavError(f"{path}: cannot write: {e.strerror or e}") from e
    try:
        os.chmod(tmp, _file_mode())  # mkstemp makes 0600; a written file gets the usual umask
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(e, OSError):
            raise CeilnavError(f"{path}: cannot write: {e.strerror or e}") from e
        raise
    _fsync_folder(folder)


def atomic_write_text(path, text: str, force: bool = False) -> None:
    """Write ``text`` (UTF-8, newlines as given) to ``path`` atomically; see atomic_write_bytes."""
    atomic_write_bytes(path, text.encode("utf-8"), force=force)


def _file_mode() -> int:
    """0666 less the process umask: the mode ``open()`` would give a new file."""
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def _fsync_folder(folder: Path) -> None:
    """Make the rename durable; not every platform lets a folder be opened, so best effort."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
