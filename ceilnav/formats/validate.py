"""Shared checks for the readers: read a file, parse YAML, require keys of a type.

Every failure is a ``FormatError(path, key, expected, got)`` and prints as one line such as
``map.yaml: landmarks[3].theta: expected a number, got 'abc'``. Nothing else escapes a reader:
a missing file, a folder, unreadable bytes, invalid YAML, a wrong type or a NaN all end here.

Keys are written as paths into the document: ``mount.x``, ``landmarks[3].cov[1][2]``; a key that
is absent is reported as ``got nothing (the key is missing)``.

Example:
    >>> try:
    ...     expect_number("abc", "map.yaml", "landmarks[3].theta")
    ... except FormatError as e:
    ...     print(e)
    map.yaml: landmarks[3].theta: expected a number, got 'abc'
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import yaml

from ceilnav.errors import FormatError

MISSING = object()  # stands for an absent key: ``expect_number(d.get("x", MISSING), ...)``


def describe(value) -> str:
    """How a value read from a file is shown after ``got`` in an error message."""
    if value is MISSING:
        return "nothing (the key is missing)"
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        text = repr(value)
        return text if len(text) <= 60 else text[:57] + "...'"
    if isinstance(value, int):
        text = str(value)
        return text if len(text) <= 30 else f"an integer of {len(text)} digits"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, dict):
        return f"a mapping with {len(value)} keys"
    if isinstance(value, (list, tuple)):
        return f"a list of {len(value)} items"
    return f"a {type(value).__name__}"


def join_key(prefix: str, key) -> str:
    """``join_key("mount", "x") == "mount.x"``; ``join_key("", "x") == "x"``."""
    return f"{prefix}.{key}" if prefix else str(key)


# ------------------------------------------------------------------------------------ reading
def read_text(path) -> str:
    """The file's text (UTF-8, an optional BOM dropped); a FormatError for anything unreadable."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise FormatError(path, None, "an existing file", "no such file") from None
    except IsADirectoryError:
        raise FormatError(path, None, "a file", "a directory") from None
    except PermissionError:
        raise FormatError(path, None, "a readable file", "permission denied") from None
    except OSError as e:
        raise FormatError(path, None, "a readable file", e.strerror or str(e)) from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise FormatError(path, None, "UTF-8 text",
                          f"undecodable bytes at offset {e.start}") from None


_BaseLoader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class _Loader(_BaseLoader):
    """yaml's safe loader, also reading YAML 1.2 floats such as ``1e-3`` as numbers.

    PyYAML follows YAML 1.1, where a float needs a dot and a signed exponent; other tools write
    ``1e-05``, which would otherwise arrive as the string ``'1e-05'``.
    """


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."))


def parse_yaml(text: str, path):
    """Parse one YAML document; syntax errors become a FormatError with the line number."""
    try:
        return yaml.load(text, Loader=_Loader)  # noqa: S506 (a safe loader)
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise FormatError(path, None, "valid YAML", f"{e.problem or e.context}{where}") from None
    except yaml.YAMLError as e:
        raise FormatError(path, None, "valid YAML", str(e).splitlines()[0] if str(e) else
                          type(e).__name__) from None
    except (ValueError, TypeError, OverflowError, RecursionError) as e:
        # e.g. a timestamp-looking scalar that is no date (ValueError from the constructor)
        raise FormatError(path, None, "valid YAML", f"{type(e).__name__}: {e}") from None


def load_yaml_mapping(path) -> dict:
    """Read ``path`` as a YAML document whose top level is a mapping with string keys."""
    text = read_text(path)
    if not text.strip():
        raise FormatError(path, None, "a YAML mapping", "an empty file")
    doc = parse_yaml(text, path)
    if not isinstance(doc, dict):
        raise FormatError(path, None, "a YAML mapping at the top level", describe(doc))
    for k in doc:
        if not isinstance(k, str):
            raise FormatError(path, None, "string keys at the top level", f"the key {describe(k)}")
    return doc


def check_format(doc: dict, path, name: str, version: int = 1) -> None:
    """``format`` must be ``name`` and ``version`` must be ``version``.

    Messages: ``calib.yaml: format: expected 'ceilnav.calib', got 'foo'`` and
    ``calib.yaml: version: expected version 1, got 7``.
    """
    fmt = doc.get("format", MISSING)
    if fmt != name or not isinstance(fmt, str):
        raise FormatError(path, "format", repr(name), describe(fmt))
    ver = doc.get("version", MISSING)
    if isinstance(ver, bool) or not isinstance(ver, int) or ver != version:
        raise FormatError(path, "version", f"version {version}", describe(ver))


