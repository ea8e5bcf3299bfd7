"""Settings as dataclasses: each setting's default, help, choices and bounds written once, in
its field, and used both to check a config and to make the command line's options.

    lr: float = setting(3e-3, "AdamW learning rate", minimum=0)

A command adds a dataclass's fields as options (``add_options``); the options a user gives
override single fields of a named preset (``overrides`` then ``dataclasses.replace``), so a
plain command runs the preset. A small helper over argparse rather than tyro: the CLI keeps
its one-line errors and the flag names it has always had (``--distractors``), and the
package gains no dependency.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import types
import typing
from typing import Any

_UNSET = object()


def setting(default: Any = _UNSET, help: str = "", *, choices: tuple | None = None,
            minimum: float | None = None, above: float | None = None, flag: str | None = None,
            factory: Any = None) -> Any:
    """A dataclass field with the metadata ``validate`` and ``add_options`` read. ``minimum``:
    the smallest value allowed; ``above``: values must exceed it; ``flag``: the option's name
    when it is not the field's (``num_distractors`` -> ``--distractors``)."""
    meta = {"help": help, "choices": choices, "minimum": minimum, "above": above, "flag": flag}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _hints(cls) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _is_union(kind: Any) -> bool:
    return isinstance(kind, types.UnionType) or typing.get_origin(kind) is typing.Union


def _check(name: str, value: Any, kind: Any, meta: dict) -> None:
    args = typing.get_args(kind)
    if _is_union(kind):
        if value is None and type(None) in args:
            return
        options = [a for a in args if a is not type(None)]
        kind = next((a for a in options if isinstance(value, a)), options[0]) \
            if all(dataclasses.is_dataclass(a) for a in options) else options[0]
        args = typing.get_args(kind)
    if dataclasses.is_dataclass(kind):
        if not isinstance(value, kind):
            raise ValueError(f"setting {name!r} must be a {kind.__name__}")
        validate(value)
        return
    origin = typing.get_origin(kind) or kind
    ok = {int: lambda v: isinstance(v, int) and not isinstance(v, bool),
          float: lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)
          and math.isfinite(v),
          bool: lambda v: isinstance(v, bool),
          str: lambda v: isinstance(v, str),
          list: lambda v: isinstance(v, list) and all(isinstance(x, args[0]) for x in v),
          tuple: lambda v: isinstance(v, tuple)}[origin]
    if not ok(value):
        raise ValueError(f"setting {name!r} cannot be {_short(value)}: it takes "
                         f"{getattr(kind, '__name__', str(kind))}")
    choices = meta.get("choices")
    items = value if origin is list else [value]
    if choices is not None and any(v not in choices for v in items):
        raise ValueError(f"setting {name!r} cannot be {_short(value)}; choose from "
                         f"{', '.join(map(str, choices))}")
    low, above = meta.get("minimum"), meta.get("above")
    if low is not None and value < low:
        raise ValueError(f"setting {name!r} must be at least {low}, not {_short(value)}")
    if above is not None and value <= above:
        raise ValueError(f"setting {name!r} must be above {above}, not {_short(value)}")


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def validate(config: Any) -> None:
    """ValueError naming the first field of ``config`` whose value has the wrong type, is not
    one of its choices or is out of its bounds (configs call this in ``__post_init__``)."""
    hints = _hints(type(config))
    for f in dataclasses.fields(config):
        _check(f.name, getattr(config, f.name), hints[f.name], dict(f.metadata))


# Settings added after configurations were saved, with the value that does what the code did
# before them: a saved configuration without one ran with that value.
ADDED_SETTINGS: dict[str, Any] = {"precision": "fp32", "paraphrase_tasks": 0,
                                  "adam_eps": 1e-8, "context_gain": 0.0,
                                  "mask_noops": False}


def comparable(data: Any) -> Any:
    """Saved or current settings (as JSON holds them) in a form equal for equal settings: the
    ``ADDED_SETTINGS`` at their old value left out, at every depth."""
    if not isinstance(data, dict):
        return data
    return {k: comparable(v) for k, v in data.items()
            if not (k in ADDED_SETTINGS and v == ADDED_SETTINGS[k])}


