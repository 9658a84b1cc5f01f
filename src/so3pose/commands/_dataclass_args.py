"""Command-line options from a config dataclass: one definition for the fields and their help.

:func:`add_config_arguments` adds one option per field of a dataclass (``so3pose.config``), and
:func:`config_from_args` builds the dataclass back from the parsed namespace. What an option
looks like comes from the field itself:

- **help**: the attribute docstring written under the field (read from the class source with
  :mod:`ast`, base classes included), else ``metadata["help"]``; the default is appended.
- **flag**: ``--`` + the field name with ``-`` for ``_``, unless ``metadata["cli"]["flag"]``
  names another (e.g. ``n_points`` -> ``--points``).
- **type**, from the annotation (``X | None`` counts as ``X``):

  ================================  =========================================================
  ``int``, ``float``, ``str``       one value (``type=`` of argparse)
  ``bool``                          default False: ``--flag``; default True: ``--no-flag``;
                                    ``bool | None`` (default None): ``--flag`` / ``--no-flag``
  ``list[str]``                     repeatable option (``--data A --data B``)
  ``list[int]``                     comma-separated integers (``--obj-ids 1,5,6``)
  ``dict[str, Any]``                repeatable ``KEY=VALUE`` (VALUE parsed as JSON if it can)
  ``tuple[float, ...]`` (fixed n)   n comma- or space-separated numbers (``--K fx,fy,cx,cy``)
  ================================  =========================================================

- ``metadata["cli"]`` may also give ``metavar``, ``choices`` (a sequence, or a zero-argument
  callable returning one, resolved only when the choices are needed: ``--help`` or a parse, so
  that building the parser imports no model code) and ``group`` (options of one group name are
  mutually exclusive).

Fields without a default are required options. :func:`given_flags` tells which fields of a
dataclass were given on the command line (``so3pose train`` refuses the options of the stage it
does not run), :func:`field_help` is one field's help text (to describe an option that two
dataclasses share). A value that argparse cannot convert is the
usual argparse usage error; the structured types (lists of ints, ``KEY=VALUE``, tuples) are
converted in :func:`config_from_args` and raise :class:`So3poseError` naming the option, which
the CLI prints as one line.
"""

import argparse
import ast
import dataclasses
import inspect
import json
import math
import textwrap
import types
import typing
from collections.abc import Callable, Iterator, Sequence
from functools import cache
from typing import Any

from so3pose.errors import So3poseError


class LazyChoices(Sequence):
    """Choices computed on first use (argparse only iterates or tests membership)."""

    def __init__(self, load: Callable[[], Sequence[str]]) -> None:
        self._load = load
        self._values: tuple[str, ...] | None = None

    @property
    def values(self) -> tuple[str, ...]:
        if self._values is None:
            self._values = tuple(self._load())
        return self._values

    def __getitem__(self, i):  # type: ignore[override]
        return self.values[i]

    def __len__(self) -> int:
        return len(self.values)

    def __iter__(self) -> Iterator[str]:
        return iter(self.values)

    def __contains__(self, value: object) -> bool:
        return value in self.values


