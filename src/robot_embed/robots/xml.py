"""Reading a robot file's XML safely, for every reader: a bounded read (a pipe or
``/dev/zero`` cannot exhaust memory) and a parse that refuses DTDs and entities
(defusedxml: no external entity or entity expansion ever runs)."""

from __future__ import annotations

from pathlib import Path
from xml.etree.ElementTree import Element, ParseError

import defusedxml.ElementTree as SafeET
from defusedxml import DefusedXmlException

from robot_embed.errors import InputError


def read_capped(path: Path, limit: int, kind: str) -> bytes:
    """At most ``limit`` bytes of ``path`` (never more than ``limit + 1`` read), or one
    line naming the problem; ``kind`` names the file (``URDF``, ``MJCF model``)."""
    try:
        if path.is_dir():
            raise InputError(f"{path}: is a directory; pass the {kind} file")
        with path.open("rb") as handle:
            data = handle.read(limit + 1)
    except OSError as error:
        raise InputError(f"{path}: cannot read the {kind} ({error.strerror})") from None
    if len(data) > limit:
        raise InputError(f"{path}: file is larger than {limit} bytes; refusing it")
    return data


def xml_root(data: bytes, source: str, kind: str) -> Element:
    """The root element of a robot file's XML text (a BOM and leading blanks allowed, as
    PyBullet allows them)."""
    if b"\x00" in data:
        raise InputError(f"{source}: contains a NUL byte; a {kind} is XML text")
    try:
        return SafeET.fromstring(
            data.removeprefix(b"\xef\xbb\xbf").lstrip(), forbid_dtd=True, forbid_entities=True
        )
    except DefusedXmlException:
        raise InputError(
            f"{source}: DTDs and entities are not allowed in a {kind}; remove the <!DOCTYPE>"
        ) from None
    except ParseError as error:
        raise InputError(f"{source}: malformed XML ({error})") from None
