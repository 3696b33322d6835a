"""Command-line flags generated from the config dataclasses, so that no default is typed twice.

:func:`add_flags` adds one option per chosen field, its default read from the config (a class or
an instance) and its parser from the field's type; :func:`config_from_args` builds the config back.
The help line is the first sentence of the field's docstring (one text for the field and its
flag), with a note for what only the command knows (a default that depends on its mode); a help
line of its own only where the flag means more or less than the field.
"""

from __future__ import annotations

import argparse
import ast
import inspect
import re
import textwrap
import types
import typing
from dataclasses import MISSING, dataclass, fields, replace
from functools import cache
from typing import Any, Callable


def comma_list(text: str) -> list[str]:
    """``a, b,c`` -> ``["a", "b", "c"]``."""
    return [t.strip() for t in text.split(",") if t.strip()]


def non_negative_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {v}")
    return v


def positive_int(text: str) -> int:
    v = non_negative_int(text)
    if v == 0:
        raise argparse.ArgumentTypeError("expected an integer > 0, got 0")
    return v


def non_negative_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v >= 0 and v != float("inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text}")
    return v


def positive_floats(text: str) -> list[float]:
    """``1,3,10`` -> ``[1.0, 3.0, 10.0]``: finite numbers > 0."""
    out = []
    for x in comma_list(text):
        v = non_negative_float(x)
        if v == 0:
            raise argparse.ArgumentTypeError(f"expected numbers > 0, got {x}")
        out.append(v)
    return out


def positive_ints(text: str) -> list[int]:
    return [positive_int(x) for x in comma_list(text)]


def non_negative_ints(text: str) -> list[int]:
    return [non_negative_int(x) for x in comma_list(text)]


def param_default(func: Callable[..., Any], name: str) -> Any:
    """The default of parameter ``name`` of ``func``: a flag that mirrors a function's keyword reads it there."""
    default = inspect.signature(func).parameters[name].default
    if default is inspect.Parameter.empty:
        raise TypeError(f"{func.__qualname__}({name}) has no default")
    return default


@dataclass(frozen=True)
class Flag:
    """How one config field becomes a command-line option."""

    help: str | None = None
    """The help line where the flag means more or less than its field (None: the first sentence of the
    field's docstring)."""
    name: str | None = None
    """The option (None: ``--field-name``)."""
    positive: bool = False
    """Integers (and lists of them) must be > 0; otherwise >= 0."""
    type: Callable[[str], Any] | None = None
    """A parser instead of the one the field's type implies."""
    choices: tuple[str, ...] | None = None
    unset: bool = False
    """The option's default is None: the base config given to :func:`config_from_args` decides."""
    note: str | None = None
    """Added in parentheses to the docstring's help line (what only the command knows, e.g. a default
    that depends on its mode)."""

    def option(self, field: str) -> str:
        return self.name or "--" + field.replace("_", "-")

    def dest(self, field: str) -> str:
        return self.option(field)[2:].replace("-", "_")


def field_default(source: Any, name: str) -> Any:
    """The default of field ``name`` of a config class, or its value in a config instance."""
    if not isinstance(source, type):
        return getattr(source, name)
    f = next(f for f in fields(source) if f.name == name)
    return f.default_factory() if f.default is MISSING else f.default


@cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _field_type(cls: type, name: str) -> tuple[Any, Any]:
    """``(kind, item)``: the field's type without ``None``, and a tuple field's item type."""
    hint = _hints(cls)[name]
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        hint = next(a for a in typing.get_args(hint) if a is not type(None))
    if typing.get_origin(hint) is tuple:
        return tuple, typing.get_args(hint)[0]
    return hint, None


@cache
def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings of a dataclass (the string literal right after each field)."""
    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
    return {a.target.id: b.value.value for a, b in zip(body, body[1:])
            if isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name)
            and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str)}


def field_help(cls: type, name: str) -> str:
    """A field docstring's first sentence as a help line: ``Step limit per episode.`` -> ``step limit per
    episode`` (reST markup dropped: ``:mod:`x``` and ````x```` read ``x``; acronyms keep their case)."""
    doc = " ".join(field_docs(cls).get(name, "").split())
    if not doc:
        raise TypeError(f"{cls.__name__}.{name} has no docstring: give the flag a help line")
    first = re.sub(r"(?::\w+:)?`+([^`]+)`+", r"\1", doc.split(". ", 1)[0].rstrip("."))
    return first if first[1:2].isupper() else first[0].lower() + first[1:]


def _parser(kind: Any, item: Any, flag: Flag) -> Callable[[str], Any]:
    ints = positive_int if flag.positive else non_negative_int
    if kind is tuple:
        return positive_ints if item is int and flag.positive else non_negative_ints if item is int else comma_list
    return {int: ints, float: float, str: str}[kind]


def add_flags(parser: argparse.ArgumentParser, source: Any, spec: dict[str, Flag]) -> None:
    """One option per field of ``spec``, its default taken from ``source`` (a config class or instance)."""
    cls = source if isinstance(source, type) else type(source)
    for name, flag in spec.items():
        kind, item = _field_type(cls, name)
        default = None if flag.unset else field_default(source, name)
        text = flag.help or field_help(cls, name).replace("%", "%%")  # argparse formats help with %
        kwargs: dict[str, Any] = {"dest": flag.dest(name), "help": f"{text} ({flag.note})" if flag.note else text}
        if kind is bool:
            if default is not False:
                raise TypeError(f"{cls.__name__}.{name}: a switch needs the default False")
            action = parser.add_argument(flag.option(name), action="store_true", **kwargs)
        else:
            action = parser.add_argument(flag.option(name), type=flag.type or _parser(kind, item, flag),
                                         default=list(default) if isinstance(default, tuple) else default,
                                         choices=flag.choices, **kwargs)
        action.config_field = name  # errors about the field name this flag (main._flag_names)


def config_from_args(source: Any, args: argparse.Namespace, spec: dict[str, Flag], **overrides: Any) -> Any:
    """The config ``source`` (a class, or an instance to replace fields of) with the values of
    ``spec``'s options (None: left to ``source``) and ``overrides`` on top."""
    values = {name: getattr(args, flag.dest(name)) for name, flag in spec.items()}
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items() if v is not None}
    values.update(overrides)
    return source(**values) if isinstance(source, type) else replace(source, **values)
