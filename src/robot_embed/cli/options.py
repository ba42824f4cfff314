"""Click options generated from the fields of config dataclasses (LeRobot's and tyro's
way, on click): a field's type, default, bounds, choices, flag and help become its option,
and the option checks what it reads by the field's :class:`~robot_embed.config.spec.Spec`,
with the API's message. Hand-written because the specs (bounds, parsers, families) are
the project's own; click does the parsing."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import MISSING
from pathlib import Path
from typing import Any

import click

from robot_embed.config.spec import config_field, flag_name
from robot_embed.errors import InputError


class FieldOption(click.Option):
    """An option generated from a config field (every option of the CLI is one); ``field``
    is that dataclass field."""

    def __init__(self, *args: Any, field: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.field = field


def option(config: type, name: str, **overrides: Any) -> Callable:
    """The click option of field ``name`` of config class ``config``: flag, type, default,
    choices, bounds and help from the field and its :class:`~robot_embed.config.spec.Spec`
    (``overrides``: a command's own help, or a default left to a preset)."""
    field = config_field(config, name)
    spec, annotation = field.metadata["spec"], str(field.type)
    kwargs: dict[str, Any] = {"help": spec.help, "metavar": spec.metavar}
    kwargs.update(cls=FieldOption, field=field)
    if field.default is MISSING:
        kwargs["required"] = True
    else:
        kwargs.update(default=field.default, show_default=field.default not in (None, ()))
    if annotation.startswith("bool"):
        kwargs.update(is_flag=True, show_default=False)
    elif annotation.startswith("tuple[str"):
        kwargs["multiple"] = True
    if spec.path is not None:
        kwargs["type"] = click.Path(
            file_okay=spec.path != "dir", dir_okay=spec.path != "file", path_type=Path
        )
    elif spec.choices is not None:
        kwargs["type"] = click.Choice(spec.choices)
    elif annotation.startswith(("int", "float")):
        kwargs["type"] = int if annotation.startswith("int") else float
    flag = spec.flag or flag_name(name)

    def check(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
        """The spec's parser and bounds, with the API's message, as the value is read."""
        try:
            value = spec.parse(value) if spec.parse and value is not None else value
        except InputError as error:
            raise InputError(f"{flag}: {error}") from None
        spec.check(flag, value)
        return value

    if spec.parse is not None:
        kwargs.update(type=str, default=None, show_default=False)
    kwargs["callback"] = check
    kwargs.update(overrides)
    return click.option(flag, *spec.aliases, name, **kwargs)


def options(config: type, *names: str, **overrides: dict[str, Any]) -> Callable:
    """The options of fields ``names`` of ``config`` (``overrides[name]``: that one's)."""

    def apply(function: Callable) -> Callable:
        for name in reversed(names):
            function = option(config, name, **overrides.get(name, {}))(function)
        return function

    return apply


class NumbersOption(FieldOption):
    """An option followed by several numbers (``--target x y z [qw qx qy qz]``): it takes
    the tokens up to the next option."""

    def add_to_parser(self, parser: Any, ctx: click.Context) -> None:
        super().add_to_parser(parser, ctx)
        for name in self.opts:
            option = parser._long_opt.get(name) or parser._short_opt.get(name)
            if option is None:
                continue
            process = option.process

            def greedy(value: str, state: Any, process: Callable = process) -> None:
                values = [value]
                while state.rargs and not state.rargs[0].startswith("--"):
                    values.append(state.rargs.pop(0))
                process(" ".join(values), state)

            option.process = greedy
