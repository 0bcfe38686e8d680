"""One command-line option per configuration field, generated from the dataclasses (never kept in sync by hand).

Naming: ``--SECTION.FIELD`` with the field's underscores written as hyphens, for every field of the four
:class:`~..config.PipelineConfig` sections and of :class:`v2g.V2GConfig`::

    --init.method random   --optim.sh-degree 1   --densify.max-gaussians 50000   --loop.clip-frames 49
    --loop.background 1 1 1   --v2g.lambda-v2g 0.028   --v2g.reference-width none   --v2g.strides 1 2

(``PipelineConfig.seed`` is the existing ``--seed``.) Values are parsed with the field's type: ``int``, ``float``,
``str``, ``bool`` (``true``/``false``, ``yes``/``no``, ``on``/``off``, ``1``/``0``), ``none`` for the fields that
may be None, and a tuple as space-separated values. The help text is the field's entry in its class's
``Attributes:`` docstring, with the default and the paper preset's value.

Why a generator over ``argparse`` and not tyro: tyro builds and owns a whole parser from a function or dataclass
signature, so keeping the existing subcommands and flags (``--iterations``, ``--no-v2g``, ``--seed``,
``--v2g-target-depth``, the ``--g2v-*`` group, ...) would mean either rewriting all five commands for tyro or reaching
into its private parser construction. The precedence rule (preset < ``--config`` file < explicit options) also needs
to know which options were *given*, which tyro resolves away into defaults. Walking ``dataclasses.fields`` is about a
hundred lines, adds no dependency, and the options it adds are plain argparse options next to the old ones.

The options store their raw text (:func:`given_options`, :func:`given_argv`); :func:`parse_text` converts it with
the field's type only when the command resolves its settings, so a bad value is a one-line
:class:`~v2g.errors.ConfigError` naming the option, raised before anything is written.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import re
import types
import typing
from dataclasses import dataclass
from typing import Any

from v2g import V2GConfig
from v2g.errors import ConfigError

from ..config import DensifyConfig, InitConfig, LoopConfig, OptimConfig, PipelineConfig

__all__ = [
    "PIPELINE_SECTIONS",
    "FieldOption",
    "add_config_options",
    "coerce_value",
    "field_options",
    "given_argv",
    "given_options",
    "option_for",
    "parse_text",
]

#: The sections of :class:`PipelineConfig` that get options, in help order.
PIPELINE_SECTIONS: dict[str, type] = {
    "init": InitConfig,
    "optim": OptimConfig,
    "densify": DensifyConfig,
    "loop": LoopConfig,
}
_GIVEN = (
    "config_options"  # namespace attribute: {dotted path: raw text or list of texts}, in command-line order
)
_TRUE, _FALSE = ("true", "yes", "on", "1"), ("false", "no", "off", "0")


@dataclass(frozen=True)
class FieldOption:
    """The option of one configuration field.

    Attributes:
        section: ``"init"``, ``"optim"``, ``"densify"``, ``"loop"`` or ``"v2g"``.
        name: the field's name (``max_gaussians``).
        kind: the field's type (``int``, ``float | None``, ``tuple[float, float, float]`` ...).
        help: the field's documentation.
    """

    section: str
    name: str
    kind: Any
    help: str

    @property
    def path(self) -> str:
        """``densify.max_gaussians``: the key in the config's ``to_dict`` form, and in error messages."""
        return f"{self.section}.{self.name}"

    @property
    def flag(self) -> str:
        """``--densify.max-gaussians``."""
        return f"--{self.section}.{self.name.replace('_', '-')}"


def _attribute_docs(cls: type) -> dict[str, str]:
    """``{field: text}`` from the ``Attributes:`` section of a Google-style class docstring, markup removed."""
    doc = (cls.__doc__ or "").expandtabs()
    lines = doc.split("\n")
    out: dict[str, str] = {}
    inside, indent, current = False, None, None
    for line in lines:
        if line.strip() == "Attributes:":
            inside = True
            continue
        if not inside:
            continue
        if not line.strip():
            continue
        width = len(line) - len(line.lstrip())
        if indent is None:
            indent = width
        if width < indent:
            break
        m = re.match(r"(\w+)(?:, (\w+))*: (.*)", line.strip()) if width == indent else None
        if m:
            current = m.group(1)
            out[current] = m.group(3)
        elif current is not None:
            out[current] += " " + line.strip()
    clean = lambda t: re.sub(r":\w+:`~?\.*([^`]+)`", r"\1", t).replace("``", "")
    return {k: clean(v) for k, v in out.items()}