def check_known_keys(doc: dict, path, allowed) -> None:
    """Settings files: every top-level key must be ``format``, ``version`` or one of ``allowed``
    (a typo should not pass silently)."""
    unknown = sorted(set(doc) - set(allowed) - {"format", "version"}, key=str)
    if unknown:
        raise FormatError(path, str(unknown[0]), f"one of {', '.join(allowed)}",
                          repr(unknown[0]))


# ------------------------------------------------------------------------------- typed values
def expect_number(value, path, key: str, *, positive: bool = False,
                  nonnegative: bool = False, allow_null: bool = False) -> float | None:
    """A finite int or float (not a bool) as a float; ``None`` for null when ``allow_null``."""
    if allow_null and (value is None or value is MISSING):
        return None
    kind = "a positive number" if positive else ("a number >= 0" if nonnegative else "a number")
    if allow_null:
        kind += " or null"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise FormatError(path, key, kind, describe(value))
    try:
        x = float(value)
    except OverflowError:
        raise FormatError(path, key, "a finite number", describe(value)) from None
    if not math.isfinite(x):
        raise FormatError(path, key, "a finite number", describe(value))
    if (positive and not x > 0) or (nonnegative and not x >= 0):
        raise FormatError(path, key, kind, describe(value))
    return x


def expect_int(value, path, key: str, *, minimum: int | None = None) -> int:
    """An integer (not a bool, not a float), optionally at least ``minimum``."""
    kind = "an integer" if minimum is None else f"an integer >= {minimum}"
    if isinstance(value, bool) or not isinstance(value, int):
        raise FormatError(path, key, kind, describe(value))
    if minimum is not None and value < minimum:
        raise FormatError(path, key, kind, describe(value))
    return int(value)


def expect_bool(value, path, key: str) -> bool:
    """``true`` or ``false``."""
    if not isinstance(value, bool):
        raise FormatError(path, key, "true or false", describe(value))
    return value


def expect_str(value, path, key: str) -> str:
    """A non-empty string."""
    if not isinstance(value, str) or not value:
        raise FormatError(path, key, "a non-empty string", describe(value))
    return value


def expect_mapping(value, path, key: str) -> dict:
    """A mapping with string keys."""
    if not isinstance(value, dict):
        raise FormatError(path, key, "a mapping", describe(value))
    for k in value:
        if not isinstance(k, str):
            raise FormatError(path, key, "a mapping with string keys", f"the key {describe(k)}")
    return value


def expect_list(value, path, key: str, lengths=None) -> list:
    """A list, optionally of one of the given ``lengths``."""
    if lengths is None:
        kind = "a list"
    elif len(lengths) == 1:
        kind = f"a list of {lengths[0]} items"
    else:
        kind = f"a list of {', '.join(map(str, lengths[:-1]))} or {lengths[-1]} items"
    if not isinstance(value, list) or (lengths is not None and len(value) not in lengths):
        raise FormatError(path, key, kind, describe(value))
    return value


def expect_matrix(value, path, key: str, shape=(3, 3)) -> np.ndarray:
    """A nested list of finite numbers of the given shape, e.g. ``[[1, 0, 0], [0, 1, 0], ...]``."""
    rows = expect_list(value, path, key, [shape[0]])
    out = np.empty(shape)
    for i, row in enumerate(rows):
        row = expect_list(row, path, f"{key}[{i}]", [shape[1]])
        for j, x in enumerate(row):
            out[i, j] = expect_number(x, path, f"{key}[{i}][{j}]")
    return out


COV_TOL = 1e-9  # relative to the largest entry: symmetry and smallest eigenvalue


def check_covariance(cov: np.ndarray, path, key: str, tol: float = COV_TOL) -> None:
    """A (3, 3) covariance must be symmetric and positive semi-definite within ``tol``.

    Both tolerances are relative to ``max|C_ij|``: ``|C - C^T| <= tol max|C|`` and
    ``min eig((C + C^T)/2) >= -tol max|C|``.
    """
    scale = float(np.max(np.abs(cov)))
    if scale == 0.0:
        return
    c = cov / scale  # entries in [-1, 1]: no overflow in the checks below
    asym = float(np.max(np.abs(c - c.T)))
    if asym > tol:
        raise FormatError(path, key, "a symmetric matrix",
                          f"max |C - C^T| = {asym * scale:.3g} (entries up to {scale:.3g})")
    eig_min = float(np.linalg.eigvalsh(0.5 * (c + c.T))[0])
    if eig_min < -tol:
        raise FormatError(path, key, "a positive semi-definite matrix",
                          f"an eigenvalue of {eig_min * scale:.3g}")
