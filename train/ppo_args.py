"""Command-line glue of :class:`TrainConfig`: one option per field (``aeroground train``), the
config of parsed arguments, and the command line that reproduces a config."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import itertools
import shlex
import textwrap
from collections.abc import Callable
from dataclasses import fields
from typing import Any

from aeroground_env.config import UAV_MODELS
from train.ppo_config import TrainConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add one option per :class:`TrainConfig` field (``--uav-model``, ``--shield on|off``, ...),
    with the field's docstring as help; a bad value is a one-line ``parser.error``."""
    docs = _field_docs(TrainConfig)
    for f in fields(TrainConfig):
        default = f.default
        help_text = f"{docs.get(f.name, '')} (default: {_format_value(default)})"
        flag = "--" + f.name.replace("_", "-")
        convert = _value_parser(f.name, default)
        if isinstance(default, bool):
            parser.add_argument(flag, type=convert, default=default, metavar="{on,off}",
                                help=help_text)
        elif isinstance(default, tuple):  # tuples of integers; an empty default: may stay so
            parser.add_argument(flag, type=convert, nargs="+" if default else "*",
                                default=list(default), metavar="N", help=help_text)
        elif f.name == "uav_model":
            parser.add_argument(flag, choices=UAV_MODELS, default=default, help=help_text)
        else:
            parser.add_argument(flag, type=convert, default=default,
                                metavar=f.name.upper(), help=help_text)


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The :class:`TrainConfig` of parsed arguments (other attributes of ``args`` are ignored)."""
    values = {f.name: getattr(args, f.name) for f in fields(TrainConfig) if hasattr(args, f.name)}
    for name in ("net_arch", "more_pairs"):
        if name in values:
            values[name] = tuple(values[name])
    return TrainConfig(**values)


def command_line(config: TrainConfig, program: str = "aeroground train") -> str:
    """The command line that reproduces ``config`` (every option spelled out)."""
    parts = [program]
    for f in fields(TrainConfig):
        value = getattr(config, f.name)
        if value == ():  # an empty list option (no extra crowds): its default, left out
            continue
        parts.append("--" + f.name.replace("_", "-"))
        if isinstance(value, tuple):
            parts.extend(str(v) for v in value)
        else:
            parts.append(shlex.quote(_format_value(value)))
    return " ".join(parts)


def _format_value(value: Any) -> str:
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, tuple):
        return " ".join(str(v) for v in value)
    return str(value)


def _value_parser(name: str, default: Any) -> Callable[[str], Any]:
    """argparse ``type`` for field ``name``: convert, then validate with TrainConfig's rules."""
    kind = bool if isinstance(default, bool) else int if isinstance(default, tuple) \
        else type(default)

    def convert(text: str) -> Any:
        try:
            if kind is bool:
                if text.lower() not in ("on", "off", "true", "false", "1", "0"):
                    raise ValueError
                value: Any = text.lower() in ("on", "true", "1")
            else:
                value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected {'on or off' if kind is bool else kind.__name__}, got {text!r}"
            ) from None
        try:
            # the value alone (a crowd size is checked against --pairs once both are known)
            base = TrainConfig(pairs=abs(value) + 1) if name == "more_pairs" else TrainConfig()
            dataclasses.replace(base, **{name: (value,) if isinstance(default, tuple)
                                         else value})
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
        return value

    convert.__name__ = name
    return convert


def _field_docs(cls: type) -> dict[str, str]:
    """Attribute docstrings of a dataclass (the string after each field), one line each."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):
        return {}
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs = {}
    for node, after in itertools.pairwise(body):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)):
            docs[node.target.id] = " ".join(after.value.value.split())
    return docs