def _defaults_of(section: str) -> tuple[object, object | None]:
    """The default instance of ``section`` and, for the pipeline's sections, the paper preset's."""
    if section == "v2g":
        return V2GConfig(), None
    return getattr(PipelineConfig(), section), getattr(PipelineConfig.paper(), section)


def field_options(*, v2g: bool = True) -> list[FieldOption]:
    """The options of every field of the pipeline's sections and (``v2g``) of :class:`v2g.V2GConfig`."""
    classes = dict(PIPELINE_SECTIONS)
    if v2g:
        classes["v2g"] = V2GConfig
    out = []
    for section, cls in classes.items():
        hints = typing.get_type_hints(cls)
        docs = _attribute_docs(cls)
        for f in dataclasses.fields(cls):
            out.append(FieldOption(section, f.name, hints[f.name], docs.get(f.name, "")))
    return out


def option_for(path: str) -> FieldOption:
    """The option of a dotted field path (``densify.max_gaussians``).

    Raises:
        ConfigError: no such field.
    """
    for opt in field_options():
        if opt.path == path:
            return opt
    raise ConfigError(f"no configuration field {path!r}.", actual=path)


def _optional(kind: Any) -> tuple[Any, bool]:
    """``(the type without None, whether None is allowed)``."""
    args = typing.get_args(kind)
    if typing.get_origin(kind) in (typing.Union, types.UnionType) and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        return rest[0], True
    return kind, False


def _shape(kind: Any) -> tuple[Any, int | str | None]:
    """``(element type, nargs)``: ``nargs`` 3 for ``tuple[float, float, float]``, ``"+"`` for ``tuple[int, ...]``."""
    if typing.get_origin(kind) is tuple:
        args = typing.get_args(kind)
        if len(args) == 2 and args[1] is Ellipsis:
            return args[0], "+"
        return args[0], len(args)
    return kind, None


def _metavar(kind: Any) -> str:
    base, nullable = _optional(kind)
    element, _ = _shape(base)
    name = {int: "INT", float: "FLOAT", str: "TEXT", bool: "BOOL"}.get(element, "VALUE")
    return f"{name}|none" if nullable else name


def _show(value: object) -> str:
    if isinstance(value, tuple):
        return " ".join(_show(v) for v in value)
    if isinstance(value, bool):
        return str(value).lower()
    if value is None:
        return "none"
    if isinstance(value, int) and value >= 10_000:
        return f"{value:_}"
    return str(value)


class _Store(argparse.Action):
    """Records the option's raw text under its field path (the conversion happens in :func:`parse_text`)."""

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        given = getattr(namespace, _GIVEN, None)
        if given is None:  # never a shared default: each parse gets its own dict
            given = {}
            setattr(namespace, _GIVEN, given)
        given[self.dest.removeprefix("cfg:")] = values


def add_config_options(
    parser: argparse.ArgumentParser, *, v2g: bool = True, exclude: tuple[str, ...] = ()
) -> None:
    """Add one ``--SECTION.FIELD`` option per configuration field, in one argument group per section.

    Args:
        parser: a command's parser.
        v2g: also the :class:`v2g.V2GConfig` fields (``--v2g.*``); the bench sets V2G per method instead.
        exclude: dotted paths that get no option (the command sets them itself).
    """
    parser.set_defaults(**{_GIVEN: None})
    groups: dict[str, Any] = {}
    defaults: dict[str, tuple[object, object | None]] = {}
    for opt in field_options(v2g=v2g):
        if opt.path in exclude:
            continue
        if opt.section not in groups:
            what = (
                "v2g.V2GConfig (the regularizer)" if opt.section == "v2g" else f"PipelineConfig.{opt.section}"
            )
            groups[opt.section] = parser.add_argument_group(f"--{opt.section}.*: {what}")
            defaults[opt.section] = _defaults_of(opt.section)
        default, paper = defaults[opt.section]
        value = getattr(default, opt.name)
        note = f"default: {_show(value)}"
        if paper is not None and getattr(paper, opt.name) != value:
            note += f"; --preset paper: {_show(getattr(paper, opt.name))}"
        _, nargs = _shape(_optional(opt.kind)[0])
        groups[opt.section].add_argument(
            opt.flag,
            dest=f"cfg:{opt.path}",
            action=_Store,
            nargs=nargs,
            default=argparse.SUPPRESS,
            metavar=_metavar(opt.kind),
            help=f"{opt.help.rstrip('.')} ({note})".replace("%", "%%"),
        )


