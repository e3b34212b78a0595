"""Bad input from the user: one exception type, so the CLI can tell it from a bug.

`asciivla.cli.main` prints an `InputError` as one line naming the bad value and exits with status 2;
anything else keeps its traceback. Argument checks in the commands' config dataclasses call `require`
in `__post_init__`, so a bad flag is refused before any model, dataset or endpoint is touched.
"""

from __future__ import annotations


class InputError(Exception):
    """A value, path or file given by the user that asciivla refuses (not a bug in asciivla).

    Deliberately not a ValueError: tyro turns a ValueError raised while it builds a config into a
    multi-line box, while an InputError reaches `asciivla.cli.main` unchanged. Errors that callers
    also catch as ValueError (`data.DataFormatError`, `data.LeakError`) derive from both.
    """


def require(ok: bool, message: str) -> None:
    """Raise `InputError(message)` unless `ok`; the message names the flag and the value given."""
    if not ok:
        raise InputError(message)
