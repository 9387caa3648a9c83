"""``--config FILE`` and ``--print-config`` for any click command, in one place.

A settings file is YAML with a ``format`` and a ``version``; its other keys are the command's
option names with ``_`` for ``-`` (``--sigma-theta-deg`` is ``sigma_theta_deg``). A tool with
several commands keeps one file with a section per command::

    format: ceilnav.calib-config
    version: 1
    ceiling:
      sigma_px: 0.2
    intrinsics:
      model: opencv8

Precedence, per setting: a flag given on the command line (or its environment variable) wins,
then the file, then the option's default (``click.Context.get_parameter_source`` tells which).
Values in the file are checked with the option's own click type (ranges, choices, ``nargs``)
and must be YAML numbers for numeric options and ``true``/``false`` for flags; an unknown key,
in any section of the tool, is an error (a typo should not pass silently). Every failure is a
``FormatError`` naming the file and the key.

``--print-config`` prints the effective settings as a settings file (it reads back to the same
settings) and exits before any input is read, so required inputs are checked only after it.

Example:
    @click.command()
    @click.option("--drive")
    @click.option("--sigma-px", type=click.FloatRange(min=0, min_open=True), default=0.3)
    @user_errors
    @settings_file("ceilnav.survey-config", ["sigma_px"], section="solve", required=["drive"])
    def solve(drive, sigma_px): ...
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import click
import yaml
from click.core import ParameterSource

from ceilnav.errors import FormatError
from ceilnav.formats.validate import (check_format, check_known_keys, describe, expect_mapping,
                                      load_yaml_mapping)

VERSION = 1
_EXPLICIT = (ParameterSource.COMMANDLINE, ParameterSource.ENVIRONMENT, ParameterSource.PROMPT)
SECTIONS: dict = {}  # format -> section -> (parameter names, the command's click params)


def section_keys(fmt: str) -> dict:
    """section -> the setting keys of every command registered for the format ``fmt``."""
    out = {}
    for sec, (names, params) in SECTIONS.get(fmt, {}).items():
        by_name = {p.name: p for p in params}
        out[sec] = tuple(setting_key(by_name[n]) for n in names if n in by_name)
    return out


def settings_file(fmt: str, keys, section: str | None = None, required=()):
    """Decorator: add ``--config`` and ``--print-config`` to a click command (see the module).

    fmt:      the settings file's ``format``, e.g. ``ceilnav.survey-config``.
    keys:     the parameter names that are settings (their click options must exist).
    section:  the command's section in a multi-command tool's file (None: top level).
    required: parameter names that must be set (by a flag or the file) unless --print-config.

    Apply it below ``user_errors`` so its errors print as one line.
    """
    keys = tuple(keys)

    def deco(fn):
        @functools.wraps(fn)
        def wrapper(*args, config_path=None, print_config=False, **kw):
            ctx = click.get_current_context()
            params = {p.name: p for p in ctx.command.params}
            if config_path is not None:
                for name, value in read_settings(config_path, fmt, section, params).items():
                    if ctx.get_parameter_source(name) not in _EXPLICIT:
                        kw[name] = value
            if print_config:
                values = {setting_key(params[k]): kw[k] for k in keys}
                click.echo(dump_settings(fmt, section, values), nl=False)
                ctx.exit(0)
            missing = [params[n] for n in required if kw.get(n) is None]
            if missing:
                raise click.UsageError("missing " + ", ".join(
                    max(p.opts, key=len) if isinstance(p, click.Option) else
                    p.human_readable_name for p in missing) + (
                    " (give it as a flag or in the --config file)" if any(
                        p.name in keys for p in missing) else ""))
            return fn(*args, **kw)

        wrapper = click.option("--print-config", is_flag=True,
                               help="Print the effective settings (a --config file) and exit."
                               )(wrapper)
        where = f" (section {section}:)" if section else ""
        wrapper = click.option("--config", "config_path", type=click.Path(path_type=Path),
                               help=f"Settings file, format {fmt}{where}; flags override it "
                                    f"(sample_configs/).")(wrapper)
        # the command's options, once click has collected them all (the list is shared by
        # functools.wraps and click.option through the decorators above this one)
        SECTIONS.setdefault(fmt, {})[section] = (keys, wrapper.__click_params__)
        return wrapper

    return deco


def setting_key(param: click.Parameter) -> str:
    """The key of an option in a settings file: its long flag, ``--sigma-px`` -> ``sigma_px``."""
    return max(param.opts, key=len).lstrip("-").replace("-", "_")


def read_settings(path, fmt: str, section: str | None, params: dict) -> dict:
    """The settings of one command from a settings file, each converted by its click option;
    returned by parameter name."""
    doc = load_yaml_mapping(path)
    check_format(doc, path, fmt, VERSION)
    known = section_keys(fmt)
    if section is None:
        check_known_keys(doc, path, known.get(None, ()))
        body, prefix = doc, ""
    else:
        check_known_keys(doc, path, [s for s in known if s is not None])
        for other, other_keys in known.items():
            if other is not None and doc.get(other) is not None:
                sub = expect_mapping(doc[other], path, other)
                unknown = sorted(set(sub) - set(other_keys))
                if unknown:
                    raise FormatError(path, f"{other}.{unknown[0]}",
                                      f"one of {', '.join(other_keys)}", repr(unknown[0]))
        body, prefix = doc.get(section) or {}, f"{section}."
    by_key = {setting_key(p): p for p in params.values()}
    return {by_key[k].name: convert(v, by_key[k], path, prefix + k) for k, v in body.items()}


def convert(value, param: click.Parameter, path, key: str):
    """A YAML value as the click option ``param`` would have parsed it; FormatError if not."""
    if value is None:
        if _default(param) is None:
            return None
        raise FormatError(path, key, _kind(param), "null")
    if param.nargs != 1:
        if not isinstance(value, list) or len(value) != param.nargs:
            raise FormatError(path, key, f"a list of {param.nargs} {_kind(param, one=True)}s",
                              describe(value))
        return tuple(_one(v, param, path, f"{key}[{i}]") for i, v in enumerate(value))
    return _one(value, param, path, key)


def _default(param):
    """The option's default, None when it has none (click 8.3+ marks that with a sentinel)."""
    d = param.default
    return None if d is None or type(d).__name__ == "Sentinel" else d