def given_options(args: argparse.Namespace) -> dict[str, Any]:
    """The configuration options given on the command line: ``{dotted path: raw text}``, in their order."""
    return dict(getattr(args, _GIVEN, None) or {})


def given_argv(args: argparse.Namespace) -> list[str]:
    """The configuration options given on the command line as argv tokens again (for a child command)."""
    out: list[str] = []
    for path, raw in given_options(args).items():
        out.append(option_for(path).flag)
        out += list(raw) if isinstance(raw, list) else [raw]
    return out


def _scalar(element: Any, text: str, nullable: bool) -> Any:
    low = text.strip().lower()
    if nullable and low in ("none", "null"):
        return None
    if element is bool:
        if low in _TRUE:
            return True
        if low in _FALSE:
            return False
        raise ValueError("expected true or false")
    if element is int:
        return int(text)
    if element is float:
        value = float(text)
        if not math.isfinite(value):
            raise ValueError("expected a finite number")
        return value
    return text


def _expected(opt: FieldOption) -> str:
    base, nullable = _optional(opt.kind)
    element, nargs = _shape(base)
    name = {int: "an integer", float: "a finite number", str: "text", bool: "true or false"}.get(
        element, "a value"
    )
    if nargs == "+":
        name = f"one or more values, each {name}"
    elif nargs is not None:
        name = f"{nargs} values, each {name}"
    return name + (" (or none)" if nullable else "")


def parse_text(opt: FieldOption, raw: str | list[str]) -> Any:
    """Convert an option's raw text with its field's type.

    Raises:
        ConfigError: the text does not parse, naming the option and the expected type.
    """
    base, nullable = _optional(opt.kind)
    element, nargs = _shape(base)
    try:
        if nargs is None:
            return _scalar(element, str(raw), nullable)
        texts = list(raw) if isinstance(raw, list) else [str(raw)]
        if nullable and len(texts) == 1 and texts[0].strip().lower() in ("none", "null"):
            return None
        return tuple(_scalar(element, t, False) for t in texts)
    except ValueError:
        shown = " ".join(raw) if isinstance(raw, list) else raw
        raise ConfigError(
            f"{opt.flag}: expected {_expected(opt)}, got {shown!r}.", expected=_expected(opt), actual=raw
        ) from None


def coerce_value(opt: FieldOption, value: Any, source: str) -> Any:
    """Check a value read from a JSON file against its field's type (a JSON list becomes a tuple).

    Args:
        opt: the field.
        value: the JSON value.
        source: where it was read, for the message (``--config run/config.json``).

    Raises:
        ConfigError: a value of the wrong type, naming the key, the file and the option.
    """
    base, nullable = _optional(opt.kind)
    element, nargs = _shape(base)

    def ok(v: Any) -> bool:
        if element is bool:
            return isinstance(v, bool)
        if element is int:
            return isinstance(v, int) and not isinstance(v, bool)
        if element is float:
            return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        return isinstance(v, str)

    if value is None and nullable:
        return None
    if nargs is None and ok(value):
        return float(value) if element is float else value
    if nargs is not None and isinstance(value, (list, tuple)) and all(ok(v) for v in value):
        if nargs == "+" and value or len(value) == nargs:
            return tuple(float(v) if element is float else v for v in value)
    raise ConfigError(
        f"{source}: expected {opt.path} to be {_expected(opt)}, got {value!r} (its option: {opt.flag}).",
        expected=_expected(opt),
        actual=value,
    )
