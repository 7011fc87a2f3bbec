"""The one error protocol of qpdual's inputs (files and arguments).

Every loader and validator raises a subclass of :class:`InputError`, a ``ValueError`` that
names the *source* (file or argument), the *field* at fault and what was *expected*, so a
caller can catch them all at once and a person can fix the input from the message alone.
"""

from __future__ import annotations


class InputError(ValueError):
    """Unusable input: ``"<source>: field '<field>': expected <expected>; found <found>"``.

    Attributes
    ----------
    source : str
        The file name, or the argument name when no file is involved.
    field : str
        The field (column, array, metadata key, argument) at fault.
    expected : str
        What was expected instead.
    found : str or None
        What was found, when it helps.
    """

    def __init__(self, source: str, field: str, expected: str, found: str | None = None) -> None:
        self.source = source
        self.field = field
        self.expected = expected
        self.found = found
        message = f"{source}: field '{field}': expected {expected}"
        if found is not None:
            message += f"; found {found}"
        super().__init__(message)