def from_dict(cls, data: Any, what: str):
    """A config rebuilt from saved JSON (an ``ADDED_SETTINGS`` it predates at its old
    value); ValueError naming ``what`` when it does not fit."""
    if not isinstance(data, dict):
        raise ValueError(f"{what} is not a settings object")
    names = {f.name for f in dataclasses.fields(cls)}
    data = {**{k: v for k, v in ADDED_SETTINGS.items() if k in names}, **data}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{what} has an unknown setting {unknown[0]!r}")
    hints = _hints(cls)
    values = {}
    for key, value in data.items():
        kind = hints[key]
        if (typing.get_origin(kind) or kind) is tuple and isinstance(value, list):
            value = tuple(value)  # JSON has no tuples: a saved tuple reads back as a list
        classes = [a for a in typing.get_args(kind) if dataclasses.is_dataclass(a)] \
            if _is_union(kind) else [kind] if dataclasses.is_dataclass(kind) else []
        if value is None and type(None) in typing.get_args(kind):
            classes = []  # an optional config left out
        if len(classes) > 1 and isinstance(value, dict):  # a union of configs: the one whose
            classes = [c for c in classes if value.get("design") in  # design it names
                       _field(c, "design").metadata.get("choices") or ()] or classes
        for option in classes:  # (else the first that takes the value)
            try:
                value = from_dict(option, value, what)
                break
            except ValueError:
                if option is classes[-1]:
                    raise
        values[key] = value
    try:
        return cls(**values)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{what}: {error}") from None


# --- the command line --------------------------------------------------------------------------


def _field(cls, name: str) -> dataclasses.Field:
    return next((f for f in dataclasses.fields(cls) if f.name == name), dataclasses.field())


def flag_of(f: dataclasses.Field) -> str:
    return "--" + (f.metadata.get("flag") or f.name).replace("_", "-")


def _parser_for(kind: Any, meta: dict):
    optional = _is_union(kind) and type(None) in typing.get_args(kind)
    base = next(a for a in typing.get_args(kind) if a is not type(None)) if optional else kind
    origin = typing.get_origin(base) or base

    def parse(text: str):
        if optional and text.lower() == "none":
            return None
        try:
            if origin is list:
                return [typing.get_args(base)[0](x) for x in text.split(",") if x]
            return int(text) if origin is int else float(text) if origin is float else text
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not a{' whole' if origin is int else ''} number") from None
    parse.__name__ = getattr(origin, "__name__", "value")
    return parse


def add_options(parser: argparse.ArgumentParser, cls, defaults: Any = None,
                skip: tuple[str, ...] = (), only: tuple[str, ...] | None = None) -> None:
    """An option for each field of ``cls`` (but ``skip``, or only ``only``), its help ending
    with its value in ``defaults`` (a preset; else the dataclass default). Options not given
    are left out of the parsed namespace, so that the preset's value stands."""
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        kind = hints[f.name]
        nested = dataclasses.is_dataclass(kind) or (_is_union(kind) and any(
            dataclasses.is_dataclass(a) for a in typing.get_args(kind)))
        if f.name in skip or (only is not None and f.name not in only) or nested \
                or not f.metadata.get("help"):
            continue
        shown = getattr(defaults, f.name) if defaults is not None else (
            f.default if f.default is not dataclasses.MISSING else f.default_factory())
        text = f"{f.metadata['help']} (default: {shown})"
        common = {"dest": f.name, "default": argparse.SUPPRESS, "help": text}
        if hints[f.name] is bool:
            parser.add_argument(flag_of(f), action=argparse.BooleanOptionalAction, **common)
            continue
        choices = f.metadata.get("choices")
        listed = typing.get_origin(kind) is list
        metavar = "{" + ",".join(map(str, choices)) + "}" if choices and not listed else \
            flag_of(f)[2:].upper().replace("-", "_")
        parser.add_argument(flag_of(f), type=_parser_for(kind, dict(f.metadata)),
                            choices=None if listed else choices, metavar=metavar, **common)


def overrides(args: argparse.Namespace, cls) -> dict[str, Any]:
    """The fields of ``cls`` given on the command line."""
    return {f.name: getattr(args, f.name) for f in dataclasses.fields(cls)
            if hasattr(args, f.name)}


def from_preset(presets: dict[str, Any], name: str, **fields: Any) -> Any:
    """The config of preset ``name`` with ``fields`` replaced (and validated): the one way every
    stage turns a named preset and a few changes into its settings."""
    if name not in presets:
        raise ValueError(f"unknown preset {name!r}; choose from {', '.join(presets)}")
    return dataclasses.replace(presets[name], **fields) if fields else presets[name]


def with_overrides(config: Any, args: argparse.Namespace) -> Any:
    """``config`` with the fields given on the command line replaced (and validated)."""
    given = overrides(args, type(config))
    return dataclasses.replace(config, **given) if given else config