def _one(value, param, path, key):
    t = param.type
    numeric = isinstance(t, (click.types.FloatParamType, click.types.IntParamType))
    if isinstance(t, click.types.BoolParamType) or getattr(param, "is_flag", False):
        if not isinstance(value, bool):
            raise FormatError(path, key, "true or false", describe(value))
        return value
    if numeric:
        is_int = isinstance(t, click.types.IntParamType)
        ok = isinstance(value, int) if is_int else isinstance(value, (int, float))
        if isinstance(value, bool) or not ok:
            raise FormatError(path, key, _kind(param, one=True), describe(value))
        if isinstance(value, float) and not math.isfinite(value) and not (
                value == math.inf and _default(param) == math.inf):
            raise FormatError(path, key, "a finite number", describe(value))
    elif type(t).__module__.startswith("click.") and not isinstance(value, str):
        # click's own string-like types; a project ParamType checks its own values
        raise FormatError(path, key, _kind(param, one=True), describe(value))
    try:
        return t.convert(value, param, None)
    except click.BadParameter as e:
        raise FormatError(path, key, _kind(param, one=True),
                          f"{describe(value)} ({e.message})") from None
    except (OverflowError, ValueError) as e:
        raise FormatError(path, key, _kind(param, one=True), describe(value)) from e


def _kind(param, one=False) -> str:
    t = param.type
    if isinstance(t, click.types.BoolParamType) or getattr(param, "is_flag", False):
        return "true or false"
    if isinstance(t, click.Choice):
        return "one of " + ", ".join(map(str, t.choices))
    if isinstance(t, (click.FloatRange, click.IntRange)):
        return f"a number {t._describe_range()}"
    if isinstance(t, click.types.IntParamType):
        return "an integer"
    if isinstance(t, click.types.FloatParamType):
        return "a number"
    if not type(t).__module__.startswith("click."):
        return getattr(t, "expected", t.name)
    return "a string"


def dump_settings(fmt: str, section: str | None, values: dict) -> str:
    """The settings as a settings file's text (tuples as lists, paths as strings)."""
    def plain(v):
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        if isinstance(v, Path):
            return str(v)
        return v

    body = {k: plain(v) for k, v in values.items()}
    doc = {"format": fmt, "version": VERSION}
    doc.update({section: body} if section else body)
    return yaml.dump(doc, Dumper=_Dumper, sort_keys=False)


class _Dumper(yaml.SafeDumper):
    """Block mappings, lists of numbers on one line: ``odometry_alpha: [0.002, 0.0005, ...]``."""


_Dumper.add_representer(list, lambda d, v: d.represent_sequence(
    "tag:yaml.org,2002:seq", v, flow_style=True))


__all__ = ["settings_file", "read_settings", "dump_settings", "convert", "setting_key", "SECTIONS"]
