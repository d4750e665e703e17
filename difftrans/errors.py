"""The error of bad input: :class:`FieldError` names the field at fault.

Every message of the project's input checks begins with the field (a config field, a model
option, a document key, a command-line flag), then what is wrong and the fix:
``steps: must be a whole number >= 1, got 0.``. A FieldError carries that field as an
attribute, so the CLI maps it to its flag (``steps`` → ``--steps``) without reading the message.
It is a ValueError: code that catches ValueError catches it.
"""

from __future__ import annotations

__all__ = ["FieldError"]


class FieldError(ValueError):
    """Bad input in ``field``; ``str(err)`` is ``"<field>: <detail>"``.

    Attributes:
        field: what to fix (e.g. ``steps``, ``fog.sigma``, ``--res``).
        detail: the rest of the message (what is wrong and the fix).
    """

    def __init__(self, field: str, detail: str):
        super().__init__(f"{field}: {detail}")
        self.field = field
        self.detail = detail

    def renamed(self, field: str) -> FieldError:
        """The same error under another name for its field (e.g. the command-line flag)."""
        return FieldError(field, self.detail)
