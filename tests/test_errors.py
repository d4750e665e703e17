"""FieldError: the message begins with its field, the field is an attribute, and the CLI renames
it to its flag from the attribute (a message that merely starts like a field is left alone)."""

from __future__ import annotations

import pytest

from difftrans.cli import _flagged
from difftrans.errors import FieldError
from difftrans.fit import FitConfig


def test_message_and_attributes():
    e = FieldError("steps", "must be a whole number >= 1, got 0.")
    assert isinstance(e, ValueError)
    assert str(e) == "steps: must be a whole number >= 1, got 0."
    assert (e.field, e.detail) == ("steps", "must be a whole number >= 1, got 0.")
    r = e.renamed("--steps")
    assert str(r) == "--steps: must be a whole number >= 1, got 0." and r.field == "--steps"


def test_config_checks_raise_field_errors_the_cli_renames():
    with pytest.raises(FieldError) as info:
        FitConfig(steps=0).validate()
    assert info.value.field == "steps"
    assert str(_flagged(info.value, {"steps": "--steps"})).startswith("--steps: must be")
    # a field without a flag, and a plain ValueError that only looks like one, are unchanged
    assert _flagged(info.value, {"lr": "--lr"}) is info.value
    plain = ValueError("steps: not a field error")
    assert _flagged(plain, {"steps": "--steps"}) is plain
