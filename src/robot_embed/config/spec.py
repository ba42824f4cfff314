"""The Spec machinery: a config field's help, bounds and choices, checked on creation.

Each config is a frozen dataclass whose fields carry a :class:`Spec` (help text, bounds,
choices). ``__post_init__`` checks every field against its spec, so the Python API and
the CLI refuse the same values with the same message; the CLI builds its options from
these fields (LeRobot's way), so no default or list of choices is written twice.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import MISSING, dataclass, field, fields
from pathlib import PurePath
from typing import Any

from robot_embed.errors import InputError


def check_choice(name: str, value: object, choices: tuple[str, ...]) -> None:
    """Refuse ``value`` unless it is one of ``choices``, naming them all."""
    if value not in choices:
        raise InputError(f"unknown {name} {value!r}; expected one of {', '.join(choices)}")


# ---------------------------------------------------------------------- field specs
@dataclass(frozen=True)
class Spec:
    """What a config field accepts, and how the CLI shows it.

    ``low``/``high`` bound numbers (``*_open``: strictly); tuples of numbers are checked
    element by element. ``parse`` turns a CLI string into the field's value.
    ``families`` restricts a data field to some robot families (``None`` on the others).
    A field without a default is a required option.
    """

    help: str
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple[str, ...] | None = None
    parse: Callable[[str], Any] | None = None
    families: tuple[str, ...] | None = None
    #: The CLI's view: the flag (default ``--field-name``), the placeholder in ``--help``,
    #: and, for a path, what it names (``file``, ``dir`` or ``any``).
    flag: str | None = None
    metavar: str | None = None
    path: str | None = None
    #: Other flags the option also answers to (an older name kept working).
    aliases: tuple[str, ...] = ()

    def bounds(self) -> str:
        if self.low is not None and self.high is not None:
            left, right = "(" if self.low_open else "[", ")" if self.high_open else "]"
            return f"in {left}{_num(self.low)}, {_num(self.high)}{right}"
        if self.low is not None:
            return f"{'>' if self.low_open else '>='} {_num(self.low)}"
        if self.high is not None:
            return f"{'<' if self.high_open else '<='} {_num(self.high)}"
        return "finite"

    def check(self, flag: str, value: object) -> None:
        if value is None or self.path is not None:
            return
        if self.choices is not None:
            check_choice(flag, value, self.choices)
            return
        if isinstance(value, bool) or not isinstance(value, int | float | tuple):
            return
        for item in value if isinstance(value, tuple) else (value,):
            if isinstance(item, str | PurePath):
                continue
            if (
                not isinstance(item, int | float)
                or not math.isfinite(item)
                or not self._inside(item)
            ):
                raise InputError(f"expected {flag} {self.bounds()} (got {value!r})")

    def _inside(self, value: float) -> bool:
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return False
        return not (
            self.high is not None and (value >= self.high if self.high_open else value > self.high)
        )


def _num(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else repr(value)


#: The default of a field that must be given (a required option).
REQUIRED: Any = MISSING


def spec_field(default: Any, spec: Spec) -> Any:
    """A dataclass field with its :class:`Spec` (``REQUIRED``: no default)."""
    return field(default=default, metadata={"spec": spec})


def flag_name(name: str) -> str:
    return "--" + name.replace("_", "-")


def validate(config: object) -> None:
    """Check every field of a config dataclass against its :class:`Spec`."""
    for f in fields(config):  # type: ignore[arg-type]
        spec = f.metadata.get("spec")
        if spec is not None:
            spec.check(spec.flag or flag_name(f.name), getattr(config, f.name))


def config_field(cls: type, name: str) -> Any:
    """The dataclass field ``name`` of config class ``cls`` (its type, default and spec)."""
    for f in fields(cls):
        if f.name == name:
            return f
    raise KeyError(name)


def parse_int_set(text: str) -> tuple[int, ...]:
    """'2-4' → (2, 3, 4); '2,4' → (2, 4); '3' → (3,)."""
    try:
        if "-" in text.strip()[1:]:
            low, high = (int(v) for v in text.split("-", 1))
            values = tuple(range(low, high + 1))
        else:
            values = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"expected a range like 2-4 or a list like 2,3,4 (got {text!r})") from None
    if not values:
        raise InputError(f"expected at least one value in {text!r} (is the range reversed?)")
    return values


def parse_range(text: str) -> tuple[float, float]:
    """'0.1:0.4' → (0.1, 0.4)."""
    try:
        low, high = (float(v) for v in text.split(":"))
    except ValueError:
        raise InputError(f"expected LOW:HIGH, like 0.1:0.4 (got {text!r})") from None
    return low, high
