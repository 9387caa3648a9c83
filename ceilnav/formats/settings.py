"""Settings files: one YAML format family for the settings of every tool and of the runtime.

A settings file names its format and version; its other keys are settings, at the top level
(the localizer's and the detector's files) or in one section per command (a tool of several
commands, ``calib`` or ``survey``)::

    format: ceilnav.survey-config     # ceilnav.<tool>-config
    version: 1
    solve:                            # the section of `survey solve`
      sigma_px: 0.3
      odometry_alpha: [0.002, 0.0005, 0.0004, 0.0001]

A ``SettingsFormat`` says which sections and keys there are and the type of each value
(``Number``, ``Integer``, ``Flag``, ``Choice``, ``Text``, ``Numbers``, ``Custom``).
``read_settings`` checks the format name (or one of its older names) and the version, that every
section and key is known (a typo is an error naming the file and the key, not a setting
silently ignored) and every value against its type; it returns the settings the file sets,
``{section: {key: value}}`` (section ``None`` for the top level). ``dump_settings`` writes
settings as such a file's text, which reads back to the same values. Every failure is a
``FormatError`` that prints as one line, e.g.
``survey.yaml: solve.huber_k: expected a number > 0, got -1``.

Example:
    >>> import tempfile, pathlib
    >>> fmt = SettingsFormat("ceilnav.example-config", 1, {None: {
    ...     "sigma_px": Number(min=0, min_open=True, default=0.3),
    ...     "kidnap_frames": Integer(min=1, default=3)}})
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "s.yaml"
    >>> _ = p.write_text(dump_settings(fmt, {None: {"sigma_px": 0.2}}))
    >>> read_settings(p, fmt)
    {None: {'sigma_px': 0.2}}
    >>> _ = p.write_text("format: ceilnav.example-config\\nversion: 1\\nsigma_pz: 3\\n")
    >>> try:
    ...     read_settings(p, fmt)
    ... except FormatError as e:
    ...     print(str(e).replace(str(p), "s.yaml"))
    s.yaml: sigma_pz: expected one of sigma_px, kidnap_frames, got 'sigma_pz'
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Callable

import yaml

from ceilnav.errors import FormatError
from ceilnav.formats.validate import MISSING, describe, expect_mapping, load_yaml_mapping


# ------------------------------------------------------------------------------ value types
@dataclass(frozen=True)
class Number:
    """A finite YAML number (int or float, not a bool), optionally bounded: ``min``/``max``,
    open or closed. ``allow_inf``: ``.inf`` is accepted too (a distance "at infinity")."""

    min: float | None = None
    max: float | None = None
    min_open: bool = False
    max_open: bool = False
    allow_inf: bool = False
    nullable: bool = False
    default: object = None

    @property
    def expected(self) -> str:
        lo = None if self.min is None else f"{'>' if self.min_open else '>='} {self.min:g}"
        hi = None if self.max is None else f"{'<' if self.max_open else '<='} {self.max:g}"
        if lo and hi:
            left, right = "(" if self.min_open else "[", ")" if self.max_open else "]"
            text = f"a number in {left}{self.min:g}, {self.max:g}{right}"
        else:
            text = "a number" + (f" {lo or hi}" if lo or hi else "")
        return text + (" or null" if self.nullable else "")

    def read(self, value, path, key):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise FormatError(path, key, self.expected, describe(value))
        try:
            x = float(value)
        except OverflowError:
            raise FormatError(path, key, "a finite number", describe(value)) from None
        if not math.isfinite(x) and not (self.allow_inf and x == math.inf):
            raise FormatError(path, key, "a finite number", describe(value))
        if not self.admits(x):
            raise FormatError(path, key, self.expected, describe(value))
        return x

    def admits(self, x: float) -> bool:
        """x within the bounds."""
        if self.min is not None and (x < self.min or (self.min_open and x == self.min)):
            return False
        return self.max is None or not (x > self.max or (self.max_open and x == self.max))


@dataclass(frozen=True)
class Integer:
    """A YAML integer (not a bool, not a float such as 2.5), optionally in [min, max]."""

    min: int | None = None
    max: int | None = None
    nullable: bool = False
    default: object = None

    @property
    def expected(self) -> str:
        if self.min is not None and self.max is not None:
            text = f"an integer in [{self.min}, {self.max}]"
        elif self.min is not None or self.max is not None:
            text = ("an integer >= " + str(self.min) if self.min is not None
                    else "an integer <= " + str(self.max))
        else:
            text = "an integer"
        return text + (" or null" if self.nullable else "")

    def read(self, value, path, key):
        if isinstance(value, bool) or not isinstance(value, int):
            raise FormatError(path, key, self.expected, describe(value))
        if (self.min is not None and value < self.min) or (self.max is not None
                                                           and value > self.max):
            raise FormatError(path, key, self.expected, describe(value))
        return int(value)


@dataclass(frozen=True)
class Flag:
    """``true`` or ``false``."""

    nullable: bool = False
    default: object = False
    expected: str = "true or false"

    def read(self, value, path, key):
        if not isinstance(value, bool):
            raise FormatError(path, key, self.expected, describe(value))
        return value


@dataclass(frozen=True)
class Choice:
    """One of a few strings."""

    choices: tuple
    nullable: bool = False
    default: object = None

    @property
    def expected(self) -> str:
        return "one of " + ", ".join(map(str, self.choices))

    def read(self, value, path, key):
        if not isinstance(value, str) or value not in self.choices:
            raise FormatError(path, key, self.expected, describe(value))
        return value


@dataclass(frozen=True)
class Text:
    """A string: a file name, a name (``chessboard:9x6``)."""

    nullable: bool = False
    default: object = None

    @property
    def expected(self) -> str:
        return "a string" + (" or null" if self.nullable else "")

    def read(self, value, path, key):
        if not isinstance(value, str):
            raise FormatError(path, key, self.expected, describe(value))
        return value


@dataclass(frozen=True)
class Numbers:
    """A list of ``length`` values of type ``item`` (a Number by default): ``[0.002, 0.0005]``;
    read as a tuple."""

    length: int
    item: object = Number()
    nullable: bool = False
    default: object = None

    @property
    def expected(self) -> str:
        what = self.item.expected.removeprefix("a ").removeprefix("an ")
        if what.startswith("number"):
            what = "numbers" + what[len("number"):]
        elif what.startswith("integer"):
            what = "integers" + what[len("integer"):]
        return f"a list of {self.length} {what}"

    def read(self, value, path, key):
        if not isinstance(value, list) or len(value) != self.length:
            raise FormatError(path, key, self.expected, describe(value))
        return tuple(self.item.read(x, path, f"{key}[{i}]") for i, x in enumerate(value))


@dataclass(frozen=True)
class Custom:
    """A value a function checks: ``convert(value)`` returns it converted or raises ValueError
    (its message is said after the value)."""

    convert: Callable
    expected: str
    nullable: bool = False
    default: object = None

    def read(self, value, path, key):
        try:
            return self.convert(value)
        except ValueError as e:
            why = f" ({e})" if str(e) else ""
            raise FormatError(path, key, self.expected, f"{describe(value)}{why}") from None


# ------------------------------------------------------------------------------- the format
@dataclass
class SettingsFormat:
    """A settings file format: its name, version and sections.

    sections: section name -> {key: value type}; the single section ``None`` for a file whose
              settings are at the top level.
    hints:    another format's name -> what to do with such a file (said in the error when a
              file of that format is given here).
    """

    name: str
    version: int
    sections: dict
    hints: dict = field(default_factory=dict)

    def defaults(self, section=None) -> dict:
        """{key: default} of a section (the types' ``default``)."""
        return {k: t.default for k, t in self.sections[section].items()}


def read_settings(path, fmt: SettingsFormat) -> dict:
    """{section: {key: value}} of the settings the file at ``path`` sets (sections it leaves
    out are absent; a section written as ``null`` is empty), every value checked; FormatError
    naming the file and the key on the first problem."""
    doc = load_yaml_mapping(path)
    check_settings_format(doc, path, fmt)
    body = {k: v for k, v in doc.items() if k not in ("format", "version")}
    if list(fmt.sections) == [None]:
        return {None: _read_section(body, path, fmt.sections[None], "")}
    _check_keys(body, path, [s for s in fmt.sections if s is not None], "")
    out = {}
    for sec, value in body.items():
        sub = {} if value is None else expect_mapping(value, path, sec)
        out[sec] = _read_section(sub, path, fmt.sections[sec], f"{sec}.")
    return out


def check_settings_format(doc: dict, path, fmt: SettingsFormat) -> None:
    """``format`` is the format's name and ``version`` its version."""
    name = doc.get("format", MISSING)
    if not isinstance(name, str) or name != fmt.name:
        hint = fmt.hints.get(name) if isinstance(name, str) else None
        raise FormatError(path, "format", repr(fmt.name),
                          describe(name) + (f" ({hint})" if hint else ""))
    ver = doc.get("version", MISSING)
    if isinstance(ver, bool) or not isinstance(ver, int) or ver != fmt.version:
        raise FormatError(path, "version", f"version {fmt.version}", describe(ver))


def _check_keys(body: dict, path, allowed, prefix: str) -> None:
    unknown = [k for k in body if k not in allowed]
    if unknown:
        raise FormatError(path, f"{prefix}{unknown[0]}", f"one of {', '.join(allowed)}",
                          repr(unknown[0]))


def _read_section(body: dict, path, types: dict, prefix: str) -> dict:
    _check_keys(body, path, list(types), prefix)
    out = {}
    for k, v in body.items():
        t = types[k]
        if v is None:
            if not t.nullable:
                raise FormatError(path, prefix + k, t.expected, "null")
            out[k] = None
        else:
            out[k] = t.read(v, path, prefix + k)
    return out


def dump_settings(fmt: SettingsFormat, values: dict) -> str:
    """The text of a settings file holding ``values`` ({section: {key: value}}): tuples as
    lists (on one line), paths as strings, numpy scalars as numbers."""
    doc = {"format": fmt.name, "version": fmt.version}
    for sec, body in values.items():
        plain = {k: _plain(v) for k, v in body.items()}
        if sec is None:
            doc.update(plain)
        else:
            doc[sec] = plain
    return yaml.dump(doc, Dumper=_Dumper, sort_keys=False)


def _plain(v):
    if isinstance(v, (tuple, list)):
        return [_plain(x) for x in v]
    if isinstance(v, os.PathLike):
        return os.fspath(v)
    if hasattr(v, "item") and not isinstance(v, (str, bytes)):  # numpy scalars
        return v.item()
    return v


class _Dumper(yaml.SafeDumper):
    """Block mappings, lists of numbers on one line: ``odometry_alpha: [0.002, 0.0005, ...]``."""


_Dumper.add_representer(list, lambda d, v: d.represent_sequence(
    "tag:yaml.org,2002:seq", v, flow_style=True))


__all__ = ["Number", "Integer", "Flag", "Choice", "Text", "Numbers", "Custom", "SettingsFormat",
           "read_settings", "check_settings_format", "dump_settings"]
