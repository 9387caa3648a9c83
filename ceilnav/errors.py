"""User-facing errors: each one prints as a single line naming the file and what was expected.

The CLI catches ``CeilnavError`` and prints ``str(error)`` with a non-zero exit, never a traceback.
Anything else escaping is a bug in ceilnav.
"""

from __future__ import annotations

from pathlib import Path


class CeilnavError(Exception):
    """A problem with the user's input or environment, explained in one line."""


class FormatError(CeilnavError):
    """A file that does not hold what its format says.

    Example:
        >>> str(FormatError("map.yaml", "landmarks[3].theta", "a number in [0, pi/2)", "'abc'"))
        "map.yaml: landmarks[3].theta: expected a number in [0, pi/2), got 'abc'"
    """

    def __init__(self, path, key: str | None, expected: str, got: str | None = None):
        self.path, self.key, self.expected, self.got = str(path), key, expected, got
        where = f"{self.path}: {key}: " if key else f"{self.path}: "
        tail = f", got {got}" if got is not None else ""
        super().__init__(f"{where}expected {expected}{tail}")

    def __reduce__(self):  # pickles whole across worker processes (ceilnav.infra.parallel)
        return type(self), (self.path, self.key, self.expected, self.got)


class OutputExistsError(CeilnavError):
    """Refusing to overwrite an existing output without --force."""

    def __init__(self, path):
        self.path = Path(path)
        super().__init__(f"{self.path}: already exists; pass --force to overwrite it")

    def __reduce__(self):
        return type(self), (self.path,)


class Interrupted(BaseException):
    """SIGINT or SIGTERM arrived: the run stops, cleaning up as the exception unwinds.

    A BaseException (like KeyboardInterrupt, so ``except Exception`` does not swallow it) but not
    a KeyboardInterrupt: CPython marks a KeyboardInterrupt that passes through some C-level code
    (e.g. an import running ``eval``) as unhandled and then ends the process by SIGINT, whatever
    exit code the CLI chose.
    """

    def __init__(self, signum: int):
        self.signum = int(signum)
        super().__init__(self.signum)
