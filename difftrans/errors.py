"""The errors of the user's input and of the user's environment, kept apart from bugs.

Every message of the project's input checks begins with the field (a config field, a model
option, a document key, a command-line flag), then what is wrong and the fix:
``steps: must be a whole number >= 1, got 0.``. The command line maps each error class to its
exit code, so the code says the cause:

- :class:`InputError` (and its :class:`FieldError`, and the scene, medium and nesting errors):
  bad input, exit 2. A FieldError carries its field as an attribute, so the CLI maps it to its
  flag (``steps`` → ``--steps``) without reading the message.
- :class:`EnvironmentProblem`: the input is fine but the machine is not (a scheduler that cannot
  be reached, a full disk, a missing GL driver, an unusable cache folder, too little memory),
  exit 4.
- anything else, a plain ``ValueError`` or ``KeyError`` included, is a bug: exit 1 with a log.

Both input classes are ValueErrors, so code that catches ValueError still catches them.
"""

from __future__ import annotations

__all__ = ["InputError", "FieldError", "EnvironmentProblem"]


class InputError(ValueError):
    """Bad input; ``str(err)`` begins with what to fix (a field, a file, a name)."""


class FieldError(InputError):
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


class EnvironmentProblem(RuntimeError):
    """The machine cannot do what valid input asks; ``str(err)`` is ``"<what>: <detail>"``.

    Attributes:
        what: the resource at fault (``--scheduler``, ``DIFFTRANS_CACHE``, ``disk``, ``memory``,
            ``GL driver``).
        detail: what is wrong and what to do.
    """

    def __init__(self, what: str, detail: str):
        super().__init__(f"{what}: {detail}")
        self.what = what
        self.detail = detail