@cache
def field_docs(cls: type) -> dict[str, str]:
    """Attribute docstrings of a dataclass and its bases: field name -> cleaned text."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):  # no source (e.g. a frozen install): metadata["help"] only
            continue
        body = ast.parse(source).body[0]
        assert isinstance(body, ast.ClassDef)
        for stmt, nxt in zip(body.body, body.body[1:], strict=False):
            if (
                isinstance(stmt, ast.AnnAssign)
                and isinstance(stmt.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                docs[stmt.target.id] = inspect.cleandoc(nxt.value.value)
    return docs


def _plain(text: str) -> str:
    """Docstring -> argparse help: one paragraph, no RST literals, ``%`` escaped; ``None``
    (the value of an option left out) reads "not given"."""
    text = " ".join(text.split()).replace("``None``", "not given").replace("``", "")
    return text.replace("%", "%%")


def _strip_optional(tp: Any) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def _kind(tp: Any) -> str:
    """``scalar``, ``bool``, ``list_str``, ``list_int``, ``dict`` or ``tuple`` (see module doc)."""
    tp = _strip_optional(tp)
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is bool:
        return "bool"
    if tp in (int, float, str):
        return "scalar"
    if origin is list and args in ((str,), (int,)):
        return "list_str" if args == (str,) else "list_int"
    if origin is dict:
        return "dict"
    if origin is tuple and args and Ellipsis not in args and all(a is float for a in args):
        return "tuple"
    raise TypeError(f"no command-line form for a field of type {tp!r}")


def _cli(f: dataclasses.Field) -> dict[str, Any]:
    return dict(f.metadata.get("cli", {}))


def flag_of(f: dataclasses.Field) -> str:
    """The option string of a field (``--no-x`` for a bool that defaults to True)."""
    flag = _cli(f).get("flag") or "--" + f.name.replace("_", "-")
    if _kind(f.type) == "bool" and f.default is True:
        return "--no-" + flag.removeprefix("--")
    return flag


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def _show(value: Any) -> str:
    if isinstance(value, list | tuple):
        return ",".join(map(str, value))
    return str(value)


def field_help(cls: type, name: str) -> str:
    """The help text of one field (its docstring as one paragraph) with its default."""
    f = next(f for f in dataclasses.fields(cls) if f.name == name)
    text = _plain(field_docs(cls).get(name) or f.metadata.get("help", ""))
    default = _default(f)
    if default is dataclasses.MISSING or default is None or default == {}:
        return text
    return f"{text} (default: {_show(default).replace('%', '%%')})"


def given_flags(
    cls: type, args: argparse.Namespace, names: Sequence[str] | None = None
) -> list[str]:
    """The options of the fields of ``cls`` (all, or ``names``) given on the command line.

    A field counts as given when its parsed value is not the "not given" value that
    :func:`add_config_arguments` set (None, or a bool flag's default).
    """
    out = []
    for f in dataclasses.fields(cls):
        if (names is not None and f.name not in names) or not hasattr(args, f.name):
            continue
        default = _default(f)
        unset = bool(default) if _kind(f.type) == "bool" and default is not None else None
        if getattr(args, f.name) != unset:
            out.append(flag_of(f))
    return out


def add_config_arguments(
    parser: Any, cls: type, skip: Sequence[str] = (), extra_notes: dict[str, str] | None = None
) -> None:
    """Add one option per field of the dataclass ``cls`` (except ``skip``) to ``parser``.

    ``parser``: an ``argparse.ArgumentParser`` or one of its argument groups. ``extra_notes``:
    field name -> text appended to that option's help.
    """
    docs = field_docs(cls)
    groups: dict[str, Any] = {}
    fields = [f for f in dataclasses.fields(cls) if f.name not in skip]
    fields.sort(key=lambda f: _default(f) is not dataclasses.MISSING)  # required ones first
    for f in fields:
        cli, kind, default = _cli(f), _kind(f.type), _default(f)
        doc = docs.get(f.name) or f.metadata.get("help")
        if not doc:
            raise TypeError(f"{cls.__name__}.{f.name} has no docstring or metadata['help']")
        help_text = _plain(doc)
        notes: list[str] = []
        required = default is dataclasses.MISSING
        kw: dict[str, Any] = {"dest": f.name}
        if "metavar" in cli:
            kw["metavar"] = cli["metavar"]
        if kind == "bool" and default is None:  # three states: on, off, not given
            kw["action"] = argparse.BooleanOptionalAction
            kw["default"] = None
        elif kind == "bool":
            kw["action"] = "store_false" if default is True else "store_true"
            kw["default"] = bool(default)
            if default is True:
                help_text = "Turn off: " + help_text
        else:
            kw["default"] = None  # None: not given, the dataclass default applies
            if required:
                kw["required"] = True
            if kind == "scalar":
                kw["type"] = _strip_optional(f.type)
            elif kind in ("list_str", "dict"):
                kw["action"] = "append"
                notes.append("repeatable")
                if kind == "dict":
                    kw.setdefault("metavar", "KEY=VALUE")
            elif kind == "list_int":
                kw.setdefault("metavar", "IDS")
            elif kind == "tuple":
                n = len(typing.get_args(_strip_optional(f.type)))
                kw.setdefault("metavar", ",".join(["X"] * n))
        choices = cli.get("choices")
        if choices is not None:
            kw["choices"] = LazyChoices(choices) if callable(choices) else tuple(choices)
            kw.setdefault("metavar", "NAME")  # else argparse lists the choices at parser build
            notes.append("one of: %(choices)s")
        if not required and default is not None and kind != "bool" and default != {}:
            notes.append(f"default: {_show(default).replace('%', '%%')}")
        kw["help"] = help_text + (f" ({'; '.join(notes)})" if notes else "")
        if extra_notes and f.name in extra_notes:
            kw["help"] += " " + extra_notes[f.name]
        target: Any = parser
        if "group" in cli:
            if cli["group"] not in groups:
                groups[cli["group"]] = parser.add_mutually_exclusive_group()
            target = groups[cli["group"]]
        target.add_argument(flag_of(f), **kw)


def _int_list(text: str, flag: str) -> list[int]:
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        values = []
    if not values:
        raise So3poseError(f"{flag} {text!r}: expected comma-separated integers")
    return values


def _key_values(items: list[str], flag: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise So3poseError(f"{flag} {item!r}: expected KEY=VALUE")
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value
    return out


def _numbers(text: str, n: int, flag: str, metavar: str) -> tuple[float, ...]:
    parts = [p for p in text.replace(",", " ").split() if p]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise So3poseError(f"{flag} {text!r}: expected {n} numbers {metavar}")
    return values


def config_from_args(cls: type, args: argparse.Namespace, **extra: Any) -> Any:
    """The dataclass ``cls`` from a namespace of :func:`add_config_arguments` (+ ``extra``).

    Options not given keep the dataclass defaults. Raises :class:`So3poseError` naming the
    option for a malformed list, ``KEY=VALUE`` or tuple value.
    """
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name in extra or not hasattr(args, f.name):
            continue
        raw, kind, flag = getattr(args, f.name), _kind(f.type), flag_of(f)
        if kind == "bool":
            if raw is not None:
                values[f.name] = bool(raw)
            continue
        if raw is None:
            continue
        if kind == "list_int":
            values[f.name] = _int_list(raw, flag)
        elif kind == "dict":
            values[f.name] = _key_values(list(raw), flag)
        elif kind == "tuple":
            n = len(typing.get_args(_strip_optional(f.type)))
            metavar = _cli(f).get("metavar", ",".join(["X"] * n))
            values[f.name] = _numbers(raw, n, flag, metavar)
        elif kind == "list_str":
            values[f.name] = list(raw)
        else:
            values[f.name] = raw
    return cls(**values, **extra)
