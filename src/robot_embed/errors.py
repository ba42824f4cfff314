"""The one exception type for bad user input.

Everything that a user can get wrong (a flag value, a URDF, a dataset directory, a run
directory) raises :class:`InputError` with a message that names the problem and the fix.
It subclasses :class:`ValueError`, so library callers can catch either; the CLI turns it
into one line on stderr and exit code 2.
"""


class InputError(ValueError):
    """Bad input from the user: the message names the problem and the fix."""


def differing_settings(mine: dict, theirs: dict) -> str:
    """The keys whose values differ, for "was made with other settings (differs in: …)"."""
    return ", ".join(sorted(k for k in mine if mine[k] != theirs.get(k)))


def check_same_settings(where: object, mine: dict, theirs: dict, made: str, fix: str) -> None:
    """Refuse to continue ``where`` (a dataset or run) made with other settings."""
    differ = differing_settings(mine, theirs)
    if differ:
        raise InputError(f"{where} was {made} with other settings (differs in: {differ}); {fix}")
