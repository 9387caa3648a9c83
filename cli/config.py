"""``--config FILE`` and ``--print-config`` on every command: click options mapped to settings.

``--config`` means one thing everywhere: this command's settings file. A tool of several
commands keeps one file with a section per command (``ceilnav.calib-config``,
``ceilnav.survey-config``, ``ceilnav.export-config``), whose keys are the command's option
names with ``_`` for ``-`` (``--sigma-theta-deg`` is ``sigma_theta_deg``); ``localize`` reads
the localizer's own file (``ceilnav.localizer-config``, ``ceilnav.localize.config``), the one
the robot's code loads. The detector's file is always given with ``--detector-config``.
Reading, checking and writing the files is ``ceilnav.formats.settings``; this module only
says which click option is which setting and of what type (from the option's click type:
ranges, choices, ``nargs``, flags)::

    format: ceilnav.calib-config
    version: 1
    ceiling:
      sigma_px: 0.2
    intrinsics:
      model: opencv8

Precedence, per setting: a flag given on the command line (or its environment variable) wins,
then the file, then the default (``click.Context.get_parameter_source`` tells which).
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

import dataclasses
import functools
import inspect
import math
from pathlib import Path

import click
from click.core import ParameterSource

from ceilnav.detect.settings import FORMAT as DETECTOR_FORMAT
from ceilnav.errors import FormatError
from ceilnav.formats.settings import (Choice, Custom, Flag, Integer, Number, Numbers,
                                      SettingsFormat, Text, dump_settings, read_settings)
from ceilnav.localize.config import FORMAT as LOCALIZER_FORMAT

VERSION = 1
_EXPLICIT = (ParameterSource.COMMANDLINE, ParameterSource.ENVIRONMENT, ParameterSource.PROMPT)
TOOLS: dict = {}  # a tool's format name -> section -> (parameter names, the command's params)
# what to do with a file of another format given to --config
HINTS = {DETECTOR_FORMAT: "a detector settings file is given with --detector-config",
         LOCALIZER_FORMAT: "a localizer settings file is given to localize --config or to "
                           "--localizer-config"}


def settings_file(fmt, keys=None, section: str | None = None, required=()):
    """Decorator: add ``--config`` and ``--print-config`` to a click command (see the module).

    fmt:      a tool's format name (``ceilnav.survey-config``): its section ``section`` holds
              the options ``keys``; or a ``SettingsFormat`` of ceilnav (the localizer's), whose
              keys are its own and the options of the same name override them.
    keys:     the parameter names that are settings (their click options must exist).
    section:  the command's section in a tool's file (None: the top level).
    required: parameter names that must be set (by a flag or the file) unless --print-config.

    A command with a ``settings`` parameter receives the effective settings ({key: value}).
    Apply it below ``user_errors`` so its errors print as one line.
    """
    keys = tuple(keys or ())

    def deco(fn):
        wants_settings = "settings" in inspect.signature(fn).parameters

        @functools.wraps(fn)
        def wrapper(*args, config_path=None, print_config=False, **kw):
            ctx = click.get_current_context()
            form = resolve(fmt)
            types = form.sections[section]
            opts = {setting_key(p): p for p in ctx.command.params
                    if isinstance(p, click.Option) and setting_key(p) in types}
            explicit = {k: kw[p.name] for k, p in opts.items()
                        if ctx.get_parameter_source(p.name) in _EXPLICIT}
            given = {}
            if config_path is not None:
                given = read_settings(config_path, form).get(section, {})
                given = {k: _as_click(opts.get(k), v, ctx, config_path, section, k)
                         for k, v in given.items()}
            values = {**form.defaults(section), **given, **explicit}
            for k, p in opts.items():
                kw[p.name] = values[k]
            if print_config:
                click.echo(dump_settings(form, {section: values}), nl=False)
                ctx.exit(0)
            params = {p.name: p for p in ctx.command.params}
            missing = [params[n] for n in required if kw.get(n) is None]
            if missing:
                raise click.UsageError("missing " + ", ".join(
                    max(p.opts, key=len) if isinstance(p, click.Option) else
                    p.human_readable_name for p in missing) + (
                    " (give it as a flag or in the --config file)" if any(
                        p.name in keys for p in missing) else ""))
            if wants_settings:
                kw["settings"] = values
            return fn(*args, **kw)

        name = fmt if isinstance(fmt, str) else fmt.name
        wrapper = click.option("--print-config", is_flag=True,
                               help="Print the effective settings (a --config file) and exit."
                               )(wrapper)
        where = f", its section {section}" if section else ""
        wrapper = click.option("--config", "config_path", type=click.Path(path_type=Path),
                               help=f"This command's settings file (format {name}{where}; "
                                    f"sample_configs/); flags given win over it.")(wrapper)
        if isinstance(fmt, str):
            # the command's options, once click has collected them all (the list is shared by
            # functools.wraps and click.option through the decorators above this one)
            TOOLS.setdefault(fmt, {})[section] = (keys, wrapper.__click_params__)
        return wrapper

    return deco


def resolve(fmt) -> SettingsFormat:
    """The SettingsFormat of ``fmt``: a tool's, every registered command's section typed by its
    click options; or ceilnav's own, with the hints for files of another format."""
    if not isinstance(fmt, str):
        return dataclasses.replace(fmt, hints={**HINTS, **fmt.hints})
    sections = {}
    for sec, (names, params) in TOOLS.get(fmt, {}).items():
        by_name = {p.name: p for p in params}
        defaults = _defaults(params)
        sections[sec] = {setting_key(by_name[n]): setting_type(by_name[n], defaults[n])
                         for n in names if n in by_name}
    return SettingsFormat(fmt, VERSION, sections, hints=dict(HINTS))


def _defaults(params) -> dict:
    """{parameter name: the value a command gets without the flag} (click resolves them)."""
    ctx = click.Command("defaults", params=list(params)).make_context(
        "defaults", [], resilient_parsing=True)
    return dict(ctx.params)


def setting_key(param: click.Parameter) -> str:
    """The key of an option in a settings file: its long flag, ``--sigma-px`` -> ``sigma_px``."""
    return max(param.opts, key=len).lstrip("-").replace("-", "_")


def setting_type(param: click.Parameter, default):
    """The settings value type of a click option (``ceilnav.formats.settings``): its click
    type's ranges and choices, a list for ``nargs`` > 1; null allowed when the default is
    None."""
    nullable = default is None
    if getattr(param, "is_flag", False) or isinstance(param.type, click.types.BoolParamType):
        return Flag(default=default)
    one = _scalar_type(param.type, default if param.nargs == 1 else None)
    if param.nargs != 1:
        return Numbers(param.nargs, one, nullable=nullable, default=default)
    return dataclasses.replace(one, nullable=nullable, default=default)


def _scalar_type(t: click.ParamType, default):
    inf = isinstance(default, float) and default == math.inf
    if isinstance(t, click.Choice):
        return Choice(tuple(t.choices))
    if isinstance(t, click.FloatRange):
        return Number(min=t.min, max=t.max, min_open=t.min_open, max_open=t.max_open,
                      allow_inf=inf)
    if isinstance(t, click.IntRange):
        lo = None if t.min is None else t.min + int(t.min_open)
        hi = None if t.max is None else t.max - int(t.max_open)
        return Integer(min=lo, max=hi)
    if isinstance(t, click.types.IntParamType):
        return Integer()
    if isinstance(t, click.types.FloatParamType):
        return Number(allow_inf=inf)
    if not type(t).__module__.startswith("click."):  # a project ParamType checks its values
        return Custom(convert=functools.partial(_click_convert, t),
                      expected=getattr(t, "expected", t.name))
    return Text()


def _click_convert(t: click.ParamType, value):
    try:
        return t.convert(value, None, None)
    except click.BadParameter as e:
        raise ValueError(e.message) from None


def _as_click(param, value, ctx, path, section, key):
    """A checked value from the file as the command receives it (a Path for a path option)."""
    if param is None or value is None:
        return value
    try:
        return param.type_cast_value(ctx, value)
    except click.BadParameter as e:
        raise FormatError(path, f"{section}.{key}" if section else key, "a valid value",
                          f"{value!r} ({e.message})") from None


__all__ = ["settings_file", "resolve", "setting_key", "setting_type", "TOOLS", "HINTS"]
